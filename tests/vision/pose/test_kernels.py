"""The small-N kernels reproduce the camera models' own projection, Jacobian and unprojection."""

from __future__ import annotations

import numpy as np
import pytest

from agilesight.calib.camera import FisheyeCamera, PinholeCamera
from agilesight.vision.pose import _kernels


@pytest.mark.parametrize(
    "camera", [FisheyeCamera.t265(), FisheyeCamera.t265(1.0), PinholeCamera.from_fov(640, 480, 1.2)]
)
def test_kernels_match_camera_model(camera, rng):
    P = rng.normal(size=(500, 3))
    P[:, 2] = np.abs(P[:, 2]) + 0.05
    P = P[camera.valid(P)]
    uv, J = camera.project_jacobian(P)
    out = np.array(_kernels.project_jacobian(camera, P.tolist()))
    np.testing.assert_allclose(out[:, :2], uv, atol=1e-9)
    np.testing.assert_allclose(out[:, 2:].reshape(-1, 2, 3), J, atol=1e-9, rtol=1e-9)
    np.testing.assert_allclose(np.array(_kernels.project(camera, P.tolist())), uv, atol=1e-9)
    rays = camera.unproject(uv)
    mine = _kernels.unproject(camera, uv.tolist())
    assert all(r is not None for r in mine)
    np.testing.assert_allclose(np.array(mine), rays, atol=1e-12)


def test_jacobian_matches_finite_differences(cam):
    P = [(0.3, -0.2, 1.5), (2.0, 1.0, 0.5), (0.0, 0.0, 3.0), (-1.0, 0.2, -0.1)]
    for p, row in zip(P, _kernels.project_jacobian(cam, P), strict=True):
        J = row[2:]
        num = np.zeros((2, 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-6
            num[:, k] = (cam.project(np.add(p, d)[None])[0] - cam.project(np.subtract(p, d)[None])[0]) / 2e-6
        np.testing.assert_allclose(np.reshape(J, (2, 3)), num, atol=1e-4)


def test_pixel_outside_image_circle_has_no_ray(cam):
    assert _kernels.unproject(cam, [(0.0, 0.0), (cam.cx, cam.cy), (float("nan"), 1.0)]) == [
        None,
        (0.0, 0.0, 1.0),
        None,
    ]
    assert np.isnan(cam.unproject(np.array([[0.0, 0.0]]))).all()


def test_pixels_just_outside_the_image_circle_get_the_rim_ray(cam):
    k1, k2, k3, k4 = cam.k
    th = cam.theta_max
    td = th * (1 + th**2 * (k1 + th**2 * (k2 + th**2 * (k3 + th**2 * k4))))
    u_rim = cam.cx + td * cam.fx
    assert _kernels.unproject(cam, [(u_rim + 1.0, cam.cy)]) == [None]
    (ray,) = _kernels.rays_near_circle(cam, [(u_rim + 1.0, cam.cy)], 2.0)
    np.testing.assert_allclose(ray, [np.sin(th), 0.0, np.cos(th)], atol=1e-9)
    assert _kernels.rays_near_circle(cam, [(u_rim + 3.0, cam.cy)], 2.0) == [None]


def test_pixel_scale_is_the_local_magnification(cam):
    for ray in [(0.0, 0.0, 1.0), (0.5, 0.2, 0.8426149773176359), (0.9, 0.0, 0.4358898943540673)]:
        r = np.asarray(ray)
        e1 = np.cross(r, [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(r, e1)
        _, J = cam.project_jacobian(r[None])
        ref = np.sqrt(abs(np.linalg.det(np.column_stack([J[0] @ e1, J[0] @ e2]))))
        assert _kernels.pixel_scale(cam, ray) == pytest.approx(ref, rel=1e-6)


def test_pixel_residuals_match_the_camera_projection(cam, rng):
    from agilesight.vision.pose import _lm

    R = _lm.exp_so3(0.2, -0.1, 0.3)
    t = [0.3, -0.2, 2.5]
    obj = rng.normal(size=(5, 3)).tolist()
    obs = rng.uniform(0, 400, (5, 2))
    P = np.asarray(obj) @ np.asarray(R).T + t
    res, cost = _lm.pixel_residuals(cam, R, t, obj, [tuple(o) for o in obs.tolist()])
    np.testing.assert_allclose(np.reshape(res, (5, 2)), cam.project(P) - obs, atol=1e-9)
    assert cost == pytest.approx(float(((cam.project(P) - obs) ** 2).sum()))
