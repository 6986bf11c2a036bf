"""``data augment``: write augmented copies of a dataset (the I/O side of :mod:`.augment`).

Image ``i`` of the source, copy ``k`` is augmented with ``numpy.random.default_rng([seed, i, k])``
(``i`` counted over the whole dataset in file order), so any one output can be reproduced alone.
Outputs are named ``<stem>_aug<k>``; ``--keep-originals`` also copies ``<stem>`` unchanged, and
splits not augmented (default: all but train) are copied unchanged. Per-image metadata records
the augmentation (``augment: {source, copy, seed}``); pose metadata of objects is dropped from
augmented copies (a flipped image no longer matches it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from agilesight.datasets.augment import AugmentConfig, augment, mosaic
from agilesight.datasets.formats import read_dataset
from agilesight.datasets.labels import make_object
from agilesight.datasets.yolo import YoloWriter, refuse_inside
from agilesight.errors import DatasetError

__all__ = ["augment_dataset", "load_image"]


def load_image(path: Path) -> np.ndarray:
    """An image as uint8, mono H×W or BGR H×W×3 (alpha dropped); DatasetError if unreadable."""
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError:
        raise DatasetError(f"{path}: image not found") from None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise DatasetError(f"{path}: unreadable image")
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    return np.ascontiguousarray(img)


def _strip_pose(objs):
    return [
        make_object(o.class_id, o.keypoints, o.box_xyxy, name=o.name, meta={}, score=o.score) for o in objs
    ]


def augment_dataset(
    src: str | Path,
    out: str | Path,
    copies: int,
    seed: int,
    config: AugmentConfig = AugmentConfig(),
    keep_originals: bool = False,
    splits: Iterable[str] = ("train",),
    progress: Callable | None = None,
) -> dict:
    """Augment every image of ``splits`` ``copies`` times into a new YOLO-pose dataset at ``out``.

    Returns:
        ``{"images", "objects", "out", "data_yaml"}``.
    """
    ds = read_dataset(src)
    out = Path(out)
    refuse_inside(ds.root, out)
    aug_splits = set(splits)
    n_img = n_obj = 0
    it = enumerate(ds.images)
    if progress is not None:
        it = progress(it, "augment", total=len(ds.images))
    by_split: dict[str, list[int]] = {}
    for i, im in enumerate(ds.images):
        by_split.setdefault(im.split, []).append(i)
    with YoloWriter(out, ds.names, ds.kpt_shape, ds.flip_idx) as w:
        for i, im in it:
            meta = {k: v for k, v in im.meta.items() if k not in ("split", "labels", "objects")}
            if im.split not in aug_splits or keep_originals:
                w.add(im.split, im.stem, im.image_path, im.objects, dict(im.meta), size=(im.width, im.height))
                n_img += 1
                n_obj += len(im.objects)
            if im.split not in aug_splits:
                continue
            img = load_image(im.image_path)
            for k in range(copies):
                rng = np.random.default_rng([seed, i, k])
                if config.mosaic > 0 and rng.random() < config.mosaic and len(by_split[im.split]) >= 4:
                    others = rng.choice([j for j in by_split[im.split] if j != i], 3, replace=False)
                    items = [(img, im.objects)] + [
                        (_match(load_image(ds.images[j].image_path), img), ds.images[j].objects)
                        for j in others
                    ]
                    a_img, a_objs = mosaic(items, rng, config)
                    a_img, a_objs = augment(a_img, a_objs, rng, config)
                else:
                    a_img, a_objs = augment(img, im.objects, rng, config)
                m = dict(meta, augment={"source": str(im.image_path), "copy": k, "seed": seed})
                w.add(im.split, f"{im.stem}_aug{k}", a_img, _strip_pose(a_objs), m)
                n_img += 1
                n_obj += len(a_objs)
    return {"images": n_img, "objects": n_obj, "out": str(out), "data_yaml": str(out / "data.yaml")}


def _match(img: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``img`` with the channel count of ``like`` (mono ↔ BGR)."""
    import cv2

    if img.ndim == like.ndim:
        return img
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if like.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
