"""A shortened ``agilesight demo`` end to end, its figures checked against the truth it rendered."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.flightlog import FlightLog

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    argv = ["demo", "--out", str(out), "--seconds", "4", "--oracle-noise", "1.0", "--image-stride", "3"]
    assert main(argv) == 0
    return out


def test_demo_writes_every_artefact(demo_dir: Path) -> None:
    for name in ("flight.mcap", "tracks.mcap", "report.md", "demo.rrd", "demo.json", "errors.png"):
        assert (demo_dir / name).stat().st_size > 0, name
    rerun = Path(sys.executable).with_name("rerun")
    r = subprocess.run(
        [str(rerun), "rrd", "verify", str(demo_dir / "demo.rrd")], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    report = (demo_dir / "report.md").read_text()
    assert "paper (AgilePilot)" in report and "gate_1" in report


def _recomputed_errors(out: Path) -> dict[str, np.ndarray]:
    """Each evaluated object's position errors, recomputed from the two logs alone: the estimates
    of the tracks the evaluation paired with it against the interpolated mocap truth."""
    flight = FlightLog.read(out / "flight.mcap")
    tracks = FlightLog.read(out / "tracks.mcap")
    res = json.loads((out / "demo.json").read_text())["evaluation"]["objects"]
    errs = {}
    for name, obj in res.items():
        parts = []
        for tname in obj["tracks"]:
            est = tracks.estimates[tname]
            T, ok = flight.poses[name].interpolate(est.stamps_ns)
            d = est.positions_xyz[ok] - T[ok, :3, 3]
            parts.append(np.linalg.norm(d if obj["class"] == "gate" else d[:, :2], axis=1))
        if parts:
            errs[name] = np.concatenate(parts)
    return errs


def _check_figures_against_logs(out: Path) -> dict:
    res = json.loads((out / "demo.json").read_text())["evaluation"]["objects"]
    for name, e in _recomputed_errors(out).items():
        pos = res[name]["position"]
        assert pos["rmse"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-6)
        assert pos["mean"] == pytest.approx(e.mean(), rel=1e-6)
        assert pos["max"] == pytest.approx(e.max(), rel=1e-6)
    return res


def test_demo_errors_equal_an_independent_comparison_with_the_mocap_truth(demo_dir: Path) -> None:
    res = _check_figures_against_logs(demo_dir)
    gate = res["gate_1"]
    # With 1 px keypoint noise the tracker is well inside issue 7's oracle targets.
    assert gate["position"]["rmse"] < 0.08
    assert gate["yaw"]["rmse"] < 0.08


def test_demo_with_the_shipped_detector_reports_figures_that_match_the_logs(tmp_path: Path) -> None:
    out = tmp_path / "det"
    assert main(["demo", "--out", str(out), "--seconds", "3", "--image-stride", "5"]) == 0
    assert "the shipped detector" in (out / "report.md").read_text()
    res = _check_figures_against_logs(out)
    # the shipped detector on the demo's mono frames: gate 0.035 m, pole 0.046 m (colour frames through
    # grey_of, unlike the detector's training renders: 0.060 m and 0.213 m)
    assert res["gate_1"]["position"]["rmse"] < 0.05
    assert res["cylinder_1"]["position"]["rmse"] < 0.1
    tracks = FlightLog.read(out / "tracks.mcap")
    detections = tracks.keypoints("/detections")
    assert sum(len(v) for v in detections.values()) > 0  # the detector saw something


def test_demo_policy_runtime_writes_a_command_per_frame(demo_dir: Path) -> None:
    tracks = FlightLog.read(demo_dir / "tracks.mcap")
    stamps, v, _ = tracks.cmd_vel
    n_frames = json.loads((demo_dir / "demo.json").read_text())["tracking"]["frames"]
    assert len(stamps) == n_frames
    assert np.all(np.isfinite(v))
    assert np.abs(v[:, :2]).max() <= 3.0 + 1e-9 and np.abs(v[:, 2]).max() <= 2.0 + 1e-9
    # Once the gate is tracked the planner flies (not only hovers).
    assert np.linalg.norm(v, axis=1).max() > 0.3


def test_demo_bad_input_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--out", str(tmp_path / "d"), "--scenario", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[-1]
    assert main(["demo", "--out", str(tmp_path / "d"), "--seconds", "-1"]) == 2
