"""FisheyeCamera / PinholeCamera against OpenCV, which defines the truth for KB4."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agilesight.calib import Camera, FisheyeCamera, PinholeCamera


def _rays(rng: np.random.Generator, n: int, theta_max: float) -> np.ndarray:
    theta = np.sqrt(rng.uniform(0, theta_max**2, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)


def test_t265_preset_is_the_factory_model_at_half_resolution() -> None:
    full = FisheyeCamera.t265(scale=1.0)
    assert (full.width, full.height) == (848, 800)
    assert (full.fx, full.fy, full.cx, full.cy) == (286.22, 287.48, 419.47, 386.98)
    half = FisheyeCamera.t265()
    assert (half.width, half.height) == (424, 400)
    assert half.fx == pytest.approx(143.11) and half.fy == pytest.approx(143.74)
    # Pixel-centre convention: u' = s (u + 0.5) - 0.5.
    assert half.cx == pytest.approx(0.5 * (419.47 + 0.5) - 0.5)
    assert half.cy == pytest.approx(0.5 * (386.98 + 0.5) - 0.5)
    assert half.k == full.k


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_project_equals_cv2_fisheye_over_the_valid_field_of_view(rng, scale) -> None:
    cam = FisheyeCamera.t265(scale)
    P = _rays(rng, 20000, cam.theta_max) * rng.uniform(0.1, 30.0, (20000, 1))
    ref, _ = cv2.fisheye.projectPoints(P.reshape(1, -1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    assert np.abs(cam.project(P) - ref.reshape(-1, 2)).max() < 1e-6


def test_unproject_inverts_project_to_1e9_rad_up_to_the_image_circle(rng) -> None:
    cam = FisheyeCamera.t265()
    assert np.rad2deg(cam.theta_max) == pytest.approx(85.0)
    rays = _rays(rng, 50000, cam.theta_max)
    rays[:4] = [[0, 0, 1], [np.sin(cam.theta_max), 0, np.cos(cam.theta_max)], [0, 1e-9, 1], [1e-14, 0, 1]]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    back = cam.unproject(cam.project(rays * 3.0))
    err = np.arctan2(np.linalg.norm(np.cross(back, rays), axis=1), (back * rays).sum(1))
    assert err.max() < 1e-9


def test_scaled_camera_projects_consistently_with_resized_pixels(rng) -> None:
    full = FisheyeCamera.t265(1.0)
    half = full.scaled(0.5)
    P = _rays(rng, 1000, full.theta_max)
    np.testing.assert_allclose(half.project(P), 0.5 * (full.project(P) + 0.5) - 0.5, atol=1e-9)


def test_jacobian_matches_finite_differences(rng) -> None:
    cam = FisheyeCamera.t265()
    P = _rays(rng, 2000, cam.theta_max) * rng.uniform(0.5, 10, (2000, 1))
    P[0] = [0.0, 0.0, 2.0]  # on the optical axis
    _, J = cam.project_jacobian(P)
    eps = 1e-6
    Jn = np.stack(
        [(cam.project(P + eps * e) - cam.project(P - eps * e)) / (2 * eps) for e in np.eye(3)], axis=2
    )
    np.testing.assert_allclose(J, Jn, atol=1e-5 * np.abs(Jn).max())


def test_valid_mask_and_image_circle() -> None:
    cam = FisheyeCamera.t265()
    P = np.array([[0, 0, 1.0], [1, 0, 0.0], [0, 0, -1.0], [0, 0, 0.0], [np.nan, 0, 1]])
    np.testing.assert_array_equal(cam.valid(P), [True, False, False, False, False])
    mask = cam.image_circle_mask()
    assert mask.shape == (400, 424)
    assert mask[200, 212] and not mask[0, 0]
    # Pixels beyond the image circle unproject to NaN, never to a wrong ray.
    assert np.isnan(cam.unproject(np.array([[0.0, 0.0]]))).all()


def test_in_image_uses_the_pixel_centre_convention() -> None:
    cam = FisheyeCamera.t265()
    uv = np.array([[-0.5, -0.5], [-0.51, 10], [423.5, 399.5], [423.51, 10]])
    np.testing.assert_array_equal(cam.in_image(uv), [True, False, True, False])


def test_pinhole_matches_cv2_project_points(rng) -> None:
    cam = PinholeCamera.from_fov(640, 480, np.deg2rad(90))
    P = _rays(rng, 500, np.deg2rad(40)) * 4
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, None)
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)
    back = cam.unproject(cam.project(P))
    np.testing.assert_allclose(back, P / np.linalg.norm(P, axis=1, keepdims=True), atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(fx=-1.0), "positive"),
        (dict(k=(0.0, 0.0, 0.0)), "4 coefficients"),
        (dict(cx=float("nan")), "finite"),
    ],
)
def test_bad_parameters_are_refused(kwargs, match) -> None:
    base = dict(fx=100.0, fy=100.0, cx=50.0, cy=50.0, k=(0.0, 0.0, 0.0, 0.0), width=100, height=100)
    with pytest.raises(ValueError, match=match):
        FisheyeCamera(**(base | kwargs))


def test_project_refuses_wrong_shapes() -> None:
    with pytest.raises(ValueError, match="N×3"):
        FisheyeCamera.t265().project(np.zeros((3, 2)))


def test_both_models_are_cameras_and_an_unrelated_object_is_not() -> None:
    fish, pin = FisheyeCamera.t265(), PinholeCamera.from_fov(640, 480, 1.2)
    assert isinstance(fish, Camera) and isinstance(pin, Camera)
    assert not isinstance(object(), Camera)
    # the shared members come from the protocol
    assert fish.in_image(np.array([[0.0, 0.0]])).all() and pin.in_image(np.array([[-1.0, 0.0]])).sum() == 0
