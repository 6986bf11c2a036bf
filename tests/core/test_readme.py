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


def _section(title: str) -> str:
    text = README.read_text()
    start = text.index(title)
    end = text.find("\n### ", start + len(title))
    return text[start : end if end > 0 else None]


def test_readme_profile_example_loads_and_names_every_object_key(tmp_path: Path) -> None:
    import yaml

    from agilesight.geometry import pose7_from_T
    from agilesight.profile import DRONE_KEYS, OBJECT_KEYS, LogProfile

    sec = _section("### Measure pose RMSE against your own mocap log")
    example = sec.split("```yaml\n", 1)[1].split("```", 1)[0]
    prof = LogProfile.from_dict(yaml.safe_load(example), base_dir=tmp_path)
    gate_2 = next(o for o in prof.object_infos if o.name == "gate_2")
    assert list(pose7_from_T(gate_2.T_M_O)) == [0.0, 0.0, -0.8, 0.0, 0.0, 0.0, 1.0]
    for key in (*OBJECT_KEYS, *DRONE_KEYS):
        assert f"`{key}`" in sec, key
