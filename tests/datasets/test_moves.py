"""Datasets that move (no absolute ``path:``), val splits that are never empty when asked for,
and dataset writers that never merge into or leave stale files in an existing folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.datasets.check import check_dataset
from agilesight.datasets.split import assign_groups
from agilesight.datasets.synth.sampler import SamplerConfig, check_splittable, sequence_splits
from agilesight.datasets.yolo import read_data_yaml, read_yolo
from agilesight.errors import RenderError


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# ------------------------------------------------------------------------------ moving a set
def test_a_copied_dataset_is_checked_where_it_now_is(make_yolo, tmp_path, capsys):
    src = make_yolo(3, 1)
    assert "path" not in yaml.safe_load((src / "data.yaml").read_text())
    copy = tmp_path / "copy"
    shutil.copytree(src, copy)
    victim = sorted((copy / "labels" / "train").glob("*.txt"))[0]
    victim.write_text(victim.read_text()[:20] + "\n")  # a truncated label, in the copy only
    assert main(["data", "check", str(copy)]) == 2
    out = capsys.readouterr().out
    assert f"{victim}:1: error: " in out and str(src) not in out
    assert main(["data", "check", str(src), "--quiet"]) == 0
    assert read_data_yaml(copy).root == copy


def test_an_absolute_path_outside_the_folder_is_a_warning_naming_it(make_yolo, tmp_path, capsys):
    src = make_yolo(3, 1)
    copy = tmp_path / "copy"
    shutil.copytree(src, copy)
    y = copy / "data.yaml"
    y.write_text(f"path: {src.resolve()}\n" + y.read_text())  # as agilesight wrote it before
    assert main(["data", "check", str(copy)]) == 0
    out = capsys.readouterr().out
    assert f"{y}: warning: field path points outside the dataset's folder, to {src.resolve()}" in out


def test_a_relative_path_is_read_against_the_yamls_folder_from_any_cwd(make_yolo, tmp_path, monkeypatch):
    src = make_yolo(3, 1)
    outer = tmp_path / "outer"
    outer.mkdir()
    (outer / "d.yaml").write_text(f"path: ../{src.name}\n" + (src / "data.yaml").read_text())
    (outer / "dot.yaml").write_text("path: .\n" + (src / "data.yaml").read_text())
    monkeypatch.chdir(tmp_path.parent)
    assert read_data_yaml(outer / "d.yaml").root.resolve() == src.resolve()
    assert len(read_yolo(outer / "d.yaml").images) == 4
    rep = check_dataset(outer / "d.yaml")
    assert any("outside the dataset's folder" in i.message for i in rep.warnings)
    shutil.copy(outer / "dot.yaml", src / "dot.yaml")
    (w,) = [i.message for i in check_dataset(src / "dot.yaml").warnings if "field path" in i.message]
    assert "is relative" in w and "Ultralytics" in w  # inside the folder, but read from the cwd there


def test_a_path_that_does_not_exist_is_a_warning(make_yolo, capsys):
    src = make_yolo(3, 1)
    y = src / "data.yaml"
    y.write_text("path: /nonexistent/agilesight/ds\n" + y.read_text())
    rep = check_dataset(src)
    assert not rep.errors and any("is not a folder" in i.message for i in rep.warnings)


@pytest.mark.parametrize("cmd", ["augment", "convert", "split"])
def test_every_dataset_writer_writes_data_yaml_without_path(cmd, make_yolo, tmp_path):
    src = make_yolo(4, 2)
    out = tmp_path / "o"
    argv = {
        "augment": ["data", "augment", str(src), "--out", str(out)],
        "convert": ["data", "convert", str(src), "--to", "yolo", "--out", str(out)],
        "split": ["data", "split", str(src), "--val", "0.5", "--copy", str(out)],
    }[cmd]
    assert main(argv) == 0
    assert "path" not in yaml.safe_load((out / "data.yaml").read_text())
    moved = tmp_path / "moved"
    out.rename(moved)
    assert not check_dataset(moved).errors and len(read_yolo(moved).images) >= 6


def test_split_yaml_has_no_path_and_moves_with_its_dataset(make_yolo, tmp_path):
    src = make_yolo(12, 4)
    assert main(["data", "split", str(src), "--val", "0.5"]) == 0
    assert "path" not in yaml.safe_load((src / "split.yaml").read_text())
    moved = tmp_path / "moved"
    src.rename(moved)
    sp = read_yolo(moved / "split.yaml")
    assert len(sp.split("train")) == 8 and len(sp.split("val")) == 8
    assert all(moved in im.image_path.parents for im in sp.images)


# -------------------------------------------------------------------------- empty splits
def test_check_reports_an_empty_val_as_an_error_and_an_empty_train_as_a_warning(make_yolo, capsys):
    ds = make_yolo(2, 0)
    assert main(["data", "check", str(ds)]) == 2
    assert f"{ds / 'data.yaml'}: error: split val is empty" in capsys.readouterr().out
    held_out = make_yolo(0, 2, name="test_set")  # a held-out set is validated on, not trained on
    assert main(["data", "check", str(held_out)]) == 0
    assert "warning: split train is empty" in capsys.readouterr().out


def test_sequence_splits_never_leave_val_or_train_empty():
    cfg = SamplerConfig(seed=3, seq_len=8, val_fraction=0.1)  # seed 3: no sequence of 5 draws val
    natural = [float(np.random.default_rng([3, q, 2]).random()) for q in range(5)]
    assert min(natural) >= 0.1
    sp = sequence_splits(cfg, 40)
    assert sorted(sp.values()).count("val") == 1 and sp[int(np.argmin(natural))] == "val"
    sp = sequence_splits(SamplerConfig(seed=3, seq_len=8, val_fraction=0.95), 40)
    assert "train" in sp.values() and "val" in sp.values()
    assert set(sequence_splits(SamplerConfig(seed=3, val_fraction=0.0), 40).values()) == {"train"}
    assert set(sequence_splits(SamplerConfig(seed=3, val_fraction=1.0), 40).values()) == {"val"}
    with pytest.raises(RenderError, match="one sequence"):
        check_splittable(SamplerConfig(seed=3, seq_len=8, val_fraction=0.1), 8)
    check_splittable(SamplerConfig(seed=3, seq_len=8, val_fraction=0.0), 8)


def test_a_small_render_has_a_val_split_that_check_and_train_accept(tmp_path, capsys):
    out = tmp_path / "small"
    argv = ["data", "render", "--out", str(out), "--images", "4", "--seq-len", "2", "--seed", "3"]
    assert main([*argv, "--camera", _small_camera(tmp_path)]) == 0
    assert len(list((out / "images" / "val").glob("*.png"))) == 2  # the sequence drawn lowest
    assert len(list((out / "images" / "train").glob("*.png"))) == 2
    assert main(["data", "check", str(out), "--quiet"]) == 0


def test_a_render_of_one_sequence_is_refused_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "one"
    assert main(["data", "render", "--out", str(out), "--images", "8"]) == 2
    err = _one_line(capsys)
    assert "--val-fraction 0.1" in err and "one sequence" in err
    assert not out.exists()


def test_split_of_a_single_group_is_refused_and_writes_nothing(make_yolo, tmp_path, capsys):
    src = make_yolo(3, 0)
    for p in sorted(src.rglob("flight1_*")):  # every image into one group
        p.rename(p.with_name(p.name.replace("flight1_", "flight0_")))
    before = sorted(p.name for p in src.rglob("*"))
    assert main(["data", "split", str(src), "--val", "0.2"]) == 2
    assert "one group (prefix:flight0)" in _one_line(capsys)
    assert sorted(p.name for p in src.rglob("*")) == before
    assert main(["data", "split", str(src), "--val", "0.2", "--copy", str(tmp_path / "c")]) == 2
    assert not (tmp_path / "c").exists()
    # one video: cut into blocks of frames, it splits (frames meet across the split at block edges only)
    argv = ["data", "split", str(src), "--val", "0.34", "--cut-sequences", "--block", "1", "--json"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["groups"] == 3 and res["val"] >= 1 and res["train"] >= 1


def test_assign_groups_keeps_a_group_in_train_when_val_is_below_one():
    assert assign_groups({"a": 1, "b": 1}, 0.95, seed=0) in ({"a"}, {"b"})
    assert assign_groups({"a": 1, "b": 1}, 1.0, seed=0) == {"a", "b"}
    assert len(assign_groups({"a": 5, "b": 1}, 0.01, seed=0)) == 1


# ------------------------------------------------------------------- existing output folders
def test_augment_overwrite_leaves_no_stale_split_files(make_yolo, tmp_path, capsys):
    src = make_yolo(4, 2)
    out = tmp_path / "aug"
    assert main(["data", "augment", str(src), "--out", str(out), "--copies", "2"]) == 0
    assert main(["data", "split", str(out), "--val", "0.3"]) == 0
    assert (out / "split.yaml").is_file()
    assert main(["data", "augment", str(src), "--out", str(out), "--copies", "1"]) == 2
    err = _one_line(capsys)
    assert str(out) in err and "--overwrite" in err
    assert len(list((out / "images" / "train").iterdir())) == 8  # untouched
    assert main(["data", "augment", str(src), "--out", str(out), "--copies", "1", "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["data.yaml", "images", "labels", "meta"]
    assert len(list((out / "images" / "train").iterdir())) == 4


def test_render_overwrite_starts_afresh_and_resume_needs_a_render(tmp_path, capsys):
    out = tmp_path / "r"
    cam = _small_camera(tmp_path)
    base = ["data", "render", "--out", str(out), "--images", "2", "--seq-len", "1", "--camera", cam]
    (out / "images" / "train").mkdir(parents=True)
    (out / "images" / "train" / "stale.png").write_bytes(b"x")
    assert main([*base, "--resume"]) == 2
    assert "no render.json" in _one_line(capsys)
    assert main([*base, "--overwrite", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rendered"] == 2
    assert not (out / "images" / "train" / "stale.png").exists()


def test_convert_and_stats_refuse_then_overwrite(make_yolo, tmp_path, capsys):
    src = make_yolo(2, 1)
    for argv in (
        ["data", "convert", str(src), "--to", "coco", "--out"],
        ["data", "stats", str(src), "--out"],
    ):
        out = tmp_path / argv[1]
        out.mkdir()
        (out / "stale.json").write_text("{}")
        assert main([*argv, str(out)]) == 2
        assert "--overwrite" in _one_line(capsys)
        assert main([*argv, str(out), "--overwrite"]) == 0
        assert not (out / "stale.json").exists() and any(out.iterdir())


def _small_camera(tmp_path: Path) -> str:
    from agilesight.calib import FisheyeCamera

    p = tmp_path / "small.yaml"
    if not p.exists():
        FisheyeCamera.t265().scaled(0.5).save(p)
    return str(p)
