"""int8 export (``vision export --int8``): calibrated on rendered frames, its outputs against the
float model's, the shipped int8 corner model, and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest

from agilesight.app.cli import main
from agilesight.vision.data import load_split, read_image
from agilesight.vision.detect import WEIGHTS_DIR, Detector
from agilesight.vision.refiner import CORNER_ZOOM_SIDE, crop_image, load_refiner_file, pyramid, split_rows


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    """12 rendered frames (seed 3: frames 8–11 show three gates and two poles), all in train."""
    out = tmp_path_factory.mktemp("int8") / "ds"
    args = [
        "data",
        "render",
        "--out",
        str(out),
        "--images",
        "12",
        "--seed",
        "3",
        "--mono",
        "--val-fraction",
        "0",
    ]
    assert main(args) == 0
    _, ims = load_split(out / "data.yaml", "train")
    assert sum(o.class_id == 0 for im in ims for o in im.objects) >= 6
    return out


def _corner_crops(data: Path, side: float) -> tuple[np.ndarray, np.ndarray]:
    """Crops centred 2 px off every visible gate corner of the set (what the corner model sees),
    and the corner index of each."""
    _, ims = load_split(data / "data.yaml", "train")
    rows, ks = [], []
    for im in ims:
        pyr = pyramid(read_image(im.image_path, 1))
        for o in im.objects:
            for k, (x, y, v) in enumerate(o.keypoints[:4] if o.class_id == 0 else ()):
                if v == 2:
                    rows.append(crop_image(pyr, (x + 2 - side / 2, y - 2 - side / 2, side), 32))
                    ks.append(k)
    return np.stack(rows)[:, None].astype(np.float32) / 255.0, np.array(ks)


def _corner_shift(q, f, crops) -> np.ndarray:
    """Distances (crop px) between two models' estimates of each crop's own corner."""
    x, ks = crops
    uv = [split_rows(r.cfg, r._run(x)).kpts[np.arange(len(ks)), ks, :2] for r in (q, f)]
    return np.linalg.norm(uv[0] - uv[1], axis=-1)


def _int8_nodes(path: Path) -> int:
    return sum(n.op_type == "QuantizeLinear" for n in onnx.load(str(path)).graph.node)


def test_int8_corner_model_keeps_its_keypoints_and_metadata(rendered, tmp_path, capsys):
    out = tmp_path / "corners_int8.onnx"
    pt = WEIGHTS_DIR / "corners.pt"
    args = ["vision", "export", "--model", str(pt), "--int8", str(rendered / "data.yaml"), "--out", str(out)]
    assert main([*args, "--calib-images", "12"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert _int8_nodes(out) > 20
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert json.loads(meta["agilesight_refiner"])["role"] == "corners"
    note = json.loads(meta["agilesight_int8"])
    assert note["images"] == 12 and note["rows"] > 0 and note["quantized_nodes"] > 20
    q, f = load_refiner_file(out, 1, None), load_refiner_file(pt, 1, None)
    d = _corner_shift(q, f, _corner_crops(rendered, CORNER_ZOOM_SIDE * 32))
    assert np.median(d) < 0.15 and np.percentile(d, 90) < 0.4, (np.median(d), np.percentile(d, 90))


def test_int8_detector_finds_what_the_float_one_finds(rendered, tmp_path):
    out = tmp_path / "det_int8.onnx"
    pt = WEIGHTS_DIR / "detector.pt"
    data = str(rendered / "data.yaml")
    assert main(["vision", "export", "--model", str(pt), "--int8", data, "--out", str(out)]) == 0
    assert _int8_nodes(out) > 20
    q = Detector.load(out, refiner=None)
    f = Detector.load(pt, refiner=None, backend="onnx")
    _, ims = load_split(data, "train")
    for im in ims[8:]:
        img = read_image(im.image_path, 1)
        a, b = f.detect(img), q.detect(img)
        assert len(a) > 0 and abs(len(a) - len(b)) <= 1
        best = max(b, key=lambda o: -np.abs(o.box_xyxy - a[0].box_xyxy).max())
        assert np.abs(best.box_xyxy - a[0].box_xyxy).max() < 6.0


def test_shipped_corner_model_is_int8_and_matches_its_checkpoint(rendered):
    onnx_path = WEIGHTS_DIR / "corners.onnx"
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert "agilesight_int8" in meta and _int8_nodes(onnx_path) > 20
    q, f = load_refiner_file(onnx_path, 1, None), load_refiner_file(onnx_path.with_suffix(".pt"), 1, None)
    assert q.cfg == f.cfg
    d = _corner_shift(q, f, _corner_crops(rendered, CORNER_ZOOM_SIDE * 32))
    assert np.median(d) < 0.15 and np.percentile(d, 90) < 0.4


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_int8_bad_inputs_are_one_line_errors_and_write_nothing(rendered, tmp_path, capsys):
    out = tmp_path / "x.onnx"
    pt = str(WEIGHTS_DIR / "corners.pt")
    data = str(rendered / "data.yaml")
    base = ["vision", "export", "--model", pt, "--out", str(out)]
    assert main([*base, "--int8", data, "--format", "torchscript"]) == 2
    assert "onnx" in _one_line_error(capsys)
    assert main([*base, "--int8", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml: dataset not found" in _one_line_error(capsys)
    assert main([*base, "--int8", data, "--calib-images", "0"]) == 2
    assert "--calib-images" in _one_line_error(capsys)
    empty = tmp_path / "empty"
    (empty / "images" / "train").mkdir(parents=True)
    (empty / "data.yaml").write_text(
        "path: .\ntrain: images/train\nval: images/train\nnames: {0: gate, 1: cylinder}\nkpt_shape: [4, 3]\n"
    )
    assert main([*base, "--int8", str(empty / "data.yaml")]) == 2
    assert "no images" in _one_line_error(capsys)
    assert main([*base, "--int8", data, "--detector", str(tmp_path / "det.onnx")]) == 2
    assert "det.onnx: detector not found" in _one_line_error(capsys)
    assert not out.exists()


def test_int8_refiner_calibrates_on_the_candidates_of_the_given_detector(rendered, tmp_path):
    out = tmp_path / "ref_int8.onnx"
    pt = WEIGHTS_DIR / "refiner.pt"
    det = WEIGHTS_DIR / "detector.onnx"
    args = ["vision", "export", "--model", str(pt), "--int8", str(rendered / "data.yaml"), "--out", str(out)]
    assert main([*args, "--detector", str(det)]) == 0
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert json.loads(meta["agilesight_int8"])["detector"] == str(det)
    q = Detector.load(det, refiner=out, corners=None)
    f = Detector.load(det, refiner=pt, corners=None, backend="onnx")
    _, ims = load_split(rendered / "data.yaml", "train")
    img = read_image(ims[9].image_path, 1)
    a, b = f.detect(img), q.detect(img)
    assert len(a) >= 2 and abs(len(a) - len(b)) <= 1
    for o in a[:2]:  # the best detections keep their class, score and box
        m = max(b, key=lambda x: -np.abs(x.box_xyxy - o.box_xyxy).max())
        assert m.class_id == o.class_id and abs(m.score - o.score) < 0.1
        assert np.abs(m.box_xyxy - o.box_xyxy).max() < 4.0
