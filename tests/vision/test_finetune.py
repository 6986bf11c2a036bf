"""``vision finetune``: labels as people make them in, a model folder with a before/after table out,
--resume, the time budget, and bad inputs (one line, exit 2, nothing written, the shipped model untouched)."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.vision.detect import Detector, shipped_model_dir
from agilesight.vision.finetune import normalise_objects

from .synthetic import draw_scene, make_dataset

SHIPPED = shipped_model_dir()


def _digest(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()
    }


def people_dataset(out: Path, n_train: int = 6, n_val: int = 3, seed: int = 0) -> Path:
    """Colour frames of 200×150, gate corners only: no visibility column (kpt_shape [4, 2]), boxes
    missing (w = h = 0), names {0: gate} only, one negative frame per split."""
    rng = np.random.default_rng(seed)
    for split, n in (("train", n_train), ("val", n_val)):
        (out / "images" / split).mkdir(parents=True)
        (out / "labels" / split).mkdir(parents=True)
        for i in range(n):
            img, objs = draw_scene(rng, 200, 150)
            if i == n - 1:  # a negative: no gate drawn, empty label file
                img = np.clip(rng.normal(90, 12, (150, 200)), 0, 255).astype(np.uint8)
                objs = []
            cv2.imwrite(str(out / "images" / split / f"f{i:03d}.jpg"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
            lines = []
            for o in objs:
                if o.class_id != 0:
                    continue
                xy = (o.keypoints[:, :2] + 0.5) / [200, 150]
                c = xy.mean(0)
                lines.append(
                    " ".join(["0", f"{c[0]:.6f}", f"{c[1]:.6f}", "0", "0", *(f"{v:.6f}" for v in xy.ravel())])
                )
            (out / "labels" / split / f"f{i:03d}.txt").write_text("".join(line + "\n" for line in lines))
    d = {"train": "images/train", "val": "images/val", "names": {0: "gate"}, "kpt_shape": [4, 2]}
    (out / "data.yaml").write_text(yaml.safe_dump(d))
    return out / "data.yaml"


def test_normalise_objects_rebuilds_missing_boxes_and_maps_classes():
    from agilesight.datasets.labels import make_object

    kp = np.array([[10, 10, 2], [50, 12, 2], [48, 60, 2], [12, 58, 2]], float)
    o = make_object(0, kp, np.zeros(4))
    (n,) = normalise_objects([o], {0: 0}, 100, 80)
    np.testing.assert_allclose(n.box_xyxy, [10, 10, 50, 60])
    small = make_object(0, kp, np.array([20.0, 20, 30, 30]))
    (n,) = normalise_objects([small], {0: 0}, 100, 80)
    np.testing.assert_allclose(n.box_xyxy, [10, 10, 50, 60])  # grown to hold the corners
    assert normalise_objects([make_object(1, np.zeros((3, 3)))], {1: 1}, 100, 80) == []


def test_full_hd_colour_frames_are_detected():
    """Users' frames of any size: a 1920×1080 colour frame at the shipped 256 px input."""
    img, _ = draw_scene(np.random.default_rng(1), 1920, 1080)
    objs = Detector.load(conf=0.05).detect(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    assert isinstance(objs, list)


@pytest.mark.slow
def test_finetune_writes_a_model_folder_with_a_table_and_resumes(tmp_path, capsys):
    data = people_dataset(tmp_path / "mine")
    renders = make_dataset(tmp_path / "renders", 4, 2, (160, 120), seed=5)
    out = tmp_path / "ft"
    before = _digest(SHIPPED)
    t0 = time.perf_counter()
    args = ["vision", "finetune", "--data", str(data), "--out", str(out), "--renders", str(renders)]
    assert main([*args, "--minutes", "0.15", "--json"]) == 0
    wall = time.perf_counter() - t0
    res = json.loads(capsys.readouterr().out)
    assert _digest(SHIPPED) == before  # the shipped model untouched
    for when in ("before", "after"):
        g = res[when]["val"]["corner_match"]["gate"]
        assert g["n_gt"] == 2 and 0.0 <= g["recall"] <= 1.0
        assert res[when]["renders_val"]["corner_match"]["gate"]["n_gt"] == 2
    det = Detector.load(out)
    assert det.refiner is not None and det.refiner.corners is not None and det.folder.root == out
    card = (out / "MODEL_CARD.md").read_text()
    assert "| before, val | gate | 2 |" in card and "| after, val | gate | 2 |" in card
    assert "| after, renders val | gate |" in card
    assert f"agilesight vision finetune --data {data} --out {out} --minutes 0.15 --renders {renders}" in card
    assert f"known limits: `{SHIPPED / 'MODEL_CARD.md'}`" in card  # the card of the model it started from
    # labels as people make them were normalised: 4 corners v = 2, boxes hold them
    lab = (out / "checkpoints/data/labels/train/f000.txt").read_text().split()
    assert len(lab) == 5 + 12 and lab[7::3] == ["2"] * 4 and float(lab[3]) > 0
    assert (out / "checkpoints/data/labels/train/f005.txt").read_text() == ""
    st = json.loads((out / "checkpoints/state.json").read_text())
    assert st["done"] == ["data", "renders", "detector", "refiner", "corners"]
    assert sum(st["stage_seconds"].values()) < 9 + 3 * 6 and wall < 120  # the budget, plus fixed costs
    # stopped inside the corner stage: --resume trains it on from its checkpoint and measures anew
    st["done"].remove("corners")
    st["current"], st["current_started"] = "corners", st["elapsed_s"] - 1.0
    (out / "checkpoints/state.json").write_text(json.dumps(st))
    (out / "checkpoints/corners/refiner.pt").unlink()
    assert main([*args, "--minutes", "0.15", "--resume", "--json"]) == 0
    res2 = json.loads(capsys.readouterr().out)
    assert "after" in res2 and (out / "checkpoints/corners/refiner.pt").is_file()
    assert Detector.load(out).refiner.corners is not None
    # a run in --out is not overwritten
    assert main([*args, "--minutes", "0.15"]) == 2
    assert "folder is not empty" in capsys.readouterr().err


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("no_images", "split 'train' has no images"),
        ("corrupt", "f000.txt:1: 9 columns"),
        ("unknown_class", "class 0 'person' is not one the model knows"),
        ("minutes", "--minutes 0.0: must be > 0"),
        ("resume", "nothing to resume"),
        ("out_is_shipped", "output is the source"),
        ("init_without_checkpoints", "stage detector has no checkpoint"),
        ("not_empty", "folder is not empty"),
    ],
)
def test_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path, capsys, case, message):
    data = people_dataset(tmp_path / "mine", 2, 1)
    out = tmp_path / "ft"
    extra: list[str] = []
    if case == "no_images":
        for p in (tmp_path / "mine/images/train").iterdir():
            p.unlink()
    elif case == "corrupt":
        (tmp_path / "mine/labels/train/f000.txt").write_text("0 0.5 0.5 0 0 0.1 0.1 0.2 0.2\n")
    elif case == "unknown_class":
        d = yaml.safe_load(data.read_text())
        d["names"] = {0: "person"}
        data.write_text(yaml.safe_dump(d))
    elif case == "minutes":
        extra = ["--minutes", "0"]
    elif case == "resume":
        extra = ["--resume"]
    elif case == "out_is_shipped":
        out = SHIPPED
        extra = ["--overwrite"]
    elif case == "init_without_checkpoints":
        init = tmp_path / "init"
        init.mkdir()
        for n in ("detector.onnx", "refiner.onnx", "corners.onnx", "MODEL_CARD.md"):
            (init / n).write_bytes((SHIPPED / n).read_bytes())
        m = yaml.safe_load((SHIPPED / "model.yaml").read_text())
        for st in m["stages"].values():
            st.pop("checkpoint")
        (init / "model.yaml").write_text(yaml.safe_dump(m))
        extra = ["--init", str(init)]
    elif case == "not_empty":
        out.mkdir()
        (out / "mine.txt").write_text("keep me\n")
    before = _digest(SHIPPED)
    rc = main(["vision", "finetune", "--data", str(data), "--out", str(out), *extra])
    assert rc == 2 and message in _one_line(capsys)
    assert _digest(SHIPPED) == before
    if case == "not_empty":
        assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    elif case != "out_is_shipped":
        assert not out.exists()


