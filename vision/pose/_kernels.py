"""Small-N camera calls for the pose solvers: unprojection and projection with Jacobian of a few
points as plain Python floats.

The pose solvers handle 3 or 4 points per call. For the fisheye these are the compiled
Kannala–Brandt kernels of :mod:`agilesight.calib.kb4` (the same ones ``FisheyeCamera`` calls);
for the pinhole a few float operations; any other camera type falls back to its own methods.
``tests/vision/pose/test_kernels.py`` checks them against the camera's own ``unproject`` and
``project_jacobian``.

Convention: camera frame C is OpenCV's (x right, y down, z forward); pixels use the pixel-centre
convention of :mod:`agilesight.calib.camera`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agilesight.calib import kb4
from agilesight.calib.camera import Camera, FisheyeCamera, PinholeCamera

__all__ = [
    "MAX_DAMPING",
    "next_damping",
    "pixel_scale",
    "project",
    "project_jacobian",
    "rays_near_circle",
    "unproject",
]

Vec3 = tuple[float, float, float]
#: ``[u, v, du/dx, du/dy, du/dz, dv/dx, dv/dy, dv/dz]`` of one point.
Row8 = list[float]


def unproject(camera: Camera, uv: Sequence[tuple[float, float]]) -> list[Vec3 | None]:
    """Unit rays (camera frame) for pixels; ``None`` for a pixel outside the image circle.

    Args:
        camera: a :class:`FisheyeCamera`, :class:`PinholeCamera` or any object with ``unproject``.
        uv: N pixel coordinates ``(u, v)`` as Python floats.

    Returns:
        N rays ``(x, y, z)`` with unit norm, or ``None`` where the camera model has no ray.
    """
    if type(camera) is FisheyeCamera:
        rays = kb4.unproject(camera.kb4_params, camera.theta_max, np.array(uv, dtype=float).reshape(-1, 2))
        return [tuple(r) if r[2] == r[2] else None for r in rays.tolist()]
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        out: list[Vec3 | None] = []
        for u, v in uv:
            x = (u - cx) / fx
            y = (v - cy) / fy
            n = math.sqrt(x * x + y * y + 1.0)
            out.append((x / n, y / n, 1.0 / n) if math.isfinite(n) else None)
        return out
    rays = np.asarray(camera.unproject(np.asarray(uv, dtype=float).reshape(-1, 2)), dtype=float)
    return [tuple(map(float, r)) if np.isfinite(r).all() else None for r in rays]  # type: ignore[misc]


def project(camera: Camera, P: Sequence[Vec3]) -> list[tuple[float, float]]:
    """Pixels of camera-frame points (NaN where the model has none)."""
    if type(camera) is FisheyeCamera:
        return kb4.project(camera.kb4_params, np.array(P, dtype=float).reshape(-1, 3)).tolist()
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        return [(fx * x / z + cx, fy * y / z + cy) if z > 0 else (math.nan, math.nan) for x, y, z in P]
    uv = np.asarray(camera.project(np.asarray(P, dtype=float).reshape(-1, 3)), dtype=float)
    return [(float(a), float(b)) for a, b in uv]


def project_jacobian(camera: Camera, P: Sequence[Vec3]) -> list[Row8]:
    """Pixels and Jacobians d(u, v)/d(x, y, z) of camera-frame points.

    Returns:
        per point ``[u, v, du/dx, du/dy, du/dz, dv/dx, dv/dy, dv/dz]`` (NaN where the model has none).
    """
    if type(camera) is FisheyeCamera:
        return kb4.project_jacobian(camera.kb4_params, np.array(P, dtype=float).reshape(-1, 3)).tolist()
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        out = []
        for x, y, z in P:
            iz = 1.0 / z if z != 0 else math.nan
            out.append(
                [
                    fx * x * iz + cx,
                    fy * y * iz + cy,
                    fx * iz,
                    0.0,
                    -fx * x * iz * iz,
                    0.0,
                    fy * iz,
                    -fy * y * iz * iz,
                ]
            )
        return out
    uv, J = camera.project_jacobian(np.asarray(P, dtype=float).reshape(-1, 3))
    return np.concatenate([np.reshape(uv, (-1, 2)), np.reshape(J, (-1, 6))], axis=1).tolist()


def pixel_scale(camera: Camera, ray: Vec3) -> float:
    """Pixels per radian of view angle around a unit ray: the geometric mean of the radial
    (``f·θd'(θ)``) and tangential (``f·θd(θ)/sin θ``) magnifications; ``f = √(fx·fy)``."""
    if type(camera) is PinholeCamera:
        return math.sqrt(camera.fx * camera.fy)
    if type(camera) is not FisheyeCamera:
        # Any other model: the area magnification of its projection on the ray's tangent plane.
        r = np.asarray(ray, dtype=float)
        e1 = np.cross(r, [1.0, 0.0, 0.0] if abs(r[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(r, e1)
        _, J = camera.project_jacobian(r[None])
        det = float(np.linalg.det(np.column_stack([J[0] @ e1, J[0] @ e2])))
        return math.sqrt(abs(det)) if math.isfinite(det) and det != 0 else 1.0
    f = math.sqrt(camera.fx * camera.fy)
    th = math.acos(max(-1.0, min(1.0, ray[2])))
    g, dg = kb4.distortion(th, *camera.k)
    tang = g / math.sin(th) if th > 1e-9 else 1.0
    return f * math.sqrt(max(dg, 0.0) * tang)


def rays_near_circle(
    camera: Camera, uv: Sequence[tuple[float, float]], margin_px: float
) -> list[Vec3 | None]:
    """Like :func:`unproject`, but a pixel at most ``margin_px`` outside a fisheye's image circle
    (keypoint noise at the rim) gets the ray of the nearest point on the circle.

    Only the *initial* rays use this; the pixel-space refinement keeps the observed pixels.
    """
    rays = unproject(camera, uv)
    if None not in rays or type(camera) is not FisheyeCamera or margin_px <= 0:
        return rays
    td_max = camera.theta_d_max
    out = list(rays)
    for i, r in enumerate(rays):
        if r is not None:
            continue
        u, v = uv[i]
        xd = (u - camera.cx) / camera.fx
        yd = (v - camera.cy) / camera.fy
        td = math.sqrt(xd * xd + yd * yd)
        if not math.isfinite(td) or td <= 0:
            continue
        s = td_max / td * (1 - 1e-12)
        # Pixel distance from the circle along the radius.
        gap = math.hypot(xd * (1 - s) * camera.fx, yd * (1 - s) * camera.fy)
        if gap <= margin_px:
            out[i] = unproject(camera, [(camera.cx + xd * s * camera.fx, camera.cy + yd * s * camera.fy)])[0]
    return out


#: Levenberg–Marquardt gives up when the damping grows past this
MAX_DAMPING = 1e6


def next_damping(lam: float, accepted: bool) -> float:
    """The Levenberg–Marquardt damping after a step: towards Gauss–Newton (0) while steps are
    accepted, 1e-4 and then ×10 after each rejected one."""
    if accepted:
        return 0.0 if lam <= 1e-6 else lam * 0.1
    return 1e-4 if lam == 0.0 else lam * 10.0
