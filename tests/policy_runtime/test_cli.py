"""``agilesight fly``: bad inputs exit 2 with one line; help has examples."""

from __future__ import annotations

import pytest
import torch

from agilesight.app.cli import main
from agilesight.policy_runtime.actor import build_torch_actor


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


def test_help_has_examples(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["fly", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--planner policy:" in out


def test_unknown_scenario_exits_2(capsys) -> None:
    assert main(["fly", "--scenario", "case9", "--planner", "apf"]) == 2
    assert "unknown scenario 'case9'" in _err(capsys)


def test_shipped_policy_flies(capsys) -> None:
    from agilesight.policy_runtime.fly import SHIPPED_POLICY

    assert SHIPPED_POLICY.is_file() and SHIPPED_POLICY.stat().st_size <= 5e6
    assert (
        main(
            [
                "fly",
                "--scenario",
                "case2",
                "--planner",
                "policy",
                "--episodes",
                "2",
                "--seed",
                "100",
                "--json",
            ]
        )
        == 0
    )
    import json

    res = json.loads(capsys.readouterr().out)
    assert res["cases"]["case2"]["success_rate"] == 1.0
    assert res["cases"]["case2"]["time_mean"] < 5.0


def test_shipped_policy_missing_says_so(capsys, monkeypatch, tmp_path) -> None:
    import agilesight.policy_runtime.fly as fly

    monkeypatch.setattr(fly, "SHIPPED_POLICY", tmp_path / "policy.zip")
    assert main(["fly", "--scenario", "case1", "--planner", "policy"]) == 2
    assert "no policy ships with this install" in _err(capsys)


def test_wrong_policy_file_exits_2(tmp_path, capsys) -> None:
    p = tmp_path / "junk.zip"
    p.write_bytes(b"nope")
    assert main(["fly", "--scenario", "case1", "--planner", f"policy:{p}"]) == 2
    assert "junk.zip: not a zip file" in _err(capsys)


def test_missing_policy_file_exits_2(tmp_path, capsys) -> None:
    assert main(["fly", "--scenario", "case1", "--planner", f"policy:{tmp_path / 'x.onnx'}"]) == 2
    assert "policy file not found" in _err(capsys)


def test_wrong_layout_policy_exits_2(tmp_path, capsys) -> None:
    p = tmp_path / "small.pt"
    torch.save(build_torch_actor(12).state_dict(), p)
    assert main(["fly", "--scenario", "case1", "--planner", f"policy:{p}"]) == 2
    err = _err(capsys)
    assert "takes 12 observation values" in err and "drone_position[3]" in err


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--planner", "rrt"], "unknown planner 'rrt'"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--rate", "100"], "--rate must lie in [30, 50] Hz"),
        (["--perception", "detector", "--model", "missing.onnx"], "missing.onnx"),
        (["--refiner", "none"], "--refiner: only with --perception detector"),
        (["--perception", "oracle", "--corners", "shipped"], "--corners: only with --perception detector"),
        (
            ["--perception", "detector", "--refiner", "missing_ref.onnx"],
            "--refiner missing_ref.onnx: file not found",
        ),
    ],
)
def test_bad_options_exit_2(args, msg, capsys) -> None:
    assert main(["fly", "--scenario", "case1", *args]) == 2
    assert msg in _err(capsys)


def test_scenario_lists() -> None:
    from agilesight.policy_runtime.fly import parse_scenarios

    assert parse_scenarios("all") == ("case1", "case2", "case3", "case4", "case5")
    assert parse_scenarios("case2..case4") == ("case2", "case3", "case4")
    assert parse_scenarios("case1, case5") == ("case1", "case5")


def test_bad_log_paths_exit_2_before_flying(tmp_path, capsys) -> None:
    assert main(["fly", "--scenario", "case1", "--log", str(tmp_path)]) == 2
    assert "is a directory" in _err(capsys)
    assert main(["fly", "--scenario", "case1", "--log", str(tmp_path / "no" / "x.mcap")]) == 2
    assert "not found" in _err(capsys)
    assert not (tmp_path / "no").exists()
