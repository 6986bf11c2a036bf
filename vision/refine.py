"""Optional sub-pixel refinement of gate corners on the image (``cv2.cornerSubPix``).

The inner corners of a gate frame are L-shaped intensity corners; ``cornerSubPix`` moves each
predicted corner to the point where the image gradient is orthogonal to the offset within a small
window. A corner is kept where it was when refinement moves it further than ``max_shift`` px or
the window leaves the image.

Convention: pixel-centre coordinates (as ``cv2.cornerSubPix``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.vision.data import grey_of

__all__ = ["refine_corners", "refine_gate_corners"]


def refine_corners(
    gray: np.ndarray, corners_xy: np.ndarray, win: int = 3, max_shift: float = 1.5
) -> np.ndarray:
    """(N, 2) corners → (N, 2) refined corners on a uint8 mono image (unrefined where rejected)."""
    import cv2

    pts = np.asarray(corners_xy, dtype=np.float32).reshape(-1, 1, 2).copy()
    h, w = gray.shape[:2]
    out = pts.reshape(-1, 2).astype(float).copy()
    inside = (
        (pts[:, 0, 0] >= win + 1)
        & (pts[:, 0, 0] < w - win - 1)
        & (pts[:, 0, 1] >= win + 1)
        & (pts[:, 0, 1] < h - win - 1)
    )
    if not inside.any():
        return out
    sel = pts[inside].copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    ref = cv2.cornerSubPix(gray, sel, (win, win), (-1, -1), crit).reshape(-1, 2)
    shift = np.linalg.norm(ref - sel.reshape(-1, 2), axis=1)
    idx = np.where(inside)[0]
    ok = shift <= max_shift
    out[idx[ok]] = ref[ok]
    return out


def refine_gate_corners(image: np.ndarray, obj: KeypointObject, max_shift: float = 1.5) -> KeypointObject:
    """A copy of a gate detection with its labelled corners refined on ``image`` (mono or BGR)."""
    gray = grey_of(image)
    kp = obj.keypoints.copy()
    h = obj.box_xyxy[3] - obj.box_xyxy[1]
    win = int(np.clip(h / 20, 2, 5))
    vis = kp[:, 2] > 0
    if vis.any():
        kp[vis, :2] = refine_corners(gray, kp[vis, :2], win=win, max_shift=max_shift)
    return replace(obj, keypoints=kp, meta={**obj.meta, "refined": True})
