"""Gate pose from its 4 (or 3) corner keypoints: IPPE, disambiguation, LM refinement, covariance.

Pipeline of :func:`solve_gate`:

1. Corner pixels → exact unit rays with the camera model's own Kannala–Brandt inversion (not
   ``cv2.fisheye.undistortPoints``, which loses accuracy at wide angles; the kernel of
   :mod:`agilesight.calib.kb4` that ``FisheyeCamera.unproject`` runs too), then normalised
   coordinates in a *virtual* pinhole camera ``V`` rotated to look along the mean ray, so that a
   gate far off the optical axis of the fisheye is as well conditioned as one in the centre.
2. ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` with ``K = I`` gives the two planar
   solutions (the ambiguity is a flip about the line of sight).
3. Choice between them: the closer one to ``prior_T_C_G`` when a prior is given; else, when the
   camera attitude ``R_W_C`` is given, a score adding the reprojection χ² and the tilt of the
   gate's z axis from world up (gates are upright); else the lower reprojection error.
4. Levenberg–Marquardt on the fisheye reprojection error in pixels (analytic Jacobians), in
   6 DoF, or 4 DoF (x, y, z, yaw) with ``upright=True`` and the attitude known.
5. Covariance ``σ² (JᵀJ)⁻¹`` with ``J`` the Jacobian of the pixel residuals w.r.t. the pose.

With 3 visible corners and the attitude (or a prior) known, an upright linear solve seeds a
4-DoF refinement.

Convention: the returned gate frame G is that of :mod:`agilesight.objects` (origin at the centre,
x along the normal, z up) with **+x on the camera's side** (the keypoints are ordered as seen from
the camera, so yaw is only known modulo π). Covariance order: ``[x, y, z, θx, θy, θz]`` —
the gate centre in the camera frame (metres) and a small rotation vector about the *camera* axes
applied on the left (``R_true = exp([θ]×) · R_est``), radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from agilesight.vision.pose import _kernels
from agilesight.vision.pose._lm import (
    LMOutcome,
    Mat3,
    exp_so3,
    lm_pose,
    matmul3,
    spd_inverse,
    upright_R,
)

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera

__all__ = ["CORNER_NAMES", "GateAlternative", "GateResult", "solve_gate"]

CORNER_NAMES: tuple[str, ...] = ("TL", "TR", "BR", "BL")

# IPPE_SQUARE object frame Q: corners (−h, h), (h, h), (h, −h), (−h, −h) on z = 0. Gate frame G has
# corners (0, −h, h), (0, h, h), (0, h, −h), (0, −h, −h): Q_x = G_y, Q_y = G_z, Q_z = G_x.


@dataclass(frozen=True, eq=False)
class GateAlternative:
    """The rejected IPPE solution and its RMS reprojection error (px); ``T_C_G`` (4×4, unrefined)
    is built on access from IPPE's output.

    The error is IPPE's own (RMS in the virtual normalised image plane) times the camera's local
    magnification at the gate's direction: a pixel figure to within the distortion across the gate.
    """

    reprojection_error: float
    _ippe: tuple  # (rvec_V_Q, tvec_V, R_C_V): IPPE's solution in the virtual camera V

    @property
    def T_C_G(self) -> np.ndarray:
        """4×4 pose of the rejected solution."""
        R, t = _ippe_to_camera(*self._ippe)
        return _T(R, t)


def _ippe_to_camera(w: tuple, s: tuple, VT: Mat3) -> tuple[Mat3, list[float]]:
    """``R_C_G``, ``t_C_G`` from IPPE's rotation vector / translation in the virtual camera V."""
    R_V_Q = exp_so3(*w)
    # R_V_G: the columns (Q_z, Q_x, Q_y) of R_V_Q; then R_C_G = Vᵀ · R_V_G.
    R = matmul3(VT, [[row[2], row[0], row[1]] for row in R_V_Q])
    s0, s1, s2 = s
    t = [
        VT[0][0] * s0 + VT[0][1] * s1 + VT[0][2] * s2,
        VT[1][0] * s0 + VT[1][1] * s1 + VT[1][2] * s2,
        VT[2][0] * s0 + VT[2][1] * s1 + VT[2][2] * s2,
    ]
    return R, t


