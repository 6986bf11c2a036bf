"""``vision train`` and ``train-refiner`` into an existing run folder: refused, continued with
``--resume``, or replaced with ``--overwrite`` leaving no file of the old run."""

from __future__ import annotations

from pathlib import Path

from agilesight.app.cli import main

from .synthetic import make_dataset

TINY = ["--imgsz", "64x64", "--scale", "f", "--batch", "4", "--reg-max", "8", "--head-width", "16"]


def test_train_refuses_a_used_run_folder_resumes_it_or_overwrites_it(tmp_path: Path, capsys):
    data = make_dataset(tmp_path / "ds", 4, 2, (64, 64), seed=1)
    run = tmp_path / "run"
    base = ["vision", "train", "--data", str(data), "--out", str(run), *TINY]
    assert main([*base, "--epochs", "1"]) == 0
    (run / "det.onnx").write_bytes(b"exported from the old best.pt")
    capsys.readouterr()
    assert main([*base, "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(run) in err[0] and "--resume" in err[0] and "--overwrite" in err[0]
    assert main([*base, "--epochs", "2", "--resume"]) == 0
    rows = (run / "results.csv").read_text().strip().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1", "2"] and (run / "det.onnx").is_file()
    assert main([*base, "--epochs", "1", "--overwrite"]) == 0
    assert not (run / "det.onnx").exists()  # no old det.onnx beside the new best.pt
    rows = (run / "results.csv").read_text().strip().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1"]


def test_train_refiner_refuses_a_non_empty_folder_without_a_run(tmp_path: Path, capsys):
    data = make_dataset(tmp_path / "ds", 2, 1, (64, 64), seed=1)
    out = tmp_path / "ref"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert main(["vision", "train-refiner", "--data", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume to continue it, --overwrite" in err[0]
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
