"""Calibration from corner arrays: recovers the truth, rejects outliers, reports honest σ."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agilesight.calib import FisheyeCamera, PinholeCamera
from agilesight.calib.board import parse_board
from agilesight.calib.calibrate import ViewObservation, calibrate
from agilesight.calib.synth import sample_board_poses
from agilesight.errors import CalibrationError

CAM = FisheyeCamera.t265()
BOARD = parse_board("checker:9x6:0.03")


def _views(cam, n: int, sigma_2d: float, rng: np.random.Generator) -> tuple[list[ViewObservation], list]:
    poses = sample_board_poses(cam, BOARD, n, rng)
    obs = []
    for i, T in enumerate(poses):
        uv = cam.project(BOARD.object_points() @ T[:3, :3].T + T[:3, 3])
        obs.append(ViewObservation(f"v{i:02d}", uv + rng.normal(0, sigma_2d / np.sqrt(2), uv.shape)))
    return obs, poses


def test_fisheye_calibration_recovers_the_camera_and_the_board_poses(rng) -> None:
    obs, poses = _views(CAM, 25, 0.2, rng)
    res = calibrate(obs, BOARD, (CAM.width, CAM.height))
    cam = res.camera
    assert isinstance(cam, FisheyeCamera)
    assert res.rms == pytest.approx(0.2, rel=0.1)
    for name in ("fx", "fy", "cx", "cy"):
        err = getattr(cam, name) - getattr(CAM, name)
        assert abs(err) < 4 * res.std[name] + 1e-9, name
        assert 0 < res.std[name] < 0.5
    assert abs(cam.fx / CAM.fx - 1) < 0.003
    # Poses: the views' translations come back to a fraction of a millimetre.
    by_name = {v.name: v for v in res.views}
    for o, T in zip(obs, poses, strict=True):
        if o.name in by_name:
            assert np.linalg.norm(by_name[o.name].T_C_B[:3, 3] - T[:3, 3]) < 2e-3


def test_calibration_rms_matches_opencv_fisheye_calibrate(rng) -> None:
    obs, _ = _views(CAM, 12, 0.3, rng)
    res = calibrate(obs, BOARD, (CAM.width, CAM.height), max_rounds=1)
    obj = [BOARD.object_points().reshape(1, -1, 3)] * len(obs)
    img = [o.corners.reshape(1, -1, 2) for o in obs]
    flags = (
        cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
        | cv2.fisheye.CALIB_FIX_SKEW
        | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    )
    f0 = 424 / np.pi
    K0 = np.array([[f0, 0, 211.5], [0, f0, 199.5], [0, 0, 1.0]])
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, D, _, _ = cv2.fisheye.calibrate(
        obj, img, (424, 400), K0, np.zeros((4, 1)), flags=flags, criteria=crit
    )
    assert res.rms == pytest.approx(rms, rel=1e-6)
    assert res.camera.fx == pytest.approx(K[0, 0], rel=1e-9)


def test_parameter_std_matches_the_spread_over_noise_draws() -> None:
    rng = np.random.default_rng(7)
    poses = sample_board_poses(CAM, BOARD, 10, rng)
    clean = [CAM.project(BOARD.object_points() @ T[:3, :3].T + T[:3, 3]) for T in poses]
    fx, stds = [], []
    for _ in range(8):
        obs = [ViewObservation(f"v{i}", c + rng.normal(0, 0.5, c.shape)) for i, c in enumerate(clean)]
        res = calibrate(obs, BOARD, (424, 400), max_rounds=1)
        fx.append(res.camera.fx)
        stds.append(res.std["fx"])
    # Eight draws: the sample SD lies within a factor 2 of the predicted σ.
    assert 0.5 < np.std(fx, ddof=1) / np.mean(stds) < 2.0


def test_a_corrupted_view_is_rejected_as_an_outlier(rng) -> None:
    obs, _ = _views(CAM, 10, 0.2, rng)
    obs[3] = ViewObservation(obs[3].name, obs[3].corners + rng.normal(0, 4.0, obs[3].corners.shape))
    res = calibrate(obs, BOARD, (CAM.width, CAM.height))
    assert [n for n, _ in res.rejected] == ["v03"]
    assert "outlier view" in res.rejected[0][1]
    assert res.rms < 0.3
    assert abs(res.camera.fx - CAM.fx) < 0.5


def test_outlier_corners_are_dropped_once_more_than_20_views(rng) -> None:
    obs, _ = _views(CAM, 22, 0.2, rng)
    obs[5].corners[10] += [3.0, -2.0]
    obs[9].corners[40] += [-2.5, 2.5]
    res = calibrate(obs, BOARD, (CAM.width, CAM.height))
    dropped = {v.name: v.outliers for v in res.views if v.outliers}
    assert dropped.get("v05", 0) >= 1 and dropped.get("v09", 0) >= 1
    assert res.corners_rejected <= 6
    v5 = next(v for v in res.views if v.name == "v05")
    assert np.any(np.all(np.isclose(v5.dropped, obs[5].corners[10]), axis=1))


def test_pinhole_model_calibrates_with_zero_distortion(rng) -> None:
    cam = PinholeCamera(400.0, 402.0, 319.2, 241.7, 640, 480)
    obs, _ = _views(cam, 12, 0.2, rng)
    res = calibrate(obs, BOARD, (640, 480), model="pinhole")
    assert isinstance(res.camera, PinholeCamera)
    assert abs(res.camera.fx - 400.0) < 4 * res.std["fx"] + 0.05
    assert abs(res.camera.cx - 319.2) < 4 * res.std["cx"] + 0.05
    assert res.rms == pytest.approx(0.2, rel=0.15)
    assert set(res.std) == {"fx", "fy", "cx", "cy"}


def test_fewer_than_three_views_raise(rng) -> None:
    obs, _ = _views(CAM, 2, 0.2, rng)
    with pytest.raises(CalibrationError, match="only 2 usable views"):
        calibrate(obs, BOARD, (424, 400))


def test_summary_has_the_design_keys(rng) -> None:
    obs, _ = _views(CAM, 6, 0.2, rng)
    s = calibrate(obs, BOARD, (424, 400)).summary()
    for key in ("rms", "fx", "fy", "cx", "cy", "k", "views_used", "views_rejected"):
        assert key in s
    assert len(s["k"]) == 4 and s["views_used"] == 6


def test_a_degenerate_view_is_rejected_before_opencv_sees_it(rng) -> None:
    """A board a kilometre away spans a fraction of a pixel; OpenCV would fail without naming it."""
    obs, _ = _views(CAM, 8, 0.2, rng)
    T = np.eye(4)
    T[:3, 3] = [0.05, 0.02, 1000.0]
    far = CAM.project(BOARD.object_points() @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, 0.2, (54, 2))
    res = calibrate([*obs[:4], ViewObservation("far", far), *obs[4:]], BOARD, (424, 400))
    assert len(res.rejected) == 1
    assert res.rejected[0][0] == "far" and "degenerate view" in res.rejected[0][1]
    assert len(res.views) == 8


@pytest.mark.parametrize("fx", [90.0, 320.0])
def test_lenses_far_from_opencvs_default_focal_guess_calibrate(fx) -> None:
    """OpenCV 5's own start (f = max(w, h)/π) fails on these; the homography-based guess does not."""
    rng = np.random.default_rng(1)
    cam = FisheyeCamera(fx, fx, 211.0, 199.0, CAM.k, 424, 400)
    obs, _ = _views(cam, 10, 0.2, rng)
    res = calibrate(obs, BOARD, (424, 400))
    assert abs(res.camera.fx - fx) < 4 * res.std["fx"]
    assert abs(res.camera.fx / fx - 1) < 0.02
    assert res.rms == pytest.approx(0.2, rel=0.2)