@dataclass(frozen=True, eq=False)
class GateResult:
    """Outcome of :func:`solve_gate`.

    Attributes:
        ok: whether a pose was found; when False, ``reason`` says why and the pose fields are None.
        reason: one line naming the failed check ('' when ok).
        T_C_G: 4×4 gate pose in the camera frame (maps gate points into the camera frame).
        covariance: 6×6, order ``[x, y, z, θx, θy, θz]`` (camera frame, left rotation perturbation;
            see the module docstring). Rank 4 for a 4-DoF (upright) solve.
        reprojection_error: RMS over the used corners of the pixel distance (px), after refinement.
        alternative: the other IPPE solution (None for a 3-corner solve).
        criterion: what chose the solution: 'prior', 'upright', 'reprojection', or 'three-corner'.
        ambiguity_ratio: IPPE's reprojection error of the alternative over the chosen one's (both
            unrefined); near 1 means the image alone could not tell them apart.
        visible: which of TL, TR, BR, BL were used.
        residuals_px: (n_used, 2) pixel residuals (projected − observed) of the used corners.
        dof: 6, or 4 for an upright (x, y, z, yaw) refinement.
        iterations: LM iterations.
        sigma_px: the keypoint noise the covariance assumes.
    """

    ok: bool
    reason: str = ""
    T_C_G: np.ndarray | None = None
    covariance: np.ndarray | None = None
    reprojection_error: float = math.nan
    alternative: GateAlternative | None = None
    criterion: str = ""
    ambiguity_ratio: float = math.nan
    visible: tuple[bool, ...] = ()
    residuals_px: np.ndarray | None = None
    dof: int = 0
    iterations: int = 0
    sigma_px: float = math.nan
    meta: dict = field(default_factory=dict)

    @property
    def position_C(self) -> np.ndarray | None:
        """(3,) gate centre in the camera frame, or None."""
        return None if self.T_C_G is None else self.T_C_G[:3, 3]


def _fail(reason: str, visible: tuple[bool, ...] = ()) -> GateResult:
    return GateResult(ok=False, reason=reason, visible=visible)


def check_rotation(R: object, name: str) -> tuple[np.ndarray | None, str]:
    """A 3×3 rotation from ``R`` (3×3, or the rotation of a 4×4 pose), or ``(None, reason)``."""
    try:
        M = np.asarray(R, dtype=float)
    except (TypeError, ValueError):
        return None, f"{name} is not a numeric array"
    if M.shape == (4, 4):
        M = M[:3, :3]
    if M.shape != (3, 3):
        return None, f"{name} must be a 3×3 rotation, got shape {M.shape}"
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    err = max(
        abs(a * a + b * b + c * c - 1.0),
        abs(d * d + e * e + f * f - 1.0),
        abs(g * g + h * h + i * i - 1.0),
        abs(a * d + b * e + c * f),
        abs(a * g + b * h + c * i),
        abs(d * g + e * h + f * i),
    )
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if not (err < 1e-3 and det > 0):  # also catches NaN
        return None, f"{name} is not a finite rotation matrix (orthonormal, det +1)"
    return M, ""


def parse_keypoints(
    keypoints_px: object, visible: object, n_expected: int
) -> tuple[list[tuple[float, float] | None], str]:
    """Usable keypoints as ``(u, v)`` floats (None where missing), or ``([], reason)``.

    Accepts ``(n, 2)`` or ``(n, 3)`` (x, y, v) arrays with at least ``n_expected`` rows (the first
    ``n_expected`` are used); a keypoint is missing when it is non-finite, has ``v <= 0`` or
    ``visible`` is False for it.
    """
    try:
        kp = np.asarray(keypoints_px, dtype=float)
    except (TypeError, ValueError):
        return [], "keypoints_px is not a numeric array"
    if kp.ndim != 2 or kp.shape[0] < n_expected or kp.shape[1] not in (2, 3):
        return [], f"keypoints_px must be {n_expected}×2 or {n_expected}×3 (x, y, v), got shape {kp.shape}"
    rows = kp[:n_expected].tolist()
    if visible is not None:
        try:
            m = np.asarray(visible).reshape(-1).astype(bool).tolist()
        except (TypeError, ValueError):
            return [], "visible is not a boolean mask"
        if len(m) < n_expected:
            return [], f"visible must have {n_expected} entries, got {len(m)}"
    else:
        m = None
    isf = math.isfinite
    if m is None and kp.shape[1] == 2:  # the common case: plain (n, 2) pixels
        return [(u, v) if isf(u) and isf(v) else None for u, v in rows], ""
    out: list[tuple[float, float] | None] = []
    for i, row in enumerate(rows):
        u, v = row[0], row[1]
        ok = isf(u) and isf(v) and (len(row) == 2 or row[2] > 0) and (m is None or m[i])
        out.append((u, v) if ok else None)
    return out, ""


