"""Keypoint-exact image augmentation: the paper's pipeline plus scale/translate, blur, noise, cutout, mosaic.

Pure numpy/OpenCV (no torch) so the detector's trainer calls :func:`augment` on the fly::

    img2, objs2 = augment(img, objs, rng, AugmentConfig())

Pipeline (each step drawn from ``rng``): one combined affine warp (horizontal flip with p
``fliplr``, rotation ±``degrees``, scale 1 ± ``scale``, translation ± ``translate`` of the image
size), HSV gains (Ultralytics' LUT form: h ``hsv_h``, s ``hsv_s``, v ``hsv_v``; mono images get
the v gain only), Gaussian blur, Gaussian noise, cutout. :func:`mosaic` combines 4 images.

Convention: pixel-centre coordinates (the top-left pixel's centre is (0, 0)), which is also the
convention of ``cv2.warpAffine``: a point ``p`` of the source lands exactly at ``M @ [p, 1]``, and
the flip is ``x → W − 1 − x`` as ``cv2.flip``. After every geometric change keypoints that left
the image get v = 0 and (0, 0); gate corners that no longer run TL TR BR BL as seen in the image
(:func:`gate_order_ok`: after a flip, once ``FLIP_PERMUTATIONS`` is applied, or past ±90° of roll)
are re-ordered (:func:`canonical_gate_order`), cylinder top/bottom so that the top is higher;
boxes are recomputed from the keypoints, keeping the margins the input box had around them
(a cylinder's width). Objects without a labelled keypoint left are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agilesight.datasets.labels import make_object
from agilesight.detection import KeypointObject
from agilesight.objects import CLASS_IDS, FLIP_IDX

__all__ = [
    "AugmentConfig",
    "FLIP_PERMUTATIONS",
    "PAPER_CONFIG",
    "affine_matrix",
    "apply_hsv",
    "augment",
    "canonical_gate_order",
    "canonical_order",
    "gate_order_ok",
    "mosaic",
    "sample_affine",
    "transform_objects",
    "warp",
]

#: Horizontal-flip keypoint permutation per class (the cylinder's is the identity).
FLIP_PERMUTATIONS: dict[int, tuple[int, ...]] = {
    CLASS_IDS["gate"]: FLIP_IDX,
    CLASS_IDS["cylinder"]: (0, 1, 2),
}
_GATE, _CYLINDER = CLASS_IDS["gate"], CLASS_IDS["cylinder"]


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation parameters (probabilities in [0, 1], gains as fractions).

    Attributes:
        fliplr: probability of a horizontal flip (keypoints permuted per class).
        degrees: rotation drawn uniformly in ±degrees about the image centre.
        scale: scale drawn uniformly in 1 ± scale.
        translate: translation drawn uniformly in ± translate × (W, H).
        hsv_h, hsv_s, hsv_v: HSV gains (gain = 1 + U(−1, 1) · value), Ultralytics' form.
        blur: probability of a Gaussian blur with sigma U(0.3, blur_sigma).
        noise: probability of additive Gaussian noise with std U(0, noise_std) (grey levels).
        cutout: probability of 1..cutout_max rectangles (up to cutout_size × the image side)
            filled with grey; covered visible keypoints become v = 1 (occluded).
        mosaic: probability (used by :func:`mosaic` callers such as ``data augment``).
        border_value: grey level of pixels the warp brings in from outside.
    """

    fliplr: float = 0.5
    degrees: float = 10.0
    scale: float = 0.1
    translate: float = 0.05
    hsv_h: float = 0.015
    hsv_s: float = 0.2
    hsv_v: float = 0.2
    blur: float = 0.1
    blur_sigma: float = 1.5
    noise: float = 0.1
    noise_std: float = 8.0
    cutout: float = 0.1
    cutout_max: int = 3
    cutout_size: float = 0.15
    mosaic: float = 0.0
    border_value: int = 0


