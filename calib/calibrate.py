"""Camera calibration from detected checkerboard corners (pure: arrays in, a result out).

Fisheye (``model="kb4"``): ``cv2.fisheye.calibrate`` with ``CALIB_RECOMPUTE_EXTRINSIC |
CALIB_CHECK_COND | CALIB_FIX_SKEW | CALIB_USE_INTRINSIC_GUESS``. The initial guess is explicit:
the principal point at the image centre, no distortion, and the equidistant focal length that
best explains the views as planar homographies (:func:`_initial_focal`) — OpenCV 5's own start
(f = max(w, h)/π) fails in InitExtrinsics ("Too few image points can be undistorted") on rim
views and on lenses far from that guess. When CHECK_COND fails with "Ill-conditioned matrix for
input array N" (or OpenCV reports "Cannot compute the initial pose for input array N"), view N is
set aside and the calibration retried; once a solution exists, the views set aside are offered
again with that solution as the initial guess, and those that still fail are rejected. Views
whose corners span under 2 px (RMS along the narrowest axis) are rejected beforehand, as they make
OpenCV fail without naming the view. Arrays are passed as (1, N, 3) / (1, N, 2) float64, the
shapes OpenCV 5 accepts. (OpenCV 5 uses the unified ``cv::CALIB_*`` flag values for fisheye and
rejects ``CALIB_FIX_INTRINSIC``; the flags used here are checked by the tests.)

Pinhole (``model="pinhole"``): ``cv2.calibrateCamera`` with all distortion fixed at zero
(``CALIB_FIX_K1..K3 | CALIB_ZERO_TANGENT_DIST``), since :class:`PinholeCamera` has none.

Outliers, as Kalibr does: after each solve, when more than 20 views are in use, corners whose
reprojection error exceeds 4σ (σ the per-axis RMS of all residuals) are dropped; in any case a
view whose RMS exceeds 3× the median view RMS (and 0.5 px) is rejected; then the camera is
re-calibrated, until nothing changes (at most ``max_rounds``).

Uncertainty: per-parameter standard deviation ``sqrt(diag(σ² (JᵀJ)⁻¹))`` with J the Jacobian of
all residuals with respect to the intrinsics and every view's pose at the solution (OpenCV's
``projectPoints`` Jacobians) and ``σ² = SSE / (2·corners − parameters)``.

Convention: RMS reprojection error is the 2-D RMS, ``sqrt(mean |e|²)`` over corners (OpenCV's
``calibrate`` return value), in pixels; board poses ``T_C_B`` map board points into the camera.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from agilesight.calib.board import CheckerBoard
from agilesight.calib.camera import Camera, FisheyeCamera, PinholeCamera
from agilesight.errors import CalibrationError

__all__ = ["CalibrationResult", "ViewObservation", "ViewResult", "calibrate"]

MIN_VIEWS = 3
_ILL = re.compile(r"(Ill-conditioned matrix|Cannot compute the initial pose) for input array (\d+)")
MIN_SPREAD_PX = 2.0
MAX_RMS_PX = 5.0


@dataclass
class ViewObservation:
    """Corners found in one image.

    Attributes:
        name: the image's name (file name).
        corners: (N, 2) float64 pixel coordinates.
        ids: (N,) indices into :meth:`CheckerBoard.object_points` (all corners by default).
    """

    name: str
    corners: np.ndarray
    # None at construction means all corners; __post_init__ always stores an array
    ids: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.corners = np.asarray(self.corners, dtype=np.float64).reshape(-1, 2)
        self.ids = np.arange(len(self.corners)) if self.ids is None else np.asarray(self.ids, dtype=np.intp)


@dataclass
class ViewResult:
    """One view used in the final solution.

    Attributes:
        name: image name.
        T_C_B: (4, 4) board pose in the camera frame.
        rms: 2-D RMS reprojection error of the view's corners in use (px).
        corners: number of corners in use.
        outliers: corners dropped as outliers.
        residuals: (corners, 2) reprojection residuals (detected − projected) px.
        ids: (corners,) board corner indices in use.
        dropped: (outliers, 2) detected pixels of the corners dropped as outliers.
    """

    name: str
    T_C_B: np.ndarray
    rms: float
    corners: int
    outliers: int
    residuals: np.ndarray
    ids: np.ndarray
    dropped: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes:
        camera: the calibrated camera.
        model: ``kb4`` or ``pinhole``.
        rms: overall 2-D RMS reprojection error (px).
        std: standard deviation of each parameter (``fx fy cx cy`` and ``k1..k4`` for kb4).
        views: the views used.
        rejected: (image name, reason) of each view not used.
        rounds: solve / reject rounds run.
    """

    camera: Camera
    model: str
    rms: float
    std: dict[str, float]
    views: list[ViewResult]
    rejected: list[tuple[str, str]] = field(default_factory=list)
    rounds: int = 1

    @property
    def corners_used(self) -> int:
        return int(sum(v.corners for v in self.views))

    @property
    def corners_rejected(self) -> int:
        return int(sum(v.outliers for v in self.views))

    def summary(self) -> dict:
        """JSON-ready summary with the keys of DESIGN.md (rms fx fy cx cy k views_used views_rejected)."""
        cam = self.camera
        k = list(cam.k) if isinstance(cam, FisheyeCamera) else []
        return {
            "model": self.model,
            "rms": self.rms,
            "fx": cam.fx,
            "fy": cam.fy,
            "cx": cam.cx,
            "cy": cam.cy,
            "k": k,
            "width": cam.width,
            "height": cam.height,
            "views_used": len(self.views),
            "views_rejected": len(self.rejected),
            "std": dict(self.std),
            "corners_used": self.corners_used,
            "corners_rejected": self.corners_rejected,
            "rounds": self.rounds,
            "views": [
                {"image": v.name, "rms": v.rms, "corners": v.corners, "outliers": v.outliers}
                for v in self.views
            ],
            "rejected": [{"image": n, "reason": r} for n, r in self.rejected],
        }


