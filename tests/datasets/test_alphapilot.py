"""AlphaPilot corner JSON: read, write, round trip through YOLO-pose, bad inputs, the Cyberzoo labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.datasets.alphapilot import read_alphapilot, write_alphapilot
from agilesight.datasets.formats import detect_format
from agilesight.datasets.yolo import read_yolo
from agilesight.errors import DatasetError

CYBERZOO = Path("/work/shared/real-data/cyberzoo")


def _images(folder: Path, names: list[str], w: int = 160, h: int = 120) -> Path:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for n in names:
        cv2.imwrite(str(folder / n), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    return folder


@pytest.fixture
def small(tmp_path: Path) -> tuple[Path, Path, dict]:
    imgs = _images(tmp_path / "imgs", ["a.png", "b.png", "c.png"])
    labels = {
        "a.png": [[20.25, 10.5, 90.75, 12.125, 88.5, 70.0, 22.0, 68.375]],
        "b.png": [],
        "c.png": [[1.0, 2.0, 50.0, 3.0, 49.0, 40.0, 0.5, 41.0], [100, 60, 150, 61, 149, 110, 101, 109]],
    }
    f = tmp_path / "labels.json"
    f.write_text(json.dumps(labels))
    return f, imgs, labels


def test_read_corners_negatives_boxes(small):
    f, imgs, labels = small
    ds = read_alphapilot(f, imgs)
    by = {im.image_path.name: im for im in ds.images}
    assert [len(by[n].objects) for n in ("a.png", "b.png", "c.png")] == [1, 0, 2]
    a = by["a.png"].objects[0]
    assert a.class_id == 0
    np.testing.assert_allclose(a.keypoints[:, :2].reshape(-1), labels["a.png"][0])
    assert (a.keypoints[:, 2] == 2).all()
    np.testing.assert_allclose(a.box_xyxy, [20.25, 10.5, 90.75, 70.0])
    grown = read_alphapilot(f, imgs, bar_width=3).images[0].objects[0]
    np.testing.assert_allclose(grown.box_xyxy, [17.25, 7.5, 93.75, 73.0])
    frac = read_alphapilot(f, imgs, bar_width=0.1).images[0].objects[0]
    assert 5.0 < a.box_xyxy[0] - frac.box_xyxy[0] < 7.0  # 10 % of a ~63 px side


def test_corner_outside_image_is_invisible(tmp_path):
    imgs = _images(tmp_path / "imgs", ["a.png"])
    f = tmp_path / "l.json"
    f.write_text(json.dumps({"a.png": [[-5, 10, 90, 10, 90, 70, 10, 200]]}))
    kp = read_alphapilot(f, imgs).images[0].objects[0].keypoints
    assert kp[:, 2].tolist() == [0, 2, 2, 0]


def test_round_trip_through_yolo_cli(small, tmp_path):
    f, imgs, labels = small
    ds_dir = tmp_path / "ds"
    args = ["data", "convert", "--from", "alphapilot", str(f), "--images", str(imgs), "--out", str(ds_dir)]
    assert main(args) == 0
    d = yaml.safe_load((ds_dir / "data.yaml").read_text())
    assert "path" not in d and d["kpt_shape"] == [4, 3]
    assert (ds_dir / "labels/train/b.txt").read_text() == ""  # a negative: an empty label file
    back = tmp_path / "back.json"
    assert main(["data", "convert", str(ds_dir), "--to", "alphapilot", "--out", str(back)]) == 0
    got = json.loads(back.read_text())
    assert sorted(got) == sorted(labels)
    for name, gates in labels.items():
        assert len(got[name]) == len(gates)
        for g, e in zip(got[name], gates, strict=True):
            np.testing.assert_allclose(g, e, atol=0.01)
    # the JSON is found by looking at it too
    assert detect_format(back) == "alphapilot"
    assert main(["data", "convert", str(back), "--to", "alphapilot", "--out", str(back)]) == 2  # exists


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[1, 2]", "expected an AlphaPilot object"),
        ('{"a.png": [[1, 2, 3, 4, 5, 6, 7]]}', "a.png[0]: 7 numbers, expected 8"),
        ('{"a.png": [[1, 2, 3, 4, 5, 6, 7, "x"]]}', "a.png[0]: not a finite number"),
        ('{"nope.png": []}', "nope.png: image not found"),
        ('{"a.png": [[1, 2, 3, 4, 5, 6, 7, 8]', "corrupt JSON"),
        ("{}", "no images"),
    ],
)
def test_bad_inputs_one_line_exit_2(tmp_path, capsys, content, message):
    imgs = _images(tmp_path / "imgs", ["a.png"])
    f = tmp_path / "bad.json"
    f.write_text(content)
    out = tmp_path / "ds"
    rc = main(["data", "convert", "--from", "alphapilot", str(f), "--images", str(imgs), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()  # nothing half-written


def test_val_takes_the_end_of_the_sequence(small, tmp_path, capsys):
    f, imgs, _ = small
    out = tmp_path / "ds"
    args = ["data", "convert", "--from", "alphapilot", str(f), "--images", str(imgs), "--out", str(out)]
    assert main([*args, "--val", "0.3"]) == 0
    assert sorted(p.name for p in (out / "images/val").iterdir()) == ["c.png"]
    assert sorted(p.name for p in (out / "images/train").iterdir()) == ["a.png", "b.png"]
    assert main([*args[:-1], str(tmp_path / "ds2"), "--val", "1.5"]) == 2
    assert "--val 1.5: must be in (0, 1)" in capsys.readouterr().err


def test_images_are_found_in_subfolders(make_yolo, tmp_path):
    src = make_yolo(2, 1)  # images/train/…, images/val/…
    f, _ = write_alphapilot(read_yolo(src), tmp_path / "corners.json")
    ds = read_alphapilot(f, src / "images")
    assert len(ds.images) == 3 and all(im.image_path.is_file() for im in ds.images)
    with pytest.raises(DatasetError, match="image not found"):
        read_alphapilot(f, tmp_path / "nowhere")


def test_bar_width_needs_alphapilot_source(make_yolo, tmp_path, capsys):
    src = make_yolo(1, 1)
    rc = main(["data", "convert", str(src), "--to", "coco", "--out", str(tmp_path / "c"), "--bar-width", "2"])
    assert rc == 2 and "--bar-width" in capsys.readouterr().err


@pytest.mark.skipif(not (CYBERZOO / "labels.json").is_file(), reason="real Cyberzoo data not present")
def test_real_cyberzoo_labels(tmp_path):
    labels = json.loads((CYBERZOO / "labels.json").read_text())
    ds = read_alphapilot(CYBERZOO / "labels.json", CYBERZOO / "images")
    assert len(ds.images) == len(labels) == 545
    assert sum(len(im.objects) == 0 for im in ds.images) == sum(len(v) == 0 for v in labels.values())
    assert {(im.width, im.height) for im in ds.images} == {(315, 160)}
    n = sum(len(v) for v in labels.values())
    assert sum(len(im.objects) for im in ds.images) == n
    # YOLO round trip without copying the images anywhere but tmp_path
    ds_dir = tmp_path / "cz"
    from agilesight.datasets.yolo import write_yolo

    write_yolo(ds, ds_dir)
    back = read_yolo(ds_dir)
    from agilesight.datasets.alphapilot import alphapilot_dict

    got, skipped = alphapilot_dict(back.images)
    inside = sum(all(o.keypoints[:, 2] > 0) for im in ds.images for o in im.objects)
    assert sum(len(v) for v in got.values()) == inside and skipped == n - inside
    for name, gates in got.items():
        ref = [g for g in labels[name] if all(-0.5 <= g[i] <= (315, 160)[i % 2] - 0.5 for i in range(8))]
        np.testing.assert_allclose(np.array(gates).reshape(-1, 8), np.array(ref).reshape(-1, 8), atol=0.01)
