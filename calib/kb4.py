"""The Kannala–Brandt fisheye model (KB4, OpenCV's ``cv2.fisheye``): projection, its Jacobian and
its inverse, batched over points, compiled with numba. Every user of the model calls these —
:class:`~agilesight.calib.camera.FisheyeCamera`, the pose solvers, the renderers.

Model of a point ``(x, y, z)`` in the camera frame: ``ρ = √(x² + y²)``, ``θ = atan2(ρ, z)``,
``θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``, ``u = fx · θd · x/ρ + cx``, ``v = fy · θd · y/ρ + cy``
(for z > 0 exactly what ``cv2.fisheye.projectPoints`` computes with zero skew; unlike OpenCV it is
also defined beyond 90°). Near the optical axis (``ρ ≤ 1e-9 z``) the model is the pinhole
``u = fx · x/z + cx`` to first order and is evaluated so; a point on the backward axis, at the
centre or non-finite has no pixel (NaN).

Convention: camera frame C is OpenCV's (x right, y down, z forward); pixels use the pixel-centre
convention of :mod:`agilesight.calib.camera`. ``params`` is always the float64 array
``[fx, fy, cx, cy, k1, k2, k3, k4]`` (shape (8,)), as :attr:`FisheyeCamera.kb4_params` holds it.

Why compiled: the pose solvers call these on 3 or 4 points per iteration, where numpy's per-call
overhead (about a microsecond per ufunc) would dominate; numba runs the one loop below at the
speed of hand-unrolled code, for 3 points and for a million (the renderers' rays) alike.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["distortion", "project", "project_jacobian", "theta_max", "unproject"]

# Near the axis (ρ² ≤ 1e-18 z²) the pinhole limit replaces θd/ρ, which is 1/z to rounding there.
_AXIS = 1e-18


@njit(cache=True, nogil=True)
def distortion(theta, k1, k2, k3, k4):
    """``θd(θ)`` and its derivative ``θd'(θ)`` (scalars or arrays of θ, radians)."""
    t2 = theta * theta
    g = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    dg = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    return g, dg


@njit(cache=True, nogil=True)
def _scale(params, x, y, z):
    """``s = θd/ρ`` (so that ``u = fx·s·x + cx``) and the Jacobian terms ``a``, ``sz``:
    ``∂s/∂x = x·a``, ``∂s/∂y = y·a``, ``∂s/∂z = sz``, with ``a = θd'·z/(ρ²r²) − s/ρ²`` and
    ``sz = −θd'/r²`` (``r² = ρ² + z²``); ``ok`` False where the point has no pixel."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return math.nan, math.nan, math.nan, False
    rho2 = x * x + y * y
    zz = z * z
    if rho2 > _AXIS * zz and rho2 > 0.0:
        rho = math.sqrt(rho2)
        g, dg = distortion(math.atan2(rho, z), params[4], params[5], params[6], params[7])
        s = g / rho
        r2 = rho2 + zz
        return s, (dg * z / r2 - s) / rho2, -dg / r2, True
    if z > 0.0:
        s = 1.0 / z
        return s, 0.0, -s * s, True
    return math.nan, math.nan, math.nan, False


@njit(cache=True, nogil=True)
def project(params, P):
    """Pixels (N, 2) of camera-frame points ``P`` (N, 3); NaN rows where a point has no pixel."""
    n = P.shape[0]
    uv = np.empty((n, 2))
    fx, fy, cx, cy = params[0], params[1], params[2], params[3]
    for i in range(n):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        s, _, _, ok = _scale(params, x, y, z)
        if ok:
            uv[i, 0] = fx * s * x + cx
            uv[i, 1] = fy * s * y + cy
        else:
            uv[i, 0] = math.nan
            uv[i, 1] = math.nan
    return uv


@njit(cache=True, nogil=True)
def project_jacobian(params, P):
    """Pixels and Jacobians of camera-frame points ``P`` (N, 3), as one (N, 8) array of rows
    ``[u, v, ∂u/∂x, ∂u/∂y, ∂u/∂z, ∂v/∂x, ∂v/∂y, ∂v/∂z]`` (NaN rows where a point has no pixel)."""
    n = P.shape[0]
    out = np.empty((n, 8))
    fx, fy, cx, cy = params[0], params[1], params[2], params[3]
    for i in range(n):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        s, a, sz, ok = _scale(params, x, y, z)
        if not ok:
            out[i, :] = math.nan
            continue
        xya = x * y * a
        out[i, 0] = fx * s * x + cx
        out[i, 1] = fy * s * y + cy
        out[i, 2] = fx * (s + x * x * a)
        out[i, 3] = fx * xya
        out[i, 4] = fx * x * sz
        out[i, 5] = fy * xya
        out[i, 6] = fy * (s + y * y * a)
        out[i, 7] = fy * y * sz
    return out


@njit(cache=True, nogil=True)
def unproject(params, th_max, uv):
    """Unit rays (N, 3) of pixels ``uv`` (N, 2) by Newton inversion of ``θd(θ)`` on
    ``[0, th_max]``; NaN rows for pixels beyond ``θd(th_max)`` (outside the image circle)."""
    fx, fy, cx, cy = params[0], params[1], params[2], params[3]
    k1, k2, k3, k4 = params[4], params[5], params[6], params[7]
    td_lim = distortion(th_max, k1, k2, k3, k4)[0] * (1 + 1e-12)
    n = uv.shape[0]
    rays = np.empty((n, 3))
    for i in range(n):
        xd = (uv[i, 0] - cx) / fx
        yd = (uv[i, 1] - cy) / fy
        td = math.sqrt(xd * xd + yd * yd)
        if not td <= td_lim:  # also rejects NaN
            rays[i, :] = math.nan
            continue
        th = min(td, th_max)
        for _ in range(50):
            g, dg = distortion(th, k1, k2, k3, k4)
            step = (g - td) / dg
            th = min(max(th - step, 0.0), th_max)
            # Quadratic convergence: a step below 1e-12 rad leaves an error far below 1e-15 rad
            # (a tighter test can stall on rounding noise).
            if abs(step) < 1e-12:
                break
        sc = math.sin(th) / td if td > 1e-300 else 1.0
        x, y, z = xd * sc, yd * sc, math.cos(th)
        nr = math.sqrt(x * x + y * y + z * z)
        rays[i, 0] = x / nr
        rays[i, 1] = y / nr
        rays[i, 2] = z / nr
    return rays


def theta_max(k: tuple[float, float, float, float], limit: float) -> float:
    """Largest angle off the axis (radians, at most ``limit``) up to which ``θd(θ)`` increases:
    beyond it the model is not invertible (searched on a 20001-node grid)."""
    th = np.linspace(0.0, limit, 20001)
    _, d = distortion(th, *k)
    bad = np.nonzero(d <= 0)[0]
    return float(th[bad[0] - 1]) if len(bad) else float(limit)
