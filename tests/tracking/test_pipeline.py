"""End to end on a tiny synthetic flight log: true keypoints + noise → pose → tracker → estimates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agilesight.flightlog import FlightLog
from agilesight.geometry import wrap_angle_pi, yaw_from_R
from agilesight.tracking.pipeline import TrackRunConfig, noisy_keypoints, object_sigma_px, run_tracking
from agilesight.tracking.simulate import LinearObject, write_flight_log

OBJECTS = [
    LinearObject("gate_1", "gate", (1.0, 0.3, 1.5), (0.0, 0.3, 0.0), yaw0=0.2),
    LinearObject("pole_1", "cylinder", (-0.5, -1.0, 0.0)),
]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("flight") / "flight.mcap"
    write_flight_log(str(p), OBJECTS, seconds=3.0)
    return p


@pytest.fixture(scope="module")
def tracked(flight: Path) -> tuple[Path, object]:
    out = flight.parent / "tracks.mcap"
    res = run_tracking(flight, out, TrackRunConfig(oracle_noise_px=0.5, seed=3))
    return out, res


def _errors(flight: Path, tracks: Path, track: str, truth: str, after_s: float = 0.5):
    log, tl = FlightLog.read(flight), FlightLog.read(tracks)
    est = tl.estimates[track]
    keep = est.stamps_ns >= est.stamps_ns[0] + int(after_s * 1e9)
    T_true, valid = log.poses[truth].interpolate(est.stamps_ns[keep])
    assert valid.all()
    T_est = est.T[keep]
    pos = np.linalg.norm(T_est[:, :3, 3] - T_true[:, :3, 3], axis=1)
    yaw = np.array(
        [
            wrap_angle_pi(yaw_from_R(a[:3, :3]) - yaw_from_R(b[:3, :3]))
            for a, b in zip(T_est, T_true, strict=True)
        ]
    )
    return pos, yaw, tl


def test_estimates_of_a_moving_gate_land_within_a_few_cm_of_the_truth(flight: Path, tracked) -> None:
    out, res = tracked
    assert res.frames == 90 and res.skipped == 0
    assert res.estimates.get("gate_1", 0) > 80
    pos, yaw, tl = _errors(flight, out, "gate_1", "gate_1")
    assert np.sqrt(np.mean(pos**2)) < 0.04 and pos.max() < 0.08
    assert np.sqrt(np.mean(yaw**2)) < 0.05
    assert res.truth["gate"]["id_switches"] == 0 and res.truth["gate"]["tracks"] == ["gate_1"]
    assert res.truth["gate"]["motp"] < 0.05
    cov = tl.estimate_covariances["gate_1"]
    assert cov.shape[1:] == (6, 6) and np.all(cov[:, 0, 0] > 0)


def test_estimates_of_a_cylinder_land_within_a_few_cm_of_the_truth(flight: Path, tracked) -> None:
    out, res = tracked
    assert "cylinder_1" in res.estimates
    pos, _, _ = _errors(flight, out, "cylinder_1", "pole_1")
    assert np.sqrt(np.mean(pos**2)) < 0.04


def test_track_log_holds_detections_metadata_and_camera(flight: Path, tracked) -> None:
    out, _ = tracked
    tl = FlightLog.read(out)
    det = tl.keypoints("/detections")
    assert len(det) == 90
    src = FlightLog.read(flight).keypoints()
    s0 = min(src)
    a = next(o for o in det[s0] if o.name == "gate_1").keypoints
    b = next(o for o in src[s0] if o.name == "gate_1").keypoints
    d = np.linalg.norm(a[:, :2] - b[:, :2], axis=1)
    assert 0.0 < d.mean() < 2.5  # 0.5 px noise was added
    assert tl.metadata["keypoints"] == "oracle" and tl.metadata["oracle_noise_px"] == 0.5
    assert tl.camera is not None and tl.T_B_C is not None


def test_same_seed_replays_bit_for_bit_and_another_seed_differs(
    flight: Path, tracked, tmp_path: Path
) -> None:
    out, _ = tracked
    again = tmp_path / "again.mcap"
    run_tracking(flight, again, TrackRunConfig(oracle_noise_px=0.5, seed=3))
    other = tmp_path / "other.mcap"
    run_tracking(flight, other, TrackRunConfig(oracle_noise_px=0.5, seed=4))
    a, b, c = (FlightLog.read(p).estimates["gate_1"].T for p in (out, again, other))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[-1], c[-1])


def test_noisy_keypoints_leave_unlabelled_points_alone() -> None:
    from agilesight.detection import KeypointObject

    kp = np.array([[10.0, 10, 2], [20, 10, 2], [20, 20, 0], [10, 20, 1]])
    o = KeypointObject(0, np.array([10.0, 10, 20, 20]), kp, name="g")
    (n,) = noisy_keypoints([o], 1.0, np.random.default_rng(1))
    assert n.name == "g" and np.array_equal(n.keypoints[2], kp[2])
    assert np.all(n.keypoints[[0, 1, 3], :2] != kp[[0, 1, 3], :2])
    assert np.array_equal(o.keypoints, kp)  # the input is not modified


def test_replay_yields_one_frame_result_per_image_in_stamp_order(flight: Path) -> None:
    from agilesight.tracking.pipeline import replay

    log = FlightLog.read(flight)
    frames = list(replay(log, TrackRunConfig(oracle_noise_px=0.0)))
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and len(stamps) == 90
    assert np.array_equal(np.array(stamps), log.image_stamps_ns)
    last = frames[-1]
    assert all(m.stamp_ns == last.stamp_ns for m in last.measurements)
    (gate,) = [t for t in last.tracks if t.class_name == "gate"]
    T, _ = log.poses["gate_1"].interpolate(np.array([last.stamp_ns]))
    assert np.linalg.norm(gate.position - T[0, :3, 3]) < 0.01  # exact keypoints: millimetres


def test_on_frame_sees_every_tracked_image_and_can_write_into_the_track_log(
    flight: Path, tmp_path: Path
) -> None:
    seen = []

    def on_frame(frame, writer) -> None:
        seen.append(frame.stamp_ns)
        confirmed = [t for t in frame.tracks if t.is_confirmed]
        writer.cmd_vel(frame.stamp_ns, [0.1 * len(confirmed), 0.0, 0.0])

    out = tmp_path / "t.mcap"
    run_tracking(flight, out, TrackRunConfig(oracle_noise_px=0.5), on_frame=on_frame)
    assert len(seen) == 90 and seen == sorted(seen)
    stamps, v, _ = FlightLog.read(out).cmd_vel
    assert np.array_equal(stamps, np.array(seen)) and v[-1, 0] == pytest.approx(0.2)


def test_object_sigma_follows_the_detectors_keypoint_spreads() -> None:
    from agilesight.detection import KeypointObject

    kp = np.array([[10.0, 10, 2], [20, 10, 2], [20, 20, 1], [10, 20, 0]])
    box = np.array([10.0, 10, 20, 20])

    def obj(spread):
        return KeypointObject(0, box, kp, 0.9, "gate", kpt_spread=spread)

    assert object_sigma_px(obj(None), 1.5) == 1.5  # one stage, oracle: the floor
    # RMS over the labelled keypoints (v > 0); the unlabelled one's spread is ignored
    assert object_sigma_px(obj([3.0, 4.0, 5.0, 100.0]), 1.5) == pytest.approx(np.sqrt((9 + 16 + 25) / 3))
    assert object_sigma_px(obj([0.2, 0.3, 0.4, 0.5]), 1.5) == 1.5  # never below the floor
    with pytest.raises(ValueError, match="kpt_spread needs 4 values"):  # spreads that do not fit
        obj([3.0, 4.0])
    assert object_sigma_px(obj([np.inf, 4.0, np.inf, 1.0]), 1.5) == 4.0


# ------------------------------------------------------------------ which truth objects are in view
#: The scene of test_pipeline plus a pole behind the drone, never in view.
SCENE = [*OBJECTS, LinearObject("pole_2", "cylinder", (-8.0, 0.5, 0.0))]


def _published(tracks: Path) -> list[tuple[int, list[tuple[str, str, np.ndarray]]]]:
    """What run_tracking published per image, read back from its track log."""
    from agilesight.tracking.evaluation import class_from_name

    tl = FlightLog.read(tracks)
    per: dict[int, list] = {int(s): [] for s in tl.keypoints("/detections")}
    for tid, series in tl.estimates.items():
        for st, T in zip(series.stamps_ns, series.T, strict=True):
            per[int(st)].append((tid, class_from_name(tid), T[:3, 3]))
    return sorted(per.items())


@pytest.fixture(scope="module")
def with_and_without_truth_keypoints(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("visibility")
    with_kp, without_kp = d / "with.mcap", d / "without.mcap"
    write_flight_log(str(with_kp), SCENE, seconds=3.0)
    write_flight_log(str(without_kp), SCENE, seconds=3.0, truth_keypoints_topic=False)
    res = run_tracking(with_kp, d / "tracks.mcap", TrackRunConfig(oracle_noise_px=0.5, seed=3))
    return res, _published(d / "tracks.mcap"), FlightLog.read(without_kp)


def test_same_tracks_score_alike_with_true_keypoints_and_with_projected_visibility(
    with_and_without_truth_keypoints,
) -> None:
    from agilesight.tracking.pipeline import score_against_truth, truth_visibility

    res, published, stripped = with_and_without_truth_keypoints
    assert "/truth/keypoints" not in stripped.topics
    ref = res.truth
    assert ref["visibility"] == "truth_keypoints"
    visible, how = truth_visibility(stripped, [s for s, _ in published])
    assert how == "projected" and all("pole_2" not in v for v in visible.values())
    proj = score_against_truth(stripped, published, visible, visibility=how)
    assert proj["visibility"] == "projected" and "camera" in proj["visibility_note"]
    for cls in ("gate", "cylinder"):
        assert proj[cls]["mota"] == pytest.approx(ref[cls]["mota"], abs=0.02), cls
        assert proj[cls]["id_switches"] == ref[cls]["id_switches"]
    assert proj["gospa"] == pytest.approx(ref["gospa"], abs=0.02)
    assert ref["cylinder"]["mota"] > 0.8  # the tracked pole, the unseen one not counted


def test_unknown_visibility_is_labelled_and_counts_every_object_as_in_view(
    with_and_without_truth_keypoints, tmp_path: Path
) -> None:
    from agilesight.flightlog import FlightLogWriter
    from agilesight.tracking.pipeline import score_against_truth, truth_visibility

    res, published, stripped = with_and_without_truth_keypoints
    unk = score_against_truth(stripped, published, None)
    assert unk["visibility"] == "unknown"
    assert "every mocap object counted as in view" in unk["visibility_note"]
    # the pole behind the drone counts as missed in every frame: what the label warns of
    assert unk["cylinder"]["mota"] < res.truth["cylinder"]["mota"] - 0.3
    assert unk["gospa"] > res.truth["gospa"] + 0.3
    bare = tmp_path / "bare.mcap"  # mocap poses, no camera: nothing to project through
    with FlightLogWriter(bare) as w:
        for k in range(10):
            w.pose(10 + k * 10_000_000, np.eye(4), "drone")
    assert truth_visibility(FlightLog.read(bare), [10, 20]) == (None, "unknown")