# ---------------------------------------------------------------------------------- solvers
@dataclass
class _Fit:
    K: np.ndarray
    D: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    kept: list[int]  # indices into the views passed in
    ill: list[int]  # indices set aside by CHECK_COND


def _cv_message(e: Exception) -> str:
    msg = str(e)
    detail = [ln[1:].strip() for ln in msg.splitlines() if ln.startswith(">")]
    if detail:
        return " ".join(detail)
    m = re.search(r"error: \([^)]*\) (.*?)(?: in function|$)", msg, flags=re.S)
    text = (m.group(1) if m else msg).strip().splitlines()
    return text[0] if text else "OpenCV error"


def _initial_focal(views: list[ViewObservation], board: CheckerBoard, size) -> float:
    """Equidistant focal length (px) that best explains the views as planar homographies.

    For each candidate f (a log grid around max(w, h)/π), every view's corners are mapped to the
    pinhole plane by the equidistant model (θ = r / f, principal point at the image centre, no
    distortion), a homography is fitted from the board, and the fit is measured back in pixels.
    The f with the smallest mean error over the views it can map (at least half of them) wins.
    """
    import cv2

    c = np.array([size[0] / 2 - 0.5, size[1] / 2 - 0.5])
    f_ref = max(size) / np.pi
    obj = board.object_points()[:, :2]
    sample = views[:: max(1, len(views) // 12)]
    best, best_err = f_ref, np.inf
    for f in np.geomspace(0.4 * f_ref, 4.0 * f_ref, 41):
        errs = []
        for v in sample:
            d = v.corners - c
            r = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
            theta = r / f
            if theta.max() > np.deg2rad(80.0):
                continue
            xn = d / r[:, None] * np.tan(theta)[:, None]
            H, _ = cv2.findHomography(obj[v.ids], xn, 0)
            if H is None:
                continue
            p = np.c_[obj[v.ids], np.ones(len(v.ids))] @ H.T
            if np.any(p[:, 2] <= 0):
                continue
            pn = p[:, :2] / p[:, 2:]
            rho = np.maximum(np.linalg.norm(pn, axis=1), 1e-12)
            uv = c + f * (np.arctan(rho) / rho)[:, None] * pn
            errs.append(float(np.mean(np.sum((uv - v.corners) ** 2, axis=1))))
        if len(errs) >= max(1, (len(sample) + 1) // 2):
            err = float(np.mean(errs))
            if err < best_err:
                best, best_err = float(f), err
    return best


def _fisheye_once(views: list[ViewObservation], board: CheckerBoard, size, idx, K0, D0) -> _Fit:
    import cv2

    obj_all = board.object_points()
    active = list(idx)
    ill: list[int] = []
    flags = (
        cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
        | cv2.fisheye.CALIB_CHECK_COND
        | cv2.fisheye.CALIB_FIX_SKEW
        | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    )
    if K0 is None:
        # Explicit start: OpenCV 5's own (f = max(w, h)/π, no USE_INTRINSIC_GUESS) fails in
        # InitExtrinsics ("Too few image points can be undistorted") on rim views and on lenses
        # whose focal length is far from that guess.
        f0 = _initial_focal([views[i] for i in active], board, size)
        K0 = np.array([[f0, 0.0, size[0] / 2 - 0.5], [0.0, f0, size[1] / 2 - 0.5], [0.0, 0.0, 1.0]])
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    while True:
        if len(active) < MIN_VIEWS:
            raise CalibrationError(
                f"only {len(active)} usable views left after dropping ill-conditioned ones (need {MIN_VIEWS})"
            )
        obj = [obj_all[views[i].ids].reshape(1, -1, 3) for i in active]
        img = [views[i].corners.reshape(1, -1, 2) for i in active]
        K: np.ndarray = np.array(K0, dtype=np.float64)
        D: np.ndarray = np.zeros((4, 1)) if D0 is None else np.array(D0, dtype=np.float64).reshape(4, 1)
        try:
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                obj, img, size, K, D, flags=flags, criteria=criteria
            )
        except cv2.error as e:
            m = _ILL.search(str(e))
            if m is not None and int(m.group(2)) < len(active):
                ill.append(active.pop(int(m.group(2))))
                continue
            # OpenCV did not name the view: find those whose pose cannot even be initialised.
            culprits = [i for i in active if not _pose_initialises(views[i], board, size, K0, D0)]
            if not culprits:
                raise CalibrationError(f"cv2.fisheye.calibrate failed: {_cv_message(e)}") from None
            ill.extend(culprits)
            active = [i for i in active if i not in culprits]
            continue
        return _Fit(
            K, D.reshape(4), [r.reshape(3) for r in rvecs], [t.reshape(3) for t in tvecs], active, ill
        )


def _pose_initialises(view: ViewObservation, board: CheckerBoard, size, K0, D0) -> bool:
    """Whether ``cv2.fisheye.solvePnP`` can pose this one view with the given intrinsics."""
    import cv2

    K = np.array(K0, dtype=np.float64)
    D = np.zeros((4, 1)) if D0 is None else np.array(D0, dtype=np.float64).reshape(4, 1)
    obj = board.object_points()[view.ids].reshape(1, -1, 3)
    try:
        ok, r, t = cv2.fisheye.solvePnP(obj, view.corners.reshape(1, -1, 2), K, D)
    except cv2.error:
        return False
    return bool(ok) and bool(np.isfinite(r).all() and np.isfinite(t).all()) and float(t.ravel()[2]) > 0


def _fit_fisheye(views: list[ViewObservation], board: CheckerBoard, size) -> _Fit:
    fit = _fisheye_once(views, board, size, range(len(views)), None, None)
    if fit.ill:
        # Offer the views CHECK_COND set aside again, starting from the solution found.
        try:
            again = _fisheye_once(views, board, size, sorted(fit.kept + fit.ill), fit.K, fit.D)
        except CalibrationError:
            return fit
        if len(again.kept) >= len(fit.kept):
            return again
    return fit


def _fit_pinhole(views: list[ViewObservation], board: CheckerBoard, size) -> _Fit:
    import cv2

    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"only {len(views)} usable views (need {MIN_VIEWS})")
    obj_all = board.object_points()
    obj = [obj_all[v.ids].astype(np.float32).reshape(-1, 1, 3) for v in views]
    img = [v.corners.astype(np.float32).reshape(-1, 1, 2) for v in views]
    flags = cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        _, K, _, rvecs, tvecs = cv2.calibrateCamera(
            obj, img, size, None, None, flags=flags, criteria=criteria
        )
    except cv2.error as e:
        raise CalibrationError(f"cv2.calibrateCamera failed: {_cv_message(e)}") from None
    return _Fit(
        K,
        np.zeros(4),
        [r.reshape(3) for r in rvecs],
        [t.reshape(3) for t in tvecs],
        list(range(len(views))),
        [],
    )


def _camera(model: str, fit: _Fit, size) -> Camera:
    K = fit.K
    try:
        if model == "kb4":
            return FisheyeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(fit.D), size[0], size[1])
        return PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], size[0], size[1])
    except ValueError as e:
        raise CalibrationError(f"calibration diverged: {e}") from None


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    import cv2

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    T[:3, 3] = tvec
    return T