def check_inputs(
    keypoints_px: object,
    visible: np.ndarray | None,
    n_keypoints: int,
    size_name: str,
    size: float,
    sigma_px: float,
    R_W_C: object,
) -> tuple[list, tuple[bool, ...], np.ndarray | None, str]:
    """The input checks both solvers share: ``(points, visibility, R_W_C as 3×3 or None, reason)``;
    ``reason`` is empty when the input is usable."""
    pts, err = parse_keypoints(keypoints_px, visible, n_keypoints)
    if err:
        return [], (), None, err
    vis = tuple([p is not None for p in pts])
    if not (math.isfinite(size) and size > 0):
        return pts, vis, None, f"{size_name} must be a positive length, got {size}"
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        return pts, vis, None, f"sigma_px must be positive, got {sigma_px}"
    R_wc = None
    if R_W_C is not None:
        R_wc, err = check_rotation(R_W_C, "R_W_C")
        if err:
            return pts, vis, None, err
    return pts, vis, R_wc, ""


def _rot_to_z(mx: float, my: float, mz: float) -> Mat3:
    """Rotation R (nested lists) with R·m = e_z for a unit vector m (m_z > −1)."""
    # v = m × e_z = (my, −mx, 0), c = mz: R = I + [v]× + [v]×²/(1 + c).
    k = 1.0 / (1.0 + mz)
    return [
        [1.0 - k * mx * mx, -k * mx * my, -mx],
        [-k * mx * my, 1.0 - k * my * my, -my],
        [mx, my, mz],
    ]


def _dot_col1_so3(a: tuple[float, float, float], w: tuple[float, float, float]) -> float:
    """``a · exp([w]×)[:, 1]``: a vector dotted with the second column of a rotation vector's matrix."""
    w0, w1, w2 = w
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-24:
        p, q = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        p = math.sin(th) / th
        q = (1.0 - math.cos(th)) / th2
    return (
        a[0] * (-p * w2 + q * w0 * w1)
        + a[1] * (1.0 - q * (w0 * w0 + w2 * w2))
        + a[2] * (p * w0 + q * w1 * w2)
    )


def _rot_angle(Ra: Mat3, Rb: Mat3) -> float:
    """Angle (rad) of the rotation between two 3×3 nested-list rotations."""
    tr = sum(Ra[i][j] * Rb[i][j] for i in range(3) for j in range(3))
    return math.acos(max(-1.0, min(1.0, (tr - 1.0) / 2.0)))


_EYE3 = np.eye(3)
_ALL4 = (True, True, True, True)
_IPPE_OBJECTS: dict[float, np.ndarray] = {}


def _ippe_object(size: float) -> np.ndarray:
    """The square's corners in the order IPPE_SQUARE wants: (−h, h), (h, h), (h, −h), (−h, −h)."""
    obj = _IPPE_OBJECTS.get(size)
    if obj is None:
        h = size / 2
        obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        if len(_IPPE_OBJECTS) < 64:
            _IPPE_OBJECTS[size] = obj
    return obj


