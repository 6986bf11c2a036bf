"""The detector as one model folder: the shipped one loads as before, folders are checked on loading,
every --model option takes one, single files still load."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.errors import VisionError
from agilesight.vision.detect import Detector, shipped_model_dir
from agilesight.vision.model_folder import MODEL_YAML, read_model_folder
from agilesight.vision.refiner import load_refiner

from .synthetic import draw_scene

SHIPPED = shipped_model_dir()
CYBERZOO = Path("/work/shared/real-data/cyberzoo/images/arena_img_00100.jpg")
pytestmark = pytest.mark.skipif(not (SHIPPED / MODEL_YAML).is_file(), reason="no shipped model folder")


def _frame() -> np.ndarray:
    img, _ = draw_scene(np.random.default_rng(3), 424, 400)
    return img


def _same(a, b) -> None:
    assert len(a) == len(b) and len(a) > 0
    for x, y in zip(a, b, strict=True):
        assert x.class_id == y.class_id and x.score == y.score
        assert np.array_equal(x.keypoints, y.keypoints) and np.array_equal(x.box_xyxy, y.box_xyxy)


def test_shipped_folder_is_bit_identical_to_its_stages_loaded_one_by_one():
    """Detector.load(), Detector.load(<shipped folder>) and the three stages loaded by hand (what
    the shipped model was measured with) give identical detections."""
    frames = [_frame()]
    if CYBERZOO.is_file():
        import cv2

        frames.append(cv2.imread(str(CYBERZOO)))
    a = Detector.load(conf=0.05)
    b = Detector.load(SHIPPED, conf=0.05)
    c = Detector._load_stage1(SHIPPED / "detector.onnx", None, 2)
    c.set_operating_point(conf=0.05)
    c.refiner = load_refiner(SHIPPED / "refiner.onnx", 2, None, corners=SHIPPED / "corners.onnx")
    assert a.backend == b.backend == "onnx" and a.refiner.corners is not None
    for f in frames:
        _same(a.detect(f), b.detect(f))
        _same(a.detect(f), c.detect(f))


def test_single_stage_files_still_load():
    d = Detector.load(SHIPPED / "detector.onnx")
    assert d.refiner is None and d.folder is None
    d = Detector.load(SHIPPED / "detector.onnx", refiner=SHIPPED / "refiner.onnx")
    assert d.refiner is not None and d.refiner.corners is not None  # the shipped refiner's corner model
    t = Detector.load(SHIPPED, backend="torch")  # a folder's checkpoints
    assert t.backend == "torch" and t.refiner.corners is not None


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    out = tmp_path / "m"
    out.mkdir()
    for n in ("model.yaml", "MODEL_CARD.md", "detector.onnx", "refiner.onnx", "corners.onnx"):
        shutil.copy(SHIPPED / n, out / n)
    d = yaml.safe_load((out / MODEL_YAML).read_text())
    for st in d["stages"].values():
        st.pop("checkpoint")
    (out / MODEL_YAML).write_text(yaml.safe_dump(d))
    return out


def _edit(folder: Path, fn) -> None:
    d = yaml.safe_load((folder / MODEL_YAML).read_text())
    fn(d)
    (folder / MODEL_YAML).write_text(yaml.safe_dump(d))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: (f / "refiner.onnx").unlink(), "refiner.onnx: stage file named in model.yaml not found"),
        (lambda f: (f / MODEL_YAML).unlink(), "model.yaml: missing"),
        (lambda f: _edit(f, lambda d: d["stages"]["detector"].update(input=[1, 320, 320])), "[1, 320, 320]"),
        (lambda f: _edit(f, lambda d: d["stages"]["corners"].update(input=[1, 64, 64])), "corners stage"),
        (lambda f: _edit(f, lambda d: d["stages"]["detector"].update(file="notes.txt")), "not a model file"),
        (lambda f: _edit(f, lambda d: d["stages"].update(extra={"file": "x.onnx"})), "stages.extra: unknown"),
        (lambda f: _edit(f, lambda d: d["stages"].pop("detector")), "at least a detector stage"),
        (lambda f: _edit(f, lambda d: d["stages"].pop("refiner")), "stages.corners needs a refiner"),
        (lambda f: _edit(f, lambda d: d["stages"]["detector"].update(file="refiner.onnx")), "lacks the"),
    ],
)
def test_bad_folders_are_one_line_errors(folder, change, message, capsys):
    change(folder)
    with pytest.raises(VisionError, match=None) as e:
        Detector.load(folder)
    assert message in str(e.value) and "\n" not in str(e.value)
    img = folder.parent / "f.png"
    import cv2

    cv2.imwrite(str(img), _frame())
    assert main(["vision", "detect", str(img), "--model", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_a_copied_folder_is_a_model_everywhere(folder, tmp_path, capsys):
    """`vision detect --model DIR` runs the folder's three stages, as the shipped default does."""
    import json

    import cv2

    img = tmp_path / "f.png"
    cv2.imwrite(str(img), _frame())
    assert main(["vision", "detect", str(img), "--model", str(folder), "--json"]) == 0
    mine = json.loads(capsys.readouterr().out)
    assert main(["vision", "detect", str(img), "--json"]) == 0
    shipped = json.loads(capsys.readouterr().out)
    assert mine["images"] == shipped["images"]
    assert read_model_folder(folder).card == folder / "MODEL_CARD.md"


def test_vision_val_takes_a_folder(folder, tmp_path, capsys):
    import json

    from .synthetic import make_dataset

    data = make_dataset(tmp_path / "ds", 1, 2, (424, 400), seed=1)
    assert main(["vision", "val", "--model", str(folder), "--data", str(data), "--json"]) == 0
    mine = json.loads(capsys.readouterr().out)
    assert main(["vision", "val", "--data", str(data), "--json"]) == 0
    shipped = json.loads(capsys.readouterr().out)
    assert mine["per_class"] == shipped["per_class"] and mine["corners"] is not None


def test_track_takes_a_folder(folder, tmp_path, capsys):
    """`agilesight track --model DIR` (the path `demo --model` takes too) runs the folder's stages."""
    import json

    from agilesight.tracking.simulate import LinearObject, write_flight_log

    log = tmp_path / "f.mcap"
    write_flight_log(
        str(log), [LinearObject("gate_1", "gate", (1.0, 0.0, 1.5), (0.0, 0.2, 0.0))], seconds=0.5
    )
    res = []
    for extra in (["--model", str(folder)], []):
        out = tmp_path / f"t{len(res)}.mcap"
        assert main(["track", str(log), "--out", str(out), "--json", *extra]) == 0
        res.append(json.loads(capsys.readouterr().out))
    assert res[0]["tracks"] == res[1]["tracks"] and res[0]["frames"] == res[1]["frames"] > 0
