"""``agilesight track``: a run on a synthetic log, and every bad input → exit 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.tracking.simulate import LinearObject, write_flight_log

OBJECTS = [LinearObject("gate_1", "gate", (1.0, 0.0, 1.5), (0.0, 0.2, 0.0))]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("cli") / "flight.mcap"
    write_flight_log(str(p), OBJECTS, seconds=1.5)
    return p


def _one_line_error(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("agilesight: error: ")
    for w in words:
        assert w in err, err
    return err


def test_track_writes_estimates_and_json(flight: Path, tmp_path: Path, capsys) -> None:
    out, js = tmp_path / "t.mcap", tmp_path / "r.json"
    rc = main(
        ["track", str(flight), "--out", str(out), "--oracle-noise", "1.0", "--seed", "2", "--json", str(js)]
    )
    assert rc == 0 and out.is_file()
    res = json.loads(js.read_text())
    assert res["frames"] == 45 and res["tracks"]["gate_1"] > 35
    assert res["truth"]["visibility"] == "truth_keypoints"
    assert "gate_1" in capsys.readouterr().out
    assert main(["track", str(flight), "--out", str(tmp_path / "t2.mcap"), "--oracle-noise", "1.0"]) == 0
    text = capsys.readouterr().out
    assert "(objects in view: those with a true keypoint in the image (the log's /truth/keypoints))" in text


def test_track_is_a_top_level_command_with_examples(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["track", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "--oracle-noise 1.0" in text


def test_missing_log(tmp_path: Path, capsys) -> None:
    out = tmp_path / "t.mcap"
    assert main(["track", str(tmp_path / "nope.mcap"), "--out", str(out), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "nope.mcap", "not found")
    assert not out.exists()


def test_model_and_oracle_noise_together(flight: Path, tmp_path: Path, capsys) -> None:
    args = [
        "track",
        str(flight),
        "--out",
        str(tmp_path / "t.mcap"),
        "--model",
        "m.onnx",
        "--oracle-noise",
        "1",
    ]
    assert main(args) == 2
    _one_line_error(capsys, "--model", "--oracle-noise")


@pytest.mark.parametrize(
    ("flag", "value", "word"), [("--oracle-noise", "-1", "--oracle-noise"), ("--sigma-px", "0", "--sigma-px")]
)
def test_bad_numbers(flight: Path, tmp_path: Path, capsys, flag: str, value: str, word: str) -> None:
    args = ["track", str(flight), "--out", str(tmp_path / "t.mcap"), "--oracle-noise", "1", flag, value]
    assert main(args) == 2
    _one_line_error(capsys, word)


def test_log_without_truth_keypoints_with_oracle_noise(tmp_path: Path, capsys) -> None:
    from agilesight.calib.camera import FisheyeCamera
    from agilesight.flightlog import FlightLogWriter
    from agilesight.geometry import R_B_C_FORWARD, make_T

    p = tmp_path / "nokp.mcap"
    with FlightLogWriter(p) as w:
        w.camera_info(1, FisheyeCamera.t265())
        w.tf_static(1, "body", "camera", make_T(R_B_C_FORWARD, [0.1, 0, 0]))
        for k in range(10):
            w.pose(10 + k * 10_000_000, np.eye(4), "drone")
            w.image(10 + k * 10_000_000, np.zeros((8, 8), np.uint8), fmt="png")
    out = tmp_path / "t.mcap"
    assert main(["track", str(p), "--out", str(out), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "/truth/keypoints", "--oracle-noise")
    assert not out.exists()


def test_log_without_camera_or_drone(tmp_path: Path, capsys) -> None:
    from agilesight.flightlog import FlightLogWriter

    p = tmp_path / "bare.mcap"
    with FlightLogWriter(p) as w:
        for k in range(10):
            w.pose(10 + k * 10_000_000, np.eye(4), "drone")
    assert main(["track", str(p), "--out", str(tmp_path / "t.mcap"), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "no camera model")


def test_not_an_mcap_file(tmp_path: Path, capsys) -> None:
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"this is not mcap")
    assert main(["track", str(p), "--out", str(tmp_path / "t.mcap"), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "junk.mcap")


def test_output_equal_to_input_or_a_directory(flight: Path, tmp_path: Path, capsys) -> None:
    before = flight.read_bytes()
    assert main(["track", str(flight), "--out", str(flight), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "overwrite")
    assert flight.read_bytes() == before
    assert main(["track", str(flight), "--out", str(tmp_path), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "directory")


def test_missing_model_or_profile(flight: Path, tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "t.mcap")
    assert main(["track", str(flight), "--out", out, "--model", str(tmp_path / "m.onnx")]) == 2
    _one_line_error(capsys, "m.onnx", "not found")
    assert main(["track", str(flight), "--out", out, "--oracle-noise", "1", "--profile", "nope.yaml"]) == 2
    _one_line_error(capsys, "nope.yaml")


@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_corrupt_detector_model(flight: Path, tmp_path: Path, capsys, suffix: str) -> None:
    model = tmp_path / f"m{suffix}"
    model.write_bytes(b"junk")
    out = tmp_path / "t.mcap"
    assert main(["track", str(flight), "--out", str(out), "--model", str(model)]) == 2
    _one_line_error(capsys, f"m{suffix}")
    assert not out.exists()


def test_without_model_uses_the_shipped_detector_or_says_it_is_missing(
    flight: Path, tmp_path: Path, capsys
) -> None:
    from agilesight.vision.detect import WEIGHTS_DIR

    out = tmp_path / "t.mcap"
    rc = main(["track", str(flight), "--out", str(out)])
    if any((WEIGHTS_DIR / n).is_file() for n in ("detector.onnx", "detector.pt")):
        assert rc == 0 and out.is_file()
    else:
        assert rc == 2
        _one_line_error(capsys, "detector")
        assert not out.exists()


def test_profile_supplies_camera_extrinsics_and_drone_topic(tmp_path: Path, capsys) -> None:
    """A log with no camera_info, no /tf_static and the drone under another name tracks via --profile."""
    from agilesight.calib.camera import FisheyeCamera
    from agilesight.flightlog import FlightLogWriter
    from agilesight.geometry import R_B_C_FORWARD, make_T, pose7_from_T, rot_z
    from agilesight.tracking.simulate import drone_pose, truth_keypoints

    cam = FisheyeCamera.t265()
    cam.save(tmp_path / "cam.yaml")
    T_B_C = make_T(R_B_C_FORWARD, [0.1, 0.0, 0.0])
    (gate,) = OBJECTS
    start, vel = np.array([-4.0, 0.0, 1.5]), np.array([0.5, 0.0, 0.0])
    log = tmp_path / "theirs.mcap"
    with FlightLogWriter(log) as w:
        for k in range(151):
            t = k / 100
            w.pose(10**9 + int(t * 1e9), drone_pose(t, start, vel), "quad")
            w.pose(10**9 + int(t * 1e9), make_T(rot_z(gate.yaw(t)), gate.position(t)), "gate_1")
        for k in range(40):
            t = 0.005 + k / 30
            kps = truth_keypoints(OBJECTS, t, drone_pose(t, start, vel) @ T_B_C, cam)
            w.keypoints(10**9 + int(round(t * 1e9)), kps)
    out = tmp_path / "t.mcap"
    assert main(["track", str(log), "--out", str(out), "--oracle-noise", "0.5"]) == 2
    _one_line_error(capsys, "no camera model")
    prof = tmp_path / "p.yaml"
    prof.write_text(
        "camera: cam.yaml\n"
        f"T_B_C: {[float(v) for v in pose7_from_T(T_B_C)]}\n"
        "drone: /mocap/quad\n"
        "objects:\n  - {name: gate_1, topic: /mocap/gate_1, class: gate, size: 1.5}\n"
    )
    js = tmp_path / "r.json"
    rc = main(
        [
            "track",
            str(log),
            "--out",
            str(out),
            "--oracle-noise",
            "0.5",
            "--profile",
            str(prof),
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    res = json.loads(js.read_text())
    assert res["tracks"]["gate_1"] > 30 and res["truth"]["gate"]["id_switches"] == 0
    assert res["truth"]["gate"]["motp"] < 0.05


def test_tracker_config_file_is_applied(flight: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "tracker.yaml"
    cfg.write_text("confirm_m: 5\nconfirm_n: 5\ngate: {q_xy: 0.5, q_yaw: 0.02}\n")
    js = {}
    for name, extra in (("default", []), ("five", ["--tracker-config", str(cfg)])):
        out, j = tmp_path / f"{name}.mcap", tmp_path / f"{name}.json"
        args = ["track", str(flight), "--out", str(out), "--oracle-noise", "1", "--json", str(j), *extra]
        assert main(args) == 0
        js[name] = json.loads(j.read_text())
    assert js["five"]["tracks"]["gate_1"] == js["default"]["tracks"]["gate_1"] - 2  # confirmed 2 scans later


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("confirm_m: 3\nfoo: 1\n", ["'foo'", "unknown field"]),
        ("gate: {q: 1}\n", ["gate", "'q'"]),
        ("confirm_m: x\n", ["'confirm_m'", "number"]),
        ("confirm_m: 6\nconfirm_n: 5\n", ["confirm_m"]),
        ("gate: {q_xy: -1}\n", ["q_xy", ">= 0"]),
        ("[1, 2\n", ["tracker.yaml", "line"]),
        ("- 1\n- 2\n", ["mapping"]),
    ],
)
def test_bad_tracker_config(flight: Path, tmp_path: Path, capsys, text: str, words: list[str]) -> None:
    cfg = tmp_path / "tracker.yaml"
    cfg.write_text(text)
    out = tmp_path / "t.mcap"
    args = ["track", str(flight), "--out", str(out), "--oracle-noise", "1", "--tracker-config", str(cfg)]
    assert main(args) == 2
    _one_line_error(capsys, "tracker.yaml", *words)
    assert not out.exists()


def test_truncated_log_is_tracked_up_to_the_cut_with_a_warning_or_refused(
    flight: Path, tmp_path: Path, capsys
) -> None:
    from agilesight.flightlog import FlightLogWarning

    data = flight.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    out = tmp_path / "t.mcap"
    with pytest.warns(FlightLogWarning, match="truncated"):
        assert main(["track", str(cut), "--out", str(out), "--oracle-noise", "1"]) == 0
    assert out.is_file()
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: len(data) // 2])
    out2 = tmp_path / "t2.mcap"
    assert main(["track", str(half), "--out", str(out2), "--oracle-noise", "1"]) == 2
    _one_line_error(capsys, "half.mcap", "truncated")
    assert not out2.exists()


def test_refiner_options(flight: Path, tmp_path: Path, capsys) -> None:
    from agilesight.tracking.pipeline import _detector
    from agilesight.vision.detect import shipped_refiner_path

    out = tmp_path / "t.mcap"
    base = ["track", str(flight), "--out", str(out)]
    assert main([*base, "--oracle-noise", "1", "--refiner", "none"]) == 2
    _one_line_error(capsys, "--refiner", "--oracle-noise")
    assert main([*base, "--refiner", str(tmp_path / "r.onnx")]) == 2
    _one_line_error(capsys, "r.onnx", "not found")
    assert main([*base, "--corners", str(tmp_path / "c.onnx")]) == 2
    _one_line_error(capsys, "c.onnx", "not found")
    corners = shipped_refiner_path("corners")
    if corners is None:
        pytest.skip("no shipped second stage")
    assert main([*base, "--refiner", str(corners)]) == 2  # a corner model is not an object refiner
    _one_line_error(capsys, corners.name, "object refiner")
    assert not out.exists()
    assert _detector(None, None, None).__self__.refiner is None  # --refiner none: one stage
    two = _detector(None).__self__
    assert two.refiner is not None and two.refiner.corners is not None
    assert main([*base, "--refiner", "none"]) == 0 and out.is_file()


def test_candidate_options_reach_the_detector_or_are_one_line_errors(
    flight: Path, tmp_path: Path, capsys
) -> None:
    """``--candidates / --candidate-conf / --second-pass-min`` as in ``vision val/detect``: checked
    before the log is read, refused beside oracle keypoints or one stage, recorded in the track log."""
    from agilesight.flightlog import FlightLog
    from agilesight.tracking.pipeline import _detector
    from agilesight.vision.detect import shipped_model_path, shipped_refiner_path

    out = tmp_path / "t.mcap"
    base = ["track", str(flight), "--out", str(out)]
    for extra, words in [
        (["--candidates", "0"], ["--candidates 0", "whole number"]),
        (["--candidates", "4,x"], ["--candidates 4,x"]),
        (["--candidate-conf", "1.5"], ["--candidate-conf 1.5", "[0, 1]"]),
        (["--oracle-noise", "1", "--second-pass-min", "0.2"], ["--second-pass-min", "--oracle-noise"]),
        (["--refiner", "none", "--candidates", "8"], ["--candidates", "only with a refiner"]),
        # another detector file: no shipped refiner behind it, so one stage (known once loaded)
        (["--model", str(shipped_model_path()), "--candidate-conf", "0.1"], ["candidate_conf", "refiner"]),
        (["--candidates", "8,4,2"], ["max_candidates", "one per class"]),
    ]:
        if shipped_refiner_path() is None and "--refiner" not in extra:
            continue
        assert main([*base, *extra]) == 2, extra
        _one_line_error(capsys, *words)
        assert not out.exists()
    if shipped_refiner_path() is None:
        pytest.skip("no shipped second stage")
    point = {"max_candidates": (8, 4), "candidate_conf": 0.001, "second_pass_min": 0.2}
    det = _detector(None, operating_point=point).__self__
    p = det.operating_point
    assert (p.max_candidates, p.candidate_conf, p.second_pass_min) == ((8, 4), 0.001, 0.2)
    extra = ["--candidates", "8,4", "--candidate-conf", "0.001", "--second-pass-min", "0.2"]
    assert main([*base, *extra]) == 0
    assert FlightLog.read(out).metadata["operating_point"] == {
        "max_candidates": [8, 4],
        "candidate_conf": 0.001,
        "second_pass_min": 0.2,
    }


def test_json_is_strict_when_a_figure_is_undefined(tmp_path: Path, capsys) -> None:
    """A pole behind the drone is never in view: its MOTA/MOTP are undefined and written null,
    on stdout and in the --json file alike."""

    def reject(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    log = tmp_path / "f.mcap"
    objs = [*OBJECTS, LinearObject("pole_1", "cylinder", (-30.0, 0.0, 0.0))]
    write_flight_log(str(log), objs, seconds=1.0)

    def track(out: str, *extra: str) -> int:
        return main(["track", str(log), "--out", str(tmp_path / out), "--oracle-noise", "1", *extra])

    assert track("t.mcap", "--json") == 0
    res = json.loads(capsys.readouterr().out, parse_constant=reject)
    assert res["truth"]["cylinder"]["mota"] is None and res["truth"]["cylinder"]["motp"] is None
    assert res["truth"]["gate"]["mota"] > 0.5
    js = tmp_path / "r.json"
    assert track("t2.mcap", "--json", str(js)) == 0
    assert json.loads(js.read_text(), parse_constant=reject)["truth"]["cylinder"]["motp"] is None
    capsys.readouterr()
    assert track("t3.mcap") == 0  # the table says why the figures are missing
    text = capsys.readouterr().out
    assert "cylinders: 0 ID switches, 0 fragmentations, MOTA – (never in view), MOTP – (no match)" in text