def _upright_linear(
    rays: list[tuple[float, float, float]], obj: Sequence[tuple[float, float, float]], frame_C_W: np.ndarray
) -> tuple[float, np.ndarray] | None:
    """Yaw and position of an upright gate from ≥ 3 corner rays (algebraic least squares).

    ``P_i = cosψ·(c_y ey) + sinψ·(−c_y ex) + c_z up + t`` must be parallel to ray ``r_i``:
    ``[r_i]× P_i = 0``, linear in ``(cosψ, sinψ, t)``.
    """
    ex, ey, up = frame_C_W
    rows, rhs = [], []
    for r, (_, cy, cz) in zip(rays, obj, strict=True):
        S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        rows.append(np.column_stack([S @ (cy * ey), S @ (-cy * ex), S]))
        rhs.append(-(S @ (cz * up)))
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    if not np.isfinite(x).all() or math.hypot(x[0], x[1]) < 1e-9:
        return None
    psi = math.atan2(x[1], x[0])
    # Position again with the yaw fixed: min Σ |(I − r rᵀ)(R c_i + t)|².
    R = np.array(upright_R(frame_C_W.tolist(), psi))
    M = np.zeros((3, 3))
    v = np.zeros(3)
    for r, c in zip(rays, obj, strict=True):
        rr = np.asarray(r)
        Pm = np.eye(3) - np.outer(rr, rr)
        M += Pm
        v -= Pm @ (R @ np.asarray(c))
    try:
        t = np.linalg.solve(M, v)
    except np.linalg.LinAlgError:
        return None
    return psi, t


def _turns(p: list[tuple[float, float]]) -> list[float]:
    """Cross products of consecutive edges of the closed polygon ``p``, over the largest edge²
    (for 3 points the triangle has one turn; all its turns are equal)."""
    (x0, y0), (x1, y1), (x2, y2) = p[0], p[1], p[2]
    ax, ay = x1 - x0, y1 - y0
    bx, by = x2 - x1, y2 - y1
    if len(p) == 3:
        cx, cy = x0 - x2, y0 - y2
        scale = max(ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy)
        return [(ax * by - ay * bx) / scale]
    x3, y3 = p[3]
    cx, cy = x3 - x2, y3 - y2
    dx, dy = x0 - x3, y0 - y3
    scale = max(ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy, dx * dx + dy * dy)
    return [
        (ax * by - ay * bx) / scale,
        (bx * cy - by * cx) / scale,
        (cx * dy - cy * dx) / scale,
        (dx * ay - dy * ax) / scale,
    ]


