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

Besides the Jacobian w.r.t. the point, the pose solvers' normal equations are here: of a rigid
pose (:func:`pose_normal_equations`, 6 or 4 DoF) and of a pole's axis (:func:`line_normal_equations`);
their ``*_rows`` forms take any camera model's projection rows.

Why compiled: the pose solvers call these on 3 or 4 points per iteration, where numpy's per-call
overhead (about a microsecond per ufunc) would dominate; numba runs the one loop below at the
speed of hand-unrolled code, for 3 points and for a million (the renderers' rays) alike. The
compiled code is cached on disk (``cache=True``, in ``__pycache__``); numba invalidates that cache
per source file, which is why every compiled function that calls another lives in this one file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "distortion",
    "line_normal_equations",
    "line_normal_equations_rows",
    "pose_normal_equations",
    "pose_residuals",
    "project",
    "project_jacobian",
    "rows_normal_equations",
    "theta_max",
    "unproject",
]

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
        rho = math.hypot(x, y)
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


@njit(cache=True, nogil=True)
def _rigid(R, t, obj):
    """``q = R·c`` and ``P = q + t`` (N, 3) of object points ``obj`` (N, 3)."""
    n = obj.shape[0]
    q = np.empty((n, 3))
    P = np.empty((n, 3))
    for i in range(n):
        c0, c1, c2 = obj[i, 0], obj[i, 1], obj[i, 2]
        for r in range(3):
            v = R[r, 0] * c0 + R[r, 1] * c1 + R[r, 2] * c2
            q[i, r] = v
            P[i, r] = v + t[r]
    return q, P


@njit(cache=True, nogil=True)
def rows_normal_equations(pj, q, obs, up, six):
    """``M = [J r]ᵀ[J r]`` and the residuals ``r`` (2N,) ``[u0 − ū0, v0 − v̄0, …]`` of a rigid pose
    from the projection rows ``pj`` (N, 8, as :func:`project_jacobian`) of its points ``R·c + t``,
    ``q = R·c`` (N, 3) and the observed pixels ``obs`` (N, 2). Any camera model's rows will do.

    Pose parameters (the Jacobian ``J`` w.r.t. them): ``six`` — ``[δt, δθ]`` with ``t ← t + δt``,
    ``R ← exp([δθ]×) R`` (left perturbation, camera frame): row ``[a, q × a]`` for a projection
    row ``a = ∂u/∂P``; else ``[δt, δψ]``, a turn about the unit axis ``up`` (3,): ``[a, a·(up × q)]``.
    ``M`` is (7, 7) or (5, 5); its last diagonal entry is the cost ``Σ r²``.
    """
    n = pj.shape[0]
    m = 7 if six else 5
    Jr = np.empty((2 * n, m))
    ux, uy, uz = up[0], up[1], up[2]
    for i in range(n):
        a0, a1, a2, b0, b1, b2 = pj[i, 2], pj[i, 3], pj[i, 4], pj[i, 5], pj[i, 6], pj[i, 7]
        qx, qy, qz = q[i, 0], q[i, 1], q[i, 2]
        ja = Jr[2 * i]
        jb = Jr[2 * i + 1]
        ja[0], ja[1], ja[2] = a0, a1, a2
        jb[0], jb[1], jb[2] = b0, b1, b2
        if six:
            ja[3], ja[4], ja[5] = qy * a2 - qz * a1, qz * a0 - qx * a2, qx * a1 - qy * a0
            jb[3], jb[4], jb[5] = qy * b2 - qz * b1, qz * b0 - qx * b2, qx * b1 - qy * b0
        else:
            dx, dy, dz = uy * qz - uz * qy, uz * qx - ux * qz, ux * qy - uy * qx
            ja[3] = a0 * dx + a1 * dy + a2 * dz
            jb[3] = b0 * dx + b1 * dy + b2 * dz
        ja[m - 1] = pj[i, 0] - obs[i, 0]
        jb[m - 1] = pj[i, 1] - obs[i, 1]
    M = np.empty((m, m))
    for j in range(m):
        for k in range(j, m):
            acc = 0.0
            for i in range(2 * n):
                acc += Jr[i, j] * Jr[i, k]
            M[j, k] = acc
            M[k, j] = acc
    return M, Jr[:, m - 1].copy()


