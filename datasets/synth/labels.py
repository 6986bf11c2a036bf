"""Keypoint labels of the scene objects from the exact geometry, visibility from the rendered frame.

Keypoints are projected from the object geometry (never measured in the image): gate corners in
the order seen from the camera (:func:`agilesight.objects.gate_keypoints_seen_from`), cylinder
top/middle/bottom. Visibility (COCO): 0 outside the image or field of view, 1 inside the image but
hidden by another object (the rendered segmentation and distance around the keypoint show
something else in front of it), 2 visible. The box is the extent of the object's pixels in the
rendered segmentation (its visible part), in pixel-edge coordinates.

Convention: pixel-centre coordinates (:mod:`agilesight.calib.camera`); boxes ``x1, y1, x2, y2``
span whole pixels (the leftmost labelled pixel column c contributes x1 = c − 0.5).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from agilesight.calib import Camera
from agilesight.datasets.synth.render import RenderOutput
from agilesight.datasets.synth.scene import CylinderObject, GateObject, SceneSpec
from agilesight.detection import KeypointObject, box_from_keypoints
from agilesight.geometry import invert_T, transform_points
from agilesight.objects import CLASS_IDS, cylinder_keypoints, gate_keypoints_seen_from

__all__ = ["label_objects", "object_keypoints_world", "project_object", "segment_boxes", "truth_keypoints"]


def object_keypoints_world(obj: GateObject | CylinderObject, p_W_cam: np.ndarray) -> np.ndarray:
    """The object's keypoints (K×3, world frame) in the class order, gates ordered as seen from a
    camera at ``p_W_cam``."""
    if isinstance(obj, GateObject):
        p_O_cam = transform_points(invert_T(obj.T_W_O), np.asarray(p_W_cam, dtype=float)[None])[0]
        kp_O = gate_keypoints_seen_from(p_O_cam, obj.spec.size)
    else:
        kp_O = cylinder_keypoints(obj.spec.length)
    return transform_points(obj.T_W_O, kp_O)


def project_object(
    obj: GateObject | CylinderObject, T_W_C: np.ndarray, camera: Camera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project an object's keypoints: ``(uv K×2 px, in_image K bool, P_C K×3 camera frame)``."""
    P_W = object_keypoints_world(obj, T_W_C[:3, 3])
    P_C = transform_points(invert_T(T_W_C), P_W)
    uv = camera.project(P_C)
    ok = camera.visible(P_C)
    return uv, ok, P_C


def segment_boxes(seg: np.ndarray, ids: list[int]) -> dict[int, tuple[np.ndarray, int]]:
    """Pixel extent and pixel count of each body id in a segmentation image.

    Returns ``{id: (box_xyxy (4,), n_pixels)}`` for the ids that have at least one pixel.
    """
    lab = seg.astype(np.int64) + 1  # background -1 → 0
    top = int(lab.max()) if lab.size else 0
    counts = np.bincount(lab.ravel(), minlength=top + 1)
    slices = ndimage.find_objects(lab)
    out: dict[int, tuple[np.ndarray, int]] = {}
    for i in ids:
        k = i + 1
        if k > top or counts[k] == 0 or slices[k - 1] is None:
            continue
        sy, sx = slices[k - 1]
        out[i] = (np.array([sx.start - 0.5, sy.start - 0.5, sx.stop - 0.5, sy.stop - 0.5]), int(counts[k]))
    return out


def _visible(uv: np.ndarray, dist: float, body: int, frame: RenderOutput, radius: int, tol: float) -> bool:
    H, W = frame.seg.shape
    u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
    u0, u1 = max(u - radius, 0), min(u + radius + 1, W)
    v0, v1 = max(v - radius, 0), min(v + radius + 1, H)
    s = frame.seg[v0:v1, u0:u1]
    d = frame.distance[v0:v1, u0:u1]
    # outside the image circle the distance is +inf too, but nothing is seen there: no evidence
    free = (d >= dist - tol) & frame.inside[v0:v1, u0:u1]
    return bool(np.any(s == body) or np.any(free))