def _T(R: np.ndarray | list, t: np.ndarray | list) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def solve_gate(
    keypoints_px: np.ndarray,
    camera: Camera,
    size: float = 1.5,
    R_W_C: np.ndarray | None = None,
    prior_T_C_G: np.ndarray | None = None,
    sigma_px: float = 1.0,
    *,
    visible: np.ndarray | None = None,
    refine: bool = True,
    upright: bool = False,
    tilt_sigma: float = math.radians(3.0),
    max_reprojection_error: float = 10.0,
    min_separation_px: float = 1.0,
    circle_margin_px: float = 2.0,
    max_iterations: int = 10,
) -> GateResult:
    """Pose of a square gate from its corner keypoints.

    Args:
        keypoints_px: (4, 2) corner pixels TL, TR, BR, BL **as seen from the camera**, or (4, 3)
            with a COCO visibility column (0 = missing). Missing corners may also be NaN.
        camera: a camera model of :mod:`agilesight.calib.camera` (``FisheyeCamera`` or
            ``PinholeCamera``; any object with ``unproject``/``project_jacobian`` works, slower).
        size: side of the square opening (metres).
        R_W_C: camera attitude (3×3, or a 4×4 ``T_W_C``), world z up. Decides between the two
            IPPE solutions (the gate is upright) and enables 3-corner solves and ``upright``.
        prior_T_C_G: a predicted gate pose (4×4, e.g. from the tracker); the IPPE solution closer
            to it in rotation is chosen (its yaw is taken modulo π). Enables 3-corner solves.
        sigma_px: keypoint noise (px, standard deviation per coordinate) for the covariance.
        visible: optional (4,) bool mask of usable corners (ANDed with NaN / v = 0).
        refine: run the LM refinement (False returns the chosen IPPE solution as is).
        upright: refine only x, y, z, yaw with the gate upright in the world (needs ``R_W_C``).
        tilt_sigma: assumed spread (rad) of a gate's z axis around world up, for the choice.
        max_reprojection_error: fail if the final RMS reprojection error exceeds this (px).
        min_separation_px: fail if two corners are closer than this (px).
        circle_margin_px: keypoints up to this far outside a fisheye's image circle (noise at the
            rim) are accepted; farther out they fail.
        max_iterations: LM iteration cap.

    Returns:
        :class:`GateResult`. Bad input (too few corners, NaN, coincident or collinear corners, a
        corner outside the fisheye image circle, a wrong corner order) gives ``ok=False`` with the
        reason; this function does not raise on bad keypoints.
    """
    pts, vis, R_wc, err = check_inputs(keypoints_px, visible, 4, "size", size, sigma_px, R_W_C)
    if err:
        return _fail(err, vis)
    idx = [0, 1, 2, 3] if vis == _ALL4 else [i for i in range(4) if vis[i]]
    n = len(idx)
    R_prior, err = _check_prior(prior_T_C_G)
    if not err:
        err = _check_corner_count(n, vis, R_wc is not None, R_prior is not None, upright)
    if err:
        return _fail(err, vis)
    obs: list[tuple[float, float]] = pts if n == 4 else [pts[i] for i in idx]
    rays, mean_ray, V, nv, err = _corner_geometry(camera, obs, idx, min_separation_px, circle_margin_px)
    if err:
        return _fail(err, vis)
    frame_C_W = None if R_wc is None else R_wc.tolist()  # rows: world x, y, z (up) in the camera frame
    if n == 3 and frame_C_W is None:
        # Up from the prior (an upright gate's z axis), yaw measured from the prior's x axis.
        frame_C_W = R_prior.T.tolist()  # type: ignore[union-attr]
    obj = _gate_corners(size, idx)
    if n == 4:
        start, err = _ippe_start(
            camera, size, nv, mean_ray, V, R_prior, frame_C_W, sigma_px, tilt_sigma, upright
        )
    else:
        start, err = _three_corner_start(rays, obj, frame_C_W)  # type: ignore[arg-type]
    if err:
        return _fail(err, vis)
    R0, t0, psi0, criterion, alternative, ambiguity = start
    frame = frame_C_W if upright or n == 3 else None  # 4 DoF: x, y, z, yaw
    out = _refine(camera, obj, obs, R0, t0, psi0, frame, max_iterations if refine else 0, sigma_px)
    return _finish(
        out, n, vis, sigma_px, frame, alternative, criterion, ambiguity, rays, obj, max_reprojection_error
    )


def _gate_corners(size: float, idx: list[int]) -> tuple | list:
    """The gate-frame corners (TL, TR, BR, BL) numbered ``idx``."""
    h = size / 2
    corners = ((0.0, -h, h), (0.0, h, h), (0.0, h, -h), (0.0, -h, -h))
    return corners if len(idx) == 4 else [corners[i] for i in idx]


def _refine(
    camera: Camera,
    obj: Sequence,
    obs: list[tuple[float, float]],
    R0: Mat3,
    t0: list[float],
    psi0: float,
    frame: list | None,
    max_iterations: int,
    sigma_px: float,
) -> LMOutcome:
    """LM on the pixel reprojection error from the start pose (4 DoF when ``frame`` is given)."""
    return lm_pose(
        camera,
        obj,
        obs,
        R0,
        t0,
        frame_C_W=frame,
        psi=psi0,
        max_iterations=max_iterations,
        step_tol=1e-2 * sigma_px**2,
        last_step_tol=sigma_px**2,
    )


def _check_prior(prior_T_C_G: object) -> tuple[np.ndarray | None, str]:
    """The prior's rotation with its +x facing the camera (yaw modulo π), or ``(None, reason)``;
    ``(None, '')`` without a prior."""
    if prior_T_C_G is None:
        return None, ""
    try:
        Tp = np.asarray(prior_T_C_G, dtype=float)
    except (TypeError, ValueError):
        return None, "prior_T_C_G is not a numeric array"
    if Tp.shape != (4, 4) or not np.isfinite(Tp).all():
        return None, f"prior_T_C_G must be a finite 4×4 pose, got shape {Tp.shape}"
    R_prior, err = check_rotation(Tp[:3, :3], "prior_T_C_G rotation")
    if err:
        return None, err
    if float(R_prior[:, 0] @ Tp[:3, 3]) > 0:  # type: ignore[index]
        R_prior = R_prior * np.array([-1.0, -1.0, 1.0])
    return R_prior, ""


