"""COCO-style evaluation: keypoint OKS AP (same numbers as pycocotools), box AP, pixel errors.

:func:`coco_evaluate` re-implements ``pycocotools.cocoeval.COCOeval`` (evaluate + accumulate +
the first three summary numbers) for one area range ("all") with either OKS or box IoU as the
similarity; :func:`eval_keypoints_json` runs it on COCO JSON files.

Convention: COCO coordinates (``bbox = [x, y, w, h]``, keypoints flat ``[x, y, v] * K``); GTs
with ``num_keypoints == 0`` are ignored (as pycocotools does for keypoints); sigmas are the
per-keypoint σ of COCO's OKS (``exp(−d² / (2 (2σ)² area))``). Each category has its own keypoint
count and sigmas (agilesight's COCO files: gate 4 corners, cylinder 3 axis points); a category's
figures equal pycocotools' ``COCOeval`` run with ``params.catIds = [that category]`` and its
sigmas, and the overall AP averages the categories' precision as ``COCOeval`` does.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import cast

import numpy as np

from agilesight.errors import VisionError
from agilesight.fileio import read_json

__all__ = [
    "STRICT_SIGMAS",
    "ULTRALYTICS_SIGMAS",
    "box_iou_matrix",
    "coco_evaluate",
    "corner_match",
    "recall_at_precision",
    "eval_keypoints_json",
    "oks_matrix",
]

#: Ultralytics' default for a non-COCO pose dataset: 1 / K per keypoint.
ULTRALYTICS_SIGMAS: tuple[float, ...] = (0.25, 0.25, 0.25, 0.25)
#: Strict sigmas for corners (COCO's eyes are 0.025).
STRICT_SIGMAS: tuple[float, ...] = (0.025, 0.025, 0.025, 0.025)

#: the corner-match rule: a labelled object is found when a detection's keypoints lie on average
#: within this fraction of the object's diagonal
CORNER_MATCH_FRACTION = 0.1
#: corner errors are also reported scaled to this image height (px)
CORNER_REF_HEIGHT = 360.0
#: the precision at which :func:`corner_match` reports the best recall (``recall_at_p``)
CORNER_MATCH_PRECISION = 0.8

IOU_THRS = np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True)
REC_THRS = np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True)


def oks_matrix(dts: list[dict], gts: list[dict], sigmas: np.ndarray) -> np.ndarray:
    """(D, G) OKS as ``COCOeval.computeOks`` (GT area, box-distance case for unlabelled GTs)."""
    ious = np.zeros((len(dts), len(gts)))
    if not dts or not gts:
        return ious
    vars_ = (sigmas * 2) ** 2
    k = len(sigmas)
    for j, gt in enumerate(gts):
        g = np.array(gt["keypoints"], dtype=float)
        if len(g) != 3 * k:
            raise VisionError(f"GT annotation {gt.get('id')}: {len(g) // 3} keypoints, sigmas has {k}")
        xg, yg, vg = g[0::3], g[1::3], g[2::3]
        k1 = np.count_nonzero(vg > 0)
        bb = gt["bbox"]
        x0, x1 = bb[0] - bb[2], bb[0] + bb[2] * 2
        y0, y1 = bb[1] - bb[3], bb[1] + bb[3] * 2
        for i, dt in enumerate(dts):
            d = np.array(dt["keypoints"], dtype=float)
            if len(d) != 3 * k:
                raise VisionError(f"detection {dt.get('id')}: {len(d) // 3} keypoints, sigmas has {k}")
            xd, yd = d[0::3], d[1::3]
            if k1 > 0:
                dx, dy = xd - xg, yd - yg
            else:
                z = np.zeros(k)
                dx = np.max((z, x0 - xd), axis=0) + np.max((z, xd - x1), axis=0)
                dy = np.max((z, y0 - yd), axis=0) + np.max((z, yd - y1), axis=0)
            e = (dx**2 + dy**2) / vars_ / (gt["area"] + np.spacing(1)) / 2
            if k1 > 0:
                e = e[vg > 0]
            ious[i, j] = np.sum(np.exp(-e)) / e.shape[0]
    return ious


def box_iou_matrix(dts: list[dict], gts: list[dict]) -> np.ndarray:
    """(D, G) IoU of COCO ``bbox`` [x, y, w, h] (non-crowd)."""
    if not dts or not gts:
        return np.zeros((len(dts), len(gts)))
    d = np.array([x["bbox"] for x in dts], dtype=float)
    g = np.array([x["bbox"] for x in gts], dtype=float)
    dx2, dy2, gx2, gy2 = d[:, 0] + d[:, 2], d[:, 1] + d[:, 3], g[:, 0] + g[:, 2], g[:, 1] + g[:, 3]
    iw = np.clip(np.minimum(dx2[:, None], gx2[None]) - np.maximum(d[:, None, 0], g[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(dy2[:, None], gy2[None]) - np.maximum(d[:, None, 1], g[None, :, 1]), 0, None)
    inter = iw * ih
    union = (d[:, 2] * d[:, 3])[:, None] + (g[:, 2] * g[:, 3])[None] - inter
    return inter / np.where(union > 0, union, 1)


def _evaluate_img(gt, dt, ious, max_det, area_rng, kind):
    if not gt and not dt:
        return None
    for g in gt:
        ign = bool(g.get("iscrowd", 0))  # pycocotools overwrites "ignore" with iscrowd
        if kind == "keypoints":
            ign = ign or g.get("num_keypoints", 0) == 0
        g["_ignore"] = 1 if (ign or g["area"] < area_rng[0] or g["area"] > area_rng[1]) else 0
    gtind = np.argsort([g["_ignore"] for g in gt], kind="mergesort")
    gt = [gt[i] for i in gtind]
    dtind = np.argsort([-d["score"] for d in dt], kind="mergesort")
    dt = [dt[i] for i in dtind[:max_det]]
    ious = ious[:, gtind] if len(ious) else ious
    T, G, D = len(IOU_THRS), len(gt), len(dt)
    gtm = np.zeros((T, G))
    dtm = np.zeros((T, D))
    gt_ig = np.array([g["_ignore"] for g in gt])
    crowd = [int(g.get("iscrowd", 0)) for g in gt]
    dt_ig = np.zeros((T, D))
    if len(ious):
        for tind, t in enumerate(IOU_THRS):
            for dind in range(D):
                iou = min(t, 1 - 1e-10)
                m = -1
                for gind in range(G):
                    if gtm[tind, gind] > 0 and not crowd[gind]:
                        continue
                    if m > -1 and gt_ig[m] == 0 and gt_ig[gind] == 1:
                        break
                    if ious[dind, gind] < iou:
                        continue
                    iou = ious[dind, gind]
                    m = gind
                if m == -1:
                    continue
                dt_ig[tind, dind] = gt_ig[m]
                dtm[tind, dind] = gt[m]["id"]
                gtm[tind, m] = dt[dind]["id"]
    a = np.array([d["area"] < area_rng[0] or d["area"] > area_rng[1] for d in dt]).reshape((1, D))
    dt_ig = np.logical_or(dt_ig, np.logical_and(dtm == 0, np.repeat(a, T, 0)))
    return {"scores": [d["score"] for d in dt], "dtm": dtm, "dt_ig": dt_ig, "gt_ig": gt_ig}


def _accumulate(evals: list) -> tuple[np.ndarray, np.ndarray]:
    """(T, R) precision and (T,) recall over the images of one category (−1 when no GT)."""
    T, R = len(IOU_THRS), len(REC_THRS)
    precision = -np.ones((T, R))
    recall = -np.ones(T)
    E = [e for e in evals if e is not None]
    if not E:
        return precision, recall
    scores = np.concatenate([e["scores"] for e in E])
    inds = np.argsort(-scores, kind="mergesort")
    dtm = np.concatenate([e["dtm"] for e in E], axis=1)[:, inds]
    dt_ig = np.concatenate([e["dt_ig"] for e in E], axis=1)[:, inds]
    gt_ig = np.concatenate([e["gt_ig"] for e in E])
    npig = np.count_nonzero(gt_ig == 0)
    if npig == 0:
        return precision, recall
    tps = np.logical_and(dtm, np.logical_not(dt_ig))
    fps = np.logical_and(np.logical_not(dtm), np.logical_not(dt_ig))
    tp_sum = np.cumsum(tps, axis=1).astype(dtype=float)
    fp_sum = np.cumsum(fps, axis=1).astype(dtype=float)
    for t, (tp, fp) in enumerate(zip(tp_sum, fp_sum, strict=False)):
        nd = len(tp)
        rc = tp / npig
        pr = tp / (fp + tp + np.spacing(1))
        q = np.zeros(R)
        recall[t] = rc[-1] if nd else 0
        pr = pr.tolist()
        for i in range(nd - 1, 0, -1):
            if pr[i] > pr[i - 1]:
                pr[i - 1] = pr[i]
        ri = np.searchsorted(rc, REC_THRS, side="left")
        for k, pi in enumerate(ri):
            if pi < nd:
                q[k] = pr[pi]
        precision[t] = q
    return precision, recall


def coco_evaluate(
    gt: dict,
    dts: list[dict],
    kind: str = "keypoints",
    sigmas: np.ndarray | Mapping[int, np.ndarray] | None = None,
    max_det: int | None = None,
    area_rng: tuple[float, float] = (0.0, 1e5**2),
) -> dict:
    """COCO AP of detections ``dts`` against the COCO dict ``gt``; kind "keypoints" or "bbox".

    ``sigmas``: one vector for every category, or category id → that category's vector.

    Returns ``{"AP", "AP50", "AP75", "per_class": {cat_id: {"AP", "AP50"}}}`` (−1 when no GT).
    Keypoint detections get ``area``/``bbox`` from their keypoints' extent and ids 1…N, as
    ``COCO.loadRes`` does; detections on images absent from ``gt`` are not evaluated.
    """
    if kind not in ("keypoints", "bbox"):
        raise ValueError(kind)
    max_det = max_det or (20 if kind == "keypoints" else 100)
    img_ids = sorted(im["id"] for im in gt.get("images", []))
    cat_ids = sorted(c["id"] for c in gt.get("categories", []))
    gts: dict = defaultdict(list)
    for a in gt.get("annotations", []):
        gts[a["image_id"], a["category_id"]].append(dict(a))
    dd: dict = defaultdict(list)
    for i, d in enumerate(dts):
        d = dict(d)
        d["id"] = i + 1  # as COCO.loadRes numbers results
        if kind == "keypoints":
            s = d["keypoints"]
            x, y = np.array(s[0::3]), np.array(s[1::3])
            x0, x1, y0, y1 = np.min(x), np.max(x), np.min(y), np.max(y)
            d["area"] = (x1 - x0) * (y1 - y0)
            d["bbox"] = [x0, y0, x1 - x0, y1 - y0]
        elif kind == "bbox":
            d["area"] = d["bbox"][2] * d["bbox"][3]
        dd[d["image_id"], d["category_id"]].append(d)
    per_class = {}
    all_prec = []
    for c in cat_ids:
        evals = []
        for im in img_ids:
            g, dt = gts[im, c], dd[im, c]
            dsort = np.argsort([-x["score"] for x in dt], kind="mergesort")
            dt = [dt[i] for i in dsort[:max_det]]
            if kind == "keypoints":
                sig = sigmas.get(c) if isinstance(sigmas, Mapping) else sigmas
                sig = np.asarray(sig if sig is not None else ULTRALYTICS_SIGMAS, dtype=float)
                ious = oks_matrix(dt, g, sig)
            else:
                ious = box_iou_matrix(dt, g)
            evals.append(_evaluate_img(g, dt, ious, max_det, area_rng, kind))
        prec, _ = _accumulate(evals)
        all_prec.append(prec)
        per_class[c] = {"AP": _mean_valid(prec), "AP50": _mean_valid(prec[0]), "AP75": _mean_valid(prec[5])}
    P = np.stack(all_prec, -1) if all_prec else -np.ones((10, 101, 1))
    return {
        "AP": _mean_valid(P),
        "AP50": _mean_valid(P[0]),
        "AP75": _mean_valid(P[5]),
        "per_class": per_class,
    }


def _mean_valid(a: np.ndarray) -> float:
    v = a[a > -1]
    return float(np.mean(v)) if v.size else -1.0


def _category_keypoints(gt: dict, gt_path: str | Path) -> dict[int, tuple[str, int]]:
    """Category id → (name, keypoint count): the category's keypoint names, else its annotations'."""
    cats: dict[int, tuple[str, int | None]] = {}
    for c in gt.get("categories", []):
        if not isinstance(c, dict) or "id" not in c:
            raise VisionError(f"{gt_path}: a category lacks field 'id'")
        names = c.get("keypoints")
        cats[c["id"]] = (
            str(c.get("name", c["id"])),
            len(names) if isinstance(names, list) and names else None,
        )
    for a in gt["annotations"]:
        if "keypoints" not in a:
            raise VisionError(f"{gt_path}: annotation {a.get('id')} lacks field 'keypoints'")
        c = a.get("category_id")
        if c not in cats:
            raise VisionError(
                f"{gt_path}: annotation {a.get('id')}: category_id {c!r} is not in 'categories'"
            )
        name, k = cats[c]
        n = len(a["keypoints"]) // 3
        if k is None:
            cats[c] = (name, n)
        elif n != k or len(a["keypoints"]) % 3:
            raise VisionError(
                f"{gt_path}: annotation {a.get('id')} ({name}): {len(a['keypoints'])} keypoint values, "
                f"category {name} has {k} keypoints ({3 * k} values)"
            )
    return {c: (name, k if k is not None else 4) for c, (name, k) in cats.items()}


def _sigmas_per_category(
    cats: dict[int, tuple[str, int]], sigmas: Sequence[float] | Sequence[Sequence[float]] | None
) -> dict[int, list[float]]:
    """Each category's sigmas: the given vector of its keypoint count, or 1/K each when none is given."""
    if sigmas is None:
        return {c: [1.0 / k] * k for c, (_, k) in cats.items()}
    vectors = (
        [[float(x) for x in cast("Sequence[float]", sigmas)]]
        if sigmas and np.isscalar(sigmas[0])
        else [list(v) for v in cast("Sequence[Sequence[float]]", sigmas)]
    )
    by_len: dict[int, list[float]] = {}
    for v in vectors:
        if len(v) in by_len:
            raise VisionError(f"--sigmas: two vectors of {len(v)} values; give one per keypoint count")
        by_len[len(v)] = v
    counts = ", ".join(f"{name} {k}" for name, k in cats.values())
    for n in by_len:
        if not any(k == n for _, k in cats.values()):
            raise VisionError(f"--sigmas: {n} values, but no category has {n} keypoints ({counts})")
    out = {}
    for c, (name, k) in cats.items():
        if k not in by_len:
            raise VisionError(
                f"--sigmas: none of {k} values for category {name} ({k} keypoints); "
                "give --sigmas once per keypoint count"
            )
        out[c] = by_len[k]
    return out


