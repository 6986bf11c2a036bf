"""The compiled KB4 kernels against OpenCV's fisheye model, finite differences and themselves."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agilesight.calib import kb4
from agilesight.calib.camera import FisheyeCamera


@pytest.fixture
def cam() -> FisheyeCamera:
    return FisheyeCamera.t265()


def _points_in_front(rng: np.random.Generator, n: int) -> np.ndarray:
    P = rng.normal(size=(n, 3))
    P[:, 2] = np.abs(P[:, 2]) + 0.05
    return P


def test_point_jacobian_equals_cv2_fisheye_translation_jacobian(cam, rng) -> None:
    # With rvec = tvec = 0, OpenCV's d(u, v)/d(tvec) is the Jacobian w.r.t. the point itself.
    P = _points_in_front(rng, 300)
    ref_uv, J_cv = cv2.fisheye.projectPoints(P.reshape(1, -1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    rows = kb4.project_jacobian(cam.kb4_params, P)
    np.testing.assert_allclose(rows[:, :2], ref_uv.reshape(-1, 2), atol=1e-8)
    np.testing.assert_allclose(
        rows[:, 2:].reshape(-1, 2, 3), J_cv[:, 11:14].reshape(-1, 2, 3), rtol=1e-7, atol=1e-6
    )


def test_batched_and_single_point_calls_agree(cam, rng) -> None:
    P = _points_in_front(rng, 50)
    batch = kb4.project_jacobian(cam.kb4_params, P)
    single = np.vstack([kb4.project_jacobian(cam.kb4_params, P[i : i + 1]) for i in range(len(P))])
    np.testing.assert_array_equal(batch, single)
    np.testing.assert_array_equal(kb4.project(cam.kb4_params, P), batch[:, :2])


def test_points_without_a_pixel_give_nan_rows(cam) -> None:
    P = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [np.nan, 0.0, 1.0], [0.0, np.inf, 1.0], [0.0, 0.0, 2.0]])
    rows = kb4.project_jacobian(cam.kb4_params, P)
    assert np.isnan(rows[:4]).all()
    # On the axis: the pinhole limit.
    np.testing.assert_allclose(rows[4], [cam.cx, cam.cy, cam.fx / 2, 0, 0, 0, cam.fy / 2, 0])
    np.testing.assert_array_equal(np.isnan(kb4.project(cam.kb4_params, P)), np.isnan(rows[:, :2]))


def test_unproject_inverts_project_and_refuses_pixels_outside_the_circle(cam, rng) -> None:
    P = _points_in_front(rng, 500)
    P = P[cam.valid(P)]
    rays = kb4.unproject(cam.kb4_params, cam.theta_max, kb4.project(cam.kb4_params, P))
    np.testing.assert_allclose(rays, P / np.linalg.norm(P, axis=1, keepdims=True), atol=1e-12)
    rim = cam.cx + cam.theta_d_max * cam.fx
    out = kb4.unproject(cam.kb4_params, cam.theta_max, np.array([[rim + 1.0, cam.cy], [np.nan, 0.0]]))
    assert np.isnan(out).all()


@pytest.mark.parametrize("six", [True, False])
def test_pose_normal_equations_match_finite_differences(cam, rng, six) -> None:
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(rng.normal(0.0, 0.3, 3)).as_matrix()
    t = np.array([0.2, -0.1, 3.0])
    obj = rng.uniform(-0.75, 0.75, (4, 3))
    obs = kb4.project(cam.kb4_params, obj @ R.T + t) + rng.normal(0.0, 1.0, (4, 2))
    up = np.array([0.1, -0.99, 0.1])
    up /= np.linalg.norm(up)

    def residuals(p: np.ndarray) -> np.ndarray:
        w = p[3:6] if six else p[3] * up
        Rp = Rotation.from_rotvec(w).as_matrix() @ R
        return (kb4.project(cam.kb4_params, obj @ Rp.T + t + p[:3]) - obs).ravel()

    m = 6 if six else 4
    J = np.empty((8, m))
    for k in range(m):
        d = np.zeros(6)
        d[k] = 1e-6
        J[:, k] = (residuals(d) - residuals(-d)) / 2e-6
    r = residuals(np.zeros(6))
    M, res = kb4.pose_normal_equations(cam.kb4_params, R, t, obj, obs, up, six)
    Jr = np.column_stack([J, r])
    np.testing.assert_allclose(res, r, atol=1e-9)
    np.testing.assert_allclose(M, Jr.T @ Jr, rtol=1e-5, atol=1e-6 * np.abs(Jr.T @ Jr).max())
    res2, cost = kb4.pose_residuals(cam.kb4_params, R, t, obj, obs)
    np.testing.assert_array_equal(res2, res)
    assert cost == pytest.approx(float(r @ r), rel=1e-12)
