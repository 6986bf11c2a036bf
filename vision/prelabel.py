"""Pre-label images with the detector: its detections as a YOLO-pose dataset to correct in a
labelling tool (``agilesight data prelabel``; :mod:`agilesight.datasets.labelstudio`,
:mod:`agilesight.datasets.cvat` take it from there).

Convention: as :mod:`agilesight.datasets.labels` (pixel-centre pixels in memory).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from agilesight.datasets.labelling import box_holding_keypoints, staged_output
from agilesight.datasets.labels import IMAGE_SUFFIXES, make_object
from agilesight.datasets.yolo import YoloWriter, image_size
from agilesight.errors import DatasetError
from agilesight.vision.detect import Detector, shipped_model_path

__all__ = ["prelabel"]


def prelabel(
    images_dir: str | Path,
    out: str | Path,
    model: str | Path | None = None,
    conf: float = 0.25,
    progress: Callable | None = None,
) -> dict:
    """Run the detector over every image under ``images_dir`` and write its detections as a YOLO-pose
    dataset in ``out`` (split ``train``, images copied; sub-folders become ``_`` in the stem).

    Each object's ``score`` and ``kpt_conf`` go in ``meta/train/<stem>.json`` (``labels[i].meta``),
    the model in its ``model_version``. Returns ``{"images", "objects", "out", "data_yaml",
    "model_version"}``.
    """
    src = Path(images_dir)
    if not src.is_dir():
        raise DatasetError(f"{src}: images folder not found")
    files = sorted(f for f in src.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
    if not files:
        raise DatasetError(f"{src}: no images (looked for {', '.join(IMAGE_SUFFIXES)})")
    stems: dict[str, Path] = {}
    for f in files:
        stem = f.relative_to(src).with_suffix("").as_posix().replace("/", "_")
        if stem in stems:
            raise DatasetError(f"{f}: same name as {stems[stem]} once folders are flattened")
        stems[stem] = f
    det = Detector.load(model, conf=conf)
    model_path = Path(model) if model is not None else shipped_model_path()
    version = f"agilesight:{model_path.name}" if model is None else str(model_path)
    n_obj = 0
    it = progress(stems.items(), "prelabel") if progress is not None else stems.items()
    with staged_output(out) as tmp:
        with YoloWriter(tmp) as w:
            for stem, f in it:
                img: np.ndarray | None = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise DatasetError(f"{f}: unreadable image")
                if img.dtype == np.uint16:
                    img = (img >> 8).astype(np.uint8)
                objs = []
                for o in det.detect(img):
                    m: dict[str, float | list[float]] = {"score": round(float(o.score), 5)}
                    if o.kpt_conf is not None:
                        m["kpt_conf"] = [round(float(c), 5) for c in o.kpt_conf]
                    obj = make_object(o.class_id, o.keypoints, o.box_xyxy, meta=m, score=o.score)
                    objs.append(box_holding_keypoints(obj))
                n_obj += len(objs)
                meta = {"model_version": version, "source": str(f.relative_to(src))}
                w.add("train", stem, f, objs, meta, size=image_size(f))
    return {
        "images": len(stems),
        "objects": n_obj,
        "out": str(Path(out)),
        "data_yaml": str(Path(out) / "data.yaml"),
        "model_version": version,
    }