#: The AgilePilot paper's augmentation only: flip 0.5, rotation ±10°, HSV 0.015 / 0.2 / 0.2.
PAPER_CONFIG = AugmentConfig(scale=0.0, translate=0.0, blur=0.0, noise=0.0, cutout=0.0)


def affine_matrix(
    width: int,
    height: int,
    flip: bool = False,
    angle_deg: float = 0.0,
    scale: float = 1.0,
    shift_xy=(0.0, 0.0),
) -> np.ndarray:
    """(2, 3) affine matrix of: flip (x → W−1−x), then rotation by ``angle_deg`` (counter-clockwise
    as seen in the image, like ``cv2.getRotationMatrix2D``) and scale about the image centre
    ((W−1)/2, (H−1)/2), then translation ``shift_xy`` pixels.

    Convention: pixel-centre coordinates, as ``cv2.warpAffine`` uses them.
    """
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    F = np.eye(3)
    if flip:
        F[0, 0], F[0, 2] = -1.0, width - 1.0
    a = np.deg2rad(angle_deg)
    ca, sa = np.cos(a) * scale, np.sin(a) * scale
    R = np.array([[ca, sa, 0.0], [-sa, ca, 0.0], [0.0, 0.0, 1.0]])
    R[:2, 2] = c - R[:2, :2] @ c + np.asarray(shift_xy, dtype=float)
    return (R @ F)[:2]


def sample_affine(
    rng: np.random.Generator, config: AugmentConfig, width: int, height: int
) -> tuple[np.ndarray, bool]:
    """Draw the combined geometric transform: ((2, 3) matrix, flipped?)."""
    flip = bool(rng.random() < config.fliplr)
    angle = float(rng.uniform(-config.degrees, config.degrees)) if config.degrees > 0 else 0.0
    s = float(rng.uniform(1 - config.scale, 1 + config.scale)) if config.scale > 0 else 1.0
    t = (
        rng.uniform(-config.translate, config.translate, 2) * (width, height)
        if config.translate > 0
        else (0, 0)
    )
    return affine_matrix(width, height, flip, angle, s, t), flip