def _check_corner_count(n: int, vis: tuple[bool, ...], attitude: bool, prior: bool, upright: bool) -> str:
    """Why ``n`` visible corners cannot be solved with what is known ('' when they can)."""
    if n < 3:
        return f"only {n} gate corners visible (need 4, or 3 with R_W_C or a prior)"
    if n == 3 and not attitude and not prior:
        missing = CORNER_NAMES[vis.index(False)]
        return f"3 gate corners visible ({missing} missing): need R_W_C or prior_T_C_G"
    if upright and not attitude:
        return "upright=True needs R_W_C"
    return ""


def _corner_geometry(
    camera: Camera,
    obs: list[tuple[float, float]],
    idx: list[int],
    min_separation_px: float,
    circle_margin_px: float,
) -> tuple[
    list[tuple[float, float, float]], tuple[float, float, float], Mat3, list[tuple[float, float]], str
]:
    """Rays of the corners (:func:`_corner_rays`) and the virtual camera looking along them
    (:func:`_virtual_view`): ``(rays, mean ray, V, normalised corners in V, reason)``."""
    rays, err = _corner_rays(camera, obs, idx, min_separation_px, circle_margin_px)
    if err:
        return rays, (0.0, 0.0, 0.0), [], [], err
    mean_ray, V, nv, err = _virtual_view(rays, obs)
    return rays, mean_ray, V, nv, err


def _corner_rays(
    camera: Camera,
    obs: list[tuple[float, float]],
    idx: list[int],
    min_separation_px: float,
    circle_margin_px: float,
) -> tuple[list[tuple[float, float, float]], str]:
    """Unit rays of the corner pixels ``obs`` (corner numbers ``idx``), or ``([], reason)`` when two
    coincide or one lies outside the image circle."""
    n = len(obs)
    sep2 = min_separation_px * min_separation_px
    for a in range(n):
        ua, va = obs[a]
        for b in range(a + 1, n):
            du, dv = ua - obs[b][0], va - obs[b][1]
            if not du * du + dv * dv >= sep2:
                return [], f"corners {CORNER_NAMES[idx[a]]} and {CORNER_NAMES[idx[b]]} coincide"
    rays = _kernels.rays_near_circle(camera, obs, circle_margin_px)
    for k, r in enumerate(rays):
        if r is None:
            u, v = obs[k]
            return [], (
                f"corner {CORNER_NAMES[idx[k]]} at ({u:.1f}, {v:.1f}) px is outside the image circle "
                "(by more than circle_margin_px)"
            )
    return rays, ""  # type: ignore[return-value]


def _virtual_view(
    rays: list[tuple[float, float, float]], obs: list[tuple[float, float]]
) -> tuple[tuple[float, float, float], Mat3, list[tuple[float, float]], str]:
    """The virtual pinhole camera V looking along the mean ray: ``(mean ray, V, the corners'
    normalised coordinates in V, '')``, or a reason (last item) when the corners are unusable:
    rays too far apart, collinear corners, or corners out of order."""
    mx = my = mz = 0.0
    for rx, ry, rz in rays:
        mx += rx
        my += ry
        mz += rz
    mn = math.sqrt(mx * mx + my * my + mz * mz)
    if mn < 1e-9:
        return (0.0, 0.0, 0.0), [], [], "corner rays point in opposite directions"
    m = (mx / mn, my / mn, mz / mn)
    V = _rot_to_z(*m)
    (v00, v01, v02), (v10, v11, v12), (v20, v21, v22) = V
    nv: list[tuple[float, float]] = []
    for rx, ry, rz in rays:
        qz = v20 * rx + v21 * ry + v22 * rz
        if qz < 1e-6:
            return m, V, [], "corner rays span more than a hemisphere"
        nv.append(((v00 * rx + v01 * ry + v02 * rz) / qz, (v10 * rx + v11 * ry + v12 * rz) / qz))
    # Shape and order: consecutive edges turn the same way (clockwise in the image, y down), in
    # the virtual plane (straight edges) and, for the collinearity test, in the pixels too.
    turn_v = _turns(nv)
    least = min(map(abs, turn_v))
    if least < 1e-3 or (least < 0.05 and min(map(abs, _turns(obs))) < 1e-3):
        return m, V, nv, "gate corners are collinear"
    if min(turn_v) < 0:
        return m, V, nv, "gate corners are not in TL, TR, BR, BL order as seen from the camera"
    return m, V, nv, ""