def test_exact_projections_give_back_the_exact_camera(rng) -> None:
    obs, _ = _views(CAM, 10, 0.0, rng)
    res = calibrate(obs, BOARD, (424, 400))
    assert res.rms < 1e-6
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(res.camera, name) == pytest.approx(getattr(CAM, name), abs=1e-5)
    np.testing.assert_allclose(res.camera.k, CAM.k, atol=1e-6)


def test_check_cond_failures_set_the_named_view_aside_and_retry() -> None:
    """Real OpenCV: from a poor start (f = 110 px) CHECK_COND names views; they are set aside, the
    calibration goes on, and from its solution every view is accepted again."""
    from agilesight.calib.calibrate import _fisheye_once

    rng = np.random.default_rng(1)
    poses = sample_board_poses(CAM, BOARD, 10, rng)
    # From this poor start OpenCV's outcome turns on the last bits of the corners (a change of
    # 6e-14 px makes InitExtrinsics fail instead), so they are rounded to a micro-pixel: the data no
    # longer depends on the rounding of the projection (6, 7 or 8 decimals all give the same run).
    obs = [
        ViewObservation(
            f"v{i}",
            np.round(
                CAM.project(BOARD.object_points() @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, 0.14, (54, 2)), 6
            ),
        )
        for i, T in enumerate(poses)
    ]
    K0 = np.array([[110.0, 0, 211.5], [0, 110.0, 199.5], [0, 0, 1]])
    fit = _fisheye_once(obs, BOARD, (424, 400), range(10), K0, None)
    assert fit.ill and len(fit.kept) >= 3
    assert sorted(fit.ill + fit.kept) == list(range(10))
    assert abs(fit.K[0, 0] - CAM.fx) < 2.0
    again = _fisheye_once(obs, BOARD, (424, 400), range(10), fit.K, fit.D)
    assert again.ill == [] and len(again.kept) == 10
    assert abs(again.K[0, 0] - CAM.fx) < 0.5
