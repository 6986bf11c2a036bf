"""Validation metrics of a detector on a labelled split.

Figures (all computed here, COCO machinery of :mod:`agilesight.vision.metrics`):

- ``box_map50_95`` / ``box_map50``: COCO box AP (maxDets 100).
- ``kpt_map50_95`` (+ ``kpt_map50``): OKS AP with Ultralytics' default sigmas (1/K) and its area
  convention (GT box area × 0.53); ``kpt_map50_95_strict`` with :data:`STRICT_SIGMAS`.
- ``corner_match`` per class: recall, precision and corner error by the corner-match rule
  (:func:`agilesight.vision.metrics.corner_match`: found when a detection's keypoints lie on
  average within 10 % of the labelled object's diagonal), on detections above ``conf``.
- On detections above ``conf`` matched one-to-one to GTs of the same class (IoU ≥ 0.5, greedy by
  score): per-class precision/recall; pixel error of GT keypoints with v = 2
  (``kpt_px_error_mean``/``median``, and ``..._24px`` for objects at least 24 px tall);
  PCK at 1, 2, 5 px; ``recall_at_p97`` (best recall with precision ≥ 0.97 over thresholds);
  per class ``by_height``: that pixel error, and the recall at ``conf`` (``n_objects`` labelled,
  ``recall``), by the GT box's height (:data:`HEIGHT_BANDS` px).

Convention: errors in pixels of the source images (letterbox undone).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.progress import progress
from agilesight.vision.data import read_image
from agilesight.vision.metrics import (
    STRICT_SIGMAS,
    ULTRALYTICS_SIGMAS,
    coco_evaluate,
    corner_match,
    recall_at_precision,
)

__all__ = ["evaluate_detections", "match_objects", "validate"]

OKS_AREA_FACTOR = 0.53
#: edges (px) of the object-height bands of ``by_height``
HEIGHT_BANDS = (0, 24, 48, 96, 200)
#: the issue's keypoint goal counts objects at least this tall (px): ``kpt_px_error_*_24px``
GOAL_MIN_HEIGHT = 24.0


@dataclass
class _Match:
    pred: KeypointObject
    gt: KeypointObject | None


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / u if u > 0 else 0.0


def match_objects(
    preds: list[KeypointObject], gts: list[KeypointObject], iou_thres: float = 0.5
) -> list[tuple[int, int]]:
    """Greedy one-to-one matching by descending score, same class, IoU ≥ ``iou_thres``: (pi, gi) pairs."""
    order = sorted(range(len(preds)), key=lambda i: -preds[i].score)
    used: set[int] = set()
    pairs = []
    for i in order:
        best, bi = iou_thres, -1
        for j, g in enumerate(gts):
            if j in used or g.class_id != preds[i].class_id:
                continue
            v = _iou(preds[i].box_xyxy, g.box_xyxy)
            if v >= best:
                best, bi = v, j
        if bi >= 0:
            used.add(bi)
            pairs.append((i, bi))
    return pairs


def _pad(kp: np.ndarray, k: int) -> np.ndarray:
    out = np.zeros((k, 3))
    out[: len(kp)] = kp[:k]
    return out


def _coco(
    preds: list[list[KeypointObject]], gts: list[list[KeypointObject]], names: dict[int, str], k: int
) -> tuple[dict, list[dict], list[dict]]:
    images, anns, dts_k, dts_b = [], [], [], []
    aid = 1
    for i, (pl, gl) in enumerate(zip(preds, gts, strict=False)):
        images.append({"id": i + 1})
        for g in gl:
            b = g.box_xyxy
            w, h = b[2] - b[0], b[3] - b[1]
            kp = _pad(g.keypoints, k)
            anns.append(
                {
                    "id": aid,
                    "image_id": i + 1,
                    "category_id": g.class_id + 1,
                    "bbox": [b[0], b[1], w, h],
                    "area": float(w * h),
                    "iscrowd": 0,
                    "keypoints": kp.ravel().tolist(),
                    "num_keypoints": int((kp[:, 2] > 0).sum()),
                }
            )
            aid += 1
        for p in pl:
            b = p.box_xyxy
            kp = _pad(p.keypoints, k)
            kp[len(p.keypoints) :, :2] = p.keypoints[:, :2].mean(0)
            dts_k.append(
                {
                    "image_id": i + 1,
                    "category_id": p.class_id + 1,
                    "keypoints": kp.ravel().tolist(),
                    "score": p.score,
                }
            )
            dts_b.append(
                {
                    "image_id": i + 1,
                    "category_id": p.class_id + 1,
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                    "score": p.score,
                }
            )
    cats = [{"id": c + 1, "name": n} for c, n in sorted(names.items())]
    return {"images": images, "annotations": anns, "categories": cats}, dts_k, dts_b


def evaluate_detections(
    preds: list[list[KeypointObject]],
    gts: list[list[KeypointObject]],
    names: dict[int, str],
    conf: float = 0.25,
    nkpt: int = 4,
    heights: list[int] | None = None,
) -> dict:
    """All figures of the module docstring for per-image predictions (any conf) and labels
    (``heights``: each image's height, for the corner error at 360 px)."""
    gt_coco, dts_k, dts_b = _coco(preds, gts, names, nkpt)
    box = coco_evaluate(gt_coco, dts_b, "bbox", max_det=100)
    gt_oks = {
        **gt_coco,
        "annotations": [{**a, "area": a["area"] * OKS_AREA_FACTOR} for a in gt_coco["annotations"]],
    }
    kpt = coco_evaluate(gt_oks, dts_k, "keypoints", np.array(ULTRALYTICS_SIGMAS[:nkpt]), max_det=100)
    kpt_s = coco_evaluate(gt_oks, dts_k, "keypoints", np.array(STRICT_SIGMAS[:nkpt]), max_det=100)
    errs_all: list[float] = []
    errs_24: list[float] = []
    per_class: dict[str, dict] = {}
    for c, name in sorted(names.items()):
        m = _match_class(c, preds, gts, conf)
        errs_all += m.cerr
        errs_24 += m.errs_24
        per_class[name] = _class_row(m, c, box, kpt)
    e = np.array(errs_all)
    e24 = np.array(errs_24)
    return {
        "box_map50_95": box["AP"],
        "box_map50": box["AP50"],
        "kpt_map50_95": kpt["AP"],
        "kpt_map50": kpt["AP50"],
        "kpt_map50_95_strict": kpt_s["AP"],
        "kpt_map50_strict": kpt_s["AP50"],
        "kpt_px_error_mean": float(e.mean()) if e.size else float("nan"),
        "kpt_px_error_median": float(np.median(e)) if e.size else float("nan"),
        "kpt_px_error_mean_24px": float(e24.mean()) if e24.size else float("nan"),
        "kpt_px_error_median_24px": float(np.median(e24)) if e24.size else float("nan"),
        "pck": {f"{t}px": float((e <= t).mean()) if e.size else 0.0 for t in (1, 2, 5)},
        "n_keypoints": int(e.size),
        "conf": conf,
        "per_class": per_class,
        "corner_match": corner_match(preds, gts, names, heights, conf),
        "sigmas": {"ultralytics": list(ULTRALYTICS_SIGMAS[:nkpt]), "strict": list(STRICT_SIGMAS[:nkpt])},
    }


@dataclass
class _ClassMatch:
    """One class's detections matched to its labels over all images."""

    #: matches and false positives at ``conf``, labelled objects
    tp: int = 0
    fp: int = 0
    n_gt: int = 0
    #: keypoint errors (px) of the matches, image by image; those of labels ≥ GOAL_MIN_HEIGHT tall
    cerr: list[float] = field(default_factory=list)
    errs_24: list[float] = field(default_factory=list)
    #: per height band: keypoint errors, labelled objects, matched ones
    bands: list[list[float]] = field(default_factory=lambda: [[] for _ in HEIGHT_BANDS])
    band_gt: list[int] = field(default_factory=lambda: [0] * len(HEIGHT_BANDS))
    band_found: list[int] = field(default_factory=lambda: [0] * len(HEIGHT_BANDS))
    #: (score, matched?) of every detection at any conf
    scored: list[tuple[float, int]] = field(default_factory=list)


def _match_class(
    c: int, preds: list[list[KeypointObject]], gts: list[list[KeypointObject]], conf: float
) -> _ClassMatch:
    """Class ``c``'s detections matched to its labels: at any score (for recall at precision) and
    at ``conf`` (the rest of its figures)."""
    m = _ClassMatch()
    for pl, gl in zip(preds, gts, strict=False):
        g = [x for x in gl if x.class_id == c]
        m.n_gt += len(g)
        for x in g:
            m.band_gt[_band_of(x)] += 1
        pall = [x for x in pl if x.class_id == c]
        matched = {pi for pi, _ in match_objects(pall, g)}
        m.scored += [(pall[pi].score, 1) for pi in matched]
        m.scored += [(x.score, 0) for i, x in enumerate(pall) if i not in matched]
        p = [x for x in pl if x.class_id == c and x.score >= conf]
        pairs = match_objects(p, g)
        m.tp += len(pairs)
        m.fp += len(p) - len(pairs)
        for pi, gi in pairs:
            gk, pk = g[gi].keypoints, p[pi].keypoints
            vis = gk[:, 2] == 2
            d = np.linalg.norm(pk[vis, :2] - gk[vis, :2], axis=1)
            m.cerr += d.tolist()
            if g[gi].box_xyxy[3] - g[gi].box_xyxy[1] >= GOAL_MIN_HEIGHT:
                m.errs_24 += d.tolist()
            band = _band_of(g[gi])
            m.bands[band] += d.tolist()
            m.band_found[band] += 1
    return m


def _class_row(m: _ClassMatch, c: int, box: dict, kpt: dict) -> dict:
    """The ``per_class`` figures of class ``c`` (``box``, ``kpt``: the COCO evaluations)."""
    r_at_p97, thr_p97 = recall_at_precision(m.scored, m.n_gt, 0.97)
    return {
        "precision": m.tp / (m.tp + m.fp) if m.tp + m.fp else 0.0,
        "recall": m.tp / m.n_gt if m.n_gt else 0.0,
        "n_gt": m.n_gt,
        "kpt_px_error_mean": float(np.mean(m.cerr)) if m.cerr else float("nan"),
        "kpt_px_error_median": float(np.median(m.cerr)) if m.cerr else float("nan"),
        "recall_at_p97": r_at_p97,
        "conf_at_p97": thr_p97,
        "box_map50_95": box["per_class"].get(c + 1, {}).get("AP", -1.0),
        "kpt_map50_95": kpt["per_class"].get(c + 1, {}).get("AP", -1.0),
        "by_height": [
            {**_band(lo, hi, b), "n_objects": ng, "recall": nf / ng if ng else float("nan")}
            for lo, hi, b, ng, nf in zip(
                HEIGHT_BANDS, (*HEIGHT_BANDS[1:], None), m.bands, m.band_gt, m.band_found, strict=True
            )
        ],
    }


def _band_of(o) -> int:
    """Index in :data:`HEIGHT_BANDS` of a labelled object's box height."""
    h = o.box_xyxy[3] - o.box_xyxy[1]
    return int(np.searchsorted(HEIGHT_BANDS, h, side="right")) - 1


def _band(lo: float, hi: float | None, errs: list[float]) -> dict:
    """One ``by_height`` row: the band's edges (px; ``max`` None = open), keypoints, mean, median."""
    e = np.asarray(errs, dtype=float)
    return {
        "min_px": lo,
        "max_px": hi,
        "n_keypoints": int(e.size),
        "mean": float(e.mean()) if e.size else float("nan"),
        "median": float(np.median(e)) if e.size else float("nan"),
    }


def validate(detector, images: list, conf: float = 0.25, progress_desc: str | None = "val") -> dict:
    """Run ``detector`` (a :class:`Detector`, its conf lowered to 0.001) on LabelledImages."""

    old = detector.operating_point
    detector.set_operating_point(conf=0.001)
    preds, gts, heights = [], [], []
    try:
        it = progress(
            images, progress_desc or "val", total=len(images), disable=None if progress_desc else True
        )
        for im in it:
            img = read_image(im.image_path, detector.config.in_channels)
            preds.append(detector.detect(img))
            gts.append(list(im.objects))
            heights.append(im.height)
    finally:
        detector.operating_point = old
    return evaluate_detections(preds, gts, detector.config.names, conf, detector.config.kpt_shape[0], heights)
