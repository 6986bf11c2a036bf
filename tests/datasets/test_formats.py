"""YOLO-pose, COCO keypoints, CVAT and Label Studio: reading, writing, round trips, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agilesight.datasets.coco import read_coco, read_label_studio, write_coco
from agilesight.datasets.formats import read_dataset
from agilesight.datasets.labels import make_object, norm_to_px, px_to_norm
from agilesight.datasets.yolo import YoloWriter, format_label_line, parse_label_line, read_yolo, write_yolo
from agilesight.errors import DatasetError


def _same(a, b, tol: float = 1e-5) -> None:
    assert [im.image_path.name for im in a.images] == [im.image_path.name for im in b.images]
    for ia, ib in zip(a.images, b.images, strict=True):
        assert (ia.width, ia.height, ia.split) == (ib.width, ib.height, ib.split)
        assert len(ia.objects) == len(ib.objects)
        for oa, ob in zip(ia.objects, ib.objects, strict=True):
            assert oa.class_id == ob.class_id
            np.testing.assert_array_equal(oa.keypoints[:, 2], ob.keypoints[:, 2])
            np.testing.assert_allclose(oa.keypoints[:, :2], ob.keypoints[:, :2], atol=tol)
            np.testing.assert_allclose(oa.box_xyxy, ob.box_xyxy, atol=tol)


def test_normalised_coordinates_put_pixel_centres_half_a_pixel_in():
    np.testing.assert_allclose(
        px_to_norm([[0, 0], [423, 399]], 424, 400), [[0.5 / 424, 0.5 / 400], [1 - 0.5 / 424, 1 - 0.5 / 400]]
    )
    np.testing.assert_allclose(norm_to_px(px_to_norm([[12.3, 45.6]], 424, 400), 424, 400), [[12.3, 45.6]])


def test_label_line_layout_pads_cylinder_with_zeros():
    c = make_object(1, [[99.5, 9.5, 2], [99.5, 49.5, 1], [99.5, 89.5, 2]], [95.5, 9.5, 103.5, 89.5])
    line = format_label_line(c, 200, 100)
    cols = line.split()
    assert len(cols) == 17 and cols[0] == "1" and cols[-3:] == ["0"] * 3
    assert float(cols[1]) == pytest.approx(0.5) and float(cols[3]) == pytest.approx(0.04)
    back = parse_label_line(line, 200, 100, "x:1")
    np.testing.assert_allclose(back.keypoints, c.keypoints, atol=1e-5)


def test_written_data_yaml_has_no_absolute_path_so_the_dataset_can_move(make_yolo, tmp_path):
    import shutil

    import yaml

    src = make_yolo(2, 1)
    assert "path" not in yaml.safe_load((src / "data.yaml").read_text())
    moved = shutil.move(str(src), str(tmp_path / "elsewhere"))
    ds = read_yolo(moved)
    assert len(ds.images) == 3 and all(str(im.image_path).startswith(moved) for im in ds.images)


def test_yolo_to_coco_to_yolo_is_lossless(make_yolo, tmp_path):
    src = make_yolo()
    a = read_yolo(src)
    write_coco(a, tmp_path / "coco")
    b = read_dataset(tmp_path / "coco")
    write_yolo(b, tmp_path / "yolo2")
    c = read_yolo(tmp_path / "yolo2")
    _same(a, c, tol=0)
    for im in a.images:
        rel = Path("labels") / im.split / (im.stem + ".txt")
        assert (src / rel).read_text() == (tmp_path / "yolo2" / rel).read_text()
        assert (
            tmp_path / "yolo2" / "images" / im.split / im.image_path.name
        ).read_bytes() == im.image_path.read_bytes()


def test_coco_to_yolo_to_coco_is_lossless(make_yolo, tmp_path):
    src = make_yolo()
    write_coco(read_yolo(src), tmp_path / "coco")
    a = read_coco(tmp_path / "coco" / "train.json")
    write_yolo(a, tmp_path / "yolo")
    write_coco(read_yolo(tmp_path / "yolo", splits=["train"]), tmp_path / "coco2")
    b = read_coco(tmp_path / "coco2" / "train.json")
    _same(a, b, tol=1e-5)
    ja = json.loads((tmp_path / "coco" / "train.json").read_text())
    jb = json.loads((tmp_path / "coco2" / "train.json").read_text())
    assert ja["categories"] == jb["categories"]
    assert [c["keypoints"] for c in ja["categories"]] == [
        ["top_left", "top_right", "bottom_right", "bottom_left"],
        ["top", "middle", "bottom"],
    ]
    assert [x["num_keypoints"] for x in ja["annotations"]] == [x["num_keypoints"] for x in jb["annotations"]]


def test_object_names_and_meta_survive_both_formats(tmp_path):
    o = make_object(
        0, [[10, 10, 2], [50, 10, 2], [50, 50, 2], [10, 50, 2]], name="gate_1", meta={"distance": 3.5}
    )
    with YoloWriter(tmp_path / "y") as w:
        w.add("val", "s_000001", np.zeros((60, 80), np.uint8), [o], meta={"seq": "s"})
    y = read_yolo(tmp_path / "y")
    assert y.images[0].objects[0].name == "gate_1" and y.images[0].objects[0].meta == {"distance": 3.5}
    assert y.images[0].meta["seq"] == "s" and y.images[0].split == "val"
    write_coco(y, tmp_path / "c")
    c = read_dataset(tmp_path / "c")
    assert c.images[0].objects[0].name == "gate_1" and c.images[0].meta["seq"] == "s"


def test_pycocotools_loads_our_coco_and_scores_it_perfect_against_itself(make_yolo, tmp_path):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    write_coco(read_yolo(make_yolo()), tmp_path / "coco", copy_images=False)
    gt = COCO(str(tmp_path / "coco" / "train.json"))
    dets = [dict(a, score=1.0) for a in gt.dataset["annotations"]]
    ev = COCOeval(gt, gt.loadRes(dets), "keypoints")
    ev.params.kpt_oks_sigmas = np.full(4, 0.025)
    ev.params.catIds = [1]  # one category per run: the gate has 4 keypoints, the cylinder 3
    ev.evaluate(), ev.accumulate(), ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0)


def test_cvat_coordinates_outside_the_image_become_invisible_in_yolo(tmp_path):
    (tmp_path / "im.png").write_bytes(
        __import__("cv2").imencode(".png", np.zeros((100, 200), np.uint8))[1].tobytes()
    )
    coco = {
        "images": [{"id": 7, "file_name": "im.png", "width": 200, "height": 100}],
        "categories": [{"id": 3, "name": "gate", "keypoints": ["1", "2", "3", "4"], "skeleton": []}],
        "annotations": [
            {
                "id": 1,
                "image_id": 7,
                "category_id": 3,
                "bbox": [-5, 10, 100, 50],
                "keypoints": [-5, 10, 2, 95, 10, 2, 95, 60, 2, -5, 60, 1],
                "attributes": {"occluded": False},
            }
        ],
    }
    (tmp_path / "cvat.json").write_text(json.dumps(coco))
    ds = read_dataset(tmp_path / "cvat.json")
    assert ds.images[0].objects[0].keypoints[0, 0] == pytest.approx(-5.5)
    write_yolo(ds, tmp_path / "y")
    line = (tmp_path / "y" / "labels" / "train" / "im.txt").read_text().split()
    vals = np.array(line, float)
    coords = np.concatenate([vals[1:5], vals[5:].reshape(4, 3)[:, :2].ravel()])
    assert coords.min() >= 0 and coords.max() <= 1
    assert line[5:8] == ["0", "0", "0"] and line[-3:] == ["0", "0", "0"] and line[10] == "2"


def test_label_studio_percent_points_grouped_by_parent(tmp_path):
    def pt(i, label, x, y, parent=None):
        r = {
            "id": i,
            "type": "keypointlabels",
            "original_width": 200,
            "original_height": 100,
            "value": {"x": x, "y": y, "width": 0.5, "keypointlabels": [label]},
        }
        if parent:
            r["parentID"] = parent
        return r

    result = [
        {
            "id": "r1",
            "type": "rectanglelabels",
            "original_width": 200,
            "original_height": 100,
            "value": {
                "x": 10,
                "y": 10,
                "width": 40,
                "height": 50,
                "rotation": 0,
                "rectanglelabels": ["gate"],
            },
        },
        pt("a", "top_left", 10, 10, "r1"),
        pt("b", "top_right", 50, 10, "r1"),
        pt("c", "bottom_right", 50, 60, "r1"),
        pt("d", "cylinder_top", 80, 20),
        pt("e", "cylinder_bottom", 80, 90, "d"),
    ]
    tasks = [
        {"id": 5, "data": {"image": "/data/upload/1/3fa2b1-frame_1.png"}, "annotations": [{"result": result}]}
    ]
    (tmp_path / "ls.json").write_text(json.dumps(tasks))
    (tmp_path / "frame_1.png").write_bytes(b"")  # Label Studio's upload prefix "3fa2b1-" is dropped
    ds = read_label_studio(tmp_path / "ls.json")
    gate, cyl = ds.images[0].objects
    np.testing.assert_allclose(gate.keypoints, [[19.5, 9.5, 2], [99.5, 9.5, 2], [99.5, 59.5, 2], [0, 0, 0]])
    np.testing.assert_allclose(gate.box_xyxy, [19.5, 9.5, 99.5, 59.5])
    np.testing.assert_allclose(cyl.keypoints, [[159.5, 19.5, 2], [0, 0, 0], [159.5, 89.5, 2]])
    assert ds.images[0].width == 200 and ds.images[0].image_path.name == "frame_1.png"


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ("0 0.5 0.5 0.1", r"lbl\.txt:2: 4 columns, expected 17"),
        ("0 0.5 0.5 0.1 0.1 nan 0.1 2 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: non-finite"),
        ("7 0.5 0.5 0.1 0.1 0.1 0.1 2 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: unknown class id 7"),
        ("0 0.5 0.5 0.1 0.1 -0.1 0.1 2 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: negative value"),
        ("0 0.5 0.5 0.1 0.1 1.2 0.1 2 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: coordinate above 1"),
        ("0 0.5 0.5 0.1 0.1 0.1 0.1 5 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: visibility"),
        ("0 0.5 0.5 0.1 0.1 0.1 0.1 x 0.2 0.1 2 0.2 0.2 2 0.1 0.2 2", r"lbl\.txt:2: not a number: 'x'"),
    ],
)
def test_bad_label_lines_name_file_and_line(make_yolo, line, match):
    src = make_yolo(1, 0)
    f = next((src / "labels" / "train").glob("*.txt"))
    f.rename(f.with_name("lbl.txt"))
    img = next((src / "images" / "train").glob("*.png"))
    img.rename(img.with_name("lbl.png"))
    f = f.with_name("lbl.txt")
    f.write_text(f.read_text().splitlines()[0] + "\n" + line + "\n")
    with pytest.raises(DatasetError, match=match):
        read_yolo(src)


def test_missing_data_yaml_and_bad_fields(tmp_path, make_yolo):
    with pytest.raises(DatasetError, match="missing data.yaml"):
        read_yolo(tmp_path)
    src = make_yolo(1, 0)
    y = src / "data.yaml"
    y.write_text(y.read_text().replace("kpt_shape: [4, 3]", "kpt_shape: [4]"))
    with pytest.raises(DatasetError, match="data.yaml: field kpt_shape"):
        read_yolo(src)
    y.write_text("names: [gate, cylinder\n")
    with pytest.raises(DatasetError, match=r"data.yaml:\d+: not valid YAML"):
        read_yolo(src)


def test_corrupt_json_and_bad_fields_are_named(tmp_path):
    (tmp_path / "c.json").write_text('{"images": [1,\n')
    with pytest.raises(DatasetError, match=r"c.json:2: corrupt JSON"):
        read_dataset(tmp_path / "c.json")
    coco = {
        "images": [{"id": 1, "file_name": "a.png", "width": 10, "height": 10}],
        "categories": [{"id": 1, "name": "gate"}],
        "annotations": [
            {"image_id": 1, "category_id": 1, "keypoints": [1, 2, 2, 3, 4, 2, 5, 6, 2, 7, None, 2]}
        ],
    }
    (tmp_path / "c.json").write_text(json.dumps(coco))
    with pytest.raises(DatasetError, match=r"annotations\[0\]\.keypoints\[10\]: expected a number"):
        read_dataset(tmp_path / "c.json")
    coco["categories"][0]["name"] = "person"
    (tmp_path / "c.json").write_text(json.dumps(coco))
    with pytest.raises(DatasetError, match=r"categories\[0\]\.name: unknown class 'person'"):
        read_dataset(tmp_path / "c.json")


def test_unreadable_image_is_named(make_yolo):
    src = make_yolo(1, 0)
    img = next((src / "images" / "train").glob("*.png"))
    img.write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=rf"{img.name}: unreadable image"):
        read_yolo(src)


def test_package_is_import_light_and_exports_lazily():
    import subprocess
    import sys

    code = (
        "import sys, agilesight.datasets as d;"
        "assert 'cv2' not in sys.modules and 'numpy' not in sys.modules;"
        "d.read_dataset; d.LabelledImage; from agilesight.datasets.augment import augment; print('ok')"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "ok", r.stderr


def test_convert_names_a_missing_image(tmp_path):
    coco = {
        "images": [{"id": 1, "file_name": "gone.png", "width": 10, "height": 10}],
        "categories": [{"id": 1, "name": "gate"}],
        "annotations": [],
    }
    (tmp_path / "c.json").write_text(json.dumps(coco))
    with pytest.raises(DatasetError, match=r"gone.png: image not found"):
        write_yolo(read_dataset(tmp_path / "c.json"), tmp_path / "y")
