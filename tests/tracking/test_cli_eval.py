"""``agilesight eval``: both spellings, --json keys of DESIGN.md, and every bad input → exit 2, one line."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.flightlog import FlightLogWriter


def _load_case_writer():  # noqa: ANN202 - the flight writer of the evaluation tests, reused
    spec = importlib.util.spec_from_file_location(
        "_eval_flight_cases", Path(__file__).with_name("test_evaluation_flight.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_case


write_case = _load_case_writer()


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("cli") / "flight.mcap"
    write_case(p, gap=False)
    return p


def _err_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("agilesight: error: ")
    return err[0]


def test_eval_traj_json_has_the_design_keys(real_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, est = real_data / "fr2_desk_groundtruth.txt", real_data / "fr2_desk_ORB.txt"
    assert main(["eval", "traj", "--gt", str(gt), "--est", str(est), "--align", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"rmse", "mean", "median", "std", "min", "max", "n", "t_offset"} <= set(out)
    assert out["n"] == 2174 and out["rmse"] == pytest.approx(
        0.008118977562045365, abs=1e-12
    )  # evo_ape's figure


def test_eval_traj_table_and_estimated_offset(
    real_data: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    gt, est = real_data / "V102_groundtruth.csv", real_data / "V102.txt"
    j = tmp_path / "r.json"
    args = [
        "eval",
        "traj",
        "--gt",
        str(gt),
        "--est",
        str(est),
        "--align",
        "--estimate-offset",
        "--json",
        str(j),
    ]
    assert main(args) == 0
    out = json.loads(j.read_text())
    assert out["offset_estimated"] and abs(out["t_offset"]) < 0.05 and out["latency"] == -out["t_offset"]
    captured = capsys.readouterr()
    assert captured.err.count("kept 4 poses with duplicate timestamps (as evo does)") == 1  # file and count
    assert out["n"] == 798
    assert main(["eval", "traj", "--gt", str(gt), "--est", str(est), "--gt-format", "euroc"]) == 0
    assert "| rmse | mean | median | std | min | max | n |" in capsys.readouterr().out


def _evo_ape_cli(tmp_path: Path, *argv: str) -> dict:
    """The figures of the real ``evo_ape`` command (its saved results hold them unrounded)."""
    import os
    import subprocess
    import sys
    import zipfile

    exe = Path(sys.executable).with_name("evo_ape")
    if not exe.is_file():
        pytest.skip("evo_ape not installed beside this Python")
    res = tmp_path / "evo.zip"
    env = {**os.environ, "HOME": str(tmp_path)}  # evo writes its settings under HOME
    r = subprocess.run(
        [str(exe), *argv, "--save_results", str(res)], capture_output=True, text=True, env=env, timeout=120
    )
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(res) as z:
        return json.loads(z.read("stats.json"))


@pytest.mark.parametrize("pair", ["V102", "fr2_desk", "nav2"])
def test_eval_traj_equals_the_evo_ape_command_on_the_real_pairs(
    real_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], pair: str
) -> None:
    log = real_data / "nav2_turtlebot.mcap"
    ours_args, evo_args = {
        "V102": (
            ["--gt", str(real_data / "V102_groundtruth.csv"), "--est", str(real_data / "V102.txt")],
            ["euroc", str(real_data / "V102_groundtruth.csv"), str(real_data / "V102.txt")],
        ),
        "fr2_desk": (
            [
                "--gt",
                str(real_data / "fr2_desk_groundtruth.txt"),
                "--est",
                str(real_data / "fr2_desk_ORB.txt"),
            ],
            ["tum", str(real_data / "fr2_desk_groundtruth.txt"), str(real_data / "fr2_desk_ORB.txt")],
        ),
        "nav2": (
            ["--gt", f"{log}:/odom", "--est", f"{log}:/amcl_pose", "--t-max-diff", "0.05"],
            ["bag2", str(log), "/odom", "/amcl_pose", "--t_max_diff", "0.05"],
        ),
    }[pair]
    evo = _evo_ape_cli(tmp_path, *evo_args, "--align")
    assert main(["eval", "traj", *ours_args, "--align", "--json"]) == 0
    ours = json.loads(capsys.readouterr().out)
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert ours[k] == pytest.approx(evo[k], abs=1e-6), k


def test_eval_traj_drop_duplicate_stamps(real_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, est = real_data / "V102_groundtruth.csv", real_data / "V102.txt"
    args = ["eval", "traj", "--gt", str(gt), "--est", str(est), "--align", "--json"]
    assert main([*args, "--drop-duplicate-stamps"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["n"] == 794
    assert captured.err.count("dropped 4 poses with duplicate timestamps") == 1


def test_eval_traj_reads_mcap_topics(real_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = real_data / "nav2_turtlebot.mcap"
    rc = main(["eval", "traj", "--gt", f"{log}:/odom", "--est", f"{log}:/tf:base_link", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rmse"] == pytest.approx(0.0, abs=1e-9) and out["n"] > 1000  # same motion, two topics


def test_eval_flight_prints_table_and_writes_report(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    assert main(["eval", str(flight), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| gate_2 | gate (xyz) | gate_1 |" in text and "paper (AgilePilot)" in text
    assert (out / "report.md").is_file() and (out / "errors_gate_2.png").is_file()
    d = json.loads((out / "eval.json").read_text())
    assert d["objects"]["gate_1"]["position"]["mean"] == pytest.approx(0.5, abs=1e-9)


def test_eval_flight_json_with_separate_tracks_log(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from agilesight.flightlog import FlightLog

    tracks = tmp_path / "tracks.mcap"
    with FlightLogWriter(tracks) as w:
        for name, s in FlightLog.read(flight).estimates.items():
            for st, T in zip(s.stamps_ns, s.T, strict=True):
                w.estimate(int(st), name, T)
    assert main(["eval", str(flight), "--tracks", str(tracks), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    g = d["objects"]["gate_2"]
    assert g["class"] == "gate" and {"mean", "std", "rmse", "max"} <= set(g["position"]) and "yaw" in g
    assert g["latency"] == pytest.approx(0.05, abs=0.002)


# ------------------------------------------------------------------ bad input: exit 2, one line
def test_flight_without_estimates_says_run_track(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "f.mcap"
    write_case(p, with_estimates=False, gap=False)
    assert main(["eval", str(p)]) == 2
    line = _err_line(capsys)
    assert "no /estimates/* tracks" in line and "agilesight track" in line


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["eval", "{tmp}/none.mcap"], "none.mcap: flight log not found"),
        (["eval", "{flight}", "--tracks", "{tmp}/none.mcap"], "none.mcap: tracks log not found"),
        (["eval", "{flight}", "--profile", "{tmp}/none.yaml"], "none.yaml: log profile not found"),
        (["eval", "{text}"], "not an MCAP file"),
        (["eval", "{flight}", "--tracks", "{text}"], "not an MCAP file"),
        (["eval", "{flight}", "--profile", "{profile}"], "topic /vicon/drone/drone not in the log"),
        (
            ["eval", "{flight}", "--profile", "{badobj}"],
            r"o.yaml: objects\[0\] \(gate_1\): unknown key 'lenght' \(did you mean 'length'\?",
        ),
        (["eval", "{flight}", "--tracks", "{late}"], "no track overlaps the truth in time"),
        (["eval", "{flight}", "--tracks", "{empty}"], r"no /estimates/\* topics"),
        (["eval", "{flight}", "--align"], "--align is for 'agilesight eval traj'"),
        (
            ["eval", "{flight}", "--drop-duplicate-stamps"],
            "--drop-duplicate-stamps is for 'agilesight eval traj'",
        ),
        (["eval", "{flight}", "--out", "{text}"], "--out must be a directory"),
        (["eval", "traj", "--gt", "{text}"], "--gt FILE and --est FILE are both required"),
        (
            ["eval", "traj", "--gt", "{text}", "--est", "{tmp}/none.txt"],
            "none.txt: trajectory file not found",
        ),
        (
            ["eval", "traj", "--gt", "{text}", "--est", "{text}", "--est-format", "euroc"],
            "line 1: expected at least 8",
        ),
        (["eval", "traj", "--gt", "{text}", "--est", "{badline}"], r"bad.txt line 2: expected 8 numbers"),
        (["eval", "traj", "--gt", "{text}", "--est", "{shifted}"], "no matching timestamps"),
        (["eval", "traj", "--gt", "{flight}:/nope", "--est", "{text}"], "topic /nope not in the log"),
        (["eval", "traj", "--gt", "{flight}", "--est", "{text}"], "an MCAP log needs a topic"),
        (["eval", "traj", "--gt", "{text}", "--est", "{text}", "--out", "x"], "--out is for flight logs"),
        (
            ["eval", "traj", "--gt", "{text}", "--est", "{text}", "--t-max-diff", "0"],
            "--t-max-diff must be positive",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(
    argv: list[str], match: str, flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "t.txt"
    text.write_text("".join(f"{1.0 + 0.01 * i} {i} 0 0 0 0 0 1\n" for i in range(50)))
    (tmp_path / "bad.txt").write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0\n")
    (tmp_path / "s.txt").write_text("".join(f"{100.0 + 0.01 * i} {i} 0 0 0 0 0 1\n" for i in range(50)))
    (tmp_path / "p.yaml").write_text("drone: /vicon/drone/drone\n")
    (tmp_path / "o.yaml").write_text(
        "objects:\n  - {name: gate_1, topic: /mocap/gate_1, class: gate, lenght: 2}\n"
    )
    late = tmp_path / "late.mcap"
    with FlightLogWriter(late) as w:
        for i in range(10):
            w.estimate(10**15 + i * 10**7, "gate_1", np.eye(4))
    with FlightLogWriter(tmp_path / "empty.mcap") as w:
        w.pose(1, np.eye(4))
    subs = {
        "tmp": str(tmp_path),
        "flight": str(flight),
        "text": str(text),
        "badline": str(tmp_path / "bad.txt"),
        "shifted": str(tmp_path / "s.txt"),
        "profile": str(tmp_path / "p.yaml"),
        "badobj": str(tmp_path / "o.yaml"),
        "late": str(late),
        "empty": str(tmp_path / "empty.mcap"),
    }
    before = sorted(tmp_path.iterdir())
    assert main([a.format(**subs) for a in argv]) == 2
    assert re.search(match, _err_line(capsys)), match
    assert sorted(tmp_path.iterdir()) == before  # nothing half-written


def test_help_has_examples_of_both_spellings(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["eval", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "agilesight eval traj --gt" in out and "--tracks runs/demo/tracks.mcap" in out


@pytest.mark.slow
def test_eval_of_the_trackers_own_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`agilesight track` output (oracle keypoints + 1 px noise) evaluated against the log's truth."""
    from agilesight.tracking.pipeline import TrackRunConfig, run_tracking
    from agilesight.tracking.simulate import LinearObject, write_flight_log

    objects = [
        LinearObject("gate_1", "gate", (1.0, 0.3, 1.5), (0.0, 0.3, 0.0), yaw0=0.2),
        LinearObject("pole_1", "cylinder", (-0.5, -1.0, 0.0)),
    ]
    flight, tracks = tmp_path / "sim.mcap", tmp_path / "tracks.mcap"
    write_flight_log(str(flight), objects, seconds=3.0)
    run_tracking(flight, tracks, TrackRunConfig(oracle_noise_px=1.0, seed=3))
    assert main(["eval", str(flight), "--tracks", str(tracks), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    g, c = d["objects"]["gate_1"], d["objects"]["pole_1"]
    assert g["tracks"] and c["tracks"] and not d["unmatched_tracks"]
    assert g["position"]["n"] > 50 and g["position"]["rmse"] < 0.1 and g["yaw"]["mean"] < 0.1
    assert c["error_axes"] == "xy" and c["position"]["rmse"] < 0.1
    assert g["latency"] is not None and abs(g["latency"]) < 0.05  # the gate moves at 0.3 m/s
