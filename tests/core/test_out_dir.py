"""Output folders are never silently merged: :func:`prepare_out_dir` and every command that writes
a folder refuse a non-empty one unless ``--overwrite`` (or ``--resume``) says what to do."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.app.cliutil import prepare_out_dir
from agilesight.errors import UsageError


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _stale(out: Path) -> Path:
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "old.txt").write_text("from an earlier run\n")
    (out / "old.onnx").write_bytes(b"stale")
    return out


# ------------------------------------------------------------------------------ the helper
def test_missing_and_empty_folders_are_fine_and_not_created(tmp_path):
    assert prepare_out_dir(tmp_path / "new") == tmp_path / "new"
    assert not (tmp_path / "new").exists()
    (tmp_path / "empty").mkdir()
    assert prepare_out_dir(tmp_path / "empty") == tmp_path / "empty"


def test_a_non_empty_folder_is_refused_naming_it_and_the_options(tmp_path):
    out = _stale(tmp_path / "o")
    with pytest.raises(UsageError, match="--overwrite") as e:
        prepare_out_dir(out)
    assert str(out) in str(e.value) and "--resume" not in str(e.value)
    with pytest.raises(UsageError, match="--resume to continue it, --overwrite") as e:
        prepare_out_dir(out, resume=False)
    assert len(str(e.value).splitlines()) == 1
    assert _tree(out) == {"old.onnx": b"stale", "sub/old.txt": b"from an earlier run\n"}


def test_resume_keeps_and_overwrite_empties_the_folder(tmp_path):
    out = _stale(tmp_path / "o")
    prepare_out_dir(out, resume=True)
    assert len(_tree(out)) == 2
    prepare_out_dir(out, overwrite=True)
    assert out.is_dir() and list(out.iterdir()) == []
    with pytest.raises(UsageError, match="exclude each other"):
        prepare_out_dir(out, overwrite=True, resume=True)


def test_overwrite_never_deletes_inputs_cwd_home_or_a_git_repository(tmp_path, monkeypatch):
    out = _stale(tmp_path / "o")
    before = _tree(out)
    with pytest.raises(UsageError, match="holds the input"):
        prepare_out_dir(out, overwrite=True, inputs=[out / "sub" / "old.txt"])
    with pytest.raises(UsageError, match="output is the source"):
        prepare_out_dir(out, overwrite=True, inputs=[out])
    monkeypatch.chdir(out / "sub")
    with pytest.raises(UsageError, match="would delete"):
        prepare_out_dir(out, overwrite=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(out))
    with pytest.raises(UsageError, match="would delete"):
        prepare_out_dir(out, overwrite=True)
    monkeypatch.setenv("HOME", str(tmp_path / "elsewhere"))
    subprocess.run(["git", "init", "-q", str(out)], check=True)
    with pytest.raises(UsageError, match="git repository"):
        prepare_out_dir(out, overwrite=True)
    assert {k: v for k, v in _tree(out).items() if not k.startswith(".git")} == before


def test_a_file_is_not_a_folder(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(UsageError, match="must be a folder"):
        prepare_out_dir(f, overwrite=True)
    assert f.read_text() == "x"


# ------------------------------------------------------------- every folder-writing command
def _image(path: Path, w: int = 424, h: int = 400) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.zeros((h, w), np.uint8))
    return path


def _dataset(root: Path) -> Path:
    from agilesight.datasets.yolo import YoloWriter

    with YoloWriter(root) as w:
        w.add("train", "a_000001", np.zeros((40, 40), np.uint8), [])
        w.add("val", "b_000001", np.zeros((40, 40), np.uint8), [])
    return root


COMMANDS = {
    "demo": ["demo", "--out", "{o}"],
    "calib synth-board": ["calib", "synth-board", "--out", "{o}", "--views", "1"],
    "calib calibrate --report": [
        "calib",
        "calibrate",
        "{t}/imgs",
        "--board",
        "checker:9x6:0.03",
        "--out",
        "{t}/cam.yaml",
        "--report",
        "{o}",
    ],
    "calib undistort": ["calib", "undistort", "{t}/imgs/f.png", "--out", "{o}"],
    "data render": ["data", "render", "--out", "{o}", "--images", "16"],
    "data stats": ["data", "stats", "{t}/ds", "--out", "{o}"],
    "data split --copy": ["data", "split", "{t}/ds", "--copy", "{o}"],
    "data augment": ["data", "augment", "{t}/ds", "--out", "{o}"],
    "data convert": ["data", "convert", "{t}/ds", "--to", "coco", "--out", "{o}"],
    "data annotate": ["data", "annotate", "{t}/f.mcap", "--out", "{o}"],
    "data show --png": ["data", "show", "{t}/ds", "--png", "{o}"],
    "vision train": ["vision", "train", "--data", "{t}/ds", "--out", "{o}"],
    "vision train-refiner": ["vision", "train-refiner", "--data", "{t}/ds", "--out", "{o}"],
    "vision detect": ["vision", "detect", "{t}/imgs", "--out", "{o}"],
    "eval --out": ["eval", "{t}/f.mcap", "--out", "{o}"],
    "policy train": ["policy", "train", "--out", "{o}", "--steps", "10"],
}
RESUMABLE = {"data render", "vision train", "vision train-refiner", "policy train"}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_folder_writer_refuses_a_non_empty_folder_and_writes_nothing(name, tmp_path, capsys):
    _image(tmp_path / "imgs" / "f.png")
    _dataset(tmp_path / "ds")
    (tmp_path / "f.mcap").write_bytes(b"not read: the folder is refused first")
    out = _stale(tmp_path / "out")
    before_t = {k: v for k, v in _tree(tmp_path).items() if not k.startswith("out/")}
    argv = [a.format(o=out, t=tmp_path) for a in COMMANDS[name]]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0], err
    assert ("--resume" in err[0]) == (name in RESUMABLE)
    assert _tree(out) == {"old.onnx": b"stale", "sub/old.txt": b"from an earlier run\n"}
    assert {k: v for k, v in _tree(tmp_path).items() if not k.startswith("out/")} == before_t
    assert not (tmp_path / "cam.yaml").exists()


def test_every_folder_writer_has_the_overwrite_option():
    from agilesight.app.cli import build_parser

    for name, argv in COMMANDS.items():
        args = build_parser().parse_args([a.format(o="o", t="t") for a in argv] + ["--overwrite"])
        assert args.overwrite is True, name


def test_synth_board_overwrite_leaves_no_stale_view(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["calib", "synth-board", "--out", str(out), "--views", "2", "--supersample", "1"]) == 0
    assert main(["calib", "synth-board", "--out", str(out), "--views", "1", "--supersample", "1"]) == 2
    assert len(list(out.glob("view_*.png"))) == 2
    argv = ["calib", "synth-board", "--out", str(out), "--views", "1", "--supersample", "1", "--overwrite"]
    assert main(argv) == 0
    assert [p.name for p in sorted(out.glob("view_*.png"))] == ["view_000.png"]  # view_001 was stale


def test_make_demo_passes_overwrite_so_it_runs_twice():
    makefile = (Path(__file__).resolve().parents[2] / "Makefile").read_text()
    assert "agilesight demo --out runs/demo --overwrite" in makefile
