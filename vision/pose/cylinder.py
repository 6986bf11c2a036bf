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
from scipy.linalg.lapack import dposv

from agilesight.vision.pose import _kernels
from agilesight.vision.pose._lm import spd_inverse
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
    camera: object,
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
        for ((u, v), (j0, j1, j2, k0, k1, k2)), (ou, ov) in zip(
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


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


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
    camera: object,
    base: Sequence[float],
    axis: Sequence[float],
    s: Sequence[float],
    obs: list[tuple[float, float]],
) -> tuple[np.ndarray, list[float], float, tuple]:
    """``[J r]ᵀ[J r]`` (6×6) over (base, δaxis in the tangent basis), residuals, cost, basis."""
    e1, e2 = _tangent_basis(axis)
    p0, p1, p2 = base
    x0, x1, x2 = axis
    f0, f1, f2 = e1
    g0, g1, g2 = e2
    P = [(p0 + si * x0, p1 + si * x1, p2 + si * x2) for si in s]
    rows: list[float] = []
    res: list[float] = []
    for ((u, v), (a0, a1, a2, b0, b1, b2)), si, (ou, ov) in zip(
        _kernels.project_jacobian(camera, P), s, obs, strict=True
    ):
        ru, rv = u - ou, v - ov
        res.append(ru)
        res.append(rv)
        rows += (
            a0,
            a1,
            a2,
            si * (a0 * f0 + a1 * f1 + a2 * f2),
            si * (a0 * g0 + a1 * g1 + a2 * g2),
            ru,
            b0,
            b1,
            b2,
            si * (b0 * f0 + b1 * f1 + b2 * f2),
            si * (b0 * g0 + b1 * g1 + b2 * g2),
            rv,
        )
    Jr = np.array(rows)
    Jr.shape = (len(res), 6)
    M = Jr.T @ Jr
    cost = float(M[5, 5])
    return M, res, cost if math.isfinite(cost) else math.inf, (e1, e2)


def _collinear_solve(
    camera: object,
    rays: list[tuple[float, float, float]],
    length: float,
    obs: list[tuple[float, float]],
    refine: bool,
    max_iterations: int,
    step_tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[float], float, int] | str:
    """Base, axis, 5×5 normal matrix, tangent basis (3×2), residuals, cost, iterations and the
    normal matrix's inverse when the last solve gave it (else None) — or a reason."""
    rt, rm, rb = rays
    nrm = _cross(rt, rb)
    n2 = _dot(nrm, nrm)
    if n2 < 1e-12:
        return "top and bottom rays are parallel (pole seen end-on)"
    lt = 2.0 * _dot(_cross(rm, rb), nrm) / n2
    lb = 2.0 * _dot(_cross(rt, rm), nrm) / n2
    if not (lt > 0 and lb > 0):
        return "no collinear solution in front of the camera (middle keypoint not between top and bottom?)"
    seg = [lt * rt[i] - lb * rb[i] for i in range(3)]
    sl = math.sqrt(_dot(seg, seg))
    if not sl > 1e-12:
        return "degenerate collinear solution"
    k = length / sl
    base = [k * lb * rb[i] for i in range(3)]
    axis = [seg[i] / sl for i in range(3)]
    s = (length, length / 2, 0.0)
    lam = 0.0
    it = 0
    M, res, cost, E = _collinear_eval(camera, base, axis, s, obs)
    inv = None  # (JᵀJ)⁻¹ at the current pose, from an undamped solve [Jᵀr | I]
    while refine and it < max_iterations and math.isfinite(cost):
        it += 1
        A = M[:5, :5]
        g = M[:5, 5]
        B = _RHS5.copy()
        B[:, 0] = g
        if lam > 0:
            A = A.copy()
            A.flat[::6] *= 1.0 + lam
        _, X, info = dposv(A, B)
        if info != 0:
            break
        d = X[:, 0]
        if lam == 0:
            inv = X[:, 1:]
        dl = d.tolist()
        dec = float(g @ d)
        if not math.isfinite(dec) or dec < step_tol:
            break
        (e1, e2) = E
        base_n = [base[i] - dl[i] for i in range(3)]
        ax = [axis[i] - dl[3] * e1[i] - dl[4] * e2[i] for i in range(3)]
        na = math.sqrt(_dot(ax, ax))
        axis_n = [x / na for x in ax]
        M_n, res_n, cost_n, E_n = _collinear_eval(camera, base_n, axis_n, s, obs)
        if cost_n < cost:
            base, axis, M, res, cost, E = base_n, axis_n, M_n, res_n, cost_n, E_n
            inv = None
            lam = 0.0 if lam <= 1e-6 else lam * 0.1
        else:
            lam = 1e-4 if lam == 0 else lam * 10
            if lam > 1e6:
                break
    if not math.isfinite(cost):
        return "keypoints put the pole behind the camera"
    return np.array(base), np.array(axis), M[:5, :5].copy(), np.array(E).T, res, cost, it, inv


_RHS5 = np.hstack([np.zeros((5, 1)), np.eye(5)])