def eval_keypoints_json(
    gt_path: str | Path,
    pred_path: str | Path,
    sigmas: Sequence[float] | Sequence[Sequence[float]] | None = None,
) -> dict:
    """COCO keypoint AP of a result file (list of detections, or a COCO dict with annotations).

    Each category is scored with sigmas of its own keypoint count: ``sigmas`` is one vector or
    several (one per keypoint count; a category takes the one of its count); categories with
    none given default to 1/K per keypoint (Ultralytics' default). The result adds per category
    its ``name``, ``keypoints`` and ``sigmas``.
    """
    gt = read_json(gt_path, VisionError, "ground-truth JSON")
    if not isinstance(gt, dict) or "annotations" not in gt or "images" not in gt:
        raise VisionError(f"{gt_path}: not a COCO keypoints file (needs images, annotations, categories)")
    pr = read_json(pred_path, VisionError, "prediction JSON")
    if isinstance(pr, dict):
        pr = pr.get("annotations", [])
    if not isinstance(pr, list):
        raise VisionError(f"{pred_path}: expected a list of detections")
    for i, d in enumerate(pr):
        for key in ("image_id", "category_id", "keypoints", "score"):
            if not isinstance(d, dict) or key not in d:
                raise VisionError(f"{pred_path}: detection {i} lacks field {key!r}")
    cats = _category_keypoints(gt, gt_path)
    for i, d in enumerate(pr):
        if d["category_id"] in cats:
            name, k = cats[d["category_id"]]
            if len(d["keypoints"]) != 3 * k:
                raise VisionError(
                    f"{pred_path}: detection {i} ({name}): {len(d['keypoints'])} keypoint values, "
                    f"category {name} has {k} keypoints ({3 * k} values)"
                )
    per_cat = _sigmas_per_category(cats, sigmas)
    res = coco_evaluate(gt, pr, "keypoints", {c: np.asarray(v, dtype=float) for c, v in per_cat.items()})
    for c, v in res["per_class"].items():
        v.update(name=cats[c][0], keypoints=cats[c][1], sigmas=per_cat[c])
    res["sigmas"] = {cats[c][0]: v for c, v in per_cat.items()}
    return res


