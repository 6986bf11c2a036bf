"""A small Levenberg–Marquardt for rigid poses seen through a camera (3–4 points, 4 or 6 DoF).

Per iteration one augmented product ``[J r]ᵀ[J r]`` from the compiled camera kernels
(:func:`agilesight.calib.kb4.pose_normal_equations`; other cameras through :mod:`._kernels`) and
a LAPACK Cholesky solve (``dposv``): at this size that is many times faster than
``scipy.optimize.least_squares``.

Convention: the pose is ``T_C_O`` (object → camera). Parameters:

* 6 DoF: ``[δt (3, camera frame, metres), δθ (3, rotation vector about camera axes)]`` with the
  update ``t ← t + δt``, ``R ← exp([δθ]×) R`` (a left perturbation in the camera frame).
* 4 DoF (object upright, camera attitude known): ``[δt (3), δψ]`` with
  ``R = R_C_W · Rz(ψ)``: the object rotates only about the world up axis ``up_C`` (camera frame).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dposv

from agilesight.calib import kb4
from agilesight.calib.camera import Camera, FisheyeCamera
from agilesight.vision.pose import _kernels

__all__ = ["LMOutcome", "exp_so3", "lm_pose", "matmul3", "pixel_residuals", "spd_inverse", "upright_R"]

Mat3 = list[list[float]]


def exp_so3(w0: float, w1: float, w2: float) -> Mat3:
    """Rotation matrix (nested lists) of the rotation vector ``(w0, w1, w2)`` (Rodrigues)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-24:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    return [
        [1.0 - b * (w1 * w1 + w2 * w2), -a * w2 + b * w0 * w1, a * w1 + b * w0 * w2],
        [a * w2 + b * w0 * w1, 1.0 - b * (w0 * w0 + w2 * w2), -a * w0 + b * w1 * w2],
        [-a * w1 + b * w0 * w2, a * w0 + b * w1 * w2, 1.0 - b * (w0 * w0 + w1 * w1)],
    ]