def _ippe_start(
    camera: Camera,
    size: float,
    nv: list[tuple[float, float]],
    mean_ray: tuple[float, float, float],
    V: Mat3,
    R_prior: np.ndarray | None,
    frame_C_W: list | None,
    sigma_px: float,
    tilt_sigma: float,
    upright: bool,
) -> tuple[tuple, str]:
    """The 4-corner start: IPPE's two solutions, the choice between them, and the chosen one in the
    camera frame as ``((R0, t0, psi0, criterion, alternative, ambiguity), '')``, or ``((), reason)``."""
    # IPPE's errors are RMS in the virtual normalised plane: scale to pixels for the choice.
    cands, err = _ippe_candidates(size, nv, _kernels.pixel_scale(camera, mean_ray))
    if err:
        return (), err
    (v00, v01, v02), (v10, v11, v12), (v20, v21, v22) = V
    VT = [[v00, v10, v20], [v01, v11, v21], [v02, v12, v22]]
    criterion = "reprojection"
    best = 0
    alternative = None
    ambiguity = math.nan
    if len(cands) == 2:
        best, criterion = _choose(cands, VT, V, R_prior, frame_C_W, sigma_px, tilt_sigma)
        wa, sa, ea = cands[1 - best]
        alternative = GateAlternative(reprojection_error=ea, _ippe=(wa, sa, VT))
        eb = cands[best][2]
        ambiguity = ea / eb if eb > 0 else math.inf
    R0, t0 = _ippe_to_camera(cands[best][0], cands[best][1], VT)
    psi0 = 0.0
    if upright:
        # Yaw of the gate's x axis in the world: R_W_G[:, 0] = R_W_C · R0[:, 0].
        (e0, e1, e2), (f0, f1, f2) = frame_C_W[0], frame_C_W[1]  # type: ignore[index]
        psi0 = math.atan2(
            f0 * R0[0][0] + f1 * R0[1][0] + f2 * R0[2][0], e0 * R0[0][0] + e1 * R0[1][0] + e2 * R0[2][0]
        )
    return (R0, t0, psi0, criterion, alternative, ambiguity), ""


def _ippe_candidates(
    size: float, nv: list[tuple[float, float]], px_scale: float
) -> tuple[list[tuple[tuple, tuple, float]], str]:
    """IPPE_SQUARE's finite solutions in V as ``(rotation vector, translation, RMS error in px)``,
    or ``([], reason)``."""
    objQ = _ippe_object(size)
    try:
        nsol, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            objQ, np.array(nv), _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
    except cv2.error as exc:  # pragma: no cover - OpenCV rejects only degenerate input
        return [], f"IPPE failed: {str(exc).strip().splitlines()[-1]}"
    cands: list[tuple[tuple, tuple, float]] = []
    for rv, tv, (e_k,) in zip(rvecs, tvecs, errs.tolist(), strict=False):
        (w0,), (w1,), (w2,) = rv.tolist()
        (s0,), (s1,), (s2,) = tv.tolist()
        e_k *= px_scale
        if math.isfinite(e_k + s0 + s1 + s2 + w0 + w1 + w2):
            cands.append(((w0, w1, w2), (s0, s1, s2), e_k))
    if not cands:
        return [], "IPPE found no finite solution"
    return cands, ""


