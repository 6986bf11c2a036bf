"""CLI smoke and bad-input tests of data stats / split / augment / convert."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.datasets.check import check_dataset
from agilesight.datasets.split import group_of
from agilesight.datasets.yolo import read_yolo


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("cmd", ["check", "stats", "split", "augment", "convert", "annotate", "show"])
def test_every_command_has_help_with_an_example(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main(["data", cmd, "--help"])
    assert e.value.code == 0
    assert "agilesight data " + cmd in capsys.readouterr().out


def test_stats_counts_and_writes_png_and_json(make_yolo, tmp_path, capsys):
    ds = make_yolo(4, 2)
    assert main(["data", "stats", str(ds), "--out", str(tmp_path / "st"), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert (
        st["images"] == 6
        and st["per_class"]["gate"]["objects"] == 6
        and st["per_class"]["cylinder"]["objects"] == 3
    )
    assert st["per_class"]["cylinder"]["visibility"] == {"0": 0, "1": 0, "2": 9}
    assert sum(st["size_px"]["gate"]["counts"]) == 6
    assert (tmp_path / "st" / "stats.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "st" / "stats.json").read_text()) == st


def test_stats_reads_distances_from_renderer_style_metadata(make_yolo, capsys):
    ds = make_yolo(1, 0)
    img = next((ds / "images" / "train").glob("*.png"))
    meta = {
        "seq": 0,
        "T_W_C": np.eye(4).tolist(),
        "objects": [
            {
                "name": "g",
                "class": "gate",
                "labelled": True,
                "T_W_O": np.array([[1, 0, 0, 3], [0, 1, 0, 4], [0, 0, 1, 0], [0, 0, 0, 1]]).tolist(),
            },
            {"name": "hidden", "class": "gate", "labelled": False, "T_W_O": np.eye(4).tolist()},
            {
                "name": "c",
                "class": "cylinder",
                "labelled": True,
                "T_W_O": np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]).tolist(),
            },
        ],
    }
    (ds / "meta" / "train").mkdir(parents=True, exist_ok=True)
    (ds / "meta" / "train" / f"{img.stem}.json").write_text(json.dumps(meta))
    assert main(["data", "stats", str(ds), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["distance_m"]["gate"]["median"] == pytest.approx(5.0)
    assert st["distance_m"]["cylinder"]["median"] == pytest.approx(2.0)


def test_split_is_grouped_deterministic_and_non_destructive(make_yolo, tmp_path, capsys):
    ds = make_yolo(12, 4)  # stems flight0_*, flight1_*: two groups
    before = _snapshot(ds)
    assert main(["data", "split", str(ds), "--val", "0.5", "--seed", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["groups"] == 2 and res["val"] == 8 and res["train"] == 8
    after = _snapshot(ds)
    assert {k: v for k, v in after.items() if k in before} == before
    assert set(after) - set(before) == {"split_train.txt", "split_val.txt", "split.yaml"}
    sp = read_yolo(ds / "split.yaml")
    groups = {s: {group_of(im) for im in sp.split(s)} for s in ("train", "val")}
    assert not groups["train"] & groups["val"]
    first = (ds / "split_val.txt").read_text()
    (ds / "split_val.txt").write_text("stale\n")
    capsys.readouterr()
    assert main(["data", "split", str(ds), "--val", "0.5", "--seed", "3"]) == 2  # an earlier split is there
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "split.yaml" in err[0] and "--overwrite" in err[0]
    assert (ds / "split_val.txt").read_text() == "stale\n"
    assert main(["data", "split", str(ds), "--val", "0.5", "--seed", "3", "--overwrite"]) == 0
    assert (ds / "split_val.txt").read_text() == first
    assert yaml.safe_load((ds / "split.yaml").read_text())["kpt_shape"] == [4, 3]
    assert (
        main(["data", "split", str(ds), "--val", "0.5", "--seed", "3", "--copy", str(tmp_path / "cp")]) == 0
    )
    cp = read_yolo(tmp_path / "cp")
    assert len(cp.split("val")) == 8 and not check_dataset(tmp_path / "cp").errors


def test_group_rules():
    from agilesight.datasets.labels import LabelledImage

    assert group_of(LabelledImage("a/flight3_000120.png", 1, 1)) == "prefix:flight3"
    assert group_of(LabelledImage("a/lab-run2-17.png", 1, 1)) == "prefix:lab-run2"
    assert group_of(LabelledImage("a/000120.png", 1, 1)) == "block:1"
    assert group_of(LabelledImage("a/s1_0000005.png", 1, 1, meta={"seq": 4})) == "seq:4"
    # --cut-sequences: blocks of frame numbers within a sequence
    assert group_of(LabelledImage("a/flight3_000120.png", 1, 1), 100, cut=True) == "prefix:flight3:1"
    assert group_of(LabelledImage("a/s1_0000105.png", 1, 1, meta={"seq": 4}), 50, cut=True) == "seq:4:2"
    assert group_of(LabelledImage("a/000120.png", 1, 1), 100, cut=True) == "block:1"


def test_split_many_groups_hits_fraction(make_yolo, tmp_path):
    from agilesight.datasets.split import assign_groups

    sizes = {f"g{i}": 10 for i in range(20)}
    val = assign_groups(sizes, 0.2, seed=1)
    assert (
        len(val) == 4
        and val == assign_groups(sizes, 0.2, seed=1)
        and val != assign_groups(sizes, 0.2, seed=2)
    )


def test_augment_writes_valid_reproducible_dataset(make_yolo, tmp_path, capsys):
    src = make_yolo(4, 1, mono=True)
    before = _snapshot(src)
    args = [
        "data",
        "augment",
        str(src),
        "--out",
        str(tmp_path / "a"),
        "--copies",
        "2",
        "--seed",
        "5",
        "--mosaic",
        "0.5",
    ]
    assert main(args) == 0
    assert main([*args[:4], str(tmp_path / "b"), *args[5:]]) == 0
    assert _snapshot(src) == before
    a = read_yolo(tmp_path / "a")
    assert len(a.split("train")) == 8 and len(a.split("val")) == 1
    rep = check_dataset(tmp_path / "a")
    assert not rep.errors, [str(i) for i in rep.errors]
    for p in (tmp_path / "a" / "labels" / "train").glob("*.txt"):
        assert p.read_text() == (tmp_path / "b" / "labels" / "train" / p.name).read_text()


def test_convert_round_trip_via_cli(make_yolo, tmp_path, capsys):
    src = make_yolo(2, 1)
    assert main(["data", "convert", str(src), "--to", "coco", "--out", str(tmp_path / "c")]) == 0
    assert main(["data", "convert", str(tmp_path / "c"), "--to", "yolo", "--out", str(tmp_path / "y")]) == 0
    for p in (src / "labels").rglob("*.txt"):
        assert p.read_text() == (tmp_path / "y" / p.relative_to(src)).read_text()


@pytest.mark.parametrize(
    ("setup", "args", "message"),
    [
        ("none", ["convert", "{d}/nope", "--to", "yolo", "--out", "{t}/o"], "dataset not found"),
        ("empty", ["convert", "{d}", "--to", "coco", "--out", "{t}/o"], "missing data.yaml"),
        ("badjson", ["convert", "{d}/x.json", "--to", "yolo", "--out", "{t}/o"], "x.json:1: corrupt JSON"),
        ("yolo", ["convert", "{d}", "--to", "yolo", "--out", "{d}"], "output is the source"),
        ("yolo", ["augment", "{d}", "--out", "{d}", "--copies", "1"], "output is the source"),
        ("nan", ["augment", "{d}", "--out", "{t}/o", "--copies", "1"], ":1: non-finite"),
        ("nan", ["stats", "{d}"], ":1: non-finite"),
        ("yolo", ["split", "{d}", "--val", "1.5"], "--val 1.5"),
    ],
)
def test_bad_input_one_line_exit_2_source_untouched(make_yolo, tmp_path, capsys, setup, args, message):
    d = tmp_path / "src"
    if setup == "empty":
        d.mkdir()
    elif setup == "badjson":
        d.mkdir()
        (d / "x.json").write_text("{oops")
    elif setup in ("yolo", "nan"):
        d = make_yolo(1, 0, name="src")
        if setup == "nan":
            lf = next((d / "labels" / "train").glob("*.txt"))
            lf.write_text("0 0.5 0.5 0.1 0.1 nan 0.1 2 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2\n")
    before = _snapshot(d) if d.exists() else {}
    argv = ["data"] + [a.format(d=d, t=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("agilesight: error: ") and message in err[0], err
    assert (_snapshot(d) if d.exists() else {}) == before
    assert not (tmp_path / "o" / "data.yaml").exists()
