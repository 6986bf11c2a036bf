"""Non-maximum suppression and decoding of the network's output into detections (numpy only).

Convention: ``pred`` is one image's decoded output ``(4 + nc + K*3, A)`` (see
:mod:`agilesight.vision.model`): box xyxy, class probabilities, keypoints x y v, all in input
pixels. Suppression is class-aware (a gate does not suppress a cylinder).
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_iou_matrix", "nms", "postprocess"]


def nms(boxes: np.ndarray, scores: np.ndarray, iou_thres: float) -> np.ndarray:
    """Indices (descending score) kept by greedy NMS; boxes (N, 4) xyxy, scores (N,)."""
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes.T
    areas = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        rest = order[1:]
        iw = np.clip(np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest]), 0, None)
        ih = np.clip(np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest]), 0, None)
        inter = iw * ih
        iou = inter / (areas[i] + areas[rest] - inter + 1e-9)
        order = rest[iou <= iou_thres]
    return np.array(keep, dtype=np.int64)


def postprocess(
    pred: np.ndarray,
    nc: int,
    nk: int,
    conf: float = 0.25,
    iou: float = 0.6,
    max_det: int = 100,
) -> np.ndarray:
    """One image's decoded output → (N, 6 + 3K) rows ``x1 y1 x2 y2 score cls kx ky kv …``.

    The best class per anchor above ``conf`` is kept, then class-aware NMS at ``iou``.
    """
    p = np.asarray(pred, dtype=np.float32).T  # (A, no)
    cls_p = p[:, 4 : 4 + nc]
    cls = cls_p.argmax(1)
    score = cls_p[np.arange(len(p)), cls]
    sel = score > conf
    if not sel.any():
        return np.zeros((0, 6 + 3 * nk), dtype=np.float32)
    p, cls, score = p[sel], cls[sel], score[sel]
    boxes = p[:, :4]
    offs = boxes + cls[:, None].astype(np.float32) * 10000.0  # class-aware in one pass
    keep = nms(offs, score, iou)[:max_det]
    out = np.concatenate(
        [boxes[keep], score[keep, None], cls[keep, None].astype(np.float32), p[keep, 4 + nc :]], 1
    )
    return out.astype(np.float32)


def box_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of xyxy boxes."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)
