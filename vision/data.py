"""Training/validation data: YOLO-pose datasets → letterboxed tensors and loss targets.

Reading goes through :func:`agilesight.datasets.yolo.read_yolo` (the dataset tools' reader);
augmentation through :func:`agilesight.datasets.augment.augment` when that module provides it, else
the small built-in :func:`basic_augment` (flip with per-class permutation, photometric jitter,
scale/translate, noise, blur).

Convention: in memory, pixel coordinates use OpenCV's pixel-centre convention (top-left pixel's
centre is (0, 0)). Letterboxing never scales up: a 424×400 frame is padded (value 114) to
448×416 with offsets (12, 8), so keypoints only shift by whole pixels. A scale ``r`` maps
``x' = (x + 0.5) * r - 0.5 + left``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from agilesight.datasets import augment as external_augment
from agilesight.datasets.yolo import read_yolo
from agilesight.detection import KeypointObject
from agilesight.errors import DatasetError, VisionError

__all__ = [
    "AugmentConfig",
    "Letterbox",
    "PoseDataset",
    "basic_augment",
    "collate",
    "letterbox",
    "load_split",
    "read_image",
]

PAD_VALUE = 114
#: horizontal flip permutation per class (gate TL↔TR, BR↔BL; cylinder top/middle/bottom unchanged)
CLASS_FLIP: dict[int, tuple[int, ...]] = {0: (1, 0, 3, 2), 1: (0, 1, 2)}


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: ``x_in = (x + 0.5) * rx - 0.5 + left``
    (y likewise with ``ry``; rx and ry differ only by the rounding of the resized size)."""

    r: float
    left: int
    top: int
    src_hw: tuple[int, int]
    ry: float = 0.0

    @property
    def scale_xy(self) -> np.ndarray:
        return np.array([self.r, self.ry or self.r], dtype=float)

    def to_input(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        return (xy + 0.5) * self.scale_xy - 0.5 + np.array([self.left, self.top], dtype=float)

    def to_image(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        return (xy - np.array([self.left, self.top], dtype=float) + 0.5) / self.scale_xy - 0.5


def letterbox(
    image: np.ndarray, imgsz: tuple[int, int], scaleup: bool = False
) -> tuple[np.ndarray, Letterbox]:
    """Fit ``image`` (H×W or H×W×C uint8) into ``imgsz`` = (height, width), centred, padded 114.

    Returns the padded image and the :class:`Letterbox` transform.
    """
    h, w = image.shape[:2]
    H, W = imgsz
    r = min(H / h, W / w)
    if not scaleup:
        r = min(r, 1.0)
    nw, nh = int(round(w * r)), int(round(h * r))
    if (nw, nh) != (w, h):
        image = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR)
    rx, ry = nw / w, nh / h  # the exact scales after rounding the size
    left, top = (W - nw) // 2, (H - nh) // 2
    out = cv2.copyMakeBorder(
        image, top, H - nh - top, left, W - nw - left, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3
    )
    if out.ndim == 2 and image.ndim == 3:
        out = out[..., None]
    return out, Letterbox(rx, left, top, (h, w), ry)


def read_image(path: str | Path, channels: int) -> np.ndarray:
    """An image file as uint8 H×W (channels 1, :func:`grey_of` of a colour file) or H×W×3 BGR;
    DatasetError when unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if channels == 1 else None
    if img is None or img.dtype != np.uint8 or img.ndim not in (2, 3):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{path}: unreadable image")
    if channels != 1:
        return img
    return img if img.ndim == 2 else grey_of(img)


def grey_of(image: np.ndarray) -> np.ndarray:
    """The 1-channel view of a BGR(A) uint8 frame that the detector sees: the brightest channel at
    each pixel (HSV value). A saturated gate (orange, red, blue bars) stays as bright against a grey
    room as a white one would; luminance darkens it towards the background (figures on real photos:
    the model card)."""
    a = np.asarray(image)
    return a if a.ndim == 2 else np.ascontiguousarray(a[..., :3].max(axis=2))


def to_channels(image: np.ndarray, channels: int, where: str = "image") -> np.ndarray:
    """Convert an uint8 image to H×W (1 channel, :func:`grey_of`) or H×W×3; VisionError on a bad
    shape/dtype."""
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise VisionError(f"{where}: expected a uint8 image, got {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        return a if channels == 1 else cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        if a.shape[2] == 4:
            a = cv2.cvtColor(a, cv2.COLOR_BGRA2BGR)
        return grey_of(a) if channels == 1 else a
    raise VisionError(f"{where}: expected an H×W or H×W×3 image, got shape {a.shape}")


@dataclass(frozen=True)
class AugmentConfig:
    """Built-in augmentation (used when ``agilesight.datasets.augment`` provides none)."""

    fliplr: float = 0.5
    scale: float = 0.25
    translate: float = 0.08
    brightness: float = 0.25
    contrast: float = 0.25
    noise: float = 6.0
    blur: float = 0.3


def _flip_obj(o: KeypointObject, w: int) -> KeypointObject:
    kp = o.keypoints.copy()
    kp[:, 0] = np.where(kp[:, 2] > 0, (w - 1) - kp[:, 0], 0.0)
    kp = kp[list(CLASS_FLIP[o.class_id][: len(kp)])]
    b = o.box_xyxy
    box = np.array([(w - 1) - b[2], b[1], (w - 1) - b[0], b[3]])
    return KeypointObject(o.class_id, box, kp, o.score, o.name, o.meta)


def basic_augment(
    image: np.ndarray, objects: list[KeypointObject], rng: np.random.Generator, cfg: AugmentConfig
) -> tuple[np.ndarray, list[KeypointObject]]:
    """Geometric (flip, scale, translate) and photometric jitter; objects follow exactly.

    Keypoints that leave the image get v = 0; objects whose box loses > 70 % of its area or is
    under 3 px are dropped.
    """
    h, w = image.shape[:2]
    if rng.random() < cfg.fliplr:
        image = image[:, ::-1].copy()
        objects = [_flip_obj(o, w) for o in objects]
    s = 1.0 + rng.uniform(-cfg.scale, cfg.scale)
    tx, ty = rng.uniform(-cfg.translate, cfg.translate, 2) * (w, h)
    # affine about the image centre in pixel-centre coords
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    M = np.array([[s, 0, c[0] - s * c[0] + tx], [0, s, c[1] - s * c[1] + ty]])
    image = cv2.warpAffine(
        image, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3
    )
    out = []
    for o in objects:
        kp = o.keypoints.copy()
        kp[:, :2] = kp[:, :2] * s + M[:, 2]
        inside = (kp[:, 0] >= -0.5) & (kp[:, 0] <= w - 0.5) & (kp[:, 1] >= -0.5) & (kp[:, 1] <= h - 0.5)
        kp[~inside | (kp[:, 2] <= 0)] = 0.0
        b = o.box_xyxy * s + np.tile(M[:, 2], 2)
        area0 = max((b[2] - b[0]) * (b[3] - b[1]), 1e-9)
        bc = np.array(
            [
                np.clip(b[0], -0.5, w - 0.5),
                np.clip(b[1], -0.5, h - 0.5),
                np.clip(b[2], -0.5, w - 0.5),
                np.clip(b[3], -0.5, h - 0.5),
            ]
        )
        bw, bh = bc[2] - bc[0], bc[3] - bc[1]
        if bw < 3 or bh < 3 or bw * bh < 0.3 * area0:
            continue
        out.append(KeypointObject(o.class_id, bc, kp, o.score, o.name, o.meta))
    img: np.ndarray = image.astype(np.float32)
    img = (img - 128.0) * (1 + rng.uniform(-cfg.contrast, cfg.contrast)) + 128.0
    img += rng.uniform(-cfg.brightness, cfg.brightness) * 128.0
    if cfg.noise > 0:
        img += rng.normal(0, rng.uniform(0, cfg.noise), img.shape).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if rng.random() < cfg.blur:
        img = cv2.GaussianBlur(img, (3, 3), rng.uniform(0.3, 1.0))
    return img, out


def _external_augment():
    """``(augment, config)`` of :mod:`agilesight.datasets.augment`, or None when it lacks them."""
    fn = getattr(external_augment, "augment", None)
    cfg_cls = getattr(external_augment, "AugmentConfig", None)
    if fn is None or cfg_cls is None:
        return None
    return fn, cfg_cls(scale=0.2, translate=0.08, degrees=5.0, border_value=0)


def load_split(data: str | Path, split: str):
    """``(dataset, images)``: the dataset and the :class:`~agilesight.datasets.labels.LabelledImage` list of
    one split; DatasetError if the split is empty."""
    ds = read_yolo(data, splits=[split], read_meta=False)
    ims = ds.split(split)
    if not ims:
        raise DatasetError(f"{data}: split {split!r} has no images")
    return ds, ims


def check_kpt_shape(ds, kpt_shape: tuple[int, int], where: str) -> None:
    """DatasetError when a dataset's kpt_shape differs from the model's."""
    if tuple(ds.kpt_shape) != tuple(kpt_shape):
        raise DatasetError(
            f"{where}: kpt_shape {list(ds.kpt_shape)} does not match the model's {list(kpt_shape)}"
        )


class PoseDataset:
    """Indexable: ``ds[i] -> (image (C, H, W) uint8, objects array (N, 5 + 3K), Letterbox)``.

    The objects array rows are ``cls, x1, y1, x2, y2, kx1, ky1, kv1, …`` in input pixels.
    All images must share the size of the first (the camera's frame size) unless ``one_size`` is
    False (a user's frames mixed with renders: each is letterboxed to ``imgsz`` alike).
    ``ignore_classes`` (per image: class ids its labels leave out) adds a fourth item, those ids,
    which :func:`collate` hands to the loss as ``targets["cls_ignore"]``.
    """

    def __init__(
        self,
        images: list,
        imgsz: tuple[int, int],
        channels: int,
        nkpt: int,
        augment: bool = False,
        aug_cfg: AugmentConfig | None = None,
        seed: int = 0,
        one_size: bool = True,
        ignore_classes: list[tuple[int, ...]] | None = None,
    ) -> None:
        if not images:
            raise DatasetError("dataset has no images")
        if ignore_classes is not None and len(ignore_classes) != len(images):
            raise ValueError(f"ignore_classes has {len(ignore_classes)} entries for {len(images)} images")
        self.ignore_classes = ignore_classes
        self.images = images
        self.imgsz = imgsz
        self.channels = channels
        self.nkpt = nkpt
        self.augment = augment
        self.aug_cfg = aug_cfg or AugmentConfig()
        self.seed = seed
        self.epoch = 0
        self.ext_aug = _external_augment() if augment else None
        w0, h0 = images[0].width, images[0].height
        for im in images:
            if one_size and (im.width, im.height) != (w0, h0):
                raise DatasetError(
                    f"{im.image_path}: image size {im.width}x{im.height} differs from the dataset's {w0}x{h0}"
                )
            if im.width < 32 or im.height < 32:
                raise DatasetError(f"{im.image_path}: image size {im.width}x{im.height} is under 32 px")

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int) -> tuple:
        im = self.images[i]
        img = read_image(im.image_path, self.channels)
        if img.shape[:2] != (im.height, im.width):
            raise DatasetError(
                f"{im.image_path}: image is {img.shape[1]}x{img.shape[0]}, header said {im.width}x{im.height}"
            )
        objs = list(im.objects)
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            if self.ext_aug is not None:
                fn, dcfg = self.ext_aug
                img, objs = fn(img, objs, rng, dcfg)
            else:
                img, objs = basic_augment(img, objs, rng, self.aug_cfg)
        lb_img, lb = letterbox(img, self.imgsz)
        rows = np.zeros((len(objs), 5 + 3 * self.nkpt), dtype=np.float32)
        for j, o in enumerate(objs):
            rows[j, 0] = o.class_id
            b = o.box_xyxy.reshape(2, 2)
            rows[j, 1:5] = lb.to_input(b).reshape(4)
            kp = np.zeros((self.nkpt, 3))
            k = o.keypoints[: self.nkpt]
            kp[: len(k)] = k
            vis = kp[:, 2] > 0
            kp[vis, :2] = lb.to_input(kp[vis, :2])
            kp[~vis] = 0
            rows[j, 5:] = kp.reshape(-1)
        chw = lb_img[None] if lb_img.ndim == 2 else lb_img.transpose(2, 0, 1)
        if self.ignore_classes is not None:
            return np.ascontiguousarray(chw), rows, lb, self.ignore_classes[i]
        return np.ascontiguousarray(chw), rows, lb


def collate(items: list[tuple]):
    """Batch of dataset items → (images float (B, C, H, W) in [0, 1], targets dict, letterboxes);
    items with a fourth entry (:class:`PoseDataset` ``ignore_classes``) add ``targets["cls_ignore"]``,
    a list of B tuples of class ids."""
    import torch

    imgs = torch.from_numpy(np.stack([it[0] for it in items])).float().div_(255.0)
    bi, rows = [], []
    for i, it in enumerate(items):
        bi.append(np.full(len(it[1]), i))
        rows.append(it[1])
    r = np.concatenate(rows) if rows else np.zeros((0, 5))
    nk = (r.shape[1] - 5) // 3 if r.size else (items[0][1].shape[1] - 5) // 3
    t: dict[str, Any] = {
        "batch_idx": torch.from_numpy(np.concatenate(bi)).long(),
        "cls": torch.from_numpy(r[:, 0]).float(),
        "bboxes": torch.from_numpy(r[:, 1:5]).float(),
        "keypoints": torch.from_numpy(r[:, 5:]).float().view(-1, nk, 3),
    }
    if len(items[0]) > 3:
        t["cls_ignore"] = [tuple(it[3]) for it in items]
    return imgs, t, [it[2] for it in items]
