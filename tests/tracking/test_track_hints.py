"""Confirmed tracks hand the detector's second stage candidates where their objects project."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.flightlog import FlightLog
from agilesight.geometry import invert_T
from agilesight.tracking.pipeline import HintGate, TrackRunConfig, replay, track_hints


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("hints") / "real2.mcap"
    args = [
        "data",
        "flight",
        "--out",
        str(p),
        "--scenario",
        "real2",
        "--seed",
        "3",
        "--seconds",
        "1.5",
        "--mono",
    ]
    assert main(args) == 0
    return p


def _last_tracked_frame(log: FlightLog):
    """The last frame with a confirmed gate track (exact true keypoints), its image and camera pose."""
    from agilesight.vision.pose import camera_poses_at

    frames = list(replay(log, TrackRunConfig(oracle_noise_px=0.0)))
    fr = next(f for f in reversed(frames) if f.tracks and any(t.is_confirmed for t in f.tracks))
    T_W_C, _ = camera_poses_at(log.poses[log.drone], log.T_B_C, np.array([fr.stamp_ns]))
    img = dict(log.iter_images())[fr.stamp_ns]
    truth = {o.class_id: o for o in log.keypoints("/truth/keypoints")[fr.stamp_ns]}
    return fr, img, invert_T(T_W_C[0]), truth


def test_hints_are_the_projections_of_the_tracked_objects(rendered: Path) -> None:
    log = FlightLog.read(rendered)
    fr, _, T_C_W, truth = _last_tracked_frame(log)
    hints = track_hints(fr.tracks, log.camera, T_C_W)
    gate = next(h for h in hints if h.class_id == 0)
    assert gate.meta["hint"] and gate.score == 0.0 and gate.name.startswith("gate")
    vis = truth[0].keypoints[:, 2] > 0
    assert vis.sum() >= 2
    np.testing.assert_allclose(gate.keypoints[vis, :2], truth[0].keypoints[vis, :2], atol=0.5)
    x1, y1, x2, y2 = gate.box_xyxy
    assert (gate.keypoints[vis, 0] > x1).all() and (gate.keypoints[vis, 0] < x2).all()
    assert (gate.keypoints[vis, 1] > y1).all() and (gate.keypoints[vis, 1] < y2).all()


def test_the_refiner_finds_a_tracked_gate_the_first_stage_misses(rendered: Path) -> None:
    from agilesight.vision.detect import Detector

    log = FlightLog.read(rendered)
    fr, img, T_C_W, truth = _last_tracked_frame(log)
    det = Detector.load()
    det.set_operating_point(candidate_conf=1.0)  # the first stage hands over nothing
    assert not [o for o in det.detect(img) if o.class_id == 0]
    found = [o for o in det.detect(img, track_hints(fr.tracks, log.camera, T_C_W)) if o.class_id == 0]
    assert len(found) == 1 and found[0].meta["hint"]
    vis = truth[0].keypoints[:, 2] > 0
    err = np.linalg.norm(found[0].keypoints[vis, :2] - truth[0].keypoints[vis, :2], axis=1)
    assert err.mean() < 2.0, err


def test_a_track_gets_hints_only_while_the_first_stage_sees_it(rendered: Path) -> None:
    from dataclasses import replace

    log = FlightLog.read(rendered)
    fr, _, T_C_W, truth = _last_tracked_frame(log)
    gate = HintGate(max_gap=2)

    def gate_hints() -> list:
        return [h for h in gate.hints(fr.tracks, log.camera, T_C_W) if h.class_id == 0]

    assert gate_hints()  # a track the gate has not met yet: confirmed by detections
    gate.observe([])
    assert gate_hints()  # missed by the first stage for 2 frames: still looked for
    gate.observe([replace(truth[0], meta={"hint": True})])  # found only through its own hint
    assert not gate_hints()  # 3 frames without a first-stage detection: no more hints
    gate.observe([truth[0]])  # the first stage finds it again
    assert gate_hints()
    gate.observe([truth[1]] if 1 in truth else [])  # a pole does not count for the gate
    gate.observe([])
    assert gate_hints() and not gate_hints()
