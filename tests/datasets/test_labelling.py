"""data prelabel / export / import: Label Studio and CVAT files out and back in, and their bad inputs."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.datasets.labelstudio import KEYPOINT_LABELS, label_config
from agilesight.datasets.yolo import read_yolo


def _as_annotated(tasks: list[dict]) -> list[dict]:
    """What Label Studio exports once a labeller has accepted every pre-annotation as it was."""
    out = json.loads(json.dumps(tasks))
    for i, t in enumerate(out, 1):
        t["id"] = i
        t["annotations"] = [{"id": 100 + i, "result": t["predictions"][0]["result"], "was_cancelled": False}]
    return out


def _assert_same_points(a: Path, b: Path, occluded_as_visible: bool = False) -> int:
    """Every labelled keypoint of dataset ``a`` is in ``b`` within 0.01 px (same image, object order)."""
    ims_a = {im.stem: im for im in read_yolo(a).images}
    ims_b = {im.stem: im for im in read_yolo(b).images}
    assert set(ims_a) == set(ims_b)
    n = 0
    for stem, im in ims_a.items():
        objs_b = ims_b[stem].objects
        assert [o.class_id for o in im.objects] == [o.class_id for o in objs_b]
        for oa, ob in zip(im.objects, objs_b, strict=True):
            va = oa.keypoints[:, 2].copy()
            if occluded_as_visible:
                va[va == 1] = 2
            np.testing.assert_array_equal(va, ob.keypoints[:, 2])
            sel = va > 0
            np.testing.assert_allclose(oa.keypoints[sel, :2], ob.keypoints[sel, :2], atol=0.01)
            n += int(sel.sum())
    return n


def test_label_config_names_every_keypoint_in_design_order():
    root = ET.fromstring(label_config())
    rects = [lab.get("value") for lab in root.find("RectangleLabels")]
    points = [lab.get("value") for lab in root.find("KeyPointLabels")]
    assert rects == ["gate", "cylinder"]
    assert points == [
        "gate_top_left",
        "gate_top_right",
        "gate_bottom_right",
        "gate_bottom_left",
        "cylinder_top",
        "cylinder_middle",
        "cylinder_bottom",
    ]
    assert list(KEYPOINT_LABELS) == points
    assert root.find("Image").get("value") == "$image"


def test_label_studio_export_import_keeps_every_point(make_yolo, tmp_path):
    src = make_yolo(3, 2)
    out = tmp_path / "ls"
    assert main(["data", "export", str(src), "--to", "labelstudio", "--out", str(out)]) == 0
    tasks = json.loads((out / "tasks.json").read_text())
    assert len(tasks) == 5 and {t["data"]["split"] for t in tasks} == {"train", "val"}
    for t in tasks:
        assert t["data"]["image"].startswith("/data/local-files/?d=images/")
        assert (out / t["data"]["image"].split("?d=")[1]).is_file()
        pred = t["predictions"][0]
        assert pred["model_version"] == "labels" and pred["score"] == 1.0
        for r in pred["result"]:
            v = r["value"]
            assert 0 <= v["x"] <= 100 and 0 <= v["y"] <= 100
            if r["type"] == "keypointlabels":
                assert r["parentID"] in {q["id"] for q in pred["result"] if q["type"] == "rectanglelabels"}
    export = tmp_path / "export.json"
    export.write_text(json.dumps(_as_annotated(tasks)))
    back = tmp_path / "back"
    assert (
        main(
            ["data", "import", str(export), "--from", "labelstudio", "--images", str(out), "--out", str(back)]
        )
        == 0
    )
    d = yaml.safe_load((back / "data.yaml").read_text())
    assert "path" not in d
    assert (
        d["names"] == {0: "gate", 1: "cylinder"}
        and d["kpt_shape"] == [4, 3]
        and d["flip_idx"] == [1, 0, 3, 2]
    )
    assert sorted(p.name for p in (back / "images" / "val").iterdir()) == sorted(
        p.name for p in (src / "images" / "val").iterdir()
    )
    assert _assert_same_points(src, back, occluded_as_visible=True) > 20
    for line in (back / "labels" / "train").glob("*.txt"):
        for row in line.read_text().splitlines():
            if row.startswith("1 "):
                assert row.split()[-3:] == ["0", "0", "0"]
    assert main(["data", "check", str(back), "--quiet"]) == 0


def test_label_studio_import_skips_tasks_without_annotation(make_yolo, tmp_path, capsys):
    src = make_yolo(2, 0)
    out = tmp_path / "ls"
    main(["data", "export", str(src), "--to", "labelstudio", "--out", str(out)])
    tasks = _as_annotated(json.loads((out / "tasks.json").read_text()))
    tasks[0]["annotations"] = [{"id": 1, "result": [], "was_cancelled": True}]
    tasks[1]["annotations"].insert(0, {"id": 2, "result": [], "updated_at": "2020-01-01T00:00:00Z"})
    tasks[1]["annotations"][1]["updated_at"] = "2026-01-01T00:00:00Z"
    (tmp_path / "e.json").write_text(json.dumps(tasks))
    capsys.readouterr()
    rc = main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(out),
               "--out", str(tmp_path / "b"), "--json"])  # fmt: skip
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["images"] == 1 and res["skipped"] == 1
    (im,) = read_yolo(tmp_path / "b").images
    assert len(im.objects) == len(
        read_yolo(src).images[1].objects
    )  # the latest annotation, not the empty one


def test_cvat_xml_export_import_keeps_points_and_occlusion(make_yolo, tmp_path):
    src = make_yolo(3, 1)
    out = tmp_path / "cvat"
    assert main(["data", "export", str(src), "--to", "cvat", "--out", str(out)]) == 0
    root = ET.parse(out / "annotations.xml").getroot()
    assert root.findtext("version") == "1.1"
    labels = {lab.findtext("name"): lab for lab in root.iter("label")}
    assert labels["gate"].findtext("type") == "skeleton" and labels["top_left"].findtext("parent") == "gate"
    assert len(root.findall("image")) == 4
    assert all((out / "images" / im.get("name")).is_file() for im in root.iter("image"))
    assert [lab["name"] for lab in json.loads((out / "labels.json").read_text())] == ["gate", "cylinder"]
    back = tmp_path / "back"
    assert main(["data", "import", str(out / "annotations.xml"), "--from", "cvat", "--out", str(back)]) == 0
    assert {p.name for p in (back / "images").iterdir()} == {"train", "val"}
    assert _assert_same_points(src, back) > 20
    assert main(["data", "check", str(back), "--quiet"]) == 0


def test_cvat_ultralytics_pose_zip_round_trip(make_yolo, tmp_path):
    src = make_yolo(2, 2)
    out = tmp_path / "cvat"
    main(["data", "export", str(src), "--to", "cvat", "--out", str(out)])
    with zipfile.ZipFile(out / "ultralytics_pose.zip") as z:
        names = set(z.namelist())
        d = yaml.safe_load(z.read("data.yaml"))
        listed = z.read("train.txt").decode().split()
    assert d["path"] == "./" and d["train"] == "train.txt" and d["val"] == "val.txt"
    assert d["kpt_shape"] == [4, 3] and d["names"] == {0: "gate", 1: "cylinder"}
    assert set(listed) <= names and all(n.startswith("images/train/") for n in listed)
    back = tmp_path / "back"
    assert (
        main(["data", "import", str(out / "ultralytics_pose.zip"), "--from", "cvat", "--out", str(back)]) == 0
    )
    assert _assert_same_points(src, back) > 10
    assert main(["data", "check", str(back), "--quiet"]) == 0


def test_cvat_pose_import_matches_classes_by_name_and_finds_images_elsewhere(make_yolo, tmp_path):
    """CVAT numbers classes in the order they were created; labels-only exports carry no images."""
    src = make_yolo(2, 0)
    pose = tmp_path / "pose"
    (pose / "labels" / "train").mkdir(parents=True)
    (pose / "data.yaml").write_text(
        "path: ./\ntrain: train.txt\nnames:\n  0: cylinder\n  1: gate\nkpt_shape: [4, 3]\n"
    )
    for lf in (src / "labels" / "train").glob("*.txt"):
        rows = [("1" if r[0] == "0" else "0") + r[1:] for r in lf.read_text().splitlines()]
        (pose / "labels" / "train" / lf.name).write_text("\n".join(rows) + "\n")
    back = tmp_path / "back"
    rc = main(["data", "import", str(pose), "--from", "cvat", "--images", str(src / "images" / "train"),
               "--out", str(back)])  # fmt: skip
    assert rc == 0
    assert _assert_same_points(src, back) > 5


def _ls_setup(make_yolo, tmp_path: Path) -> tuple[Path, list[dict]]:
    src = make_yolo(2, 0)
    out = tmp_path / "ls"
    main(["data", "export", str(src), "--to", "labelstudio", "--out", str(out)])
    return out, _as_annotated(json.loads((out / "tasks.json").read_text()))


def _first_point(task: dict) -> dict:
    return next(r for r in task["annotations"][0]["result"] if r["type"] == "keypointlabels")


def _ls_unknown_label(t):
    _first_point(t[1])["value"]["keypointlabels"] = ["gate_centre"]


def _ls_outside(t):
    _first_point(t[1])["value"]["x"] = 100.5


def _ls_missing_image(t):
    t[1]["data"]["image"] = "/data/local-files/?d=images/train/nowhere.png"


def _ls_no_value(t):
    del _first_point(t[1])["value"]


def _ls_bad_number(t):
    _first_point(t[1])["value"]["y"] = "12"


def _ls_unknown_box(t):
    next(r for r in t[1]["annotations"][0]["result"] if r["type"] == "rectanglelabels")["value"][
        "rectanglelabels"
    ] = ["tree"]


@pytest.mark.parametrize(
    ("corrupt", "match"),
    [
        (_ls_unknown_label, r"e\.json: task 2 annotation 102 result\[\d+\]: unknown label 'gate_centre'"),
        (
            _ls_outside,
            r"e\.json: task 2 annotation 102 result\[\d+\]: point \(.*\) px is outside the 424×400",
        ),
        (_ls_missing_image, r"e\.json: task 2: image 'images/train/nowhere\.png' not found in"),
        (_ls_no_value, r"e\.json: task 2 annotation 102 result\[\d+\]: region without a value"),
        (_ls_bad_number, r"e\.json: task 2 annotation 102 result\[\d+\]\.value\.y: expected a finite number"),
        (_ls_unknown_box, r"e\.json: task 2 annotation 102 result\[\d+\]: unknown label 'tree'"),
    ],
)
def test_label_studio_bad_exports_name_file_and_task_and_write_nothing(
    make_yolo, tmp_path, capsys, corrupt, match
):
    images, tasks = _ls_setup(make_yolo, tmp_path)
    corrupt(tasks)
    (tmp_path / "e.json").write_text(json.dumps(tasks))
    capsys.readouterr()
    out = tmp_path / "out"
    rc = main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(images),
               "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert re.search(match, err), err
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", r"e\.json:1: corrupt JSON"),
        ('{"tasks": []}', r"e\.json: a Label Studio JSON export is a list of tasks"),
        ('[{"id": 7, "data": {}}]', r"e\.json: task 7: data\.image missing"),
        (
            '[{"id": 7, "data": {"image": "x.png"}, "annotations": 3}]',
            r"e\.json: task 7\.annotations: expected",
        ),
    ],
)
def test_label_studio_malformed_exports(tmp_path, capsys, text, match):
    (tmp_path / "e.json").write_text(text)
    rc = main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(tmp_path),
               "--out", str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and re.search(match, err), err
    assert not (tmp_path / "out").exists()


def _cvat_setup(make_yolo, tmp_path: Path) -> Path:
    src = make_yolo(2, 0)
    main(["data", "export", str(src), "--to", "cvat", "--out", str(tmp_path / "cvat")])
    return tmp_path / "cvat" / "annotations.xml"


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            '<skeleton label="gate"',
            '<skeleton label="door"',
            r"image 'train/\w+\.png' <skeleton> \[0\]: unknown label 'door'",
        ),
        (
            '<points label="top_left"',
            '<points label="centre"',
            r"<skeleton> \[0\] points 'centre': unknown label for a gate",
        ),
        ('name="train/', 'name="train/missing_', r"image 'train/missing_\w+\.png': image not found in"),
        ("<annotations>", "<annotations><oops>", r"annotations\.xml:\d+: not valid XML"),
    ],
)
def test_cvat_bad_xml_names_file_and_image_and_writes_nothing(make_yolo, tmp_path, capsys, old, new, match):
    xml = _cvat_setup(make_yolo, tmp_path)
    text = xml.read_text()
    assert old in text
    xml.write_text(text.replace(old, new, 1))
    capsys.readouterr()
    rc = main(["data", "import", str(xml), "--from", "cvat", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and re.search(match, err), err
    assert "annotations.xml" in err
    assert not (tmp_path / "out").exists()


def test_cvat_point_outside_the_image_is_refused(make_yolo, tmp_path, capsys):
    xml = _cvat_setup(make_yolo, tmp_path)
    root = ET.parse(xml)
    pt = next(p for p in root.iter("points") if p.get("outside") == "0")
    pt.set("points", "430.5,12")
    root.write(xml)
    rc = main(["data", "import", str(xml), "--from", "cvat", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert (
        rc == 2 and "point (430.50, 12.00) px is outside the 424×400 image" in err and "image 'train/" in err
    )


def test_cvat_pose_zip_with_an_unknown_class_is_refused(make_yolo, tmp_path, capsys):
    xml = _cvat_setup(make_yolo, tmp_path)
    zf = xml.parent / "ultralytics_pose.zip"
    with zipfile.ZipFile(zf) as z:
        files = {n: z.read(n) for n in z.namelist()}
    files["data.yaml"] = files["data.yaml"].replace(b"cylinder", b"tree")
    with zipfile.ZipFile(tmp_path / "bad.zip", "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    rc = main(["data", "import", str(tmp_path / "bad.zip"), "--from", "cvat", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.zip: data.yaml: unknown label 'tree' in names" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("to", ["labelstudio", "cvat"])
def test_export_and_import_refuse_an_existing_output(make_yolo, tmp_path, capsys, to):
    src = make_yolo(1, 0)
    out = tmp_path / "taken"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    assert main(["data", "export", str(src), "--to", to, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "taken" in err and "--overwrite" in err and len(err.splitlines()) == 1
    assert [p.name for p in out.iterdir()] == ["mine.txt"]
    main(["data", "export", str(src), "--to", "cvat", "--out", str(tmp_path / "c")])
    imp = ["data", "import", str(tmp_path / "c" / "annotations.xml"), "--from", "cvat", "--out", str(out)]
    assert main(imp) == 2
    assert [p.name for p in out.iterdir()] == ["mine.txt"]
    assert main([*imp, "--overwrite"]) == 0  # said so: the folder is emptied, then written
    assert "mine.txt" not in {p.name for p in out.iterdir()} and (out / "data.yaml").is_file()


def test_label_studio_points_placed_without_a_box_form_one_object_per_class(make_yolo, tmp_path):
    images, tasks = _ls_setup(make_yolo, tmp_path)
    result = tasks[0]["annotations"][0]["result"]
    gate_id = next(r["id"] for r in result if r["type"] == "rectanglelabels")
    kept = [r for r in result if r.get("parentID") == gate_id]
    for r in kept:
        r.pop("parentID", None)
    tasks[0]["annotations"][0]["result"] = kept
    tasks = tasks[:1]
    (tmp_path / "e.json").write_text(json.dumps(tasks))
    out = tmp_path / "out"
    assert main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(images),
                 "--out", str(out)]) == 0  # fmt: skip
    (im,) = read_yolo(out).images
    assert [o.class_id for o in im.objects] == [0] and im.objects[0].visible.sum() == len(kept)
    kept.extend(json.loads(json.dumps(kept)))  # the same corners twice: which gate is which?
    for i, r in enumerate(kept):
        r["id"] = f"p{i}"
    (tmp_path / "e.json").write_text(json.dumps(tasks))
    rc = main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(images),
               "--out", str(tmp_path / "out2")])  # fmt: skip
    assert rc == 2 and not (tmp_path / "out2").exists()


def test_label_studio_point_of_another_class_inside_a_box_is_refused(make_yolo, tmp_path, capsys):
    images, tasks = _ls_setup(make_yolo, tmp_path)
    _first_point(tasks[0])["value"]["keypointlabels"] = ["cylinder_top"]
    (tmp_path / "e.json").write_text(json.dumps(tasks))
    rc = main(["data", "import", str(tmp_path / "e.json"), "--from", "labelstudio", "--images", str(images),
               "--out", str(tmp_path / "out")])  # fmt: skip
    assert (
        rc == 2
        and "task 1 annotation 101 result[1]: a cylinder point inside a gate box" in capsys.readouterr().err
    )


def test_cvat_zip_with_images_imports_without_an_images_folder(make_yolo, tmp_path):
    """CVAT's "export with images": annotations.xml and images/<name> in one zip."""
    src = make_yolo(2, 1)
    out = tmp_path / "cvat"
    main(["data", "export", str(src), "--to", "cvat", "--out", str(out)])
    with zipfile.ZipFile(tmp_path / "task.zip", "w") as z:
        z.write(out / "annotations.xml", "annotations.xml")
        for p in (out / "images").rglob("*.png"):
            z.write(p, p.relative_to(out).as_posix())
    back = tmp_path / "back"
    assert main(["data", "import", str(tmp_path / "task.zip"), "--from", "cvat", "--out", str(back)]) == 0
    assert _assert_same_points(src, back) > 10


