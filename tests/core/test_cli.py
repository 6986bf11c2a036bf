"""The one entry point: help, version and error conventions."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from agilesight.app.cli import main


def test_help_lists_command_groups(capsys) -> None:
    try:
        main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    out = capsys.readouterr().out
    assert "COMMAND" in out


def test_console_script_runs() -> None:
    r = subprocess.run([sys.executable, "-m", "agilesight", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("agilesight ")


def test_unknown_command_exits_2() -> None:
    r = subprocess.run([sys.executable, "-m", "agilesight", "nope"], capture_output=True, text=True)
    assert r.returncode == 2


def test_building_the_parser_imports_nothing_heavy() -> None:
    code = (
        "import sys; from agilesight.app.cli import build_parser; build_parser();"
        "mods = ('numpy', 'scipy', 'cv2', 'torch', 'pybullet', 'rerun', 'mcap');"
        "heavy = [m for m in mods if m in sys.modules];"
        "print(','.join(heavy))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ""


def test_help_lists_every_command_group_of_the_design(capsys) -> None:
    from agilesight.app.cli import build_parser

    text = build_parser().format_help()
    for group in ("demo", "calib", "data", "vision", "track", "eval", "view", "fly"):
        assert f"    {group} " in text, group


def _run_into_closed_pipe(*argv: str) -> subprocess.CompletedProcess:
    """Run ``agilesight ARGV`` with stdout a pipe whose reader has already gone (``| head`` done)."""
    r, w = os.pipe()
    os.close(r)
    try:
        return subprocess.run(
            [sys.executable, "-m", "agilesight", *argv], stdout=w, stderr=subprocess.PIPE, text=True
        )
    finally:
        os.close(w)


def _tum_pair(tmp_path) -> tuple[str, str]:
    t = np.arange(50) * 0.1
    xyz = np.stack([np.cos(t), np.sin(t), 0.1 * t], axis=1)
    rows = np.column_stack([t, xyz, np.zeros((50, 3)), np.ones(50)])
    gt, est = tmp_path / "gt.txt", tmp_path / "est.txt"
    np.savetxt(gt, rows)
    rows[:, 1:4] += 0.01
    np.savetxt(est, rows)
    return str(gt), str(est)


def test_help_into_a_closed_pipe_exits_quietly() -> None:
    r = _run_into_closed_pipe("--help")
    assert r.returncode in (0, 141), r.stderr
    assert r.stderr == ""


@pytest.mark.parametrize("json_flag", [[], ["--json"]])
def test_results_into_a_closed_pipe_exit_quietly(tmp_path, json_flag) -> None:
    gt, est = _tum_pair(tmp_path)
    r = _run_into_closed_pipe("eval", "traj", "--gt", gt, "--est", est, *json_flag)
    assert r.returncode == 141, r.stderr
    assert r.stderr == ""