@njit(cache=True, nogil=True)
def pose_normal_equations(params, R, t, obj, obs, up, six):
    """:func:`rows_normal_equations` of the object points ``obj`` (N, 3) under the rigid pose
    ``R`` (3, 3), ``t`` (3,) seen through this camera model: the Jacobian of the projection
    w.r.t. the pose, as the pose solvers' normal equations."""
    q, P = _rigid(R, t, obj)
    return rows_normal_equations(project_jacobian(params, P), q, obs, up, six)


@njit(cache=True, nogil=True)
def pose_residuals(params, R, t, obj, obs):
    """Residuals (2N,) ``[u0 − ū0, v0 − v̄0, …]`` of ``obj`` under ``(R, t)`` and their sum of squares."""
    _, P = _rigid(R, t, obj)
    uv = project(params, P)
    n = uv.shape[0]
    res = np.empty(2 * n)
    cost = 0.0
    for i in range(n):
        ru = uv[i, 0] - obs[i, 0]
        rv = uv[i, 1] - obs[i, 1]
        res[2 * i] = ru
        res[2 * i + 1] = rv
        cost += ru * ru + rv * rv
    return res, cost


@njit(cache=True, nogil=True)
def line_normal_equations_rows(pj, s, obs, e1, e2):
    """Normal equations of points ``b + sᵢ·x`` on a line (a pole's axis) from their projection
    rows ``pj`` (N, 8, as :func:`project_jacobian`), positions ``s`` (N,) along the unit axis ``x``
    and observed pixels ``obs`` (N, 2). Parameters: ``δb`` (3) and ``δx`` in the tangent basis
    ``e1``, ``e2`` of ``x`` (2): a projection row ``a`` gives ``[a, sᵢ a·e1, sᵢ a·e2]``.

    Returns one flat array: the 15 upper-triangle entries of ``JᵀJ`` (row-major), ``Jᵀr`` (5),
    the residuals ``r`` (2N, ``[u0 − ū0, v0 − v̄0, …]``) and ``Σ r²``.
    """
    n = pj.shape[0]
    out = np.zeros(21 + 2 * n)
    j = np.empty(5)
    for i in range(n):
        si = s[i]
        for c in range(2):
            a0, a1, a2 = pj[i, 2 + 3 * c], pj[i, 3 + 3 * c], pj[i, 4 + 3 * c]
            r = pj[i, c] - obs[i, c]
            j[0], j[1], j[2] = a0, a1, a2
            j[3] = si * (a0 * e1[0] + a1 * e1[1] + a2 * e1[2])
            j[4] = si * (a0 * e2[0] + a1 * e2[1] + a2 * e2[2])
            k = 0
            for p in range(5):
                jp = j[p]
                for q in range(p, 5):
                    out[k] += jp * j[q]
                    k += 1
                out[15 + p] += jp * r
            out[20 + 2 * i + c] = r
            out[20 + 2 * n] += r * r
    return out


@njit(cache=True, nogil=True)
def line_normal_equations(params, base, axis, s, obs, e1, e2):
    """:func:`line_normal_equations_rows` of the points ``base + sᵢ·axis`` (``base``, ``axis``:
    3-tuples, camera frame) seen through this camera model."""
    n = s.shape[0]
    P = np.empty((n, 3))
    for i in range(n):
        for r in range(3):
            P[i, r] = base[r] + s[i] * axis[r]
    return line_normal_equations_rows(project_jacobian(params, P), s, obs, e1, e2)


def theta_max(k: tuple[float, float, float, float], limit: float) -> float:
    """Largest angle off the axis (radians, at most ``limit``) up to which ``θd(θ)`` increases:
    beyond it the model is not invertible (searched on a 20001-node grid)."""
    th = np.linspace(0.0, limit, 20001)
    _, d = distortion(th, *k)
    bad = np.nonzero(d <= 0)[0]
    return float(th[bad[0] - 1]) if len(bad) else float(limit)