def test_cvat_video_tracks_are_refused(tmp_path, capsys):
    (tmp_path / "a.xml").write_text(
        '<annotations><version>1.1</version><track id="0" label="gate"/></annotations>'
    )
    assert (
        main(["data", "import", str(tmp_path / "a.xml"), "--from", "cvat", "--out", str(tmp_path / "o")]) == 2
    )
    assert "a.xml: has <track> elements (CVAT for video)" in capsys.readouterr().err


def test_label_studio_urls_follow_the_document_root(make_yolo, tmp_path, capsys):
    src = make_yolo(1, 0)
    out = tmp_path / "served" / "ls"
    rc = main(["data", "export", str(src), "--to", "labelstudio", "--out", str(out),
               "--document-root", str(tmp_path / "served")])  # fmt: skip
    assert rc == 0
    (task,) = json.loads((out / "tasks.json").read_text())
    assert task["data"]["image"].startswith("/data/local-files/?d=ls/images/train/")
    rc = main(["data", "export", str(src), "--to", "labelstudio", "--out", str(tmp_path / "x"),
               "--document-root", str(tmp_path / "served")])  # fmt: skip
    assert rc == 2 and "not inside the document root" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    rc = main(
        ["data", "import", str(out / "tasks.json"), "--from", "labelstudio", "--out", str(tmp_path / "y")]
    )
    assert rc == 2 and "--images DIR" in capsys.readouterr().err
