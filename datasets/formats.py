"""Read any supported keypoint dataset by looking at it (YOLO folder / data.yaml, COCO, Label Studio,
AlphaPilot)."""

from __future__ import annotations

from pathlib import Path

from agilesight.datasets import alphapilot, coco, yolo
from agilesight.datasets.labels import KeypointDataset
from agilesight.errors import DatasetError
from agilesight.fileio import read_json

__all__ = ["detect_format", "read_dataset"]


def detect_format(path: str | Path) -> str:
    """ "yolo", "coco", "coco-dir", "label-studio" or "alphapilot"; DatasetError when it is none of them.

    A folder with a data.yaml (or a .yaml file) is YOLO; a folder of JSON files is COCO; a JSON
    file is COCO (an object with images/annotations), Label Studio (a list of tasks) or
    AlphaPilot (an object of image names → lists of corner lists).
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: dataset not found")
    if p.is_dir():
        if any((p / n).is_file() for n in ("data.yaml", "data.yml", "dataset.yaml")):
            return "yolo"
        if any(p.glob("*.json")) or any((p / "annotations").glob("*.json")):
            return "coco-dir"
        raise DatasetError(f"{p / 'data.yaml'}: missing data.yaml (and no COCO JSON files in {p})")
    if p.suffix.lower() in (".yaml", ".yml"):
        return "yolo"
    if p.suffix.lower() == ".json":
        try:
            return coco.detect_json_kind(p)
        except DatasetError:
            if alphapilot.is_alphapilot(read_json(p, DatasetError)):
                return "alphapilot"
            raise
    raise DatasetError(f"{p}: not a dataset (expected a folder with data.yaml, a data.yaml or a JSON file)")


def read_dataset(path: str | Path, images_dir: str | Path | None = None) -> KeypointDataset:
    """Read a keypoint dataset of any supported format (see :func:`detect_format`)."""
    kind = detect_format(path)
    if kind == "alphapilot":
        return alphapilot.read_alphapilot(path, images_dir=images_dir)
    if kind == "yolo":
        return yolo.read_yolo(path)
    if kind == "coco-dir":
        return coco.read_coco_dir(path)
    if kind == "coco":
        return coco.read_coco(path, images_dir=images_dir)
    return coco.read_label_studio(path, images_dir=images_dir)
