"""AlphaPilot corner JSON: read into a :class:`KeypointDataset`, write one back.

The layout of the AlphaPilot challenge's ``training_GT_labels_v2.json`` (and of the TU Delft
Cyberzoo labels): one JSON object ``{image_name: [[x1, y1, x2, y2, x3, y3, x4, y4], ...]}``, one
list of 8 numbers per gate, corners top-left, top-right, bottom-right, bottom-left as seen in the
image. An empty list (or AlphaPilot's ``[[]]``) is a frame without a gate, kept as a negative (an
empty label file). Labels carry corners only: no box, no visibility.

Convention: coordinates are pixels with OpenCV's pixel-centre convention (the top-left pixel's
centre is (0, 0)), the in-memory convention of :mod:`agilesight.datasets.labels`, so they are read
and written unchanged. On reading, a corner inside the image gets v = 2, one outside v = 0; the
box is the corners' tight box, grown by the frame's bar width on every side when it is given
(``bar_width`` pixels, or a fraction < 1 of the gate's mean side length), so that it holds the
frame around the inner corners.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from agilesight.datasets.coco import find_image_file
from agilesight.datasets.labels import IMAGE_SUFFIXES, KeypointDataset, LabelledImage, make_object
from agilesight.datasets.yolo import image_size
from agilesight.detection import box_from_keypoints
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_text, read_json
from agilesight.objects import CLASS_IDS

__all__ = ["is_alphapilot", "read_alphapilot", "write_alphapilot"]

_GATE = CLASS_IDS["gate"]


def is_alphapilot(data: object) -> bool:
    """True for a JSON value in the AlphaPilot layout (an object whose values are lists of lists)."""
    return (
        isinstance(data, dict)
        and bool(data)
        and all(isinstance(v, list) and all(isinstance(g, list) for g in v) for v in data.values())
    )


def _gate_corners(g: list, where: str) -> np.ndarray:
    if len(g) != 8:
        raise DatasetError(f"{where}: {len(g)} numbers, expected 8 (x1, y1, …, x4, y4: TL TR BR BL)")
    vals = []
    for v in g:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DatasetError(f"{where}: not a finite number: {v!r}")
        vals.append(float(v))
    return np.array(vals).reshape(4, 2)


def _bar_px(xy: np.ndarray, bar_width: float) -> float:
    if bar_width >= 1.0:
        return float(bar_width)
    sides = np.linalg.norm(xy - np.roll(xy, -1, axis=0), axis=1)
    return float(bar_width * sides.mean())


def read_alphapilot(
    path: str | Path,
    images_dir: str | Path | None = None,
    bar_width: float | None = None,
    split: str = "train",
) -> KeypointDataset:
    """Read an AlphaPilot corner JSON; every image it names must be found (DatasetError naming it).

    Args:
        path: the JSON file.
        images_dir: where the image names are resolved, its subfolders too (default: the JSON's
            folder and its ``images/`` folder).
        bar_width: the frame's bar width beyond the inner corners: pixels (≥ 1) or a fraction
            (< 1) of the gate's mean side length; None = boxes tight around the corners.
        split: the split every image goes to.
    """
    p = Path(path)
    data = read_json(p, DatasetError)
    if not isinstance(data, dict):
        raise DatasetError(
            f"{p}: expected an AlphaPilot object {{image: [[x1, y1, …, x4, y4], …]}}, "
            f"got {type(data).__name__}"
        )
    if not data:
        raise DatasetError(f"{p}: no images (an empty object)")
    if bar_width is not None and not (math.isfinite(bar_width) and bar_width > 0):
        raise DatasetError(f"bar width {bar_width}: must be > 0 (pixels, or a fraction < 1 of the gate side)")
    dirs = [Path(images_dir)] if images_dir is not None else [p.parent, p.parent / "images"]
    images = []
    index: dict[str, Path | None] | None = None
    for name, gates in data.items():
        where = f"{p}: {name}"
        if not isinstance(gates, list):
            raise DatasetError(f"{where}: expected a list of gates, got {type(gates).__name__}")
        found = find_image_file(name, dirs)
        if found is None and images_dir is not None:  # e.g. a YOLO layout's images/train, images/val
            index = _image_index(Path(images_dir)) if index is None else index
            found = index.get(Path(name).name)
            if Path(name).name in index and found is None:
                raise DatasetError(f"{where}: two images of that name under {images_dir}")
        if found is None:
            raise DatasetError(f"{where}: image not found in {', '.join(map(str, dirs))}")
        w, h = image_size(found)
        objs = []
        for i, g in enumerate(gates):
            if not isinstance(g, list):
                raise DatasetError(f"{where}[{i}]: expected a list of 8 numbers, got {type(g).__name__}")
            if not g:  # AlphaPilot writes a frame without a gate as [[]]
                continue
            xy = _gate_corners(g, f"{where}[{i}]")
            inside = (xy[:, 0] >= -0.5) & (xy[:, 0] <= w - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] <= h - 0.5)
            kp = np.column_stack([xy, np.where(inside, 2.0, 0.0)])
            pad = 0.0 if bar_width is None else _bar_px(xy, bar_width)
            box = box_from_keypoints(np.column_stack([xy, np.full(4, 2.0)]), pad)
            objs.append(make_object(_GATE, kp, box))
        images.append(LabelledImage(found, w, h, objs, {"split": split}))
    return KeypointDataset(images=images, root=None)


def _image_index(root: Path) -> dict[str, Path | None]:
    """File name → image under ``root`` (None for a name found twice)."""
    out: dict[str, Path | None] = {}
    for q in sorted(root.rglob("*")):
        if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file():
            out[q.name] = None if q.name in out else q
    return out


def alphapilot_dict(images: list[LabelledImage]) -> tuple[dict[str, list[list[float]]], int]:
    """(the AlphaPilot object of ``images``' gates, gates left out): a gate needs all 4 corners
    labelled (v > 0); cylinders are left out without counting (the layout has gates only)."""
    out: dict[str, list[list[float]]] = {}
    skipped = 0
    for im in images:
        name = im.image_path.name
        if name in out:
            raise DatasetError(f"{im.image_path}: two images named {name!r} (AlphaPilot keys are file names)")
        gates = []
        for o in im.objects:
            if o.class_id != _GATE:
                continue
            kp = o.keypoints
            if len(kp) < 4 or (kp[:4, 2] <= 0).any():
                skipped += 1
                continue
            gates.append([round(float(v), 3) for v in kp[:4, :2].reshape(8)])
        out[name] = gates
    return out, skipped


def write_alphapilot(ds: KeypointDataset, out: str | Path, overwrite: bool = False) -> tuple[Path, int]:
    """Write every split's images into one AlphaPilot JSON (``out`` a .json file, or a folder: then
    ``out/labels.json``); an existing file is replaced only with ``overwrite``. Returns (the file,
    gates left out)."""
    out = Path(out)
    f = out if out.suffix.lower() == ".json" else out / "labels.json"
    if f.exists() and not overwrite:
        raise DatasetError(f"{f}: already exists; choose another --out (or --overwrite)")
    d, skipped = alphapilot_dict(ds.images)
    atomic_write_text(f, json.dumps(d, indent=1) + "\n")
    return f, skipped