def _linear_block(C5: np.ndarray) -> np.ndarray:
    """The base-centre block of the linearised covariance, symmetrised."""
    return 0.5 * (C5[:3, :3] + C5[:3, :3].T)


_TILT_NODES = 6


@cache
def _hermite_nodes(k: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Gauss–Hermite nodes and weights (summing to 1) for a standard normal variable."""
    x, w = np.polynomial.hermite_e.hermegauss(k)
    return tuple(x.tolist()), tuple((w / w.sum()).tolist())


def _tilt_marginal_covariance(
    base: np.ndarray, axis: np.ndarray, C5: np.ndarray, E: np.ndarray, length: float
) -> np.ndarray:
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
    """
    # Plain floats: numpy's per-call overhead dominates at 3-vectors and a few nodes.
    b0, b1, b2 = base.tolist()
    a0, a1, a2 = axis.tolist()
    (e00, e01), (e10, e11), (e20, e21) = E.tolist()
    t0, t1, t2 = b0 + length * a0, b1 + length * a1, b2 + length * a2
    lb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    lt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    rb = (b0 / lb, b1 / lb, b2 / lb)
    rt = (t0 / lt, t1 / lt, t2 / lt)
    rho = lt / lb
    f0 = rho / (1.0 + rho)
    # Gradient of f w.r.t. the 5 parameters (δbase, δaxis in the tangent basis E).
    c = 1.0 / ((1.0 + rho) * (1.0 + rho))
    q = lt / (lb * lb)
    tf = [
        c * (rt[0] / lb - q * rb[0]),
        c * (rt[1] / lb - q * rb[1]),
        c * (rt[2] / lb - q * rb[2]),
        c * (length / lb) * (rt[0] * e00 + rt[1] * e10 + rt[2] * e20),
        c * (length / lb) * (rt[0] * e01 + rt[1] * e11 + rt[2] * e21),
    ]
    C = C5.tolist()
    t0_, t1_, t2_, t3_, t4_ = tf
    u5 = [c0 * t0_ + c1 * t1_ + c2 * t2_ + c3 * t3_ + c4 * t4_ for c0, c1, c2, c3, c4 in C]  # Cov(θ, f)
    sf2 = u5[0] * t0_ + u5[1] * t1_ + u5[2] * t2_ + u5[3] * t3_ + u5[4] * t4_
    if not (sf2 > 0.0 and math.isfinite(sf2)):
        return _linear_block(C5)
    # Regression of the rays on f, d(r_t)/df and d(r_b)/df, along the conditional mean.
    ux, uy, uz = u5[0], u5[1], u5[2]
    gx = (ux + length * (e00 * u5[3] + e01 * u5[4])) / (lt * sf2)
    gy = (uy + length * (e10 * u5[3] + e11 * u5[4])) / (lt * sf2)
    gz = (uz + length * (e20 * u5[3] + e21 * u5[4])) / (lt * sf2)
    k = gx * rt[0] + gy * rt[1] + gz * rt[2]
    gt = (gx - k * rt[0], gy - k * rt[1], gz - k * rt[2])
    k = (ux * rb[0] + uy * rb[1] + uz * rb[2]) / (lb * sf2)
    gb = (ux / (lb * sf2) - k * rb[0], uy / (lb * sf2) - k * rb[1], uz / (lb * sf2) - k * rb[2])
    sf = math.sqrt(sf2)
    xs, ws = _hermite_nodes(_TILT_NODES)
    tot = s2 = 0.0
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for x, w in zip(xs, ws, strict=True):
        df = x * sf
        fk = f0 + df
        if not 0.0 < fk < 1.0:
            continue
        p0, p1, p2 = rt[0] + df * gt[0], rt[1] + df * gt[1], rt[2] + df * gt[2]
        n = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        p0, p1, p2 = p0 / n, p1 / n, p2 / n
        h0, h1, h2 = rb[0] + df * gb[0], rb[1] + df * gb[1], rb[2] + df * gb[2]
        n = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
        h0, h1, h2 = h0 / n, h1 / n, h2 / n
        rk = fk / (1.0 - fk)
        w0, w1, w2 = rk * p0 - h0, rk * p1 - h1, rk * p2 - h2
        nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if not nw > 0.0:
            continue
        d0, d1, d2 = length * h0 / nw - b0, length * h1 / nw - b1, length * h2 / nw - b2
        # |(I − a aᵀ) r_t| with a = w/|w|: the in-plane turn rate of the axis per unit ρ, times |w|.
        k = (w0 * p0 + w1 * p1 + w2 * p2) / (nw * nw)
        v0, v1, v2 = p0 - k * w0, p1 - k * w1, p2 - k * w2
        wk = w * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) / (nw * (1.0 - fk) ** 2)
        tot += wk
        s2 += wk * (length / nw) ** 2  # |b_k|²
        m00 += wk * d0 * d0
        m01 += wk * d0 * d1
        m02 += wk * d0 * d2
        m11 += wk * d1 * d1
        m12 += wk * d1 * d2
        m22 += wk * d2 * d2
    if not (tot > 0.0 and math.isfinite(tot + m00 + m11 + m22)):
        return _linear_block(C5)
    # C = Σ wₖ dₖdₖᵀ + scale · Cov(base | f), Cov(base | f) = lin − v vᵀ/σ_f² (v = Cov(base, f)).
    i = 1.0 / tot
    scale = s2 * i / (lb * lb)
    k = scale / sf2
    (c00, c01, c02), (_, c11, c12), (_, _, c22) = (C[0][:3], C[1][:3], C[2][:3])
    c01 = 0.5 * (c01 + C[1][0])
    c02 = 0.5 * (c02 + C[2][0])
    c12 = 0.5 * (c12 + C[2][1])
    x00 = m00 * i + scale * c00 - k * ux * ux
    x01 = m01 * i + scale * c01 - k * ux * uy
    x02 = m02 * i + scale * c02 - k * ux * uz
    x11 = m11 * i + scale * c11 - k * uy * uy
    x12 = m12 * i + scale * c12 - k * uy * uz
    x22 = m22 * i + scale * c22 - k * uz * uz
    if not math.isfinite(x00 + x01 + x02 + x11 + x12 + x22):
        return _linear_block(C5)
    return np.array([[x00, x01, x02], [x01, x11, x12], [x02, x12, x22]])