def object_diagonal(keypoints: np.ndarray) -> float:
    """An object's size for the corner-match rule: a gate with its 4 corners labelled, the mean of
    its two diagonals (TL–BR, TR–BL); otherwise the diagonal of its labelled keypoints' box."""
    kp = np.asarray(keypoints, float)
    vis = kp[:, 2] > 0
    if len(kp) == 4 and vis.all():
        return float((np.linalg.norm(kp[0, :2] - kp[2, :2]) + np.linalg.norm(kp[1, :2] - kp[3, :2])) / 2)
    if not vis.any():
        return 0.0
    xy = kp[vis, :2]
    return float(np.linalg.norm(xy.max(0) - xy.min(0)))


def corner_match(
    preds: list[list],
    gts: list[list],
    names: dict[int, str],
    heights: list[int] | None = None,
    conf: float = 0.25,
    fraction: float = CORNER_MATCH_FRACTION,
    p_min: float = CORNER_MATCH_PRECISION,
) -> dict:
    """Recall, precision and corner error by the corner-match rule, per class.

    A labelled object counts as found when a detection of its class (score ≥ ``conf``) has its
    keypoints on average within ``fraction`` of the object's diagonal (:func:`object_diagonal`)
    of the labelled ones (v > 0); one-to-one, detections taken by descending score, each taking the
    closest unmatched object. ``corner_px``: mean distance of the found objects' labelled
    keypoints; ``corner_px_at_360``: the same with each image's distances scaled to an image
    CORNER_REF_HEIGHT px tall (``heights`` per image). Precision is found / detections.
    ``recall_at_p``: the best recall over score thresholds (any, not only ``conf``) at which
    precision is ≥ ``p_min``, ``conf_at_p`` that threshold (a detection's match does not depend on
    the detections scored below it, so one matching serves every threshold).
    """
    out: dict = {}
    for c, name in sorted(names.items()):
        n_gt = 0
        # per detection: score, matched, its keypoint distances and those at the reference height
        dets: list[tuple[float, bool, np.ndarray, np.ndarray]] = []
        for n, (pl, gl) in enumerate(zip(preds, gts, strict=True)):
            g = [o for o in gl if o.class_id == c and (o.keypoints[:, 2] > 0).any()]
            p = sorted((o for o in pl if o.class_id == c), key=lambda o: -o.score)
            n_gt += len(g)
            used: set[int] = set()
            scale = CORNER_REF_HEIGHT / heights[n] if heights is not None else 1.0
            for o in p:
                best, bj, bd = None, -1, np.zeros(0)
                for j, t in enumerate(g):
                    if j in used:
                        continue
                    k = min(len(t.keypoints), len(o.keypoints))
                    vis = t.keypoints[:k, 2] > 0
                    d = np.linalg.norm(o.keypoints[:k][vis, :2] - t.keypoints[:k][vis, :2], axis=1)
                    m = float(d.mean())
                    if m <= fraction * object_diagonal(t.keypoints) and (best is None or m < best):
                        best, bj, bd = m, j, d
                if bj >= 0:
                    used.add(bj)
                dets.append((float(o.score), bj >= 0, bd, bd * scale))
        at = [d for d in dets if d[0] >= conf]
        tp = sum(d[1] for d in at)
        errs = np.concatenate([d[2] for d in at if d[1]] or [np.zeros(0)])
        errs_ref = np.concatenate([d[3] for d in at if d[1]] or [np.zeros(0)])
        r_at_p, conf_at_p = recall_at_precision([(d[0], int(d[1])) for d in dets], n_gt, p_min)
        out[name] = {
            "n_gt": n_gt,
            "n_det": len(at),
            "found": tp,
            "recall": tp / n_gt if n_gt else float("nan"),
            "precision": tp / len(at) if at else float("nan"),
            "corner_px": float(np.mean(errs)) if errs.size else float("nan"),
            "corner_px_at_360": float(np.mean(errs_ref)) if errs_ref.size else float("nan"),
            "p_min": p_min,
            "recall_at_p": r_at_p if n_gt else float("nan"),
            "conf_at_p": conf_at_p,
        }
    return out


def recall_at_precision(scored: list[tuple[float, int]], n_gt: int, p_min: float) -> tuple[float, float]:
    """Best recall over score thresholds whose precision is ≥ ``p_min``, and that threshold."""
    if not scored or n_gt == 0:
        return 0.0, 1.0
    s = sorted(scored, key=lambda t: -t[0])
    tp = np.cumsum([x[1] for x in s])
    n = np.arange(1, len(s) + 1)
    prec, rec = tp / n, tp / n_gt
    ok = np.where(prec >= p_min)[0]
    if not ok.size:
        return 0.0, 1.0
    i = ok[np.argmax(rec[ok])]
    return float(rec[i]), float(s[i][0])
