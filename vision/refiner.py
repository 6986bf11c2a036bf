"""A second, top-down stage: re-scores each detection and re-locates its box and keypoints.

The one-stage network (:mod:`agilesight.vision.model`) sees the whole frame at 256 px, so a gate
400 px tall is regressed from anchors tens of cells away and a 4 px pole is a fraction of a cell.
The refiner sees one object at a time: a square crop around each candidate box, taken from the
full-resolution frame and resampled to ``crop``×``crop`` (from an image pyramid when the crop is
shrunk, so large gates are not aliased). From that crop it predicts

- the class of the object the crop is centred on, or background (a new score: this is what removes
  a pole taken for a gate or a gate bar taken for a pole), and the IoU of the crop's box with that
  object's box (the score is their product: a crop on a fragment of a gate ranks low),
- the object's box as offsets from the candidate box, in units of the crop side; with ``final_box`` a
  second box head, relative to the window's central square (:func:`window_square`), gives the refined
  box while the first one frames the next pass's crop (the crop shows the window, not the
  candidate's shorter side),
- one heatmap per keypoint type (gate TL TR BR BL, cylinder top middle bottom), read out by a
  spatial soft-argmax (integral regression, DSNT) with the spread of each heatmap,
- per-keypoint visibility.

It runs twice: the second pass crops around the box of the first, so a candidate that covered only
part of its object (one bar of a near gate) still ends with the whole object in view. Large boxes are
also refined in the mirrored crop and the two predictions averaged (test-time flip, as trained). Each refined
box is grown to hold the object's visible keypoints, and the detections are de-duplicated by
class-aware NMS. Then keypoints are re-located in zoom crops centred on each
(:meth:`Refiner.zoom`): every object by a corner model (``role`` "corners": the same network on
32 px native-resolution crops) where there is one, else large objects by the refiner itself; each
zoom fused with the estimate it started from by the inverse variance of their heatmaps.

The network's output is one flat row per crop (the layout the shipped ONNX files have); its
columns are named once, by :attr:`RefinerConfig.layout`, and read through :func:`split_rows`.

Convention: image pixel-centre coordinates (as everywhere in agilesight); a crop window
``(x0, y0, s)`` maps image ``x`` to crop ``u = (x - x0) * CROP / s - 0.5``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.errors import VisionError
from agilesight.vision.backend import load_onnx, onnx_bytes, onnx_session, torch_runner
from agilesight.vision.checkpoint import built_from, load_checkpoint
from agilesight.vision.data import grey_of
from agilesight.vision.nms import nms
from agilesight.vision.operating_point import OperatingPoint

__all__ = [
    "CROP",
    "KPT_OFFSET",
    "OutputLayout",
    "Refined",
    "Refiner",
    "RefinerConfig",
    "RefinerRows",
    "split_rows",
    "crop_window",
    "crop_image",
    "build_refiner",
    "export_refiner_onnx_bytes",
    "load_refiner",
    "load_refiner_checkpoint",
]

#: crop side in pixels (network input), heatmap stride
CROP = 64
HM_STRIDE = 4
#: first heatmap channel of each class (gate 4 channels, cylinder 3)
KPT_OFFSET = (0, 4)
N_KPT_CHANNELS = 7
#: without a corner model: objects at least this tall (px) are also refined in zoom crops around
#: each keypoint, of ZOOM_SIDE × crop image pixels
ZOOM_MIN_HEIGHT = 48.0
ZOOM_SIDE = 0.75
#: with a corner model: objects at least this tall, window side in units of its crop, passes
CORNER_MIN_HEIGHT = 12.0
CORNER_ZOOM_SIDE = 1.0
CORNER_ITERS = 2
#: refiner passes (each crops around the previous pass's box)
PASSES = 2
#: heatmap channel of each channel in the horizontally mirrored crop (gate TL↔TR, BR↔BL)
CHANNEL_FLIP = np.array([1, 0, 3, 2, 4, 5, 6])


def zoom_keypoints(class_id: int) -> tuple[int, ...]:
    """Keypoints that a zoom crop can place: every gate corner; a cylinder's top and bottom (its
    middle looks like any other point of the pole)."""
    return (0, 1, 2, 3) if class_id == 0 else (0, 2)


class OutputLayout(NamedTuple):
    """The columns of a refiner's output row, by head (``quality`` and ``final_box`` None when the
    network has no such head)."""

    probs: slice  # 1 + nc class probabilities, background first
    quality: slice | None  # predicted IoU of the crop's box with its object's
    box: slice  # 4 box offsets from the candidate box, in crop sides
    kpts: slice  # N_KPT_CHANNELS × (u, v, visibility probability), crop pixels
    spread: slice  # N_KPT_CHANNELS heatmap spreads, crop pixels
    final_box: slice | None  # 4 offsets from the window's central square, in crop sides
    width: int  # columns in all


@dataclass(frozen=True)
class RefinerConfig:
    """What a refiner network is, as its checkpoint and ONNX export record it.

    Attributes:
        crop: crop side (px, the network input).
        expand: crop window side / the candidate box's longer side.
        min_side: smallest crop window side (image px).
        width: channel width of the first stage.
        nc: object classes.
        class_kpts: keypoints per class (gate 4, cylinder 3).
        hm_stride: heatmap stride (2 or 4).
        quality: has a predicted-IoU head (the score is class probability × IoU).
        role: "object" (refines detections) or "corners" (keypoint crops only).
        final_box: has a second box head, relative to the window's central square (which the crop
            shows; the candidate box's shorter side it does not), that gives the refined box; the
            first head then only frames the next pass's crop.
    """

    crop: int = CROP
    expand: float = 1.5
    min_side: float = 24.0
    width: int = 16
    nc: int = 2
    class_kpts: tuple[int, ...] = (4, 3)
    hm_stride: int = HM_STRIDE
    quality: bool = True
    role: str = "object"
    final_box: bool = False

    def to_dict(self) -> dict:
        return {
            "final_box": self.final_box,
            "role": self.role,
            "quality": self.quality,
            "hm_stride": self.hm_stride,
            "crop": self.crop,
            "expand": self.expand,
            "min_side": self.min_side,
            "width": self.width,
            "nc": self.nc,
            "class_kpts": list(self.class_kpts),
        }

    @staticmethod
    def from_dict(d: dict) -> RefinerConfig:
        return RefinerConfig(
            int(d["crop"]),
            float(d["expand"]),
            float(d["min_side"]),
            int(d["width"]),
            int(d["nc"]),
            tuple(int(x) for x in d["class_kpts"]),
            int(d.get("hm_stride", HM_STRIDE)),
            bool(d.get("quality", False)),
            str(d.get("role", "object")),
            bool(d.get("final_box", False)),
        )

    @cached_property
    def layout(self) -> OutputLayout:
        """The columns of this network's output rows."""
        K = N_KPT_CHANNELS
        i = 0

        def take(n: int) -> slice:
            nonlocal i
            i += n
            return slice(i - n, i)

        probs = take(1 + self.nc)
        quality = take(1) if self.quality else None
        box, kpts, spread = take(4), take(3 * K), take(K)
        final_box = take(4) if self.final_box else None
        return OutputLayout(probs, quality, box, kpts, spread, final_box, i)