def _choose(
    cands: list[tuple[tuple, tuple, float]],
    VT: Mat3,
    V: Mat3,
    R_prior: np.ndarray | None,
    frame_C_W: list | None,
    sigma_px: float,
    tilt_sigma: float,
) -> tuple[int, str]:
    """Which of the two IPPE solutions to keep, and by what criterion: the one nearer the prior in
    rotation, else the upright score (reprojection χ² plus tilt from world up), else the lower
    reprojection error."""
    if R_prior is not None:
        Rp = R_prior.tolist()
        d = [_rot_angle(_ippe_to_camera(w, sv, VT)[0], Rp) for w, sv, _ in cands]
        return int(d[1] < d[0]), "prior"
    if frame_C_W is not None:
        # Gate z (= Q_y) in the world: up · (Vᵀ · column 1 of R_V_Q).
        (v00, v01, v02), (v10, v11, v12), (v20, v21, v22) = V
        u0, u1, u2 = frame_C_W[2]
        up_V = (
            u0 * v00 + u1 * v01 + u2 * v02,
            u0 * v10 + u1 * v11 + u2 * v12,
            u0 * v20 + u1 * v21 + u2 * v22,
        )
        score = []
        k_chi = 4 / (sigma_px * sigma_px)
        for w, _, e_rms in cands:
            cz = _dot_col1_so3(up_V, w)
            tilt = math.acos(max(-1.0, min(1.0, cz)))
            score.append(k_chi * e_rms * e_rms + (tilt / tilt_sigma) ** 2)
        return int(score[1] < score[0]), "upright"
    return int(cands[1][2] < cands[0][2]), "reprojection"


def _three_corner_start(
    rays: list[tuple[float, float, float]], obj: list, frame_C_W: list
) -> tuple[tuple, str]:
    """The 3-corner start, an upright linear solve: ``((R0, t0, psi0, 'three-corner', None, nan),
    '')``, or ``((), reason)``."""
    sol = _upright_linear(rays, obj, np.array(frame_C_W))
    if sol is None:
        return (), "3-corner upright solve is degenerate"
    psi0, t0a = sol
    return (upright_R(frame_C_W, psi0), t0a.tolist(), psi0, "three-corner", None, math.nan), ""


def _finish(
    out: LMOutcome,
    n: int,
    vis: tuple[bool, ...],
    sigma_px: float,
    frame: list | None,
    alternative: GateAlternative | None,
    criterion: str,
    ambiguity: float,
    rays: list,
    obj: Sequence,
    max_reprojection_error: float,
) -> GateResult:
    R = out.R
    t = out.t
    if not math.isfinite(out.cost):  # a NaN anywhere in the pose makes the cost non-finite
        return _fail("refinement diverged (non-finite pose)", vis)
    for (a, b, c), (rx, ry, rz) in zip(obj, rays, strict=True):
        px = R[0][0] * a + R[0][1] * b + R[0][2] * c + t[0]
        py = R[1][0] * a + R[1][1] * b + R[1][2] * c + t[1]
        pz = R[2][0] * a + R[2][1] * b + R[2][2] * c + t[2]
        if px * rx + py * ry + pz * rz <= 0:
            return _fail("solution puts a corner behind the camera", vis)
    rms = math.sqrt(out.cost / n)
    if not rms <= max_reprojection_error:
        return _fail(f"reprojection error {rms:.2f} px exceeds max_reprojection_error", vis)
    # (JᵀJ)⁻¹ from the LM's last Cholesky solve (finite: its step was), or computed here.
    C = out.JtJ_inv
    if C is None:
        C = spd_inverse(out.JtJ)  # None when not positive definite
        if C is None:
            return _fail("pose unobservable from these corners (singular Jacobian)", vis)
    C = C * (sigma_px * sigma_px)
    if frame is not None:
        A = np.zeros((6, 4))
        A[0, 0] = A[1, 1] = A[2, 2] = 1.0
        A[3:, 3] = frame[2]
        C = A @ C @ A.T
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    T = np.array((r00, r01, r02, t[0], r10, r11, r12, t[1], r20, r21, r22, t[2], 0.0, 0.0, 0.0, 1.0))
    T.shape = (4, 4)
    res = np.array(out.residuals)
    res.shape = (n, 2)
    return GateResult(
        ok=True,
        T_C_G=T,
        covariance=C,
        reprojection_error=rms,
        alternative=alternative,
        criterion=criterion,
        ambiguity_ratio=ambiguity,
        visible=vis,
        residuals_px=res,
        dof=6 if frame is None else 4,
        iterations=out.iterations,
        sigma_px=sigma_px,
    )
