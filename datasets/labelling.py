"""Model-assisted labelling: pre-label images with the detector, and the checks and output staging
shared by the Label Studio and CVAT exchanges (:mod:`.labelstudio`, :mod:`.cvat`).

A pre-labelled dataset is an ordinary YOLO-pose dataset (Ultralytics ignores the extras): each
image's ``meta/<split>/<stem>.json`` holds ``model_version`` and, per label line, the detection's
``score`` and per-keypoint ``kpt_conf`` under ``labels[i].meta``; those become the ``score`` of
Label Studio's pre-annotations.

Convention: as :mod:`.labels` (in memory pixel-centre pixels; in files the origin is the image's
top-left corner).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from agilesight.datasets.labels import IMAGE_SUFFIXES, KeypointDataset
from agilesight.detection import KeypointObject, box_from_keypoints
from agilesight.errors import DatasetError

__all__ = [
    "box_holding_keypoints",
    "check_inside",
    "find_image",
    "object_score",
    "prelabel",
    "staged_output",
    "write_dataset",
]


@contextmanager
def staged_output(out: str | Path) -> Iterator[Path]:
    """A fresh folder to write ``out`` into: it becomes ``out`` when the block ends without error and
    is removed otherwise, so a failed command leaves nothing behind.

    Raises DatasetError when ``out`` exists and is not an empty folder (no output is merged into or
    overwritten).
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: output exists and is not empty; choose a new --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def find_image(name: str, dirs: list[Path]) -> Path | None:
    """The image file a labelling tool calls ``name`` (a path, a URL's path part, or a bare file
    name): looked up under each of ``dirs`` as given, then by its last components (``a/b/c.png``:
    ``a/b/c.png``, ``b/c.png``, ``c.png``). None when it is in none of them."""
    parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
    if not parts:
        return None
    for d in dirs:
        for i in range(len(parts)):
            c = d.joinpath(*parts[i:])
            if c.is_file():
                return c
    return None


def check_inside(xy_file: np.ndarray, width: int, height: int, where: str) -> None:
    """DatasetError ``where: point (x, y) outside the W×H image`` unless every (N, 2) file-coordinate
    point lies in [0, W] × [0, H] (a tolerance of 1e-6 px for rounding)."""
    xy = np.asarray(xy_file, dtype=float).reshape(-1, 2)
    bad = (xy[:, 0] < -1e-6) | (xy[:, 0] > width + 1e-6) | (xy[:, 1] < -1e-6) | (xy[:, 1] > height + 1e-6)
    if bad.any():
        x, y = xy[np.argmax(bad)]
        raise DatasetError(f"{where}: point ({x:.2f}, {y:.2f}) px is outside the {width}×{height} image")


def box_holding_keypoints(obj: KeypointObject) -> KeypointObject:
    """``obj`` with its box grown to hold its labelled keypoints (a detector's box, or one drawn by
    hand, may leave a corner just outside; Ultralytics and ``data check`` want them inside)."""
    from agilesight.datasets.labels import make_object

    if not obj.visible.any():
        return obj
    kb = box_from_keypoints(obj.keypoints)
    b = obj.box_xyxy
    if (b[2] - b[0]) <= 0 or (b[3] - b[1]) <= 0:
        box = kb
    else:
        box = np.r_[np.minimum(b[:2], kb[:2]), np.maximum(b[2:], kb[2:])]
    return make_object(obj.class_id, obj.keypoints, box, name=obj.name, meta=obj.meta, score=obj.score)


def object_score(obj: KeypointObject) -> float:
    """The detector's confidence of a pre-label (``meta["score"]`` as :func:`prelabel` stores it)."""
    s = obj.meta.get("score", obj.score)
    return float(s) if isinstance(s, (int, float)) else 1.0


def write_dataset(ds: KeypointDataset, out: str | Path) -> Path:
    """Write labels read from a labelling tool as a new YOLO-pose dataset in ``out`` (images copied;
    boxes grown to hold their keypoints; nothing is written unless all of it is); returns the data.yaml."""
    from agilesight.datasets.yolo import YoloWriter

    seen: set[tuple[str, str]] = set()
    for im in ds.images:
        key = (im.split, im.stem)
        if key in seen:
            raise DatasetError(f"{im.image_path}: two images named {im.stem!r} in split {im.split}")
        seen.add(key)
    with staged_output(out) as tmp:
        with YoloWriter(tmp, ds.names, ds.kpt_shape, ds.flip_idx) as w:
            for im in ds.images:
                meta = {k: v for k, v in im.meta.items() if k != "split"}
                objects = [box_holding_keypoints(o) for o in im.objects]
                w.add(im.split, im.stem, im.image_path, objects, meta, size=(im.width, im.height))
    return Path(out) / "data.yaml"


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
    import cv2

    from agilesight.datasets.labels import make_object
    from agilesight.datasets.yolo import YoloWriter, image_size
    from agilesight.vision.detect import Detector, shipped_model_path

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
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise DatasetError(f"{f}: unreadable image")
                if img.dtype == np.uint16:
                    img = (img >> 8).astype(np.uint8)
                objs = []
                for o in det.detect(img):
                    m = {"score": round(float(o.score), 5)}
                    if "kpt_conf" in o.meta:
                        m["kpt_conf"] = [round(float(c), 5) for c in np.ravel(o.meta["kpt_conf"])]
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
