"""Model-assisted labelling: the checks and output staging shared by the Label Studio and CVAT
exchanges (:mod:`.labelstudio`, :mod:`.cvat`).

A pre-labelled dataset (:func:`agilesight.vision.prelabel.prelabel`) is an ordinary YOLO-pose
dataset (Ultralytics ignores the extras): each image's ``meta/<split>/<stem>.json`` holds
``model_version`` and, per label line, the detection's ``score`` and per-keypoint ``kpt_conf``
under ``labels[i].meta``; :func:`object_score` reads the score back, and it becomes the ``score``
of Label Studio's pre-annotations.

Convention: as :mod:`.labels` (in memory pixel-centre pixels; in files the origin is the image's
top-left corner).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from agilesight.datasets.labels import KeypointDataset, make_object
from agilesight.datasets.yolo import write_yolo
from agilesight.detection import KeypointObject, box_from_keypoints
from agilesight.errors import DatasetError

__all__ = [
    "box_holding_keypoints",
    "check_inside",
    "find_image",
    "object_score",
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
    with staged_output(out) as tmp:
        write_yolo(ds, tmp, fix=box_holding_keypoints)
    return Path(out) / "data.yaml"