def matmul3(A: Mat3, B: Mat3) -> Mat3:
    """Product of two 3×3 nested-list matrices."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return [
        [
            a00 * b00 + a01 * b10 + a02 * b20,
            a00 * b01 + a01 * b11 + a02 * b21,
            a00 * b02 + a01 * b12 + a02 * b22,
        ],
        [
            a10 * b00 + a11 * b10 + a12 * b20,
            a10 * b01 + a11 * b11 + a12 * b21,
            a10 * b02 + a11 * b12 + a12 * b22,
        ],
        [
            a20 * b00 + a21 * b10 + a22 * b20,
            a20 * b01 + a21 * b11 + a22 * b21,
            a20 * b02 + a21 * b12 + a22 * b22,
        ],
    ]


def upright_R(frame_C_W: Sequence[Sequence[float]], psi: float) -> Mat3:
    """``R_C_O = R_C_W · Rz(ψ)`` from the world axes in the camera frame (rows ex, ey, up of ``R_W_C``)."""
    ex, ey, up = frame_C_W
    c, s = math.cos(psi), math.sin(psi)
    return [[c * ex[i] + s * ey[i], -s * ex[i] + c * ey[i], up[i]] for i in range(3)]


def _points(
    R: Mat3, t: Sequence[float], obj: Sequence[Sequence[float]] | np.ndarray
) -> list[tuple[float, float, float]]:
    r0, r1, r2 = R
    tx, ty, tz = t
    return [
        (
            r0[0] * a + r0[1] * b + r0[2] * c + tx,
            r1[0] * a + r1[1] * b + r1[2] * c + ty,
            r2[0] * a + r2[1] * b + r2[2] * c + tz,
        )
        for a, b, c in obj
    ]


def pixel_residuals(
    camera: Camera,
    R: Mat3,
    t: Sequence[float],
    obj: Sequence[Sequence[float]] | np.ndarray,
    obs: Sequence[tuple[float, float]] | np.ndarray,
) -> tuple[list[float], float]:
    """Residuals ``[u0 − ū0, v0 − v̄0, …]`` (px) of object points under ``(R, t)``; their sum of squares."""
    if type(camera) is FisheyeCamera:
        r, cost = kb4.pose_residuals(
            camera.kb4_params, np.array(R), np.array(t, dtype=float), _rows(obj, 3), _rows(obs, 2)
        )
        res = r.tolist()
    else:
        res = []
        for (u, v), (ou, ov) in zip(_kernels.project(camera, _points(R, t, obj)), obs, strict=True):
            res.append(u - ou)
            res.append(v - ov)
        cost = sum([x * x for x in res])
    return res, cost if math.isfinite(cost) else math.inf


def _rows(a: Sequence[Sequence[float]] | np.ndarray, dim: int) -> np.ndarray:
    """``a`` as a float (N, dim) array (no copy when it is one)."""
    return np.asarray(a, dtype=float).reshape(-1, dim)


_NO_AXIS = np.zeros(3)


def _eval(
    camera: Camera,
    R: Mat3,
    t: Sequence[float],
    obj: np.ndarray,
    obs: np.ndarray,
    up: np.ndarray | None,
) -> tuple[np.ndarray, list[float], float]:
    """``M = [J r]ᵀ[J r]`` (augmented normal matrix), residuals and cost at ``(R, t)``: the
    camera's projection Jacobian turned into pose rows by :func:`agilesight.calib.kb4.rows_normal_equations`
    (6 DoF, or 4 with ``up`` the world up axis in the camera frame). ``obj`` (N, 3), ``obs`` (N, 2)."""
    Ra = np.array(R)
    ta = np.array(t, dtype=float)
    six = up is None
    axis = _NO_AXIS if up is None else up
    if type(camera) is FisheyeCamera:
        M, r = kb4.pose_normal_equations(camera.kb4_params, Ra, ta, obj, obs, axis, six)
    else:
        q = obj @ Ra.T
        pj = np.array(_kernels.project_jacobian(camera, (q + ta).tolist()), dtype=float).reshape(-1, 8)
        M, r = kb4.rows_normal_equations(pj, q, obs, axis, six)
    cost = float(M[-1, -1])
    return M, r.tolist(), cost if math.isfinite(cost) else math.inf


_EYE = {k: np.eye(k) for k in (3, 4, 5, 6)}
_RHS = {k: np.hstack([np.zeros((k, 1)), np.eye(k)]) for k in (3, 4, 5, 6)}


def spd_inverse(A: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric positive-definite matrix (None if it is not SPD)."""
    n = len(A)
    _, x, info = dposv(A, _EYE[n] if n in _EYE else np.eye(n))
    return x if info == 0 and np.isfinite(x).all() else None


class LMOutcome(NamedTuple):
    """Result of :func:`lm_pose`: the pose, residuals (px), normal matrix ``JᵀJ`` and counts
    (a named tuple: cheaper to build than a dataclass, at ~100 µs per solve it counts)."""

    R: Mat3
    t: list[float]
    psi: float
    residuals: list[float]
    JtJ: np.ndarray
    cost: float
    iterations: int
    cost0: float
    JtJ_inv: np.ndarray | None = None  # (JᵀJ)⁻¹ when the last solve gave it (else compute it)