def gate_order_ok(xy: np.ndarray) -> bool:
    """Do 4 gate corners (4, 2) follow TL, TR, BR, BL as seen in the image?

    True when the corners run clockwise on screen (y down), the outline does not cross itself,
    the left→right axis (mid-right minus mid-left) points to the image's +x half and the
    top→bottom axis (mid-bottom minus mid-top) to its +y half: any roll within ±90° passes,
    so do gates seen edge-on near the fisheye rim, whose outline is strongly turned.
    """
    q = np.asarray(xy, dtype=float)[:, :2]
    x, y = q[:, 0], q[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    lr = (q[1] + q[2]) - (q[0] + q[3])
    tb = (q[3] + q[2]) - (q[0] + q[1])
    return (
        area2 > 0
        and lr[0] > 0
        and tb[1] > 0
        and not _crosses(q[0], q[1], q[2], q[3])
        and not _crosses(q[1], q[2], q[3], q[0])
    )


def _crosses(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Segments a–b and c–d cross properly."""

    def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    return side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0


def canonical_gate_order(xy: np.ndarray) -> np.ndarray:
    """Permutation (4,) that puts 4 gate corners in TL, TR, BR, BL order as seen in the image.

    Corners are sorted clockwise (on screen, y down) around their centroid; the cyclic start is
    the one whose left→right and top→bottom axes best match the image's +x and +y (largest sum
    of the two cosines), i.e. the corner that is top-left for a roll within ±45°.

    Args:
        xy: (4, 2) pixel coordinates.
    Returns:
        idx such that ``xy[idx]`` is TL, TR, BR, BL.
    """
    p = np.asarray(xy, dtype=float)[:, :2]
    d = p - p.mean(0)
    order = np.argsort(np.arctan2(d[:, 1], d[:, 0]), kind="stable")
    q = p[order]
    s = q + q[[1, 2, 3, 0]]  # s[j] = q[j] + q[j+1]
    # start k: left→right (q[k+1] + q[k+2]) − (q[k] + q[k+3]) = s[k+1] − s[k+3],
    #          top→bottom (q[k+3] + q[k+2]) − (q[k] + q[k+1]) = s[k+2] − s[k]
    lr = s[[1, 2, 3, 0]] - s[[3, 0, 1, 2]]
    tb = s[[2, 3, 0, 1]] - s
    score = lr[:, 0] / (np.linalg.norm(lr, axis=1) + 1e-12) + tb[:, 1] / (np.linalg.norm(tb, axis=1) + 1e-12)
    k = int(np.argmax(score))
    return order[(np.arange(4) + k) % 4]


def canonical_order(obj: KeypointObject) -> np.ndarray:
    """Keypoint permutation that puts ``obj`` in the convention's order (identity if it already is).

    Gates with 4 labelled corners that fail :func:`gate_order_ok`: :func:`canonical_gate_order`
    (a correct order is kept as it is: near the fisheye rim the image-based order is ambiguous
    and the physical one, top = the gate's +z, wins). Cylinders with top and bottom labelled:
    top above bottom in the image (y smaller). Otherwise the identity.
    """
    return _order(obj.class_id, obj.keypoints)


def _order(class_id: int, kp: np.ndarray) -> np.ndarray:
    if class_id == _GATE and len(kp) == 4 and (kp[:, 2] > 0).all():
        return np.arange(4) if gate_order_ok(kp[:, :2]) else canonical_gate_order(kp[:, :2])
    if class_id == _CYLINDER and kp[0, 2] > 0 and kp[2, 2] > 0 and kp[0, 1] > kp[2, 1]:
        return np.array([2, 1, 0])
    return np.arange(len(kp))


def _margins(obj: KeypointObject) -> np.ndarray:
    """(2,) x and y margins of the box around the labelled keypoints (≥ 0)."""
    sel = obj.keypoints[obj.keypoints[:, 2] > 0, :2]
    if len(sel) == 0:
        return np.zeros(2)
    b = obj.box_xyxy
    lo, hi = sel.min(0), sel.max(0)
    return np.maximum(np.maximum(lo - b[:2], b[2:] - hi), 0.0)


def transform_objects(
    objects: list[KeypointObject],
    M: np.ndarray,
    width: int,
    height: int,
    flipped: bool = False,
    region: tuple[float, float, float, float] | None = None,
) -> list[KeypointObject]:
    """Move objects by the (2, 3) affine ``M`` (the matrix given to ``cv2.warpAffine``).

    Keypoints outside ``region`` (x1, y1, x2, y2 in pixel-centre coordinates; default the whole
    output image, [−0.5, W − 0.5] × [−0.5, H − 0.5]) get v = 0 and (0, 0); ``flipped`` applies
    :data:`FLIP_PERMUTATIONS`; the order is re-established; boxes recomputed; empty objects dropped.
    """
    M = np.asarray(M, dtype=float)
    A, t = M[:, :2], M[:, 2]
    rx1, ry1, rx2, ry2 = region if region is not None else (-0.5, -0.5, width - 0.5, height - 0.5)
    lin = math.sqrt(abs(A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]))  # mean linear scale
    ang = math.atan2(A[1, 0], A[0, 0])
    R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    out = []
    for o in objects:
        kp = o.keypoints.copy()
        lab = kp[:, 2] > 0
        if not lab.any():
            continue
        kp[:, :2] = kp[:, :2] @ A.T + t
        if flipped:
            kp = kp[list(FLIP_PERMUTATIONS.get(o.class_id, range(len(kp))))]
        kp = kp[_order(o.class_id, kp)]
        lab = kp[:, 2] > 0
        pts = kp[lab, :2]
        # box: the keypoints' box grown by the input margins, turned and scaled with the image
        m = _margins(o) * lin
        if m[0] > 0 or m[1] > 0:
            off = np.array([[m[0], 0.0], [-m[0], 0.0], [0.0, m[1]], [0.0, -m[1]]]) @ R.T
            ext = (pts[None, :, :] + off[:, None, :]).reshape(-1, 2)
            lo, hi = ext.min(0), ext.max(0)
        else:
            lo, hi = pts.min(0), pts.max(0)
        inside = (kp[:, 0] >= rx1) & (kp[:, 0] <= rx2) & (kp[:, 1] >= ry1) & (kp[:, 1] <= ry2)
        kp[~inside | ~lab] = 0.0
        if not (kp[:, 2] > 0).any():
            continue
        box = np.array([max(lo[0], rx1), max(lo[1], ry1), min(hi[0], rx2), min(hi[1], ry2)])
        out.append(KeypointObject(o.class_id, box, kp, score=o.score, name=o.name, meta=o.meta))
    return out


def warp(
    image: np.ndarray, M: np.ndarray, border_value: int = 0, dsize: tuple[int, int] | None = None
) -> np.ndarray:
    """``cv2.warpAffine`` with bilinear interpolation and a constant border (mono or colour)."""
    import cv2

    h, w = image.shape[:2]
    bv = (border_value,) * (3 if image.ndim == 3 else 1)
    return cv2.warpAffine(
        image,
        np.asarray(M, dtype=np.float64),
        dsize or (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=bv,
    )


def apply_hsv(image: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """HSV gains (3,) (h, s, v) applied with lookup tables, as Ultralytics' ``augment_hsv``.

    Colour (BGR, uint8): hue ``(x·gh) mod 180``, saturation and value ``clip(x·g, 0, 255)``.
    Mono (H×W): the value gain only.
    """
    import cv2

    if image.ndim == 2 or image.shape[2] == 1:
        lut = np.clip(_X256 * gains[2], 0, 255).astype(np.uint8)
        return cv2.LUT(image, lut)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lut = np.empty((256, 1, 3), np.uint8)
    lut[:, 0, 0] = (_X256 * gains[0]) % 180
    lut[:, 0, 1] = np.clip(_X256 * gains[1], 0, 255)
    lut[:, 0, 2] = np.clip(_X256 * gains[2], 0, 255)
    return cv2.cvtColor(cv2.LUT(hsv, lut, dst=hsv), cv2.COLOR_HSV2BGR)


_X256 = np.arange(256, dtype=np.float64)


def _cutout(
    image: np.ndarray, objects: list[KeypointObject], rng: np.random.Generator, config: AugmentConfig
) -> list[KeypointObject]:
    h, w = image.shape[:2]
    n = int(rng.integers(1, config.cutout_max + 1))
    rects = []
    for _ in range(n):
        cw, ch = (rng.uniform(0.02, config.cutout_size, 2) * (w, h)).astype(int) + 1
        x0, y0 = int(rng.integers(0, max(1, w - cw))), int(rng.integers(0, max(1, h - ch)))
        image[y0 : y0 + ch, x0 : x0 + cw] = 114
        rects.append((x0 - 0.5, y0 - 0.5, x0 + cw - 0.5, y0 + ch - 0.5))
    out = []
    for o in objects:
        kp = o.keypoints.copy()
        for x1, y1, x2, y2 in rects:
            cov = (kp[:, 0] >= x1) & (kp[:, 0] <= x2) & (kp[:, 1] >= y1) & (kp[:, 1] <= y2) & (kp[:, 2] == 2)
            kp[cov, 2] = 1.0
        out.append(make_object(o.class_id, kp, o.box_xyxy, name=o.name, meta=o.meta, score=o.score))
    return out


def augment(
    image: np.ndarray,
    objects: list[KeypointObject],
    rng: np.random.Generator,
    config: AugmentConfig = AugmentConfig(),
) -> tuple[np.ndarray, list[KeypointObject]]:
    """Augment one image and its objects (see the module docstring for the pipeline).

    Args:
        image: H×W (mono) or H×W×3 (BGR) uint8.
        objects: labels in pixel coordinates (pixel-centre convention).
        rng: the source of every random choice.
        config: probabilities and ranges.
    Returns:
        (new image of the same shape and dtype, new objects).
    """
    import cv2

    img = np.ascontiguousarray(image)
    one_channel = img.ndim == 3 and img.shape[2] == 1
    if one_channel:
        img = img[:, :, 0]
    h, w = img.shape[:2]
    M, flipped = sample_affine(rng, config, w, h)
    if (
        flipped
        or abs(M[0, 1]) > 1e-12
        or abs(M[0, 0] - 1) > 1e-12
        or abs(M[1, 1] - 1) > 1e-12
        or M[:, 2].any()
    ):
        if config.degrees == 0 and config.scale == 0 and config.translate == 0 and flipped:
            img = cv2.flip(img, 1)  # the same as warping by M, faster
        else:
            img = warp(img, M, config.border_value)
        objects = transform_objects(objects, M, w, h, flipped)
    else:
        objects = list(objects)
        img = img.copy()
    if config.hsv_h or config.hsv_s or config.hsv_v:
        gains = rng.uniform(-1, 1, 3) * (config.hsv_h, config.hsv_s, config.hsv_v) + 1
        img = apply_hsv(img, gains)
    if config.blur > 0 and rng.random() < config.blur:
        sigma = float(rng.uniform(0.3, config.blur_sigma))
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if config.noise > 0 and rng.random() < config.noise:
        std = float(rng.uniform(0, config.noise_std))
        # OpenCV's generator, seeded from rng (reproducible), is ~8× faster than numpy's normal
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        noise = np.empty(img.shape, np.int8)
        cv2.randn(noise, 0.0, std)  # type: ignore[call-overload]  # OpenCV takes scalar mean and std
        img = cv2.add(img, noise, dtype=cv2.CV_8U)
    if config.cutout > 0 and rng.random() < config.cutout:
        img = np.ascontiguousarray(img)
        objects = _cutout(img, objects, rng, config)
    return (img[:, :, None] if one_channel else img), objects


def mosaic(
    items: list[tuple[np.ndarray, list[KeypointObject]]],
    rng: np.random.Generator,
    config: AugmentConfig = AugmentConfig(),
) -> tuple[np.ndarray, list[KeypointObject]]:
    """Combine 4 images into one of the first one's size (Ultralytics-style mosaic, 4 quadrants).

    A random centre splits the canvas into 4 quadrants; image i is scaled by U(0.4, 0.6) and
    placed with its inner corner at the centre, cropped to its quadrant; keypoints outside their
    quadrant get v = 0. All images must have the same number of channels.
    """
    if len(items) != 4:
        raise ValueError(f"mosaic needs 4 images, got {len(items)}")
    h, w = items[0][0].shape[:2]
    canvas = np.full(items[0][0].shape, config.border_value, dtype=np.uint8)
    xc, yc = rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h
    out_objs: list[KeypointObject] = []
    quads = [(0, 0, xc, yc), (xc, 0, w, yc), (0, yc, xc, h), (xc, yc, w, h)]
    for i, ((img, objs), (x1, y1, x2, y2)) in enumerate(zip(items, quads, strict=True)):
        ih, iw = img.shape[:2]
        s = float(rng.uniform(0.4, 0.6)) * min(w / iw, h / ih)
        # the corner of the image that touches the centre (pixel-centre coordinates)
        ax = iw - 0.5 if i in (0, 2) else -0.5
        ay = ih - 0.5 if i in (0, 1) else -0.5
        # (ax, ay) lands on the centre (xc, yc) given in corner-origin coordinates
        M = np.array([[s, 0.0, (xc - 0.5) - s * ax], [0.0, s, (yc - 0.5) - s * ay]])
        tile = warp(img, M, config.border_value, (w, h))
        c0, c1 = int(round(x1)), int(round(x2))
        r0, r1 = int(round(y1)), int(round(y2))
        canvas[r0:r1, c0:c1] = tile[r0:r1, c0:c1]
        region = (c0 - 0.5, r0 - 0.5, c1 - 0.5, r1 - 0.5)
        out_objs += transform_objects(objs, M, w, h, False, region)
    return canvas, out_objs
