"""``data check``: Ultralytics' checks and ours, file:line reports, --fix with a backup."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.datasets.check import check_dataset
from agilesight.datasets.yolo import read_yolo


def _label(ds: Path) -> Path:
    return sorted((ds / "labels" / "train").glob("*.txt"))[0]


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


GOOD_GATE = "0 0.5 0.5 0.2 0.2 0.4 0.4 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 2"


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("0 0.5 0.5 0.2", "4 columns, expected 17"),
        ("0 0.5 0.5 0.2 0.2 0.4 nan 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 2", "non-finite"),
        ("5 0.5 0.5 0.2 0.2 0.4 0.4 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 2", "unknown class id 5"),
        ("0 0.5 0.5 0.2 0.2 0.4 0.4 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 7", "visibility must be 0, 1 or 2"),
        ("0 0.5 0.5 0.2 0.2 -0.2 0.4 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 2", "outside the image"),
        ("0 0.5 0.5 0.2 0.2 0.6 0.4 2 0.4 0.4 2 0.4 0.6 2 0.6 0.6 2", "not in TL TR BR BL order"),
        ("0 0.5 0.5 0.1 0.1 0.4 0.4 2 0.6 0.4 2 0.6 0.6 2 0.4 0.6 2", "outside their box"),
        ("0 0.5 0.5 0.2 0.2 0 0 0 0 0 0 0 0 0 0 0 0", "no labelled keypoint"),
        ("1 0.5 0.5 0.02 0.4 0.5 0.7 2 0.5 0.5 2 0.5 0.3 2 0 0 0", "cylinder top below its bottom"),
        ("1 0.5 0.5 0.02 0.4 0.5 0.3 2 0.5 0.5 2 0.5 0.7 2 0.5 0.5 2", "keypoint 4 is labelled"),
        (GOOD_GATE, "duplicate of the object on line 1"),
    ],
)
def test_each_problem_is_reported_with_file_and_line_and_exit_2(make_yolo, capsys, line, message):
    ds = make_yolo(1, 0)
    lf = _label(ds)
    lf.write_text(GOOD_GATE + "\n" + line + "\n")
    before = _snapshot(ds)
    assert main(["data", "check", str(ds)]) == 2
    out = capsys.readouterr().out
    assert f"{lf}:2: error: " in out and message in out, out
    assert _snapshot(ds) == before  # nothing touched without --fix


def test_clean_dataset_passes(make_yolo, capsys):
    ds = make_yolo(3, 1)
    assert main(["data", "check", str(ds), "--quiet"]) == 0
    assert "0 errors" in capsys.readouterr().err


def test_orphans_and_unreadable_images(make_yolo, capsys):
    ds = make_yolo(2, 0)
    imgs = sorted((ds / "images" / "train").glob("*.png"))
    imgs[0].write_bytes(b"\x89PNG broken")
    (ds / "labels" / "train" / "ghost.txt").write_text(GOOD_GATE + "\n")
    _label(ds).with_name(imgs[1].stem + ".txt").unlink()
    assert main(["data", "check", str(ds)]) == 2
    out = capsys.readouterr().out
    assert f"{imgs[0]}: error: unreadable image" in out
    assert f"{ds / 'labels' / 'train' / 'ghost.txt'}: error: label file without an image" in out
    assert f"{imgs[1]}: warning: image without labels" in out


def test_tiny_and_truncated_images(make_yolo, capsys):
    import cv2

    ds = make_yolo(2, 0)
    imgs = sorted((ds / "images" / "train").glob("*.png"))
    cv2.imwrite(str(imgs[0]), np.zeros((8, 8), np.uint8))
    jpg = imgs[1].with_suffix(".jpg")
    data = cv2.imencode(".jpg", cv2.imread(str(imgs[1])))[1].tobytes()
    imgs[1].unlink()
    jpg.write_bytes(data[:-2])
    assert main(["data", "check", str(ds)]) == 2
    out = capsys.readouterr().out
    assert f"{imgs[0]}: error: image size 8×8 under 10 pixels" in out
    # OpenCV 5 refuses a JPEG cut before its end marker (older builds decode it: then a warning)
    assert f"{jpg}: error: unreadable image" in out or f"{jpg}: warning: corrupt JPEG" in out


def test_data_yaml_problems(make_yolo, tmp_path, capsys):
    assert main(["data", "check", str(tmp_path)]) == 2
    assert "missing data.yaml" in capsys.readouterr().err
    ds = make_yolo(1, 0)
    y = ds / "data.yaml"
    y.write_text(y.read_text().replace("flip_idx: [1, 0, 3, 2]", "flip_idx: [0, 1, 2, 3]"))
    assert main(["data", "check", str(ds)]) == 2
    assert "flip_idx [0, 1, 2, 3] would scramble gate corners" in capsys.readouterr().out


def test_fix_repairs_keeps_backup_and_then_passes(make_yolo, capsys):
    ds = make_yolo(1, 1)
    lf = _label(ds)
    original = (
        "0 0.5 0.5 0.2 0.2 0.6 0.4 2 0.4 0.4 2 0.4 0.6 2 0.6 0.6 2\n"  # corners out of order
        "0 0.5 0.5 0.2 0.2 0.6 0.4 2 0.4 0.4 2 0.4 0.6 2 0.6 0.6 2\n"  # duplicate
        "1 0.5 0.5 0.02 0.4 0.5 0.7 2 0.5 0.5 2 0.5 0.3 2 0 0 0\n"  # cylinder upside down
        "0 0.3 0.3 0.2 0.2 -0.005 0.2 2 0.4 0.2 2 0.4 0.4 2 1.2 0.4 2\n"  # slightly negative, one out
        "0 0.5 0.5 0.2 0.2 0 0 0 0 0 0 0 0 0 0 0 0\n"  # degenerate
    )
    lf.write_text(original)
    assert main(["data", "check", str(ds), "--fix"]) == 0
    assert "(fixed)" in capsys.readouterr().out
    backup = ds / "labels.bak" / "train" / lf.name
    assert backup.read_text() == original
    rows = [np.array(r.split(), float) for r in lf.read_text().splitlines()]
    assert len(rows) == 3
    np.testing.assert_allclose(rows[0][5:], [0.4, 0.4, 2, 0.6, 0.4, 2, 0.6, 0.6, 2, 0.4, 0.6, 2])
    np.testing.assert_allclose(rows[1][[6, 12]], [0.3, 0.7])
    np.testing.assert_allclose(rows[2][5:8], [0, 0.2, 2])
    np.testing.assert_array_equal(rows[2][14:17], [0, 0, 0])
    assert main(["data", "check", str(ds), "--quiet"]) == 0
    read_yolo(ds)  # loads strictly now
    assert backup.read_text() == original  # a second fix keeps the oldest original


def test_json_report(make_yolo, capsys):
    import json

    ds = make_yolo(1, 1)
    _label(ds).write_text("0 0.5 0.5\n")
    assert main(["data", "check", str(ds), "--json"]) == 2
    rep = json.loads(capsys.readouterr().out)
    assert rep["errors"] == 1 and rep["issues"][0]["line"] == 1


def test_check_api_counts(make_yolo):
    rep = check_dataset(make_yolo(3, 2))
    assert (rep.images, rep.labels) == (5, 5) and not rep.errors


def test_cvat_style_out_of_range_yolo_export_is_fixed_then_reads(make_yolo, capsys):
    """CVAT's Ultralytics pose export can hold coordinates outside [0, 1]: the reader refuses them
    (as Ultralytics does), check --fix turns them into v = 0 and clips the box."""
    from agilesight.errors import DatasetError

    ds = make_yolo(1, 1)
    lf = _label(ds)
    lf.write_text("0 0.05 0.5 0.2 0.2 -0.05 0.4 2 0.15 0.4 2 0.15 0.6 2 -0.05 0.6 1\n")
    with pytest.raises(DatasetError, match="check --fix"):
        read_yolo(ds)
    assert main(["data", "check", str(ds), "--fix"]) == 0
    (o,) = read_yolo(ds).images[0].objects
    np.testing.assert_array_equal(o.keypoints[[0, 3]], 0.0)
    assert (o.keypoints[[1, 2], 2] == 2).all() and o.box_xyxy[0] >= -0.5
