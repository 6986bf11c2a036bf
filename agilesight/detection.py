"""Keypoint objects: what a label, a detection and a projected truth all are.

Convention: pixel coordinates in the image (OpenCV pixel-centre convention), keypoints in the
class order of :mod:`agilesight.objects` (gate: TL, TR, BR, BL as seen from the camera;
cylinder: top, middle, bottom), visibility as COCO (0 not labelled / outside, 1 occluded,
2 visible). A cylinder has 3 keypoints here; file formats pad it to the dataset's kpt_shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agilesight.objects import CLASS_NAMES, NUM_KEYPOINTS

__all__ = ["KeypointObject", "box_from_keypoints"]


@dataclass(frozen=True, eq=False)
class KeypointObject:
    """One object in one image.

    Attributes:
        class_id: 0 gate, 1 cylinder (:data:`agilesight.objects.CLASS_NAMES`).
        box_xyxy: (4,) x1, y1, x2, y2 in pixels.
        keypoints: (K, 3) x, y, v with K = 4 for gates, 3 for cylinders.
        score: detector confidence (1.0 for labels and truth).
        name: the object's name when known (mocap body / scene object), else "".
        meta: free-form extras (e.g. ``{"T_C_O": 4×4 list, "distance": m}``).
        kpt_conf: (K,) a detection's predicted probability that each keypoint is visible (its ``v``
            is 2 where this is ≥ 0.5, else 1); None for labels and truth.
        kpt_spread: (K,) a detection's standard deviation of each keypoint's position in pixels
            (the spread of the second stage's heatmaps); None where the detector gives none.
    """

    class_id: int
    box_xyxy: np.ndarray
    keypoints: np.ndarray
    score: float = 1.0
    name: str = ""
    meta: dict = field(default_factory=dict)
    kpt_conf: np.ndarray | None = None
    kpt_spread: np.ndarray | None = None

    def __post_init__(self) -> None:
        cls = int(self.class_id)
        if cls not in CLASS_NAMES:
            raise ValueError(f"unknown class id {self.class_id}")
        kp = np.asarray(self.keypoints, dtype=float)
        nk = NUM_KEYPOINTS[CLASS_NAMES[cls]]
        if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < nk:
            raise ValueError(f"{CLASS_NAMES[cls]} needs keypoints of shape ({nk}, 3), got {kp.shape}")
        object.__setattr__(self, "class_id", cls)
        object.__setattr__(self, "keypoints", kp[:nk])
        object.__setattr__(self, "box_xyxy", np.asarray(self.box_xyxy, dtype=float).reshape(4))
        object.__setattr__(self, "score", float(self.score))
        for name in ("kpt_conf", "kpt_spread"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.array(v, dtype=float).reshape(-1)
            if len(a) < nk:
                raise ValueError(f"{name} needs {nk} values for a {CLASS_NAMES[cls]}, got {len(a)}")
            object.__setattr__(self, name, a[:nk])

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.class_id]

    @property
    def visible(self) -> np.ndarray:
        """(K,) bool: labelled keypoints (v > 0)."""
        return self.keypoints[:, 2] > 0


def box_from_keypoints(keypoints: np.ndarray, pad: float = 0.0) -> np.ndarray:
    """Tight x1, y1, x2, y2 box of the labelled keypoints (v > 0), padded by ``pad`` pixels."""
    kp = np.asarray(keypoints, dtype=float)
    sel = kp[kp[:, 2] > 0, :2]
    if len(sel) == 0:
        return np.zeros(4)
    return np.array([*(sel.min(0) - pad), *(sel.max(0) + pad)])