def _grow_box(box: np.ndarray, kp: np.ndarray, min_size: float, width: int, height: int) -> np.ndarray:
    """``box`` grown to hold the labelled keypoints and to ``min_size`` a side, inside the image."""
    b = np.array(box, dtype=float)
    sel = kp[kp[:, 2] > 0, :2]
    if len(sel):
        b[:2] = np.minimum(b[:2], sel.min(0))
        b[2:] = np.maximum(b[2:], sel.max(0))
    lo = np.array([-0.5, -0.5])
    hi = np.array([width - 0.5, height - 0.5])
    for k in range(2):
        size = b[k + 2] - b[k]
        if size < min_size:
            c = (b[k] + b[k + 2]) / 2
            b[k], b[k + 2] = c - min_size / 2, c + min_size / 2
            if b[k] < lo[k]:
                b[k], b[k + 2] = lo[k], lo[k] + min_size
            if b[k + 2] > hi[k]:
                b[k], b[k + 2] = hi[k] - min_size, hi[k]
    b[[0, 2]] = np.clip(b[[0, 2]], lo[0], hi[0])
    b[[1, 3]] = np.clip(b[[1, 3]], lo[1], hi[1])
    return b


def label_objects(
    spec: SceneSpec,
    T_W_C: np.ndarray,
    camera: Camera,
    frame: RenderOutput,
    body_of: dict[str, int],
    min_pixels: int = 6,
    radius: int = 1,
    tol: float = 0.05,
    min_box: float = 3.0,
) -> list[KeypointObject]:
    """Labels of the objects of ``spec`` in one rendered ``frame``.

    An object is labelled when at least ``min_pixels`` of its pixels are visible and at least one
    keypoint is inside the image. Keypoint visibility: 0 outside the image; 1 occluded (no pixel
    of the image circle within ``radius`` of the keypoint shows the object itself or anything at
    or beyond its distance − ``tol``); 2 visible. The box is the extent of the visible pixels grown
    to hold the labelled keypoints (occluded corners included) and to at least ``min_box`` pixels a side
    (thin far cylinders), clipped to the image. ``meta`` holds ``T_C_O`` (4×4 list), ``distance``
    (m, to the object origin) and ``pixels``.
    """
    objs = spec.labelled()
    boxes = segment_boxes(frame.seg, [body_of[o.name] for o in objs])
    T_C_W = invert_T(T_W_C)
    out: list[KeypointObject] = []
    for o in objs:
        body = body_of[o.name]
        if body not in boxes or boxes[body][1] < min_pixels:
            continue
        uv, ok, P_C = project_object(o, T_W_C, camera)
        kp = np.zeros((len(uv), 3))
        for j in range(len(uv)):
            if not ok[j]:
                continue
            vis = _visible(uv[j], float(np.linalg.norm(P_C[j])), body, frame, radius, tol)
            kp[j] = (uv[j, 0], uv[j, 1], 2.0 if vis else 1.0)
        if not (kp[:, 2] > 0).any():
            continue
        box = _grow_box(boxes[body][0], kp, min_box, camera.width, camera.height)
        cls = CLASS_IDS["gate" if isinstance(o, GateObject) else "cylinder"]
        T_C_O = T_C_W @ o.T_W_O
        out.append(
            KeypointObject(
                class_id=cls,
                box_xyxy=box,
                keypoints=kp,
                name=o.name,
                meta={
                    "T_C_O": T_C_O.tolist(),
                    "distance": float(np.linalg.norm(T_C_O[:3, 3])),
                    "pixels": boxes[body][1],
                },
            )
        )
    return out


def truth_keypoints(spec: SceneSpec, T_W_C: np.ndarray, camera: Camera) -> list[KeypointObject]:
    """Projected keypoints of every labelled object from geometry alone (no render): v = 2 inside
    the image, 0 outside; the box is the keypoints' extent. For flight-log truth of frames where
    no segmentation is at hand."""
    T_C_W = invert_T(T_W_C)
    out = []
    for o in spec.labelled():
        uv, ok, _ = project_object(o, T_W_C, camera)
        kp = np.zeros((len(uv), 3))
        kp[ok, :2] = uv[ok]
        kp[ok, 2] = 2.0
        cls = CLASS_IDS["gate" if isinstance(o, GateObject) else "cylinder"]
        T_C_O = T_C_W @ o.T_W_O
        out.append(
            KeypointObject(
                class_id=cls,
                box_xyxy=box_from_keypoints(kp),
                keypoints=kp,
                name=o.name,
                meta={"T_C_O": T_C_O.tolist(), "distance": float(np.linalg.norm(T_C_O[:3, 3]))},
            )
        )
    return out
