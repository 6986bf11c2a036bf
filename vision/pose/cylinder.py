"""Cylinder (vertical pole) position from its top, middle and bottom axis keypoints.

:func:`solve_cylinder` works from the exact bearing rays of the keypoints (the camera model's own
inversion, as for gates):

* **attitude known** (``R_W_C`` given, the pole vertical): the segment ``b + s·up`` with
  ``s = L, L/2, 0`` for top, middle, bottom that best fits the rays, by linear least squares on
  the perpendicular distances (``Σ (I − r rᵀ)(b + s up) = 0``, a 3×3 system); 2 of the 3 points
  suffice. Then Gauss–Newton on the pixel reprojection error over ``b`` (3 DoF).
* **attitude unknown**: the general collinear three-point solution — the middle point is the
  midpoint, ``λ_t r_t + λ_b r_b = 2 λ_m r_m``, solved in closed form and scaled to the known
  length; then Levenberg–Marquardt over ``b`` and the axis direction (5 DoF). This is poorly
  conditioned for a pole seen side-on from afar (only perspective tells its tilt), and the
  covariance says so.

Covariance: ``σ² (JᵀJ)⁻¹`` with ``J`` the Jacobian of the pixel residuals w.r.t. the parameters;
the 3×3 block of the base centre is returned. Without attitude the tilt is integrated out instead
of linearised (see :func:`_tilt_marginal_covariance`): far away the distance depends on it too
nonlinearly for ``σ² (JᵀJ)⁻¹`` to hold.

Convention: camera frame C is OpenCV's (x right, y down, z forward); ``p_C_base`` is the centre of
the base (the bottom keypoint, object frame origin of :mod:`agilesight.objects`) in the camera
frame, metres; ``axis_C`` the unit vector from base to top.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from agilesight.calib import kb4
from agilesight.calib.camera import Camera, FisheyeCamera
from agilesight.vision.pose import _kernels
from agilesight.vision.pose.gate import check_inputs

__all__ = ["CYLINDER_KEYPOINT_NAMES", "CylinderResult", "solve_cylinder"]

CYLINDER_KEYPOINT_NAMES: tuple[str, ...] = ("top", "middle", "bottom")


@dataclass(frozen=True, eq=False)
class CylinderResult:
    """Outcome of :func:`solve_cylinder`.

    Attributes:
        ok: whether a position was found; when False, ``reason`` says why and the arrays are None.
        reason: one line naming the failed check ('' when ok).
        p_C_base: (3,) base centre in the camera frame (metres).
        covariance: (3, 3) covariance of ``p_C_base`` (camera frame, m²).
        axis_C: (3,) unit axis from base to top in the camera frame (world up when the attitude
            was given).
        axis_covariance: (3, 3) covariance of ``axis_C`` (rank 2; zeros when the attitude was given).
        reprojection_error: RMS pixel distance over the used keypoints (px).
        residuals_px: (n_used, 2) projected − observed pixels of the used keypoints.
        method: 'vertical' (attitude known) or 'collinear' (general three-point solution).
        visible: which of top, middle, bottom were used.
        dof: 3 (vertical) or 5 (collinear).
        iterations: refinement iterations.
        sigma_px: the keypoint noise the covariance assumes.
    """

    ok: bool
    reason: str = ""
    p_C_base: np.ndarray | None = None
    covariance: np.ndarray | None = None
    axis_C: np.ndarray | None = None
    axis_covariance: np.ndarray | None = None
    reprojection_error: float = math.nan
    residuals_px: np.ndarray | None = None
    method: str = ""
    visible: tuple[bool, ...] = ()
    dof: int = 0
    iterations: int = 0
    sigma_px: float = math.nan
    length: float = math.nan

    @property
    def p_C_top(self) -> np.ndarray | None:
        """(3,) top of the axis in the camera frame, or None."""
        if self.p_C_base is None or self.axis_C is None:
            return None
        return self.p_C_base + self.length * self.axis_C


def _fail(reason: str, visible: tuple[bool, ...] = ()) -> CylinderResult:
    return CylinderResult(ok=False, reason=reason, visible=visible)


def _inv3(a: float, b: float, c: float, d: float, e: float, f: float) -> list[float] | None:
    """Inverse of the symmetric 3×3 ``[[a, b, c], [b, d, e], [c, e, f]]`` as 6 entries (same order)."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    if not (abs(det) > 1e-300 and math.isfinite(det)):
        return None
    i = 1.0 / det
    return [A * i, B * i, C * i, (a * f - c * c) * i, (b * c - a * e) * i, (a * d - b * b) * i]