def lm_pose(
    camera: Camera,
    obj: Sequence[Sequence[float]],
    obs: Sequence[tuple[float, float]],
    R: Mat3,
    t: Sequence[float],
    *,
    frame_C_W: Sequence[Sequence[float]] | None = None,
    psi: float = 0.0,
    max_iterations: int = 10,
    step_tol: float = 1e-4,
    last_step_tol: float = 0.0,
) -> LMOutcome:
    """Minimise the pixel reprojection error of ``obj`` (object frame) against ``obs`` (px).

    Args:
        camera: camera model (see :mod:`._kernels`).
        obj: N object points (object frame).
        obs: N observed pixels.
        R, t: initial ``R_C_O`` (nested lists) and ``t_C_O``.
        frame_C_W: for 4-DoF upright refinement, the world axes x, y, z (up) expressed in the
            camera frame (the rows of ``R_W_C``); ``R`` is then ignored and ``R = R_C_W·Rz(psi)``.
        psi: initial yaw (4 DoF only).
        max_iterations: cap on accepted and rejected steps together (0: evaluate only).
        step_tol: stop when the Gauss–Newton step is below ``step_tol`` in the metric of the
            normal matrix (``δᵀJᵀJδ < step_tol``, px²): with ``step_tol = 1e-4·σ²`` a step of
            a hundredth of a standard deviation.
        last_step_tol: a Gauss–Newton step smaller than this (``δᵀJᵀJδ``, px²) is taken as the
            last one: Gauss–Newton converges quadratically, so the step after a sub-σ step is
            orders of magnitude smaller (measured: median 1e-4 σ², 99th percentile 0.09 σ² after
            a step below 1 σ²). The new pose is checked with a projection only, and ``JtJ`` is
            kept from the pose before that step (the Jacobian barely moves over a sub-σ step).

    Returns:
        :class:`LMOutcome`; ``JtJ`` is evaluated at the returned pose, or one sub-σ step before it
        (see ``last_step_tol``), for the covariance.
    """
    up = None if frame_C_W is None else np.array(frame_C_W[2], dtype=float)
    if up is not None:
        R = upright_R(frame_C_W, psi)  # type: ignore[arg-type]
    t = list(t)
    obj_a = _rows(obj, 3)
    obs_a = _rows(obs, 2)
    M, res, cost = _eval(camera, R, t, obj_a, obs_a, up)
    cost0 = cost
    n = M.shape[0] - 1
    # Right-hand sides [Jᵀr | I]: one Cholesky solve gives the step and (JᵀJ)⁻¹ for the covariance.
    rhs = _RHS[n]
    inv: np.ndarray | None = None  # (JᵀJ)⁻¹ at the pose M was evaluated at, when solved undamped
    lam = 0.0  # Gauss–Newton while steps are accepted; damping only after a rejected step
    it = 0
    while it < max_iterations and math.isfinite(cost):
        it += 1
        X, dl, dec = _solve_step(M, n, rhs, lam)
        if X is None:
            break
        if lam == 0.0:
            inv = X[:, 1:]
        if not math.isfinite(dec) or dec < step_tol:
            break
        R_new, t_new, psi_new = _stepped(R, t, psi, dl, frame_C_W)
        if lam == 0.0 and dec < last_step_tol:
            res_new, cost_new = pixel_residuals(camera, R_new, t_new, obj_a, obs_a)
            if cost_new < cost:
                R, t, psi, res, cost = R_new, t_new, psi_new, res_new, cost_new
                break
            lam = 1e-4
            continue
        M_new, res_new, cost_new = _eval(camera, R_new, t_new, obj_a, obs_a, up)
        accepted = cost_new < cost
        if accepted:
            R, t, psi, M, res, cost = R_new, t_new, psi_new, M_new, res_new, cost_new
            inv = None
        lam = _kernels.next_damping(lam, accepted)
        if lam > _kernels.MAX_DAMPING:
            break
    return LMOutcome(R, t, psi, res, M[:n, :n], cost, it, cost0, inv)


def _solve_step(
    M: np.ndarray, n: int, rhs: np.ndarray, lam: float
) -> tuple[np.ndarray | None, list[float], float]:
    """``(X = A⁻¹ [Jᵀr | I], d = X[:, 0] as a list, δᵀAδ)`` by Cholesky, with ``A = JᵀJ`` and
    ``Jᵀr`` the blocks of the augmented product ``M`` (the diagonal of ``A`` scaled by ``1 + lam``
    when damped); ``(None, [], nan)`` when ``A`` is not positive definite."""
    A = M[:n, :n]
    g = M[:n, n]
    B = rhs.copy()
    B[:, 0] = g
    if lam > 0.0:
        A = A.copy()
        A.flat[:: n + 1] *= 1.0 + lam
    _, X, info = dposv(A, B)  # A·d = Jᵀr; the step is −d
    if info != 0:
        return None, [], math.nan
    d = X[:, 0]
    return X, d.tolist(), float(g @ d)


def _stepped(
    R: Mat3, t: list[float], psi: float, dl: list[float], frame_C_W: Sequence[Sequence[float]] | None
) -> tuple[Mat3, list[float], float]:
    """The pose after the step ``−d`` (6 DoF, or 4 DoF about world up when ``frame_C_W`` is given)."""
    t_new = [t[0] - dl[0], t[1] - dl[1], t[2] - dl[2]]
    if frame_C_W is None:
        return matmul3(exp_so3(-dl[3], -dl[4], -dl[5]), R), t_new, psi
    psi_new = psi - dl[3]
    return upright_R(frame_C_W, psi_new), t_new, psi_new
