"""Training of the refiner (:mod:`agilesight.vision.refiner`) on a keypoint dataset.

Object refiner (``role`` "object"): samples are crops around (a) the one-stage detector's own
candidates on the training images (what the refiner will see at run time, false positives
included), (b) the labelled boxes, jittered in centre, scale and aspect, (c) random boxes
(background), and (d) zoom crops around keypoints of objects ≥ ZOOM_MIN_HEIGHT px (keypoint losses
only). Each box sample's target is the labelled object with the highest IoU with the sample's box
(any class) when that IoU is ≥ ``pos_iou``, else background. Corner model (``role`` "corners"):
zoom crops only, around every visible gate corner and cylinder end. Augmentation: horizontal flip
(gate corners TL↔TR, BR↔BL), gain, offset, noise, blur.

Loss: class cross-entropy; BCE of the predicted IoU (the sample box's with its object's);
smooth-L1 box offsets (crop-side units); L1 keypoint distance in crop pixels from the soft-argmax
plus a cross-entropy of the heatmap to a Gaussian at the label (σ one heatmap cell; DSNT's
regulariser); visibility BCE.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.errors import VisionError
from agilesight.progress import progress
from agilesight.vision.checkpoint import load_checkpoint, save_checkpoint
from agilesight.vision.data import load_split, read_image
from agilesight.vision.detect import Detector
from agilesight.vision.nms import box_iou_matrix
from agilesight.vision.refiner import (
    CHANNEL_FLIP,
    CORNER_MIN_HEIGHT,
    CORNER_ZOOM_SIDE,
    KPT_OFFSET,
    N_KPT_CHANNELS,
    ZOOM_MIN_HEIGHT,
    RefinerConfig,
    build_refiner,
    crop_image,
    crop_window,
    pyramid,
    to_crop,
    window_square,
    zoom_keypoints,
)
from agilesight.vision.train import ignored_classes

__all__ = ["RefinerTrainArgs", "train_refiner", "box_iou_matrix"]


@dataclass
class RefinerTrainArgs:
    data: str
    out: str
    detector: str | None = None  # one-stage model giving the candidates (None: the shipped one)
    epochs: int = 20
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 0
    threads: int = 2
    pos_iou: float = 0.15
    jitters: int = 2
    zooms: int = 2
    #: zoom-crop sides in units of the crop (0.5–1: native to 2× up; larger: the cascade's steps)
    zoom_range: tuple[float, float] = (0.5, 4.0)
    #: corner models: σ range (px) of the crop centre's offset from its keypoint
    corner_offset: tuple[float, float] = (0.5, 4.0)
    crop: int = 64
    hm_stride: int = 4
    role: str = "object"  # or "corners": a keypoint-crop model (see refiner.Refiner.zoom)
    #: a second box head giving the refined box, relative to the window's square (RefinerConfig.final_box)
    final_box: bool = False
    #: train only the final box head (from ``init``; the rest frozen, batch norm in eval mode)
    head_only: bool = False
    max_candidates: int = 12
    max_images: int = 0
    init: str | None = None
    resume: bool = False
    #: take the refiner's config (crop, widths, role, heads) from ``init`` instead of the options
    init_config: bool = False
    #: time budget in wall seconds, set-up included (0: none): the learning rate's cosine runs over
    #: it instead of over the epochs, and training stops (after the checkpoint) when it is spent
    max_seconds: float = 0.0
    #: image folder → class ids its labels leave out: a crop there that matches no label may be one
    #: of those classes, so its class loss is "background or one of them" (not "background")
    unlabelled_classes: dict[str, list[int]] | None = None


def _jitter(box: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    x1, y1, x2, y2 = box
    w, h = max(x2 - x1, 2.0), max(y2 - y1, 2.0)
    size = max(w, h)
    out = []
    for _ in range(n):
        cx = (x1 + x2) / 2 + rng.normal(0, 0.12) * size
        cy = (y1 + y2) / 2 + rng.normal(0, 0.12) * size
        sw = w * math.exp(rng.normal(0, 0.25))
        sh = h * math.exp(rng.normal(0, 0.25))
        out.append([cx - sw / 2, cy - sh / 2, cx + sw / 2, cy + sh / 2])
    return np.array(out).reshape(-1, 4)


def _random_boxes(rng: np.random.Generator, hw: tuple[int, int], n: int) -> np.ndarray:
    h, w = hw
    out = []
    for _ in range(n):
        if rng.random() < 0.5:  # pole-like
            bh = rng.uniform(10, 120)
            bw = bh * rng.uniform(0.05, 0.25)
        else:
            bh = rng.uniform(15, 250)
            bw = bh * rng.uniform(0.2, 1.5)
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        out.append([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
    return np.array(out).reshape(-1, 4)


class _Samples:
    """Images in memory (pyramids), their labels and candidate boxes."""

    def __init__(
        self, images, candidates: list[np.ndarray], ignore: list[tuple[int, ...]] | None = None
    ) -> None:
        self.ignore = ignore or [()] * len(images)  # per image: classes its labels leave out
        self.pyr = [pyramid(read_image(im.image_path, 1)) for im in images]
        self.objs = [list(im.objects) for im in images]
        self.cands = candidates
        self.gt_boxes = [np.array([o.box_xyxy for o in ob]).reshape(-1, 4) for ob in self.objs]

    def epoch(self, rng: np.random.Generator, a: RefinerTrainArgs, cfg: RefinerConfig) -> list[tuple]:
        """Shuffled ``(image, box, window, zoom object)`` samples: object crops (zoom object -1)
        and zoom crops around one keypoint of a large object (box None)."""
        items: list[tuple] = []
        if cfg.role == "corners":
            return self._corner_epoch(rng, a, cfg)
        for i in range(len(self.pyr)):
            boxes = [self.cands[i][: a.max_candidates]]
            for b in self.gt_boxes[i]:
                boxes.append(_jitter(b, rng, a.jitters))
            boxes.append(_random_boxes(rng, self.pyr[i][0].shape[:2], 1))
            for b in np.concatenate(boxes):
                if b[2] - b[0] >= 1 and b[3] - b[1] >= 1:
                    items.append((i, b, crop_window(b, cfg.expand, cfg.min_side), -1))
            for j, o in enumerate(self.objs[i]):
                if o.box_xyxy[3] - o.box_xyxy[1] < ZOOM_MIN_HEIGHT:
                    continue
                ks = [k for k in zoom_keypoints(o.class_id) if o.keypoints[k, 2] == 2]
                obj_side = crop_window(o.box_xyxy, cfg.expand, cfg.min_side)[2]
                for k in rng.permutation(ks)[: a.zooms]:
                    lo, hi = a.zoom_range
                    hi = max(lo, min(hi, 0.75 * obj_side / cfg.crop))  # zooming in, not out
                    side = cfg.crop * math.exp(rng.uniform(math.log(lo), math.log(hi)))
                    c = o.keypoints[k, :2] + rng.normal(0, 0.12 * side, 2)
                    items.append((i, None, (c[0] - side / 2, c[1] - side / 2, side), j))
        rng.shuffle(items)
        return items

    def _corner_epoch(self, rng: np.random.Generator, a: RefinerTrainArgs, cfg: RefinerConfig) -> list[tuple]:
        """Keypoint crops only: ``a.zooms`` per placeable visible keypoint of every object, the
        window ``zoom_side`` × crop px (± 25 %), centred N(0, σ) px off the keypoint, σ uniform in
        ``a.corner_offset`` (clipped to 0.35 of the window)."""
        items: list[tuple] = []
        for i in range(len(self.pyr)):
            for j, o in enumerate(self.objs[i]):
                if o.box_xyxy[3] - o.box_xyxy[1] < CORNER_MIN_HEIGHT:
                    continue
                for k in zoom_keypoints(o.class_id):
                    if o.keypoints[k, 2] != 2:
                        continue
                    for _ in range(a.zooms):
                        side = cfg.crop * CORNER_ZOOM_SIDE * rng.uniform(0.75, 1.25)
                        off = rng.normal(0, rng.uniform(*a.corner_offset), 2).clip(-0.35 * side, 0.35 * side)
                        c = o.keypoints[k, :2] + off
                        items.append((i, None, (c[0] - side / 2, c[1] - side / 2, side), j))
        rng.shuffle(items)
        return items

    def target(self, i: int, box: np.ndarray, pos_iou: float):
        """(class 0 = background else 1 + class id, object or None)."""
        g = self.gt_boxes[i]
        if not len(g):
            return 0, None
        iou = box_iou_matrix(box, g)[0]
        j = int(np.argmax(iou))
        if iou[j] < pos_iou:
            return 0, None
        o = self.objs[i][j]
        return 1 + o.class_id, o


def _make_batch(samples: _Samples, items, a: RefinerTrainArgs, cfg: RefinerConfig, rng: np.random.Generator):
    S = cfg.crop
    B = len(items)
    x = np.zeros((B, 1, S, S), np.float32)
    cls_t = np.zeros(B, np.int64)
    box_t = np.zeros((B, 4), np.float32)
    box_f = np.zeros((B, 4), np.float32)  # the final box head's target: relative to the window's square
    q_t = np.zeros(B, np.float32)
    kp_t = np.zeros((B, N_KPT_CHANNELS, 2), np.float32)
    kp_w = np.zeros((B, N_KPT_CHANNELS), np.float32)
    vis_t = np.zeros((B, N_KPT_CHANNELS), np.float32)
    vis_w = np.zeros((B, N_KPT_CHANNELS), np.float32)
    cls_w = np.ones(B, np.float32)
    # rows of classes a background sample may really be (0 = background; none set: plain background)
    alt = np.zeros((B, 1 + cfg.nc), np.float32)
    for n, (i, box, win, zoom) in enumerate(items):
        img: np.ndarray = crop_image(samples.pyr[i], win, S).astype(np.float32)
        if zoom >= 0:  # keypoint heatmaps only
            c, o = 0, samples.objs[i][zoom]
            cls_w[n] = 0.0
        else:
            c, o = samples.target(i, box, a.pos_iou)
            if c == 0 and samples.ignore[i]:
                alt[n, 0] = 1.0
                alt[n, [1 + k for k in samples.ignore[i] if 0 <= k < cfg.nc]] = 1.0
        cls_t[n] = c
        if o is not None:
            if zoom < 0:
                box_t[n] = (o.box_xyxy - box) / win[2]
                box_f[n] = (o.box_xyxy - window_square(cfg, win)) / win[2]
                q_t[n] = box_iou_matrix(box, o.box_xyxy)[0, 0]
            k0 = KPT_OFFSET[o.class_id]
            k = len(o.keypoints)
            uv = to_crop(o.keypoints[:, :2], win, S)
            v = o.keypoints[:, 2]
            inside = np.all((uv > -0.5) & (uv < S - 0.5), axis=1)
            kp_t[n, k0 : k0 + k] = uv
            kp_w[n, k0 : k0 + k] = np.where(v == 2, 1.0, np.where(v == 1, 0.3, 0.0)) * inside
            if zoom >= 0:
                keep = np.zeros(k, bool)
                keep[list(zoom_keypoints(o.class_id))] = True
                kp_w[n, k0 : k0 + k] *= keep
            else:
                vis_t[n, k0 : k0 + k] = v == 2
                vis_w[n, k0 : k0 + k] = 1.0
        if rng.random() < 0.5:  # horizontal flip
            img = img[:, ::-1]
            kp_t[n, :, 0] = S - 1 - kp_t[n, :, 0]
            kp_t[n] = kp_t[n, CHANNEL_FLIP]
            kp_w[n] = kp_w[n, CHANNEL_FLIP]
            vis_t[n] = vis_t[n, CHANNEL_FLIP]
            vis_w[n] = vis_w[n, CHANNEL_FLIP]
            box_t[n] = [-box_t[n, 2], box_t[n, 1], -box_t[n, 0], box_t[n, 3]]
            box_f[n] = [-box_f[n, 2], box_f[n, 1], -box_f[n, 0], box_f[n, 3]]
        img = img * rng.uniform(0.6, 1.5) + rng.uniform(-20, 20)
        if rng.random() < 0.5:
            img = img + rng.normal(0, rng.uniform(1, 6), img.shape)
        if rng.random() < 0.2:
            import cv2

            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.2))
        x[n, 0] = np.clip(img, 0, 255) / 255.0
    return x, cls_t, cls_w, q_t, box_t, kp_t, kp_w, vis_t, vis_w, box_f, alt


def _loss(model, batch, cfg: RefinerConfig):
    import torch
    import torch.nn.functional as F

    x, cls_t, cls_w, q_t, box_t, kp_t, kp_w, vis_t, vis_w, box_f, alt = (
        torch.from_numpy(np.ascontiguousarray(b)) for b in batch
    )
    hm, cls, box, vis, q, fb = model.heads(x)
    uv, _ = model.soft_argmax(hm)
    l_cls_n = F.cross_entropy(cls, cls_t, reduction="none")
    partial = alt.sum(1) > 0
    if partial.any():  # -log P(background or a class the labels leave out)
        lp = cls.log_softmax(1)
        l_cls_n = torch.where(partial, -torch.logsumexp(lp.masked_fill(alt == 0, -1e9), 1), l_cls_n)
    l_cls = (l_cls_n * cls_w).sum() / cls_w.sum().clamp(min=1)
    pos = (cls_t > 0).float()
    npos = pos.sum().clamp(min=1)
    l_box = (F.smooth_l1_loss(box, box_t, beta=0.02, reduction="none").sum(1) * pos).sum() / npos
    d = (uv - kp_t).abs().sum(-1)
    nk = kp_w.sum().clamp(min=1)
    l_kp = (d * kp_w).sum() / nk
    # heatmap CE to a Gaussian of one cell at the label
    h, w = hm.shape[2:]
    st = cfg.hm_stride
    g = (torch.arange(w, dtype=torch.float32) + 0.5) * st - 0.5
    gu = torch.exp(-0.5 * ((g[None, None, :] - kp_t[..., 0:1]) / st) ** 2)
    gv = torch.exp(-0.5 * ((g[None, None, :] - kp_t[..., 1:2]) / st) ** 2)
    tgt = gv[..., :, None] * gu[..., None, :]
    tgt = tgt / tgt.sum((-1, -2), keepdim=True).clamp(min=1e-12)
    logp = torch.log_softmax(hm.flatten(2), -1).reshape_as(hm)
    ce = -(tgt * logp).sum((-1, -2))
    l_hm = (ce * (kp_w > 0)).sum() / nk
    l_vis = (
        F.binary_cross_entropy_with_logits(vis, vis_t, reduction="none") * vis_w
    ).sum() / vis_w.sum().clamp(min=1)
    total = l_cls + 5.0 * l_box + 0.25 * l_kp + 0.2 * l_hm + 0.5 * l_vis
    l_q = torch.zeros(())
    if q is not None:  # predicted IoU of the crop's box with its object's box (0 for background)
        q_w = cls_w * (~partial).float()  # a crop that may be an unlabelled object: its IoU is unknown
        l_q = (
            F.binary_cross_entropy_with_logits(q[:, 0], q_t, reduction="none") * q_w
        ).sum() / q_w.sum().clamp(min=1)
        total = total + l_q
    l_fb = torch.zeros(())
    if fb is not None:
        l_fb = (F.smooth_l1_loss(fb, box_f, beta=0.02, reduction="none").sum(1) * pos).sum() / npos
        total = total + 5.0 * l_fb
    parts = {
        "cls": l_cls.item(),
        "box": l_box.item(),
        **({"final_box": l_fb.item()} if fb is not None else {}),
        "kpt_px": ((d * kp_w).sum() / nk / 2).item(),
        "hm": l_hm.item(),
        "vis": l_vis.item(),
        "quality": l_q.item(),
    }
    return total, parts


def candidates_for(
    detector, images, max_candidates: int, progress_desc: str | None = None
) -> list[np.ndarray]:
    """The detector's candidate boxes (conf ≥ 0.01, NMS'd, best first) on each image."""

    old = detector.operating_point
    detector.set_operating_point(conf=0.01)
    out = []
    try:
        for im in progress(
            images, progress_desc or "candidates", total=len(images), disable=None if progress_desc else True
        ):
            objs = detector.detect(read_image(im.image_path, detector.config.in_channels))
            out.append(np.array([o.box_xyxy for o in objs[:max_candidates]]).reshape(-1, 4))
    finally:
        detector.operating_point = old
    return out


def _cached_candidates(cache: Path, ims, detector: str, max_candidates: int) -> list[np.ndarray] | None:
    """The candidates in ``cache`` when it was made for these images by this detector (a run
    folder copied to another dataset, or a changed ``--max-train-images``, computes them anew)."""
    if not cache.is_file():
        return None
    try:
        z = np.load(cache)
        paths = [str(im.image_path) for im in ims]
        if "paths" not in z or list(z["paths"]) != paths or str(z["detector"]) != detector:
            return None
        return [z[f"c{i}"][:max_candidates] for i in range(len(ims))]
    except (OSError, ValueError, KeyError):
        return None


def train_refiner(a: RefinerTrainArgs) -> dict:
    """Train; writes ``last.pt`` each epoch, ``refiner.pt`` at the end, ``results.csv``."""
    import torch

    t_fn = time.time()  # the time budget counts the set-up (images, candidates) too
    _check_args(a)
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    out = Path(a.out)
    _, ims = load_split(a.data, "train")
    if a.max_images:
        ims = ims[: a.max_images]
    det = Detector.load(a.detector, threads=a.threads, refiner=None)  # candidates: one stage only
    model, cfg, resumed = _start_model(a, det, out)
    # the options and --init are checked: now write into OUT
    out.mkdir(parents=True, exist_ok=True)
    samples = _Samples(ims, _train_candidates(a, det, ims, out), ignored_classes(ims, a.unlabelled_classes))
    opt = _optimizer(model, a)
    run = _Run(a, cfg, model, opt, samples)
    per_epoch = math.ceil(len(run.epoch_items(np.random.default_rng(0))) / a.batch)
    history: list[dict] = []
    start = 0
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        opt.load_state_dict(resumed["optimizer"])
        start = int(resumed["epoch"])
        history = _read_history(out / "results.csv")[:start]
        if start >= a.epochs:
            raise VisionError(f"{out / 'last.pt'}: the run is complete ({start} of {a.epochs} epochs)")
    step = start * per_epoch
    spent = float(resumed.get("elapsed_s", 0.0)) if resumed is not None else 0.0
    spent += time.time() - t_fn
    lr_at = _lr_schedule(a, a.epochs * per_epoch, per_epoch)
    ck = {"kind": "refiner", "config": cfg.to_dict(), "model": model.state_dict(), "epoch": start}
    for ep in range(start, a.epochs):
        if a.max_seconds > 0 and spent >= a.max_seconds:
            break
        row, step, spent = _epoch(run, ep, step, spent, lr_at)
        history.append(row)
        print(
            " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
            flush=True,
        )
        ck = {"kind": "refiner", "config": cfg.to_dict(), "model": model.state_dict(), "epoch": ep + 1}
        save_checkpoint(out / "last.pt", {**ck, "optimizer": opt.state_dict(), "elapsed_s": spent})
        _write_history(out / "results.csv", history)
    save_checkpoint(out / "refiner.pt", ck)
    return history[-1] if history else {"epoch": start}


def _check_args(a: RefinerTrainArgs) -> None:
    """VisionError for the option combinations :func:`train_refiner` does not take."""
    if a.final_box and a.role != "object":
        raise VisionError("--final-box: object refiners only (a corner model has no box)")
    if a.head_only and not a.final_box:
        raise VisionError("--head-only trains the final box head: needs --final-box")
    if a.head_only and not (a.init or a.resume):
        raise VisionError("--head-only needs --init: the refiner whose other weights it keeps")


def _start_model(a: RefinerTrainArgs, det, out: Path):
    """(model, config, the ``last.pt`` checkpoint when resuming else None): the config from the
    options and ``det``'s classes (or from ``--init`` with ``init_config``, or from the run resumed),
    the weights from ``--init`` when given."""
    cfg = RefinerConfig(
        crop=a.crop,
        width=a.width,
        nc=det.config.nc,
        class_kpts=tuple(det.config.class_kpts),
        hm_stride=a.hm_stride,
        quality=a.role == "object",
        role=a.role,
        final_box=a.final_box,
    )
    if a.init and a.init_config and not a.resume:
        try:
            cfg = RefinerConfig.from_dict(load_checkpoint(a.init)["config"])
        except (KeyError, TypeError, ValueError) as e:
            raise VisionError(f"{a.init}: field config is invalid ({e})") from None
        if cfg.role != a.role:
            raise VisionError(f"{a.init}: a {cfg.role!r} model, not a {a.role!r} one")
    resumed = None
    if a.resume:
        resumed = load_checkpoint(out / "last.pt")
        cfg = RefinerConfig.from_dict(resumed["config"])  # the run's own widths, not the options'
    model = build_refiner(cfg)
    if a.init:
        sd = load_checkpoint(a.init)["model"]
        if cfg.final_box and "box_final.weight" not in sd:  # the final box head starts as the first
            sd = {**sd, "box_final.weight": sd["box.weight"], "box_final.bias": sd["box.bias"]}
        try:
            model.load_state_dict(sd)
        except RuntimeError as e:
            raise VisionError(
                f"{a.init}: weights do not fit the options' refiner ({str(e).splitlines()[0][:120]})"
            ) from None
    return model, cfg, resumed


def _train_candidates(a: RefinerTrainArgs, det, ims, out: Path) -> list[np.ndarray]:
    """The candidate boxes of each training image: none for a corner model; else ``det``'s, from
    ``out/candidates.npz`` when it holds them for these images and this detector (else computed
    and written there)."""
    if a.role == "corners":  # keypoint crops only: no candidates
        return [np.zeros((0, 4)) for _ in ims]
    cache = out / "candidates.npz"
    cands = _cached_candidates(cache, ims, str(a.detector or "shipped"), a.max_candidates)
    if cands is None:
        cands = candidates_for(det, ims, a.max_candidates, "candidates")
        key = {
            "paths": np.array([str(im.image_path) for im in ims]),
            "detector": np.array(str(a.detector or "shipped")),
        }
        # numpy's stubs match ** of a dict against savez's allow_pickle too
        np.savez(cache, **key, **{f"c{i}": c for i, c in enumerate(cands)})  # type: ignore[arg-type]
    return cands


def _optimizer(model, a: RefinerTrainArgs):
    """AdamW over the weights trained: all, or with ``head_only`` the final box head's (the rest
    frozen)."""
    import torch

    params = model.parameters()
    if a.head_only:
        for q in model.parameters():
            q.requires_grad_(False)
        params = list(model.box_final.parameters())
        for q in params:
            q.requires_grad_(True)
    return torch.optim.AdamW(params, lr=a.lr, weight_decay=a.weight_decay)


def _lr_schedule(a: RefinerTrainArgs, steps: int, per_epoch: int):
    """``lr_at(step, seconds spent)``: a linear warm-up (5 % of the steps; with a time budget, one
    epoch's steps, at most 20), then a cosine to 1 % over the steps or over the time budget."""

    def lr_at(i: int, spent: float = 0.0) -> float:  # 5 % linear warm-up, cosine to 1 %
        w = max(1, int(0.05 * steps)) if a.max_seconds <= 0 else max(1, min(20, per_epoch))
        if i < w:
            return a.lr * (i + 1) / w
        t = spent / a.max_seconds if a.max_seconds > 0 else (i - w) / max(1, steps - w)
        return a.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))

    return lr_at