class RefinerRows(NamedTuple):
    """Output rows (N, layout.width) split by head (views of the rows; ``quality`` and
    ``final_box`` None when the network lacks the head)."""

    probs: np.ndarray  # (N, 1 + nc)
    quality: np.ndarray | None  # (N,)
    box: np.ndarray  # (N, 4)
    kpts: np.ndarray  # (N, 7, 3) u, v (crop px), visibility probability
    spread: np.ndarray  # (N, 7) crop px
    final_box: np.ndarray | None  # (N, 4)


def split_rows(cfg: RefinerConfig, raw: np.ndarray) -> RefinerRows:
    """(N, width) output rows of the network of ``cfg`` → :class:`RefinerRows` (views)."""
    L = cfg.layout
    raw = np.asarray(raw)
    if raw.ndim != 2 or raw.shape[1] != L.width:
        raise VisionError(f"refiner output of shape {raw.shape}: expected (N, {L.width}) for its config")
    return RefinerRows(
        raw[:, L.probs],
        raw[:, L.quality][:, 0] if L.quality is not None else None,
        raw[:, L.box],
        raw[:, L.kpts].reshape(len(raw), N_KPT_CHANNELS, 3),
        raw[:, L.spread],
        raw[:, L.final_box] if L.final_box is not None else None,
    )