def solve_cylinder(
    keypoints_px: np.ndarray,
    camera: object,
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
    idx = [i for i in range(3) if vis[i]]
    n = len(idx)
    if n < (2 if R_wc is not None else 3):
        return _fail(f"only {n} cylinder keypoints visible (need 3, or 2 with R_W_C)", vis)
    obs: list[tuple[float, float]] = [pts[i] for i in idx]  # type: ignore[misc]
    for a in range(n):
        for b in range(a + 1, n):
            if math.hypot(obs[a][0] - obs[b][0], obs[a][1] - obs[b][1]) < min_separation_px:
                return _fail(
                    f"cylinder keypoints {CYLINDER_KEYPOINT_NAMES[idx[a]]} and "
                    f"{CYLINDER_KEYPOINT_NAMES[idx[b]]} coincide",
                    vis,
                )
    rays = _kernels.rays_near_circle(camera, obs, circle_margin_px)
    for k, r in enumerate(rays):
        if r is None:
            u, v = obs[k]
            return _fail(
                f"cylinder keypoint {CYLINDER_KEYPOINT_NAMES[idx[k]]} at ({u:.1f}, {v:.1f}) px is outside "
                "the image circle (by more than circle_margin_px)",
                vis,
            )
    s_all = (length, length / 2, 0.0)
    step_tol = 1e-2 * sigma_px * sigma_px
    var = sigma_px * sigma_px
    if R_wc is not None:
        up = tuple(R_wc[2].tolist())
        out = _vertical(
            camera,
            rays,
            [s_all[i] for i in idx],
            obs,
            up,
            refine,
            max_iterations,
            step_tol,  # type: ignore[arg-type]
        )
        if isinstance(out, str):
            return _fail(out, vis)
        p, N, res, cost, it = out
        inv = _inv3(*N)
        if inv is None:
            return _fail("pole position unobservable (singular Jacobian)", vis)
        i0, i1, i2, i3, i4, i5 = (x * var for x in inv)
        cov = np.array([[i0, i1, i2], [i1, i3, i4], [i2, i4, i5]])
        p_C = np.array(p)
        axis = np.array(up)
        axis_cov = np.zeros((3, 3))
        method, dof = "vertical", 3
    else:
        outc = _collinear_solve(camera, rays, length, obs, refine, max_iterations, step_tol)  # type: ignore[arg-type]
        if isinstance(outc, str):
            return _fail(outc, vis)
        p_C, axis, N5, E, res, cost, it, C5 = outc
        if C5 is None:
            C5 = spd_inverse(N5)
            if C5 is None:
                return _fail("pole pose unobservable (singular Jacobian)", vis)
        C5 = C5 * var
        cov = _tilt_marginal_covariance(p_C, axis, C5, E, length)
        axis_cov = E @ C5[3:, 3:] @ E.T
        method, dof = "collinear", 5
    if not math.isfinite(cost) or not np.isfinite(cov).all():
        return _fail("solution is not finite", vis)
    px, py, pz = p_C.tolist()
    ax, ay, az = axis.tolist()
    for i, (rx, ry, rz) in zip(idx, rays, strict=True):  # type: ignore[misc]
        si = s_all[i]
        if (px + si * ax) * rx + (py + si * ay) * ry + (pz + si * az) * rz <= 0:
            return _fail("solution puts the pole behind the camera", vis)
    rms = math.sqrt(cost / n)
    if not rms <= max_reprojection_error:
        return _fail(f"reprojection error {rms:.2f} px exceeds max_reprojection_error", vis)
    return CylinderResult(
        ok=True,
        p_C_base=p_C,
        covariance=cov,
        axis_C=axis,
        axis_covariance=axis_cov,
        reprojection_error=rms,
        residuals_px=np.array(res).reshape(n, 2),
        method=method,
        visible=vis,
        dof=dof,
        iterations=it,
        sigma_px=sigma_px,
        length=length,
    )
