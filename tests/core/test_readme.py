"""The README's commands are real: every ``agilesight …`` line parses with the CLI's own parser."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from agilesight.cli import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"


def _commands() -> list[str]:
    lines = [ln.split("  #")[0].strip() for ln in README.read_text().splitlines()]
    return [ln for ln in lines if ln.startswith("agilesight ")]


def test_readme_starts_with_the_two_commands() -> None:
    blocks = README.read_text().split("```")
    assert blocks[1].split() == ["make", "demo", "make", "test"]


@pytest.mark.parametrize("line", _commands())
def test_readme_command_parses(line: str) -> None:
    args = build_parser().parse_args(shlex.split(line)[1:])
    assert getattr(args, "func", None) is not None, line


# What the run-through below scales down (flag → largest value it keeps); the commands are otherwise run
# exactly as the README shows them, in its order, in an empty folder.
_SMALL = {
    "--images": 12,
    "--epochs": 1,
    "--steps": 256,
    "--bc-steps": 256,
    "--n-steps": 32,
    "--episodes": 1,
    "--seconds": 1.0,
    "--minutes": 0.3,
    "--workers": 1,
    "--copies": 1,
}


def _scaled(argv: list[str]) -> list[str]:
    out = list(argv)
    for i, a in enumerate(out[:-1]):
        if a in _SMALL:
            v = float(out[i + 1])
            small = min(v, _SMALL[a])
            out[i + 1] = str(int(small)) if float(small).is_integer() and a != "--seconds" else str(small)
    if out[:2] == ["policy", "train"] and "--n-steps" not in out:
        out += ["--n-steps", "32", "--envs", "2"]
    return out


def _expand(argv: list[str]) -> list[str]:
    import glob

    out: list[str] = []
    for a in argv:
        out += sorted(glob.glob(a)) if any(c in a for c in "*?[") else [a]
    return out


@pytest.mark.slow
def test_readme_commands_run_in_order_on_a_fresh_folder(tmp_path, monkeypatch, capsys) -> None:
    """Every ``agilesight …`` line of the README, in order, in an empty folder (sizes scaled down by
    ``_SMALL``): each exits 0, so no command uses a file that an earlier one does not make."""
    import time

    from agilesight.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    took = []
    for line in _commands():
        argv = _scaled(_expand(shlex.split(line)[1:]))
        t0 = time.perf_counter()
        rc = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 0, f"README line failed ({rc}): {line}\n  ran: {' '.join(argv)}\n  {err[-1:]}"
        took.append((time.perf_counter() - t0, line))
    print("\n".join(f"{t:6.1f} s  {ln}" for t, ln in sorted(took, reverse=True)[:8]))
