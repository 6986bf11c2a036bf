"""Small-N camera kernels for the pose solvers: exact unprojection and projection with Jacobian.

The pose solvers handle 3 or 4 points per call; numpy's per-call overhead (about a microsecond
per ufunc) dominates at that size, so for the two camera models of :mod:`agilesight.calib.camera`
these kernels evaluate the *same formulas* (Kannala-Brandt θd(θ) polynomial, Newton inversion of
θd, the analytic Jacobian of :meth:`FisheyeCamera.project_jacobian`) in plain Python floats.
``tests/vision/pose/test_kernels.py`` checks them against the camera's own ``unproject`` and
``project_jacobian`` to 1e-12. Any other camera type falls back to its own methods.

Convention: camera frame C is OpenCV's (x right, y down, z forward); pixels use the pixel-centre
convention of :mod:`agilesight.calib.camera`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agilesight.calib.camera import FisheyeCamera, PinholeCamera

__all__ = ["pixel_scale", "project", "project_jacobian", "rays_near_circle", "unproject"]

Vec3 = tuple[float, float, float]
Jac23 = tuple[float, float, float, float, float, float]


def unproject(camera: object, uv: Sequence[tuple[float, float]]) -> list[Vec3 | None]:
    """Unit rays (camera frame) for pixels; ``None`` for a pixel outside the image circle.

    Args:
        camera: a :class:`FisheyeCamera`, :class:`PinholeCamera` or any object with ``unproject``.
        uv: N pixel coordinates ``(u, v)`` as Python floats.

    Returns:
        N rays ``(x, y, z)`` with unit norm, or ``None`` where the camera model has no ray.
    """
    if type(camera) is FisheyeCamera:
        return _unproject_fisheye(camera, uv)
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        out: list[Vec3 | None] = []
        for u, v in uv:
            x = (u - cx) / fx
            y = (v - cy) / fy
            n = math.sqrt(x * x + y * y + 1.0)
            out.append((x / n, y / n, 1.0 / n) if math.isfinite(n) else None)
        return out
    rays = np.asarray(camera.unproject(np.asarray(uv, dtype=float).reshape(-1, 2)), dtype=float)  # type: ignore[attr-defined]
    return [tuple(map(float, r)) if np.isfinite(r).all() else None for r in rays]  # type: ignore[misc]


_INVERSE_TABLES: dict[tuple, tuple[float, list[float], list[float]]] = {}
_TABLE_SIZE = 512


def _inverse_table(
    k: tuple[float, float, float, float], th_max: float, td_max: float
) -> tuple[float, list[float], list[float]]:
    """θ and dθ/dθd at ``_TABLE_SIZE + 1`` uniform θd nodes over ``[0, td_max]`` (cached per model):
    cubic Hermite interpolation of it starts Newton within ~1e-9 rad, so one step is exact."""
    key = (k, th_max)
    tab = _INVERSE_TABLES.get(key)
    if tab is not None:
        return tab
    k1, k2, k3, k4 = k
    tds = np.linspace(0.0, td_max, _TABLE_SIZE + 1)
    th = np.minimum(tds, th_max)
    for _ in range(60):  # vectorised Newton to machine precision
        t2 = th * th
        g = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        th = np.clip(th - (g - tds) / dg, 0.0, th_max)
    t2 = th * th
    dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    tab = (_TABLE_SIZE / td_max, th.tolist(), (1.0 / np.maximum(dg, 1e-12)).tolist())
    if len(_INVERSE_TABLES) < 256:
        _INVERSE_TABLES[key] = tab
    return tab


_FISHEYE_CONSTANTS: dict[int, tuple] = {}


def _fisheye_constants(cam: FisheyeCamera) -> tuple:
    """Per-camera constants of the unprojection (cached by identity; the camera is frozen and the
    cache holds it, so its id cannot be reused while cached)."""
    c = _FISHEYE_CONSTANTS.get(id(cam))
    if c is not None and c[0] is cam:
        return c
    k1, k2, k3, k4 = cam.k
    th_max = cam.theta_max
    t2 = th_max * th_max
    td_max = th_max * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    inv_h, tab_th, tab_d = _inverse_table(cam.k, th_max, td_max)
    c = (
        cam,
        cam.fx,
        cam.fy,
        cam.cx,
        cam.cy,
        k1,
        k2,
        k3,
        k4,
        th_max,
        td_max * (1 + 1e-12),
        inv_h,
        tab_th,
        tab_d,
        3 * k1,
        5 * k2,
        7 * k3,
        9 * k4,
    )
    if len(_FISHEYE_CONSTANTS) >= 64:
        _FISHEYE_CONSTANTS.clear()
    _FISHEYE_CONSTANTS[id(cam)] = c
    return c


def _unproject_fisheye(cam: FisheyeCamera, uv: Sequence[tuple[float, float]]) -> list[Vec3 | None]:
    _, fx, fy, cx, cy, k1, k2, k3, k4, th_max, td_lim, inv_h, tab_th, tab_d, c1, c2, c3, c4 = (
        _fisheye_constants(cam)
    )
    h = 1.0 / inv_h
    sqrt = math.sqrt
    out: list[Vec3 | None] = []
    for u, v in uv:
        xd = (u - cx) / fx
        yd = (v - cy) / fy
        td = sqrt(xd * xd + yd * yd)
        if not td <= td_lim:  # also rejects NaN
            out.append(None)
            continue
        # Cubic Hermite interpolation of θ(θd) from the table, then Newton on θd(θ) = θd.
        f = td * inv_h
        i = int(f)
        if i >= _TABLE_SIZE:
            i = _TABLE_SIZE - 1
        f -= i
        f2 = f * f
        f3 = f2 * f
        th = (
            (2 * f3 - 3 * f2 + 1) * tab_th[i]
            + (f3 - 2 * f2 + f) * h * tab_d[i]
            + (-2 * f3 + 3 * f2) * tab_th[i + 1]
            + (f3 - f2) * h * tab_d[i + 1]
        )
        if not 0.0 <= th <= th_max:
            th = td if td < th_max else th_max
        for _ in range(50):
            t2 = th * th
            g = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            dg = 1 + t2 * (c1 + t2 * (c2 + t2 * (c3 + t2 * c4)))
            step = (g - td) / dg
            th -= step
            if th < 0.0:
                th = 0.0
            elif th > th_max:
                th = th_max
            # Newton is quadratic with |θd''/2θd'| < 1 here: after a step below 3e-8 the error is
            # below 1e-15.
            if abs(step) < 3e-8:
                break
        # (sin θ · (xd, yd)/θd, cos θ) has unit norm to rounding: no normalisation needed.
        sc = math.sin(th) / td if td > 1e-300 else 1.0
        out.append((xd * sc, yd * sc, math.cos(th)))
    return out


def project(camera: object, P: Sequence[Vec3]) -> list[tuple[float, float]]:
    """Pixels of camera-frame points (NaN where the model has none)."""
    if type(camera) is FisheyeCamera:
        return [uvj[0] for uvj in _pj_fisheye(camera, P, False)]
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        return [(fx * x / z + cx, fy * y / z + cy) if z > 0 else (math.nan, math.nan) for x, y, z in P]
    uv = np.asarray(camera.project(np.asarray(P, dtype=float).reshape(-1, 3)), dtype=float)  # type: ignore[attr-defined]
    return [(float(a), float(b)) for a, b in uv]


def project_jacobian(camera: object, P: Sequence[Vec3]) -> list[tuple[tuple[float, float], Jac23]]:
    """Pixels and Jacobians d(u, v)/d(x, y, z) of camera-frame points.

    Returns:
        per point ``((u, v), (du/dx, du/dy, du/dz, dv/dx, dv/dy, dv/dz))``.
    """
    if type(camera) is FisheyeCamera:
        return _pj_fisheye(camera, P, True)  # type: ignore[return-value]
    if type(camera) is PinholeCamera:
        fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
        out = []
        for x, y, z in P:
            iz = 1.0 / z if z != 0 else math.nan
            out.append(
                (
                    (fx * x * iz + cx, fy * y * iz + cy),
                    (fx * iz, 0.0, -fx * x * iz * iz, 0.0, fy * iz, -fy * y * iz * iz),
                )
            )
        return out
    uv, J = camera.project_jacobian(np.asarray(P, dtype=float).reshape(-1, 3))  # type: ignore[attr-defined]
    return [((float(a[0]), float(a[1])), tuple(map(float, j.reshape(6)))) for a, j in zip(uv, J, strict=True)]  # type: ignore[misc]


def _pj_fisheye(cam: FisheyeCamera, P: Sequence[Vec3], jac: bool) -> list:
    """KB4 projection (and its Jacobian) of a few points, the formulas of ``FisheyeCamera``.

    With ``s = θd(θ)/ρ``: ``u = fx·s·x + cx``; ``∂s/∂x = x·a``, ``∂s/∂y = y·a`` with
    ``a = θd'·z/(ρ²r²) − s/ρ²``, and ``∂s/∂z = −θd'/r²`` (r² = ρ² + z²).
    """
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    k1, k2, k3, k4 = cam.k
    out = []
    for x, y, z in P:
        rho2 = x * x + y * y
        r2 = rho2 + z * z
        if rho2 > 1e-18 * z * z and rho2 > 0.0:
            rho = math.sqrt(rho2)
            th = math.atan2(rho, z)
            t2 = th * th
            g = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            s = g / rho
            if jac:
                dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
                a = (dg * z / r2 - s) / rho2
                sz = -dg / r2
        elif z > 0.0:
            # On the axis the model is a pinhole to first order.
            s = 1.0 / z
            a = 0.0
            sz = -s * s
        else:
            out.append(((math.nan, math.nan), (math.nan,) * 6))
            continue
        uv = (fx * s * x + cx, fy * s * y + cy)
        if jac:
            xya = x * y * a
            out.append(
                (
                    uv,
                    (
                        fx * (s + x * x * a),
                        fx * xya,
                        fx * x * sz,
                        fy * xya,
                        fy * (s + y * y * a),
                        fy * y * sz,
                    ),
                )
            )
        else:
            out.append((uv, None))
    return out


def pixel_scale(camera: object, ray: Vec3) -> float:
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
        _, J = camera.project_jacobian(r[None])  # type: ignore[attr-defined]
        det = float(np.linalg.det(np.column_stack([J[0] @ e1, J[0] @ e2])))
        return math.sqrt(abs(det)) if math.isfinite(det) and det != 0 else 1.0
    f = math.sqrt(camera.fx * camera.fy)
    k1, k2, k3, k4 = camera.k
    th = math.acos(max(-1.0, min(1.0, ray[2])))
    t2 = th * th
    g = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    tang = g / math.sin(th) if th > 1e-9 else 1.0
    return f * math.sqrt(max(dg, 0.0) * tang)


def rays_near_circle(
    camera: object, uv: Sequence[tuple[float, float]], margin_px: float
) -> list[Vec3 | None]:
    """Like :func:`unproject`, but a pixel at most ``margin_px`` outside a fisheye's image circle
    (keypoint noise at the rim) gets the ray of the nearest point on the circle.

    Only the *initial* rays use this; the pixel-space refinement keeps the observed pixels.
    """
    rays = unproject(camera, uv)
    if None not in rays or type(camera) is not FisheyeCamera or margin_px <= 0:
        return rays
    k1, k2, k3, k4 = camera.k
    th = camera.theta_max
    t2 = th * th
    td_max = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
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
