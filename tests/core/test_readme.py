"""The README's commands are real: every ``agilesight …`` line parses with the CLI's own parser."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from agilesight.app.cli import build_parser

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
    "--images": 24,  # 3 sequences of 8: train keeps 2, so what is made from it can be split
    "--epochs": 1,
    "--steps": 256,
    "--bc-steps": 256,
    "--n-steps": 32,
    "--episodes": 1,
    "--seconds": 1.0,
    "--minutes": 0.3,
    "--workers": 1,
    "--copies": 1,
    "--block": 4,
}


def _scaled(argv: list[str]) -> list[str]:
    out = list(argv)
    for i, a in enumerate(out[:-1]):
        if a in _SMALL and out[i + 1].replace(".", "", 1).isdigit():  # data import --images takes a folder
            v = float(out[i + 1])
            small = min(v, _SMALL[a])
            out[i + 1] = str(int(small)) if float(small).is_integer() and a != "--seconds" else str(small)
    if out[:2] == ["policy", "train"] and "--n-steps" not in out:
        out += ["--n-steps", "32", "--envs", "2", "--batch", "64", "--epochs", "1"]
    return out


def _accept_label_studio_predictions(tasks: Path, export: Path) -> None:
    """What Label Studio exports when a person accepts every pre-annotation and submits."""
    import json

    data = json.loads(tasks.read_text())
    for i, t in enumerate(data, 1):
        t["id"] = i
        t["annotations"] = [{"id": i, "result": t["predictions"][0]["result"], "was_cancelled": False}]
    export.write_text(json.dumps(data))


def _accept_cvat_annotations(xml: Path, export: Path) -> None:
    """What CVAT exports ("CVAT for images 1.1") when a person keeps the uploaded annotations."""
    import zipfile

    with zipfile.ZipFile(export, "w") as z:
        z.write(xml, "annotations.xml")


# The README's steps made by a person in a labelling tool: the file it names, and how to make it
# from what the previous command wrote (runs/ls, runs/cvat).
_PERSON = {
    "runs/ls_export.json": lambda: _accept_label_studio_predictions(
        Path("runs/ls/tasks.json"), Path("runs/ls_export.json")
    ),
    "runs/cvat_export.zip": lambda: _accept_cvat_annotations(
        Path("runs/cvat/annotations.xml"), Path("runs/cvat_export.zip")
    ),
}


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

    from agilesight.app.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    took = []
    for line in _commands():
        argv = _scaled(_expand(shlex.split(line)[1:]))
        for f in set(argv) & set(_PERSON):
            _PERSON[f]()
        t0 = time.perf_counter()
        rc = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 0, f"README line failed ({rc}): {line}\n  ran: {' '.join(argv)}\n  {err[-1:]}"
        took.append((time.perf_counter() - t0, line))
    print("\n".join(f"{t:6.1f} s  {ln}" for t, ln in sorted(took, reverse=True)[:8]))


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