def test_a_class_the_labels_leave_out_reaches_both_trainers(tmp_path):
    """Gates labelled, poles not: poles are 'unlabelled' on the user's frames (not background), and
    the one-stage batches carry it; a set of negatives only leaves nothing out."""
    from agilesight.datasets.yolo import read_yolo
    from agilesight.vision.data import PoseDataset, collate
    from agilesight.vision.finetune import unlabelled_classes
    from agilesight.vision.train import ignored_classes

    data = people_dataset(tmp_path / "mine", 3, 1)
    ims = read_yolo(data).split("train")
    names = Detector.load().config.names
    assert unlabelled_classes(ims, {0: 0}, names) == [1]
    negatives = [im for im in ims if not im.objects]
    assert negatives and unlabelled_classes(negatives, {0: 0}, names) == []
    ignore = ignored_classes(ims, {str(tmp_path / "mine" / "images" / "train"): [1]})
    assert ignore == [(1,)] * len(ims)
    assert ignored_classes(ims, {str(tmp_path / "elsewhere"): [1]}) == [()] * len(ims)
    _, t, _ = collate(
        [PoseDataset(ims, (64, 64), 1, 4, one_size=False, ignore_classes=ignore)[i] for i in (0, 1)]
    )
    assert t["cls_ignore"] == [(1,), (1,)]


@pytest.mark.slow
def test_a_val_split_without_objects_is_said(tmp_path, capsys):
    data = people_dataset(tmp_path / "mine", 3, 1)  # val: one negative frame
    renders = make_dataset(tmp_path / "renders", 2, 1, (160, 120), seed=5)
    argv = [
        "vision",
        "finetune",
        "--data",
        str(data),
        "--out",
        str(tmp_path / "ft"),
        "--renders",
        str(renders),
    ]
    assert main([*argv, "--minutes", "0.1", "--json"]) == 0
    err = capsys.readouterr().err
    assert "val split has no labelled objects" in err
    assert "the labels leave out 'cylinder'" in err