def _vertical(
    camera: Camera,
    rays: list[tuple[float, float, float]],
    s: list[float],
    obs: list[tuple[float, float]],
    up: tuple[float, float, float],
    refine: bool,
    max_iterations: int,
    step_tol: float,
) -> tuple[list[float], list[float], list[float], float, int] | str:
    """Base centre, its normal matrix (6 entries), residuals, cost, iterations — or a reason."""
    ux, uy, uz = up
    # Σ A_i b = −Σ s_i A_i up, with A_i = I − r_i r_iᵀ.
    a = b = c = d = e = f = 0.0
    v0 = v1 = v2 = 0.0
    for (rx, ry, rz), si in zip(rays, s, strict=True):
        a += 1.0 - rx * rx
        b -= rx * ry
        c -= rx * rz
        d += 1.0 - ry * ry
        e -= ry * rz
        f += 1.0 - rz * rz
        ru = rx * ux + ry * uy + rz * uz
        v0 -= si * (ux - rx * ru)
        v1 -= si * (uy - ry * ru)
        v2 -= si * (uz - rz * ru)
    inv = _inv3(a, b, c, d, e, f)
    if inv is None:
        return "keypoint rays are degenerate (all along one line of sight)"
    i0, i1, i2, i3, i4, i5 = inv
    p = [i0 * v0 + i1 * v1 + i2 * v2, i1 * v0 + i3 * v1 + i4 * v2, i2 * v0 + i4 * v1 + i5 * v2]
    it = 0
    while True:
        pts = [(p[0] + si * ux, p[1] + si * uy, p[2] + si * uz) for si in s]
        a = b = c = d = e = f = g0 = g1 = g2 = 0.0
        res: list[float] = []
        for (u, v, j0, j1, j2, k0, k1, k2), (ou, ov) in zip(
            _kernels.project_jacobian(camera, pts), obs, strict=True
        ):
            ru, rv = u - ou, v - ov
            res.append(ru)
            res.append(rv)
            a += j0 * j0 + k0 * k0
            b += j0 * j1 + k0 * k1
            c += j0 * j2 + k0 * k2
            d += j1 * j1 + k1 * k1
            e += j1 * j2 + k1 * k2
            f += j2 * j2 + k2 * k2
            g0 += j0 * ru + k0 * rv
            g1 += j1 * ru + k1 * rv
            g2 += j2 * ru + k2 * rv
        cost = sum([x * x for x in res])
        if not math.isfinite(cost):
            return "keypoints put the pole behind the camera"
        if not refine or it >= max_iterations:
            break
        inv = _inv3(a, b, c, d, e, f)
        if inv is None:
            return "pole position unobservable (singular Jacobian)"
        i0, i1, i2, i3, i4, i5 = inv
        d0 = i0 * g0 + i1 * g1 + i2 * g2
        d1 = i1 * g0 + i3 * g1 + i4 * g2
        d2 = i2 * g0 + i4 * g1 + i5 * g2
        if d0 * g0 + d1 * g1 + d2 * g2 < step_tol:
            break
        p = [p[0] - d0, p[1] - d1, p[2] - d2]
        it += 1
    return p, [a, b, c, d, e, f], res, cost, it