@dataclass(frozen=True)
class _Run:
    """What every epoch of one :func:`train_refiner` run works on."""

    a: RefinerTrainArgs
    cfg: RefinerConfig
    model: Any
    opt: Any
    samples: _Samples

    def epoch_items(self, rng: np.random.Generator) -> list[tuple]:
        """One epoch's samples (the final box head learns from object crops only)."""
        items = self.samples.epoch(rng, self.a, self.cfg)
        return [it for it in items if it[3] < 0] if self.a.head_only else items


def _epoch(run: _Run, ep: int, step: int, spent: float, lr_at) -> tuple[dict, int, float]:
    """Train epoch ``ep`` (stopping early when the time budget is spent): (its results row, the
    step count and the seconds spent after it)."""

    a, model, opt = run.a, run.model, run.opt
    model.train(not a.head_only)  # head only: the frozen network's batch norm as at inference
    rng = np.random.default_rng([a.seed, ep])
    items = run.epoch_items(rng)
    sums: dict[str, float] = {}
    nb = 0
    t0 = time.time()
    bar = progress(
        range(0, len(items), a.batch),
        f"refiner {ep + 1}/{a.epochs}",
        total=math.ceil(len(items) / a.batch),
    )
    for s in bar:
        now = spent + time.time() - t0
        if a.max_seconds > 0 and nb > 0 and now >= a.max_seconds:
            break
        batch = _make_batch(run.samples, items[s : s + a.batch], a, run.cfg, rng)
        loss, parts = _loss(model, batch, run.cfg)
        for gr in opt.param_groups:
            gr["lr"] = lr_at(step, now)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
        nb += 1
    spent += time.time() - t0
    row = {
        "epoch": ep + 1,
        **{k: v / nb for k, v in sums.items()},
        "crops_per_s": min(len(items), nb * a.batch) / (time.time() - t0),
    }
    return row, step, spent


def _write_history(path: Path, history: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(history[0]))
        wr.writeheader()
        wr.writerows(history)


def _read_history(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) if k != "epoch" else int(v) for k, v in r.items()} for r in csv.DictReader(f)]
