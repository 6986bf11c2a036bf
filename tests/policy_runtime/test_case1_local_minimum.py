"""Issue 9: with the APF planner, case1 shows the paper's local-minimum failure."""

from __future__ import annotations

import json

import pytest

from agilesight.app.cli import main


@pytest.mark.slow
def test_apf_is_held_in_the_case1_local_minimum_and_not_elsewhere(capsys) -> None:
    argv = ["fly", "--planner", "apf", "--episodes", "3", "--seed", "7", "--json"]
    assert main([*argv[:1], "--scenario", "case1", *argv[1:]]) == 0
    case1 = json.loads(capsys.readouterr().out)["cases"]["case1"]
    assert case1["success_rate"] == 0.0
    assert main([*argv[:1], "--scenario", "real3", *argv[1:]]) == 0
    real3 = json.loads(capsys.readouterr().out)["cases"]["real3"]
    assert real3["success_rate"] > 0.5