class Decoded(NamedTuple):
    """One output row in image terms (:meth:`Refiner.decode`)."""

    class_id: int
    score: float  # class probability, × the predicted IoU when the network has a quality head
    background: float  # background probability
    box_offsets: np.ndarray  # (4,) first head, crop sides
    keypoints: np.ndarray  # (7, 3) x, y (image px), visibility probability
    spread: np.ndarray  # (7,) image px
    final_box_offsets: np.ndarray | None  # (4,) crop sides


class Refined(NamedTuple):
    """One candidate after the refiner's passes (:meth:`Refiner.refine_boxes`)."""

    class_id: int
    score: float
    background: float
    box_xyxy: np.ndarray  # (4,) image px
    keypoints: np.ndarray  # (7, 3) x, y (image px), visibility probability
    spread: np.ndarray  # (7,) image px


def crop_window(box: np.ndarray, expand: float = 1.5, min_side: float = 24.0) -> tuple[float, float, float]:
    """Square window ``(x0, y0, side)`` centred on ``box`` (x1 y1 x2 y2): its longer side × expand."""
    x1, y1, x2, y2 = (float(v) for v in box)
    s = max(max(x2 - x1, y2 - y1) * expand, min_side)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    return cx - s / 2, cy - s / 2, s


def window_square(cfg: RefinerConfig, win: tuple[float, float, float]) -> np.ndarray:
    """The central square (xyxy, side ``win / expand``) of crop window ``win``: what the final box
    head's offsets are relative to."""
    x0, y0, s = win
    h = s / (2 * cfg.expand)
    return np.array([x0 + s / 2 - h, y0 + s / 2 - h, x0 + s / 2 + h, y0 + s / 2 + h])


def pyramid(gray: np.ndarray, levels: int = 4) -> list[np.ndarray]:
    """``gray`` and its ``cv2.pyrDown`` halvings (level L pixel j sits at level-0 coordinate j·2^L)."""
    import cv2

    out = [gray]
    for _ in range(levels - 1):
        if min(out[-1].shape[:2]) < 16:
            break
        out.append(cv2.pyrDown(out[-1]))
    return out