def _spread(corners: np.ndarray) -> float:
    """RMS extent (px) of a corner cloud along its narrowest axis."""
    if len(corners) < 3 or not np.isfinite(corners).all():
        return 0.0
    sv = np.linalg.svd(corners - corners.mean(axis=0), compute_uv=False)
    return float(sv[-1] / np.sqrt(len(corners)))


def _residuals(cam: Camera, board: CheckerBoard, view: ViewObservation, T: np.ndarray) -> np.ndarray:
    P = board.object_points()[view.ids] @ T[:3, :3].T + T[:3, 3]
    return view.corners - cam.project(P)


def _std(
    model: str, fit: _Fit, views: list[ViewObservation], board: CheckerBoard, sse: float
) -> dict[str, float]:
    """Per-parameter standard deviations from the Jacobian at the solution."""
    import cv2

    n_int = 8 if model == "kb4" else 4
    obj_all = board.object_points()
    blocks_i, blocks_e = [], []
    for r, t, v in zip(fit.rvecs, fit.tvecs, views, strict=True):
        obj = obj_all[v.ids].reshape(1, -1, 3)
        if model == "kb4":
            _, J = cv2.fisheye.projectPoints(obj, r, t, fit.K, fit.D.reshape(4, 1))
            blocks_i.append(J[:, 0:8])
            blocks_e.append(J[:, 8:14])
        else:
            _, J = cv2.projectPoints(obj, r, t, fit.K, np.zeros(5))
            blocks_i.append(J[:, 6:10])
            blocks_e.append(J[:, 0:6])
    m = sum(b.shape[0] for b in blocks_i)
    p = n_int + 6 * len(views)
    J = np.zeros((m, p))
    row = 0
    for j, (bi, be) in enumerate(zip(blocks_i, blocks_e, strict=True)):
        J[row : row + len(bi), :n_int] = bi
        J[row : row + len(bi), n_int + 6 * j : n_int + 6 * j + 6] = be
        row += len(bi)
    names = ["fx", "fy", "cx", "cy"] + (["k1", "k2", "k3", "k4"] if model == "kb4" else [])
    if m <= p:
        return {n: float("nan") for n in names}
    sigma2 = sse / (m - p)
    try:
        cov = np.linalg.inv(J.T @ J)[:n_int, :n_int] * sigma2
    except np.linalg.LinAlgError:
        return {n: float("nan") for n in names}
    return {n: float(np.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(names)}


def calibrate(
    observations: list[ViewObservation],
    board: CheckerBoard,
    image_size: tuple[int, int],
    model: str = "kb4",
    outlier_sigma: float = 4.0,
    view_rms_factor: float = 3.0,
    max_rounds: int = 4,
) -> CalibrationResult:
    """Calibrate a camera from checkerboard corners (see the module docstring for the method).

    Args:
        observations: one per view with its corners (views with fewer than 4 corners are rejected).
        board: the target.
        image_size: (width, height) in pixels.
        model: ``kb4`` (fisheye) or ``pinhole``.
        outlier_sigma: corners beyond this many σ are dropped (Kalibr: 4), once > 20 views are in use.
        view_rms_factor: views whose RMS exceeds this × the median view RMS are rejected.

    Raises:
        CalibrationError: fewer than 3 usable views, or the solver fails.
    """
    if model not in ("kb4", "pinhole"):
        raise CalibrationError(f"unknown camera model {model!r} (expected kb4 or pinhole)")
    size = (int(image_size[0]), int(image_size[1]))
    rejected: list[tuple[str, str]] = []
    active = _usable_views(observations, board, rejected)
    if len(active) < MIN_VIEWS:
        raise CalibrationError(f"only {len(active)} usable views (need at least {MIN_VIEWS})")
    dropped = _Dropped({v.name: 0 for v in active}, {v.name: [] for v in active})
    fitter = _fit_fisheye if model == "kb4" else _fit_pinhole

    rounds = 0
    while True:
        rounds += 1
        fit = fitter(active, board, size)
        for i in fit.ill:
            rejected.append((active[i].name, "ill-conditioned (CALIB_CHECK_COND) or no initial pose"))
        active = [active[i] for i in fit.kept]
        cam = _camera(model, fit, size)
        poses = [_pose(r, t) for r, t in zip(fit.rvecs, fit.tvecs, strict=True)]
        res = [_residuals(cam, board, v, T) for v, T in zip(active, poses, strict=True)]
        if rounds >= max_rounds:
            break
        new_active, changed = _without_outliers(
            active, res, board, outlier_sigma, view_rms_factor, rejected, dropped
        )
        if not changed:
            break
        if len(new_active) < MIN_VIEWS:
            raise CalibrationError(
                f"only {len(new_active)} views left after outlier rejection (need {MIN_VIEWS})"
            )
        active = new_active

    all_e = np.concatenate(res)
    sse = float(np.sum(all_e**2))
    rms = float(np.sqrt(sse / len(all_e)))
    if not np.isfinite(rms) or rms > MAX_RMS_PX:
        # cv2.fisheye.calibrate can wander off to a nonsense solution without raising.
        raise CalibrationError(
            f"calibration did not converge (RMS {rms:.3g} px over {len(active)} views): "
            "check the --board spec and the images"
        )
    std = _std(model, fit, active, board, sse)
    views = _view_results(active, poses, res, dropped)
    return CalibrationResult(cam, model, rms, std, views, rejected, rounds)


@dataclass(frozen=True)
class _Dropped:
    """Outlier corners dropped so far, per view name: how many, and the dropped pixels."""

    count: dict[str, int]
    points: dict[str, list[np.ndarray]]


def _enough_corners(n: int, board: CheckerBoard) -> bool:
    return n >= max(4, board.n_corners // 2)


def _usable_views(
    observations: list[ViewObservation], board: CheckerBoard, rejected: list[tuple[str, str]]
) -> list[ViewObservation]:
    """Copies of the views with enough corners spread over more than :data:`MIN_SPREAD_PX`; the
    others are appended to ``rejected`` with the reason."""
    active: list[ViewObservation] = []
    for v in observations:
        spread = _spread(v.corners)
        if not _enough_corners(len(v.corners), board):
            rejected.append((v.name, f"only {len(v.corners)} corners"))
        elif spread < MIN_SPREAD_PX:
            rejected.append(
                (v.name, f"degenerate view: the corners span {spread:.2f} px (RMS, narrowest axis)")
            )
        else:
            active.append(ViewObservation(v.name, v.corners.copy(), v.ids.copy()))
    return active


def _without_outliers(
    active: list[ViewObservation],
    res: list[np.ndarray],
    board: CheckerBoard,
    outlier_sigma: float,
    view_rms_factor: float,
    rejected: list[tuple[str, str]],
    dropped: _Dropped,
) -> tuple[list[ViewObservation], bool]:
    """The views without outlier views and (beyond 20 views) outlier corners, and whether anything
    was removed; rejected views go to ``rejected``, dropped corners to ``dropped``."""
    all_e = np.concatenate(res)
    sigma = float(np.sqrt(np.mean(all_e**2)))
    view_rms = np.array([np.sqrt(np.mean(np.sum(e**2, axis=1))) for e in res])
    med = float(np.median(view_rms))
    bad_views = {
        i for i, r in enumerate(view_rms) if r > view_rms_factor * med and r > 0.5 and len(active) > MIN_VIEWS
    }
    changed = False
    new_active: list[ViewObservation] = []
    for i, (v, e) in enumerate(zip(active, res, strict=True)):
        if i in bad_views:
            rejected.append((v.name, f"outlier view: RMS {view_rms[i]:.3f} px > {view_rms_factor:g}× median"))
            changed = True
            continue
        if len(active) > 20:
            keep = np.linalg.norm(e, axis=1) <= outlier_sigma * sigma
            if not keep.all():
                changed = True
                dropped.count[v.name] += int((~keep).sum())
                dropped.points[v.name].append(v.corners[~keep])
                v = ViewObservation(v.name, v.corners[keep], v.ids[keep])
                if not _enough_corners(len(v.corners), board):
                    rejected.append((v.name, f"too many outlier corners ({dropped.count[v.name]})"))
                    continue
        new_active.append(v)
    return new_active, changed


def _view_results(
    active: list[ViewObservation], poses: list[np.ndarray], res: list[np.ndarray], dropped: _Dropped
) -> list[ViewResult]:
    """One :class:`ViewResult` per view in use."""
    return [
        ViewResult(
            name=v.name,
            T_C_B=T,
            rms=float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
            corners=len(e),
            outliers=dropped.count[v.name],
            residuals=e,
            ids=v.ids,
            dropped=np.concatenate(dropped.points[v.name]) if dropped.points[v.name] else np.zeros((0, 2)),
        )
        for v, T, e in zip(active, poses, res, strict=True)
    ]