def _tangent_basis(ax: Sequence[float]) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Two unit vectors completing the unit axis to a right-handed orthonormal basis."""
    a0, a1, a2 = ax
    if abs(a0) < 0.9:  # e1 = ax × e_x
        c0, c1, c2 = 0.0, a2, -a1
    else:  # e1 = ax × e_y
        c0, c1, c2 = -a2, 0.0, a0
    n = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    c0, c1, c2 = c0 / n, c1 / n, c2 / n
    return (c0, c1, c2), (a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0)


def _collinear_eval(
    camera: Camera,
    base: Sequence[float],
    axis: Sequence[float],
    s: np.ndarray,
    obs: np.ndarray,
) -> tuple[list[float], list[float], list[float], float, tuple]:
    """Normal matrix ``JᵀJ`` (15 upper-triangle entries, row-major) and gradient ``Jᵀr`` (5) over
    (δbase, δaxis in the tangent basis), residuals, cost, tangent basis; ``s`` (n,) the points'
    positions along the axis, ``obs`` (n, 2) their pixels (see
    :func:`agilesight.calib.kb4.line_normal_equations`)."""
    E = _tangent_basis(axis)
    e1, e2 = E
    if type(camera) is FisheyeCamera:
        out = kb4.line_normal_equations(camera.kb4_params, tuple(base), tuple(axis), s, obs, e1, e2)
    else:
        P = [(base[0] + si * axis[0], base[1] + si * axis[1], base[2] + si * axis[2]) for si in s.tolist()]
        pj = np.array(_kernels.project_jacobian(camera, P), dtype=float).reshape(-1, 8)
        out = kb4.line_normal_equations_rows(pj, s, obs, e1, e2)
    f = out.tolist()
    m = 20 + 2 * len(s)
    cost = f[m]
    return f[:15], f[15:20], f[20:m], cost if math.isfinite(cost) else math.inf, E


def _chol5_step(N: Sequence[float], damp: float, g: Sequence[float]) -> tuple | None:
    """Cholesky factor of the symmetric 5×5 ``N`` (15 upper entries, row-major) with its diagonal
    scaled by ``1 + damp``, and with it ``d = N⁻¹ g`` and ``gᵀN⁻¹g``: ``(factor, d, gᵀd)``, or None
    if ``N`` is not positive definite (as LAPACK's ``dpotrf``). The factor: the 10 sub-diagonal
    entries ``l10 l20 l21 l30 l31 l32 l40 l41 l42 l43`` then the 5 reciprocal diagonal entries."""
    n00, n01, n02, n03, n04, n11, n12, n13, n14, n22, n23, n24, n33, n34, n44 = N
    if damp:
        k = 1.0 + damp
        n00 *= k
        n11 *= k
        n22 *= k
        n33 *= k
        n44 *= k
    sqrt = math.sqrt
    if not n00 > 0.0:
        return None
    i0 = 1.0 / sqrt(n00)
    l10, l20, l30, l40 = n01 * i0, n02 * i0, n03 * i0, n04 * i0
    x = n11 - l10 * l10
    if not x > 0.0:
        return None
    i1 = 1.0 / sqrt(x)
    l21 = (n12 - l20 * l10) * i1
    l31 = (n13 - l30 * l10) * i1
    l41 = (n14 - l40 * l10) * i1
    x = n22 - l20 * l20 - l21 * l21
    if not x > 0.0:
        return None
    i2 = 1.0 / sqrt(x)
    l32 = (n23 - l30 * l20 - l31 * l21) * i2
    l42 = (n24 - l40 * l20 - l41 * l21) * i2
    x = n33 - l30 * l30 - l31 * l31 - l32 * l32
    if not x > 0.0:
        return None
    i3 = 1.0 / sqrt(x)
    l43 = (n34 - l40 * l30 - l41 * l31 - l42 * l32) * i3
    x = n44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
    if not (x > 0.0 and math.isfinite(x)):
        return None
    i4 = 1.0 / sqrt(x)
    g0, g1, g2, g3, g4 = g
    y0 = g0 * i0
    y1 = (g1 - l10 * y0) * i1
    y2 = (g2 - l20 * y0 - l21 * y1) * i2
    y3 = (g3 - l30 * y0 - l31 * y1 - l32 * y2) * i3
    y4 = (g4 - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) * i4
    d4 = y4 * i4
    d3 = (y3 - l43 * d4) * i3
    d2 = (y2 - l32 * d3 - l42 * d4) * i2
    d1 = (y1 - l21 * d2 - l31 * d3 - l41 * d4) * i1
    d0 = (y0 - l10 * d1 - l20 * d2 - l30 * d3 - l40 * d4) * i0
    return (
        (l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, i0, i1, i2, i3, i4),
        (d0, d1, d2, d3, d4),
        y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3 + y4 * y4,
    )


_ZERO5 = (0.0, 0.0, 0.0, 0.0, 0.0)


def _chol5_inverse(L: Sequence[float], scale: float) -> tuple[float, ...]:
    """``scale · N⁻¹`` (5×5 nested lists) from :func:`_chol5_step`'s factor: ``L⁻ᵀ L⁻¹``."""
    l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, i0, i1, i2, i3, i4 = L
    # W = L⁻¹ (lower triangular), column by column.
    w10 = -l10 * i0 * i1
    w20 = -(l20 * i0 + l21 * w10) * i2
    w21 = -l21 * i1 * i2
    w30 = -(l30 * i0 + l31 * w10 + l32 * w20) * i3
    w31 = -(l31 * i1 + l32 * w21) * i3
    w32 = -l32 * i2 * i3
    w40 = -(l40 * i0 + l41 * w10 + l42 * w20 + l43 * w30) * i4
    w41 = -(l41 * i1 + l42 * w21 + l43 * w31) * i4
    w42 = -(l42 * i2 + l43 * w32) * i4
    w43 = -l43 * i3 * i4
    s = scale
    c44 = s * i4 * i4
    c34 = s * w43 * i4
    c33 = s * (i3 * i3 + w43 * w43)
    c24 = s * w42 * i4
    c23 = s * (w32 * i3 + w42 * w43)
    c22 = s * (i2 * i2 + w32 * w32 + w42 * w42)
    c14 = s * w41 * i4
    c13 = s * (w31 * i3 + w41 * w43)
    c12 = s * (w21 * i2 + w31 * w32 + w41 * w42)
    c11 = s * (i1 * i1 + w21 * w21 + w31 * w31 + w41 * w41)
    c04 = s * w40 * i4
    c03 = s * (w30 * i3 + w40 * w43)
    c02 = s * (w20 * i2 + w30 * w32 + w40 * w42)
    c01 = s * (w10 * i1 + w20 * w21 + w30 * w31 + w40 * w41)
    c00 = s * (i0 * i0 + w10 * w10 + w20 * w20 + w30 * w30 + w40 * w40)
    return (c00, c01, c02, c03, c04, c11, c12, c13, c14, c22, c23, c24, c33, c34, c44)


def _collinear_solve(
    camera: Camera,
    rays: list[tuple[float, float, float]],
    length: float,
    obs: list[tuple[float, float]],
    refine: bool,
    max_iterations: int,
    step_tol: float,
) -> tuple[list[float], list[float], tuple, tuple, list[float], float, int] | str:
    """Base, axis, Cholesky factor of the 5×5 normal matrix (:func:`_chol5_step`), tangent basis
    ``(e1, e2)``, residuals, cost, iterations — or a reason."""
    (t0, t1, t2), (m0, m1, m2), (b0, b1, b2) = rays
    n0, n1, n2 = t1 * b2 - t2 * b1, t2 * b0 - t0 * b2, t0 * b1 - t1 * b0  # r_t × r_b
    nn = n0 * n0 + n1 * n1 + n2 * n2
    if nn < 1e-12:
        return "top and bottom rays are parallel (pole seen end-on)"
    # λ_t = 2 (r_m × r_b)·n/|n|², λ_b = 2 (r_t × r_m)·n/|n|².
    lt = 2.0 * ((m1 * b2 - m2 * b1) * n0 + (m2 * b0 - m0 * b2) * n1 + (m0 * b1 - m1 * b0) * n2) / nn
    lb = 2.0 * ((t1 * m2 - t2 * m1) * n0 + (t2 * m0 - t0 * m2) * n1 + (t0 * m1 - t1 * m0) * n2) / nn
    if not (lt > 0 and lb > 0):
        return "no collinear solution in front of the camera (middle keypoint not between top and bottom?)"
    s0, s1, s2 = lt * t0 - lb * b0, lt * t1 - lb * b1, lt * t2 - lb * b2
    sl = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if not sl > 1e-12:
        return "degenerate collinear solution"
    k = length / sl * lb
    base = [k * b0, k * b1, k * b2]
    axis = [s0 / sl, s1 / sl, s2 / sl]
    s = np.array([length, length / 2, 0.0])
    obs_a = np.array(obs, dtype=float)
    lam = 0.0
    it = 0
    N, g, res, cost, E = _collinear_eval(camera, base, axis, s, obs_a)
    L = None  # factor of the undamped normal matrix at the current pose
    while refine and it < max_iterations and math.isfinite(cost):
        it += 1
        step = _chol5_step(N, lam, g)
        if step is None:
            break
        F, d, dec = step
        if lam == 0:
            L = F
        if not math.isfinite(dec) or dec < step_tol:
            break
        (f0, f1, f2), (h0, h1, h2) = E
        d0, d1, d2, d3, d4 = d
        base_n = [base[0] - d0, base[1] - d1, base[2] - d2]
        x0 = axis[0] - d3 * f0 - d4 * h0
        x1 = axis[1] - d3 * f1 - d4 * h1
        x2 = axis[2] - d3 * f2 - d4 * h2
        na = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        axis_n = [x0 / na, x1 / na, x2 / na]
        N_n, g_n, res_n, cost_n, E_n = _collinear_eval(camera, base_n, axis_n, s, obs_a)
        accepted = cost_n < cost
        if accepted:
            base, axis, N, g, res, cost, E = base_n, axis_n, N_n, g_n, res_n, cost_n, E_n
            L = None
        lam = _kernels.next_damping(lam, accepted)
        if lam > _kernels.MAX_DAMPING:
            break
    if not math.isfinite(cost):
        return "keypoints put the pole behind the camera"
    if L is None:
        step = _chol5_step(N, 0.0, _ZERO5)
        if step is None:
            return "pole pose unobservable (singular Jacobian)"
        L = step[0]
    return base, axis, L, E, res, cost, it


def _linear_block(C: Sequence[float]) -> tuple[float, float, float, float, float, float]:
    """The base-centre block of the linearised covariance (entries 00 01 02 11 12 22) from the 15
    upper-triangle entries of the 5×5 one."""
    return (C[0], C[1], C[2], C[5], C[6], C[9])


_TILT_NODES = 6


@cache
def _hermite_pairs(k: int) -> tuple[tuple[float, float], ...]:
    """The nodes ``x ≥ 0`` of :func:`_hermite_nodes` with their weights, each standing for ``±x``
    (a node at 0, for odd ``k``, gets half its weight: it is counted for both signs)."""
    xs, ws = _hermite_nodes(k)
    return tuple((x, w if x > 0 else 0.5 * w) for x, w in zip(xs, ws, strict=True) if x >= 0)


@cache
def _hermite_nodes(k: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Gauss–Hermite nodes and weights (summing to 1) for a standard normal variable."""
    x, w = np.polynomial.hermite_e.hermegauss(k)
    return tuple(x.tolist()), tuple((w / w.sum()).tolist())


def _tilt_marginal_covariance(
    base: Sequence[float], axis: Sequence[float], C: Sequence[float], E: tuple, length: float
) -> tuple[float, float, float, float, float, float]:
    """Covariance (3×3) of the base centre of a collinear (attitude-free) solution, with the tilt
    of the pole towards the camera marginalised instead of linearised.

    Why: the image fixes the bearings of top and bottom well, but the tilt only through the
    midpoint's position along the pole's image, ``f = λ_t/(λ_t + λ_b)`` (λ: distances of top and
    bottom). Far away ``f`` is barely off ½ and its noise is as large as the whole range of
    plausible tilts, while the distance ``λ_b = L/|ρ r_t − r_b|`` (``ρ = f/(1−f)``) is a strongly
    curved function of it: flat at a side-on pole, steep at a tilted one. ``σ²(JᵀJ)⁻¹`` at the
    estimate then misstates the spread of the distance (NEES/dim 1.5–1.9 at 4–8 m, 0.5 px).

    How: the pixel noise is Gaussian, and so is the posterior in the near-linear measurement
    coordinates ``(r_t, r_b, f)`` (checked: mean Mahalanobis distance of the truth 1.00 per
    dimension). Its conditional mean given ``f`` is a line in those coordinates; along it the base
    is evaluated exactly at Gauss–Hermite nodes of ``f`` and the second moment about the estimate
    is summed (law of total covariance). Given ``f`` (the tilt), what is left is the bearing and
    image-length noise, whose effect on the base scales with its distance: the conditional
    covariance at the estimate, scaled by ``|b_k|²/|b̂|²`` per node.

    Prior: the nodes are weighted by a uniform prior on the pole's direction (uniform on the
    sphere, hence uniform in the in-plane tilt angle φ given the plane through the camera that
    holds the pole): weight ∝ ``dφ/df = |(I − a aᵀ) r_t| / (|ρ r_t − r_b| (1 − f)²)``. A prior
    flat in ``f`` instead would put as much weight on poles lying almost along the line of sight
    as on upright ones; near the camera (σ_f small) the two agree.

    The estimate itself is not changed: this is its mean squared error about it. Falls back to
    the linearised block when the quadrature has no valid node.

    Inputs: ``C`` the linearised 5×5 covariance of (δbase, δaxis in the tangent basis ``E`` =
    ``(e1, e2)``) as its 15 upper-triangle entries, row-major (:func:`_chol5_inverse`). Returns the
    entries 00 01 02 11 12 22 of the 3×3 result.
    """
    # Plain floats: numpy's per-call overhead dominates at 3-vectors and a few nodes.
    rays, f0, u, sf2 = _tilt_gradient(base, axis, C, E, length)
    if not (sf2 > 0.0 and math.isfinite(sf2)):
        return _linear_block(C)
    lb, r, o, _ = rays
    g_t, g_b = _ray_regression(rays, u, sf2, E, length)
    tot, s2, sa, sab, sbb = _tilt_quadrature(r, o, g_t, g_b, f0, math.sqrt(sf2), lb, length)
    if not (tot > 0.0 and math.isfinite(tot + sa + sab + sbb)):
        return _linear_block(C)
    x = _tilt_combine(C, u, sf2, r, g_b, lb, tot, s2, sa, sab, sbb)
    if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5]):
        return _linear_block(C)
    return x


def _tilt_gradient(
    base: Sequence[float], axis: Sequence[float], C: Sequence[float], E: tuple, length: float
) -> tuple[tuple, float, tuple[float, float, float, float, float], float]:
    """The midpoint fraction ``f`` of a collinear solution and its spread:
    ``((|b|, r_b, r_t, |t|), f, u = Cov(θ, f) (5,), Var f)`` (b, t: base and top) for the 5
    parameters θ of :func:`_tilt_marginal_covariance`."""
    sqrt = math.sqrt
    b0, b1, b2 = base
    a0, a1, a2 = axis
    (e00, e10, e20), (e01, e11, e21) = E
    t0, t1, t2 = b0 + length * a0, b1 + length * a1, b2 + length * a2
    lb = sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    lt = sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    r0, r1, r2 = b0 / lb, b1 / lb, b2 / lb  # r_b
    o0, o1, o2 = t0 / lt, t1 / lt, t2 / lt  # r_t
    rho = lt / lb
    f0 = rho / (1.0 + rho)
    # Gradient of f w.r.t. the 5 parameters (δbase, δaxis in the tangent basis E).
    c = 1.0 / ((1.0 + rho) * (1.0 + rho))
    q = lt / (lb * lb)
    cl = c * length / lb
    tf0 = c * (o0 / lb - q * r0)
    tf1 = c * (o1 / lb - q * r1)
    tf2 = c * (o2 / lb - q * r2)
    tf3 = cl * (o0 * e00 + o1 * e10 + o2 * e20)
    tf4 = cl * (o0 * e01 + o1 * e11 + o2 * e21)
    c00, c01, c02, c03, c04, c11, c12, c13, c14, c22, c23, c24, c33, c34, c44 = C
    ux = c00 * tf0 + c01 * tf1 + c02 * tf2 + c03 * tf3 + c04 * tf4
    uy = c01 * tf0 + c11 * tf1 + c12 * tf2 + c13 * tf3 + c14 * tf4
    uz = c02 * tf0 + c12 * tf1 + c22 * tf2 + c23 * tf3 + c24 * tf4
    u3 = c03 * tf0 + c13 * tf1 + c23 * tf2 + c33 * tf3 + c34 * tf4
    u4 = c04 * tf0 + c14 * tf1 + c24 * tf2 + c34 * tf3 + c44 * tf4
    sf2 = ux * tf0 + uy * tf1 + uz * tf2 + u3 * tf3 + u4 * tf4  # Cov(θ, f) = u, Var f
    return (lb, (r0, r1, r2), (o0, o1, o2), lt), f0, (ux, uy, uz, u3, u4), sf2


def _ray_regression(
    rays: tuple, u: tuple[float, float, float, float, float], sf2: float, E: tuple, length: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Regression of the rays on f along the conditional mean: ``(g_t, g_b)``, d(r_t)/df and
    d(r_b)/df (each orthogonal to its ray)."""
    lb, (r0, r1, r2), (o0, o1, o2), lt = rays
    ux, uy, uz, u3, u4 = u
    (e00, e10, e20), (e01, e11, e21) = E
    k = 1.0 / (lt * sf2)
    gx = (ux + length * (e00 * u3 + e01 * u4)) * k
    gy = (uy + length * (e10 * u3 + e11 * u4)) * k
    gz = (uz + length * (e20 * u3 + e21 * u4)) * k
    k = gx * o0 + gy * o1 + gz * o2
    g_t = (gx - k * o0, gy - k * o1, gz - k * o2)
    k = 1.0 / (lb * sf2)
    q0, q1, q2 = ux * k, uy * k, uz * k
    k = q0 * r0 + q1 * r1 + q2 * r2
    return g_t, (q0 - k * r0, q1 - k * r1, q2 - k * r2)


def _tilt_quadrature(
    r: tuple[float, float, float],
    o: tuple[float, float, float],
    g_t: tuple[float, float, float],
    g_b: tuple[float, float, float],
    f0: float,
    sf: float,
    lb: float,
    length: float,
) -> tuple[float, float, float, float, float]:
    """The prior-weighted sums over the Gauss–Hermite nodes of f: ``(Σw, Σw|b_k|², Σw ea²,
    Σw ea eb, Σw eb²)`` with ``d_k = b_k − b̂ = ea r_b + eb g_b``."""
    sqrt = math.sqrt
    r0, r1, r2 = r
    o0, o1, o2 = o
    v0, v1, v2 = g_t
    q0, q1, q2 = g_b
    # Along the line the rays are r_t + δf g_t and r_b + δf g_b normalised (g ⊥ r), so every node
    # needs only scalars: their norms, their dot product, |w| with w = ρ p − h (p, h the unit rays)
    # and the prior weight; the base b_k = L h/|w| = c_k (r_b + δf g_b) (c_k = L/(|w| |r_b + δf g_b|))
    # keeps d_k = b_k − b̂ in span{r_b, g_b}, so Σ wₖ dₖdₖᵀ takes three sums.
    Gt = v0 * v0 + v1 * v1 + v2 * v2
    Gb = q0 * q0 + q1 * q1 + q2 * q2
    P0 = o0 * r0 + o1 * r1 + o2 * r2
    P1 = o0 * q0 + o1 * q1 + o2 * q2 + v0 * r0 + v1 * r1 + v2 * r2
    P2 = v0 * q0 + v1 * q1 + v2 * q2
    tot = s2 = sa = sab = sbb = 0.0
    # The nodes come in pairs ±x (equal weights): their norms and the even part of p·h are shared.
    for x, w in _hermite_pairs(_TILT_NODES):
        df = x * sf
        df2 = df * df
        nh = sqrt(1.0 + df2 * Gb)
        nth = sqrt(1.0 + df2 * Gt) * nh
        pe = P0 + df2 * P2
        ck0 = length / nh
        for d in (df, -df):
            fk = f0 + d
            om = 1.0 - fk
            if fk > 0.0 and om > 0.0:
                ph = (pe + d * P1) / nth  # p · h
                rk = fk / om
                nw2 = rk * rk + 1.0 - 2.0 * rk * ph
                if nw2 > 0.0:
                    # |(I − a aᵀ) p| with a = w/|w| (the in-plane turn rate of the axis per unit ρ,
                    # times |w|): √(1 − (w·p)²/|w|²), w·p = ρ − p·h.
                    e = rk - ph
                    s = 1.0 - e * e / nw2
                    nw = sqrt(nw2)
                    wk = w * sqrt(s if s > 0.0 else 0.0) / (nw * om * om)
                    ck = ck0 / nw
                    ea = ck - lb  # d_k = ea r_b + eb g_b
                    eb = ck * d
                    tot += wk
                    s2 += wk / nw2  # |b_k|² / L²
                    wa = wk * ea
                    sa += wa * ea
                    sab += wa * eb
                    sbb += wk * eb * eb
    return tot, s2 * (length * length), sa, sab, sbb


def _tilt_combine(
    C: Sequence[float],
    u: tuple[float, float, float, float, float],
    sf2: float,
    r: tuple[float, float, float],
    q: tuple[float, float, float],
    lb: float,
    tot: float,
    s2: float,
    sa: float,
    sab: float,
    sbb: float,
) -> tuple[float, float, float, float, float, float]:
    """Entries 00 01 02 11 12 22 of ``Σ wₖ dₖdₖᵀ + scale · Cov(base | f)`` from the node sums."""
    r0, r1, r2 = r
    q0, q1, q2 = q
    ux, uy, uz = u[0], u[1], u[2]
    c00, c01, c02, c11, c12, c22 = C[0], C[1], C[2], C[5], C[6], C[9]
    m00 = sa * r0 * r0 + 2.0 * sab * r0 * q0 + sbb * q0 * q0
    m01 = sa * r0 * r1 + sab * (r0 * q1 + q0 * r1) + sbb * q0 * q1
    m02 = sa * r0 * r2 + sab * (r0 * q2 + q0 * r2) + sbb * q0 * q2
    m11 = sa * r1 * r1 + 2.0 * sab * r1 * q1 + sbb * q1 * q1
    m12 = sa * r1 * r2 + sab * (r1 * q2 + q1 * r2) + sbb * q1 * q2
    m22 = sa * r2 * r2 + 2.0 * sab * r2 * q2 + sbb * q2 * q2
    # C = Σ wₖ dₖdₖᵀ + scale · Cov(base | f), Cov(base | f) = lin − v vᵀ/σ_f² (v = Cov(base, f)).
    i = 1.0 / tot
    scale = s2 * i / (lb * lb)
    k = scale / sf2
    return (
        m00 * i + scale * c00 - k * ux * ux,
        m01 * i + scale * c01 - k * ux * uy,
        m02 * i + scale * c02 - k * ux * uz,
        m11 * i + scale * c11 - k * uy * uy,
        m12 * i + scale * c12 - k * uy * uz,
        m22 * i + scale * c22 - k * uz * uz,
    )


_ALL3 = (0, 1, 2)


def solve_cylinder(
    keypoints_px: np.ndarray,
    camera: Camera,
    length: float = 1.0,
    R_W_C: np.ndarray | None = None,
    sigma_px: float = 1.0,
    *,
    visible: np.ndarray | None = None,
    refine: bool = True,
    max_reprojection_error: float = 10.0,
    min_separation_px: float = 1.0,
    circle_margin_px: float = 2.0,
    max_iterations: int = 10,
) -> CylinderResult:
    """Base-centre position of a cylinder (pole) from its top, middle, bottom axis keypoints.

    Args:
        keypoints_px: (3, 2) pixels top, middle, bottom, or (3, 3) with a COCO visibility column
            (0 = missing); more rows (a padded 4th keypoint) are ignored. Missing points may be NaN.
        camera: a camera model of :mod:`agilesight.calib.camera`.
        length: pole length between top and bottom keypoints (metres).
        R_W_C: camera attitude (3×3, or a 4×4 ``T_W_C``), world z up: the pole is then taken to be
            vertical and 2 of the 3 keypoints suffice.
        sigma_px: keypoint noise (px, per coordinate) for the covariance.
        visible: optional (3,) bool mask of usable keypoints.
        refine: run the pixel-space refinement after the linear / closed-form solution.
        max_reprojection_error: fail above this RMS reprojection error (px).
        min_separation_px: fail if two keypoints are closer than this (px).
        circle_margin_px: keypoints up to this far outside a fisheye's image circle (noise at the
            rim) are accepted; farther out they fail.
        max_iterations: refinement iteration cap.

    Returns:
        :class:`CylinderResult`; bad input gives ``ok=False`` with the reason (no exception).
    """
    pts, vis, R_wc, err = check_inputs(keypoints_px, visible, 3, "length", length, sigma_px, R_W_C)
    if err:
        return _fail(err, vis)
    idx, obs, err = _used_keypoints(pts, vis, R_wc is not None)
    if not err:
        rays, err = _keypoint_rays(camera, obs, idx, min_separation_px, circle_margin_px)
    if err:
        return _fail(err, vis)
    n = len(idx)
    s_all = (length, length / 2, 0.0)
    if R_wc is not None:
        fit = _vertical_fit(
            camera, rays, [s_all[i] for i in idx], obs, R_wc, refine, max_iterations, sigma_px
        )
    else:
        fit = _collinear_fit(camera, rays, length, obs, refine, max_iterations, sigma_px)
    if isinstance(fit, str):
        return _fail(fit, vis)
    p, ax_l, covs, res, cost, it, method, dof = fit
    if not _in_front(p, ax_l, rays, idx, s_all):
        return _fail("solution puts the pole behind the camera", vis)
    rms = math.sqrt(cost / n)
    if not rms <= max_reprojection_error:
        return _fail(f"reprojection error {rms:.2f} px exceeds max_reprojection_error", vis)
    # One allocation for all the output arrays (disjoint views of it).
    buf = np.array([*p, *ax_l, *covs, *res])
    return CylinderResult(
        ok=True,
        reason="",
        p_C_base=buf[0:3],
        covariance=buf[6:15].reshape(3, 3),
        axis_C=buf[3:6],
        axis_covariance=buf[15:24].reshape(3, 3),
        reprojection_error=rms,
        residuals_px=buf[24:].reshape(n, 2),
        method=method,
        visible=vis,
        dof=dof,
        iterations=it,
        sigma_px=sigma_px,
        length=length,
    )


def _used_keypoints(
    pts: list, vis: tuple[bool, ...], attitude: bool
) -> tuple[Sequence[int], list[tuple[float, float]], str]:
    """The numbers and pixels of the usable keypoints, or a reason (last item) when too few are."""
    if None not in pts:  # the usual case: all three
        return _ALL3, pts, ""
    idx = [i for i in range(3) if vis[i]]
    n = len(idx)
    if n < (2 if attitude else 3):
        return idx, [], f"only {n} cylinder keypoints visible (need 3, or 2 with R_W_C)"
    return idx, [pts[i] for i in idx], ""


def _keypoint_rays(
    camera: Camera,
    obs: list[tuple[float, float]],
    idx: Sequence[int],
    min_separation_px: float,
    circle_margin_px: float,
) -> tuple[list, str]:
    """Unit rays of the keypoint pixels ``obs``, or ``([], reason)`` when two coincide or one lies
    outside the image circle."""
    n = len(obs)
    if n == 3:  # unrolled: all pairs far enough apart (squared distances), else the loop names them
        (u0, v0), (u1, v1), (u2, v2) = obs
        s2 = min_separation_px * min_separation_px
        du, dv, dw = u0 - u1, u1 - u2, u0 - u2
        ev, ew, ex = v0 - v1, v1 - v2, v0 - v2
        far = du * du + ev * ev >= s2 and dv * dv + ew * ew >= s2 and dw * dw + ex * ex >= s2
    else:
        far = False
    for a in range(0 if far else n):
        for b in range(a + 1, n):
            if math.hypot(obs[a][0] - obs[b][0], obs[a][1] - obs[b][1]) < min_separation_px:
                return [], (
                    f"cylinder keypoints {CYLINDER_KEYPOINT_NAMES[idx[a]]} and "
                    f"{CYLINDER_KEYPOINT_NAMES[idx[b]]} coincide"
                )
    rays = _kernels.rays_near_circle(camera, obs, circle_margin_px)
    for k, r in enumerate(rays if None in rays else ()):
        if r is None:
            u, v = obs[k]
            return [], (
                f"cylinder keypoint {CYLINDER_KEYPOINT_NAMES[idx[k]]} at ({u:.1f}, {v:.1f}) px is outside "
                "the image circle (by more than circle_margin_px)"
            )
    return rays, ""


def _vertical_fit(
    camera: Camera,
    rays: list,
    s: list[float],
    obs: list[tuple[float, float]],
    R_wc: np.ndarray,
    refine: bool,
    max_iterations: int,
    sigma_px: float,
) -> tuple | str:
    """The pole upright in the world (3 DoF): ``(base, axis, the 18 covariance entries of base
    and axis, residuals, cost, iterations, 'vertical', 3)``, or the reason it failed."""
    up = tuple(R_wc[2].tolist())
    step_tol = 1e-2 * sigma_px * sigma_px
    out = _vertical(camera, rays, s, obs, up, refine, max_iterations, step_tol)
    if isinstance(out, str):
        return out
    p, N, res, cost, it = out
    inv = _inv3(*N)
    if inv is None:
        return "pole position unobservable (singular Jacobian)"
    var = sigma_px * sigma_px
    i0, i1, i2, i3, i4, i5 = (x * var for x in inv)
    if not math.isfinite(cost + i0 + i1 + i2 + i3 + i4 + i5):
        return "solution is not finite"
    covs = [i0, i1, i2, i1, i3, i4, i2, i4, i5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    return p, up, covs, res, cost, it, "vertical", 3


def _collinear_fit(
    camera: Camera,
    rays: list,
    length: float,
    obs: list[tuple[float, float]],
    refine: bool,
    max_iterations: int,
    sigma_px: float,
) -> tuple | str:
    """The general three-point solution (5 DoF, the tilt marginalised in the base covariance):
    ``(base, axis, the 18 covariance entries of base and axis, residuals, cost, iterations,
    'collinear', 5)``, or the reason it failed."""
    step_tol = 1e-2 * sigma_px * sigma_px
    out = _collinear_solve(camera, rays, length, obs, refine, max_iterations, step_tol)
    if isinstance(out, str):
        return out
    p, ax_l, L5, E, res, cost, it = out
    C5 = _chol5_inverse(L5, sigma_px * sigma_px)
    c00, c01, c02, c11, c12, c22 = _tilt_marginal_covariance(p, ax_l, C5, E, length)
    if not math.isfinite(cost + c00 + c01 + c02 + c11 + c12 + c22):
        return "solution is not finite"
    # E C[3:, 3:] Eᵀ: the axis covariance (rank 2).
    (f0, f1, f2), (g0, g1, g2) = E
    s33, s34, s44 = C5[12], C5[13], C5[14]
    y0, y1, y2 = s33 * f0 + s34 * g0, s33 * f1 + s34 * g1, s33 * f2 + s34 * g2
    z0, z1, z2 = s34 * f0 + s44 * g0, s34 * f1 + s44 * g1, s34 * f2 + s44 * g2
    a01 = f0 * y1 + g0 * z1
    a02 = f0 * y2 + g0 * z2
    a12 = f1 * y2 + g1 * z2
    covs = [c00, c01, c02, c01, c11, c12, c02, c12, c22]
    covs += (f0 * y0 + g0 * z0, a01, a02, a01, f1 * y1 + g1 * z1, a12, a02, a12, f2 * y2 + g2 * z2)
    return p, ax_l, covs, res, cost, it, "collinear", 5


def _in_front(
    p: Sequence[float], ax_l: Sequence[float], rays: list, idx: Sequence[int], s_all: tuple
) -> bool:
    """Whether every used keypoint of the pole (base ``p``, axis ``ax_l``) lies in front of the
    camera along its ray."""
    px, py, pz = p
    ax, ay, az = ax_l
    if len(rays) == 3:  # unrolled for the usual case
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = rays
        length, h = s_all[0], s_all[1]
        return not (
            (px + length * ax) * x0 + (py + length * ay) * y0 + (pz + length * az) * z0 <= 0
            or (px + h * ax) * x1 + (py + h * ay) * y1 + (pz + h * az) * z1 <= 0
            or px * x2 + py * y2 + pz * z2 <= 0
        )
    for i, (rx, ry, rz) in zip(idx, rays, strict=True):
        si = s_all[i]
        if (px + si * ax) * rx + (py + si * ay) * ry + (pz + si * az) * rz <= 0:
            return False
    return True