def crop_image(pyr: list[np.ndarray], win: tuple[float, float, float], size: int = CROP) -> np.ndarray:
    """The ``size``×``size`` uint8 crop of window ``win`` (bilinear, from the pyramid level that
    shrinks it least below 1.4×; outside the image is 0, like the fisheye's black surround)."""
    import cv2

    x0, y0, s = win
    a = size / s
    level = int(np.clip(math.floor(math.log2(max(1.0 / a, 1e-9)) + 0.5), 0, len(pyr) - 1)) if a < 1 else 0
    aL = a * (2**level)
    # image x = xL * 2^L; u = (x - x0) * a - 0.5
    M = np.array([[aL, 0.0, -x0 * a - 0.5], [0.0, aL, -y0 * a - 0.5]], dtype=np.float64)
    return cv2.warpAffine(
        pyr[level], M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


def to_crop(xy: np.ndarray, win: tuple[float, float, float], size: int = CROP) -> np.ndarray:
    x0, y0, s = win
    return (np.asarray(xy, dtype=float) - np.array([x0, y0])) * (size / s) - 0.5


def from_crop(uv: np.ndarray, win: tuple[float, float, float], size: int = CROP) -> np.ndarray:
    x0, y0, s = win
    return (np.asarray(uv, dtype=float) + 0.5) * (s / size) + np.array([x0, y0])


def build_refiner(cfg: RefinerConfig):
    """The refiner network (torch) for ``cfg``."""
    import torch
    from torch import nn

    # vision.model imports torch at its top
    from agilesight.vision.model import C2f, Conv

    w = cfg.width
    c1, c2, c3, c4 = w, 2 * w, 4 * w, 6 * w
    nk = N_KPT_CHANNELS
    if cfg.hm_stride not in (2, 4):
        raise ValueError(f"hm_stride {cfg.hm_stride}: 2 or 4")
    hm_size = cfg.crop // cfg.hm_stride

    class RefinerNet(nn.Module):
        """Crop (B, 1, S, S) in [0, 1] → (B, ``cfg.layout.width``) rows, columns as
        :class:`OutputLayout` names them: class probabilities (background first), [the predicted
        IoU of the crop's box with its object's,] box offsets, keypoint u v (crop pixels) and
        visibility probability per channel, heatmap spreads, [final box offsets]."""

        grid: torch.Tensor  # buffer

        def __init__(self) -> None:
            super().__init__()
            self.s1 = Conv(1, c1, 3, 2)
            self.s2 = nn.Sequential(Conv(c1, c2, 3, 2), C2f(c2, c2))
            self.s3 = nn.Sequential(Conv(c2, c3, 3, 2), C2f(c3, c3))
            self.s4 = nn.Sequential(Conv(c3, c4, 3, 2), C2f(c4, c4))
            self.up = nn.Upsample(scale_factor=2, mode="nearest")
            self.l3 = Conv(c4 + c3, c3, 3)
            self.l2 = Conv(c3 + c2, c2, 3)
            self.l1 = Conv(c2 + c1, c2, 3) if cfg.hm_stride == 2 else None
            self.hm = nn.Conv2d(c2, nk, 1)
            self.fc = nn.Sequential(nn.Linear(c4, 128), nn.SiLU())
            self.cls = nn.Linear(128, 1 + cfg.nc)
            self.box = nn.Linear(128, 4)
            self.vis = nn.Linear(128, nk)
            self.quality = nn.Linear(128, 1) if cfg.quality else None
            self.box_final = nn.Linear(128, 4) if cfg.final_box else None
            g = (torch.arange(hm_size, dtype=torch.float32) + 0.5) * cfg.hm_stride - 0.5
            self.register_buffer("grid", g, persistent=False)

        def heads(self, x: torch.Tensor):
            f1 = self.s1(x)
            f2 = self.s2(f1)
            f3 = self.s3(f2)
            f4 = self.s4(f3)
            p3 = self.l3(torch.cat([self.up(f4), f3], 1))
            p2 = self.l2(torch.cat([self.up(p3), f2], 1))
            p1 = self.l1(torch.cat([self.up(p2), f1], 1)) if self.l1 is not None else p2
            hm = self.hm(p1)  # (B, 7, h, w) logits
            g = self.fc(f4.mean((2, 3)))
            q = self.quality(g) if self.quality is not None else None
            fb = self.box_final(g) if self.box_final is not None else None
            return hm, self.cls(g), self.box(g), self.vis(g), q, fb

        def soft_argmax(self, hm: torch.Tensor):
            b, k, h, wd = hm.shape
            p = torch.softmax(hm.reshape(b, k, h * wd), -1).reshape(b, k, h, wd)
            u = (p.sum(2) * self.grid[:wd]).sum(-1)
            v = (p.sum(3) * self.grid[:h]).sum(-1)
            return torch.stack([u, v], -1), p

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            hm, cls, box, vis, q, fb = self.heads(x)
            uv, p = self.soft_argmax(hm)
            kp = torch.cat([uv, torch.sigmoid(vis)[..., None]], -1).flatten(1)
            head = [torch.softmax(cls, -1)] + ([torch.sigmoid(q)] if q is not None else [])
            # spread of each heatmap (crop px): sqrt of the variance of the soft-argmax distribution
            eu2 = (p.sum(2) * self.grid[: p.shape[3]] ** 2).sum(-1)
            ev2 = (p.sum(3) * self.grid[: p.shape[2]] ** 2).sum(-1)
            var = (eu2 - uv[..., 0] ** 2) + (ev2 - uv[..., 1] ** 2)
            tail = [fb] if fb is not None else []
            return torch.cat([*head, box, kp, torch.sqrt(var.clamp(min=1e-6)), *tail], 1)

    return RefinerNet()


class Refiner:
    """A loaded refiner (ONNX Runtime or torch) applied to a frame's candidate detections.

    ``run``: (N, 1, S, S) float32 crops in [0, 1] → (N, ``cfg.layout.width``) output rows;
    ``corners``: the corner model its zoom pass uses (None: it zooms large objects itself)."""

    def __init__(self, cfg: RefinerConfig, run, passes: int = PASSES, corners: Refiner | None = None) -> None:
        self.cfg = cfg
        self._run = run
        self.passes = passes
        self.corners = corners

    def predict(
        self, pyr: list[np.ndarray], boxes: np.ndarray, flip_min_height: float | None = None
    ) -> tuple[list[tuple[float, float, float]], np.ndarray]:
        """Raw outputs for candidate boxes (N, 4) → (windows, (N, width) rows).

        Boxes at least ``flip_min_height`` tall (None: none): the mean of the crop's and its mirror
        image's (:func:`mirrored_mean`)."""
        S = self.cfg.crop
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        wins = [crop_window(b, self.cfg.expand, self.cfg.min_side) for b in boxes]
        x = np.stack([crop_image(pyr, w, S) for w in wins])[:, None].astype(np.float32) / 255.0
        big = np.zeros(0, dtype=int)
        if flip_min_height is not None:
            big = np.flatnonzero(boxes[:, 3] - boxes[:, 1] >= flip_min_height)
        if not big.size:
            return wins, self._run(x)
        out = np.asarray(self._run(np.concatenate([x, x[big, ..., ::-1]])))
        raw = out[: len(x)].astype(np.float32)
        raw[big] = mirrored_mean(self.cfg, raw[big], out[len(x) :])
        return wins, raw

    def decode(self, win: tuple[float, float, float], row: np.ndarray) -> Decoded:
        """One output row of crop window ``win`` → :class:`Decoded` (keypoints and spreads in
        image pixels)."""
        L = self.cfg.layout
        probs = row[L.probs]
        cls = int(np.argmax(probs[1:]))
        score = float(probs[1 + cls])
        if L.quality is not None:
            score *= float(row[L.quality][0])
        kp = row[L.kpts].reshape(N_KPT_CHANNELS, 3).astype(float)
        kp[:, :2] = from_crop(kp[:, :2], win, self.cfg.crop)
        spread = row[L.spread].astype(float) * (win[2] / self.cfg.crop)
        box_f = row[L.final_box] if L.final_box is not None else None
        return Decoded(cls, score, float(probs[0]), row[L.box], kp, spread, box_f)

    def refine_boxes(
        self,
        pyr: list[np.ndarray],
        boxes: np.ndarray,
        min_score: float = 0.0,
        flip_min_height: float | None = None,
    ) -> list[Refined]:
        """Candidate boxes (N, 4) → one :class:`Refined` per box.

        ``passes`` passes, each cropping around the previous pass's box; a box whose score falls
        below ``min_score`` keeps its last result and is not cropped again. With a final box head
        (``cfg.final_box``) the refined box is that head's; the first head's frames the next crop.
        ``flip_min_height``: as :meth:`predict`."""
        cur = np.array(boxes, dtype=float).reshape(-1, 4)  # a copy: the caller's boxes stay
        out: list = [None] * len(cur)
        todo = np.arange(len(cur))
        for _ in range(self.passes):
            if not todo.size:
                break
            wins, raw = self.predict(pyr, cur[todo], flip_min_height)
            for i, w, r in zip(todo, wins, raw, strict=True):
                d = self.decode(w, r)
                cur[i] = _ordered(cur[i] + d.box_offsets.astype(float) * w[2])
                if d.final_box_offsets is None:
                    nb = cur[i]
                else:
                    nb = _ordered(window_square(self.cfg, w) + d.final_box_offsets * w[2])
                out[i] = Refined(d.class_id, d.score, d.background, nb, d.keypoints, d.spread)
            todo = np.array([i for i in todo if out[i].score >= min_score], dtype=int)
        return out

    def apply(self, image: np.ndarray, candidates: list, point: OperatingPoint, max_det: int = 100) -> list:
        """Refined :class:`KeypointObject` list, best first: score ≥ ``point.conf``, class-aware NMS
        at ``point.refined_iou``; candidates scoring below ``point.second_pass_min`` after a pass are
        not cropped again (at every ``conf``: validation lowers it, and must measure what
        ``detect()`` does); boxes ≥ ``point.flip_min_height`` are refined in mirrored crops too."""
        if not candidates:
            return []
        gray = grey_of(image)
        pyr = pyramid(gray)
        res = self.refine_boxes(
            pyr, np.array([c.box_xyxy for c in candidates]), point.second_pass_min, point.flip_min_height
        )
        objs = []
        for c, r in zip(candidates, res, strict=True):
            if r.score < point.conf:
                continue
            k0 = KPT_OFFSET[r.class_id]
            k = self.cfg.class_kpts[r.class_id]
            kpc = r.keypoints[k0 : k0 + k].copy()
            kconf = kpc[:, 2].copy()
            kpc[:, 2] = np.where(kconf >= 0.5, 2.0, 1.0)
            meta = {**c.meta, "stage1_score": c.score, "stage1_class": c.class_id}
            objs.append(
                KeypointObject(
                    r.class_id,
                    _box_holding(r.box_xyxy, kpc),
                    kpc,
                    score=r.score,
                    name=c.name,
                    meta=meta,
                    kpt_conf=kconf,
                    kpt_spread=r.spread[k0 : k0 + k],
                )
            )
        if not objs:
            return []
        boxes = np.array([o.box_xyxy for o in objs]) + np.array([o.class_id for o in objs])[:, None] * 10000.0
        keep = nms(boxes, np.array([o.score for o in objs]), point.refined_iou)[:max_det]
        objs = self.zoom(pyr, [objs[i] for i in keep])
        # once more: the zoom crops moved the keypoints
        return [replace(o, box_xyxy=_box_holding(o.box_xyxy, o.keypoints)) for o in objs]

    def zoom(self, pyr: list[np.ndarray], objs: list) -> list:
        """Re-locate keypoints in crops centred on each (gate corners, cylinder ends).

        With a corner model (``self.corners``): every object ≥ CORNER_MIN_HEIGHT px, in crops of
        ``CORNER_ZOOM_SIDE`` × its input size, ``CORNER_ITERS`` times. Without: objects ≥
        ZOOM_MIN_HEIGHT px that their object crop shrinks, by this refiner, in crops of
        ``ZOOM_SIDE`` × crop image pixels."""
        if self.corners is None:
            S = self.cfg.crop

            def large(o) -> bool:
                return (
                    _height(o) >= ZOOM_MIN_HEIGHT
                    and crop_window(o.box_xyxy, self.cfg.expand, self.cfg.min_side)[2] > S
                )

            sides = {n: ZOOM_SIDE * S for n, o in enumerate(objs) if large(o)}
            return _zoom(self.cfg, self._run, pyr, objs, sides)
        c = self.corners
        side = CORNER_ZOOM_SIDE * c.cfg.crop
        for _ in range(CORNER_ITERS):
            sides = {n: side for n, o in enumerate(objs) if _height(o) >= CORNER_MIN_HEIGHT}
            objs = _zoom(c.cfg, c._run, pyr, objs, sides)
        return objs


def mirrored_mean(cfg: RefinerConfig, raw: np.ndarray, raw_mirrored: np.ndarray) -> np.ndarray:
    """Output rows of crops and of the same crops mirrored left-right → the rows of their mean.

    The mirrored rows are mapped back first (box offsets, of both heads, x0 ↔ −x1, keypoint
    ``u → S − 1 − u``, gate channels TL↔TR, BR↔BL); then probabilities, box offsets, visibilities
    and spreads are averaged and each keypoint is the inverse-variance mean (by its heatmap's
    spread) of the two."""
    a = np.asarray(raw, dtype=np.float64)
    b = np.array(raw_mirrored, dtype=np.float64)
    hb = split_rows(cfg, b)
    for box in (hb.box, hb.final_box):
        if box is not None:
            d = box.copy()
            box[:, 0], box[:, 2] = -d[:, 2], -d[:, 0]
    kb = hb.kpts[:, CHANNEL_FLIP]
    kb[:, :, 0] = cfg.crop - 1 - kb[:, :, 0]
    sb = hb.spread[:, CHANNEL_FLIP]
    ha = split_rows(cfg, a)
    ka, sa = ha.kpts, ha.spread
    out = 0.5 * (a + b)
    ho = split_rows(cfg, out)
    wa, wb = 1.0 / np.maximum(sa, 1e-6) ** 2, 1.0 / np.maximum(sb, 1e-6) ** 2
    kp = 0.5 * (ka + kb)
    kp[..., :2] = (ka[..., :2] * wa[..., None] + kb[..., :2] * wb[..., None]) / (wa + wb)[..., None]
    ho.kpts[:] = kp
    ho.spread[:] = 0.5 * (sa + sb)
    return out.astype(np.float32)


def _ordered(b: np.ndarray) -> np.ndarray:
    """xyxy with x0 ≤ x1, y0 ≤ y1."""
    b = np.asarray(b, dtype=float)
    return np.concatenate((np.minimum(b[:2], b[2:]), np.maximum(b[:2], b[2:])))


def _box_holding(box: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """``box`` (xyxy) grown to hold the visible (v = 2) keypoints ``kp``: a box regressed to one bar
    of a gate whose corners are right would otherwise be a false positive and a miss."""
    k = kp[kp[:, 2] == 2, :2]
    if not len(k):
        return box
    return np.concatenate((np.minimum(box[:2], k.min(0)), np.maximum(box[2:], k.max(0))))


def _height(o) -> float:
    return float(o.box_xyxy[3] - o.box_xyxy[1])


def _zoom(cfg: RefinerConfig, run, pyr: list[np.ndarray], objs: list, sides: dict[int, float]) -> list:
    """One zoom pass of model ``run``: object ``n`` in ``sides`` gets its placeable keypoints
    re-located in windows of ``sides[n]`` image pixels centred on each."""
    S = cfg.crop
    jobs = []
    for n, side in sides.items():
        o = objs[n]
        for k in zoom_keypoints(o.class_id):
            x, y = o.keypoints[k, :2]
            jobs.append((n, k, (x - side / 2, y - side / 2, side)))
    if not jobs:
        return objs
    crops = np.stack([crop_image(pyr, w, S) for _, _, w in jobs])[:, None].astype(np.float32) / 255.0
    rows = split_rows(cfg, run(crops))
    kps = {n: objs[n].keypoints.copy() for n, _, _ in jobs}
    spreads = {n: _spread_or_inf(objs[n]) for n in kps}
    for j, (n, k, w) in enumerate(jobs):
        ch = KPT_OFFSET[objs[n].class_id] + k
        xy = from_crop(rows.kpts[j, ch, :2], w, S)
        sz = max(float(rows.spread[j, ch]) * w[2] / S, 1e-3)  # image px
        sc = spreads[n][k]
        # inverse-variance fusion with the previous estimate (by the spreads of their heatmaps): a
        # zoom crop that sees no clear corner does not drag a good estimate away
        wz, wc = 1.0 / sz**2, (1.0 / sc**2 if np.isfinite(sc) else 0.0)
        kps[n][k, :2] = (xy * wz + kps[n][k, :2] * wc) / (wz + wc)
        spreads[n][k] = (wz + wc) ** -0.5
    return [
        KeypointObject(
            o.class_id,
            o.box_xyxy,
            kps[n],
            o.score,
            o.name,
            {**o.meta, "zoomed": True},
            o.kpt_conf,
            spreads[n],
        )
        if n in kps
        else o
        for n, o in enumerate(objs)
    ]


def _spread_or_inf(o) -> np.ndarray:
    """A detection's keypoint spreads (image px), a copy; infinite (no weight) where it has none."""
    if o.kpt_spread is None:
        return np.full(len(o.keypoints), np.inf)
    return np.array(o.kpt_spread, dtype=float)


def export_refiner_onnx_bytes(model, cfg: RefinerConfig, opset: int = 17) -> bytes:
    """ONNX bytes of a refiner (input ``crops`` (N, 1, S, S), dynamic N; config in the metadata)."""
    import torch

    x = torch.zeros(2, 1, cfg.crop, cfg.crop)
    return onnx_bytes(model, x, "crops", "agilesight_refiner", cfg.to_dict(), dynamic_batch=True, opset=opset)


def load_refiner_checkpoint(path):
    """(torch model in eval mode, RefinerConfig) from a refiner checkpoint; VisionError otherwise."""
    ck = load_checkpoint(path)
    if ck.get("kind") != "refiner":
        raise VisionError(
            f"{path}: not a refiner checkpoint (field kind is {ck.get('kind')!r}, needs 'refiner')"
        )
    model, cfg = built_from(path, ck, RefinerConfig.from_dict, build_refiner, "the refiner config")
    return model.eval(), cfg


def load_refiner(path, threads: int = 2, backend: str | None = None, corners=None) -> Refiner:
    """A :class:`Refiner` from an ONNX export or a checkpoint (.pt); ``corners``: the file of a
    keypoint-crop model (role "corners") to use for its zoom pass."""
    ref = load_refiner_file(path, threads, backend)
    if ref.cfg.role != "object":
        raise VisionError(f"{path}: a {ref.cfg.role!r} model, not an object refiner")
    if corners is not None:
        c = load_refiner_file(corners, threads, backend)
        if c.cfg.role != "corners":
            raise VisionError(f"{corners}: an {c.cfg.role!r} refiner, not a corner model")
        ref.corners = c
    return ref


def load_refiner_file(path, threads: int, backend: str | None) -> Refiner:
    p = Path(path)
    if not p.is_file():
        raise VisionError(f"{p}: refiner file not found")
    if p.suffix.lower() == ".onnx":
        cfg, run = load_onnx(
            p, threads, "agilesight_refiner", RefinerConfig.from_dict, "not a refiner export"
        )
        return Refiner(cfg, run)
    model, cfg = load_refiner_checkpoint(p)
    if backend == "onnx":
        run, _ = onnx_session(export_refiner_onnx_bytes(model, cfg), threads, str(p))
        return Refiner(cfg, run)
    return Refiner(cfg, torch_runner(model))
