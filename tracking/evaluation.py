"""Pose error against a reference: APE as evo computes it, and a latency (time-offset) estimate.

Pure numpy/scipy: no files, no plots (the report and plots are in
:mod:`agilesight.tracking.eval_report`).

* :func:`associate` — evo's nearest-timestamp association (``evo.core.sync``): the shorter
  series is the base, each of its stamps takes the nearest stamp of the other within
  ``t_max_diff``; ``t_offset`` is added to the estimate's stamps first.
* :func:`umeyama` — Umeyama's least-squares SE(3) / Sim(3) alignment (``evo.core.geometry``).
* :func:`ape` — absolute position error (evo's ``APE`` with ``translation_part``) with the
  statistics rmse, mean, median, std (population), min, max, sse, n.
* :func:`estimate_offset` — the time offset that best aligns estimate and truth: position RMSE
  over offsets with the truth interpolated (linear), coarse grid then golden-section refinement,
  resolution far below one frame.
* :func:`evaluate_flight` — per truth object: tracks matched by class and distance, position
  error mean / SD / RMSE / max (gates 3-D, cylinders horizontal), gate yaw error modulo pi,
  latency.

Convention: stamps are int64 ns; an offset ``t_offset`` (seconds) is added to the estimate's
stamps to put them on the truth's clock (evo's ``--t_offset``). An estimate that lags the truth
by ``L`` seconds has ``t_offset = -L``: latency is ``-t_offset``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from agilesight.errors import TrackingError
from agilesight.geometry import wrap_angle_pi
from agilesight.trajectory import PoseSeries

if TYPE_CHECKING:
    from agilesight.flightlog import FlightLog
    from agilesight.tracking.trajio import Trajectory

__all__ = [
    "APEResult",
    "FlightEvaluation",
    "ObjectEvaluation",
    "OffsetResult",
    "PAPER_FIGURES",
    "ape",
    "associate",
    "class_from_name",
    "error_stats",
    "estimate_offset",
    "evaluate_flight",
    "seconds",
    "umeyama",
]


def seconds(stamps_ns: np.ndarray) -> np.ndarray:
    """Float seconds of int64 ns stamps, rounded as parsing their decimal text would round them.

    Convention: ``sec + frac`` (one rounding), so a TUM stamp read as ns and converted back equals
    ``float(token)`` — what evo holds — and associations agree with evo's bit for bit.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    return (s // 1_000_000_000).astype(float) + (s % 1_000_000_000).astype(float) / 1e9


def associate(
    ref_stamps_ns: np.ndarray, est_stamps_ns: np.ndarray, t_max_diff: float = 0.01, t_offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i_ref (M,), i_est (M,))`` of nearest stamps, as ``evo.core.sync`` pairs them.

    The shorter series is the base; each of its stamps takes the nearest stamp of the other
    within ``t_max_diff`` (ties to the earlier one), in float seconds with evo's operations.

    Args:
        ref_stamps_ns, est_stamps_ns: sorted int64 ns stamps (equal stamps allowed: each pairs on
            its own, and one found among equal stamps is the last of them, as in evo).
        t_max_diff: largest allowed stamp difference (s).
        t_offset: added to the estimate's stamps (s).
    """
    ref = seconds(ref_stamps_ns)
    est = seconds(est_stamps_ns)
    est_longer = len(est) > len(ref)
    if est_longer:
        short, long_ = ref, est + t_offset
    else:
        short, long_ = est, ref + (-t_offset)
    if len(short) == 0 or len(long_) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    maxd = float(t_max_diff)
    inside = ~((short < long_[0] - maxd) | (short > long_[-1] + maxd))
    i_short = np.nonzero(inside)[0]
    s = short[i_short]
    idx = np.searchsorted(long_, s, side="right")
    idx = np.minimum(idx, len(long_) - 1)
    diff_ub = long_[idx] - s
    diff_lb = np.where(idx > 0, s - long_[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= maxd) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= maxd) & (diff_lb <= diff_ub)
    keep = take_ub | take_lb
    i_long = np.where(take_ub, idx, idx - 1)[keep].astype(np.int64)
    i_short = i_short[keep].astype(np.int64)
    return (i_short, i_long) if est_longer else (i_long, i_short)


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R (3, 3), t (3,), c)`` minimising ``Σ |y_i − (c R x_i + t)|²`` (Umeyama 1991).

    Args:
        x, y: (N, 3) corresponding points (x: estimate, y: reference).
        with_scale: also estimate the scale ``c`` (Sim(3)); else ``c = 1`` (SE(3)).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"umeyama needs two N×3 arrays, got {x.shape} and {y.shape}")
    n = len(x)
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x = float(np.sum(xc**2)) / n
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise TrackingError(f"Umeyama alignment is not possible: the {n} matched positions are degenerate")
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        S[2, 2] = -1.0
    R = u @ S @ vt
    c = float(np.trace(np.diag(d) @ S) / sigma_x) if with_scale else 1.0
    t = my - c * R @ mx
    return R, t, c


def error_stats(errors: np.ndarray) -> dict[str, float]:
    """rmse, mean, median, std (population, as evo), min, max, sse and n of an error vector."""
    e = np.asarray(errors, dtype=float).reshape(-1)
    if e.size == 0:
        nan = float("nan")
        return {
            "rmse": nan,
            "mean": nan,
            "median": nan,
            "std": nan,
            "min": nan,
            "max": nan,
            "sse": nan,
            "n": 0,
        }
    sq = e**2
    return {
        "rmse": float(np.sqrt(np.mean(sq))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(sq)),
        "n": int(e.size),
    }


@dataclass(frozen=True, eq=False)
class APEResult:
    """Absolute position error of an estimate against a reference.

    Attributes:
        stats: :func:`error_stats` of ``errors`` plus ``t_offset`` (s).
        errors: (M,) position error per matched pair (m).
        stamps_ns: (M,) the estimate's stamps of the pairs.
        i_ref, i_est: (M,) indices of the pairs.
        T_align: (4, 4) alignment applied to the estimate (identity without ``align``); scale: its scale.
        est_aligned_xyz, ref_xyz: (M, 3) the matched positions after alignment.
    """

    stats: dict[str, float]
    errors: np.ndarray
    stamps_ns: np.ndarray
    i_ref: np.ndarray
    i_est: np.ndarray
    T_align: np.ndarray = field(default_factory=lambda: np.eye(4))
    scale: float = 1.0
    est_aligned_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ref_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def ape(
    ref: PoseSeries | Trajectory,
    est: PoseSeries | Trajectory,
    align: bool = False,
    correct_scale: bool = False,
    t_max_diff: float = 0.01,
    t_offset: float = 0.0,
) -> APEResult:
    """APE (translation part) of ``est`` against ``ref``, equal to evo's ``evo_ape … [--align]``.

    Poses that share a stamp in a :class:`~agilesight.tracking.trajio.Trajectory` are associated
    and counted one by one, as evo does.
    Raises :class:`TrackingError` when no stamps match (no overlap in time).
    """
    i_ref, i_est = associate(ref.stamps_ns, est.stamps_ns, t_max_diff, t_offset)
    if len(i_ref) == 0:
        raise TrackingError(
            f"no matching timestamps between {ref.name or 'reference'} "
            f"({_span(ref)}) and {est.name or 'estimate'} ({_span(est)}) "
            f"with max. time diff {t_max_diff} s and time offset {t_offset} s"
        )
    p_ref = ref.positions_xyz[i_ref]
    p_est = est.positions_xyz[i_est]
    T = np.eye(4)
    c = 1.0
    if align or correct_scale:
        if len(i_ref) < 3:
            raise TrackingError(f"alignment needs at least 3 matched poses, got {len(i_ref)}")
        R, t, c = umeyama(p_est, p_ref, with_scale=correct_scale)
        T[:3, :3], T[:3, 3] = R, t
        p_est = c * p_est @ R.T + t
    err = np.linalg.norm(p_est - p_ref, axis=1)
    stats = error_stats(err)
    stats["t_offset"] = float(t_offset)
    return APEResult(stats, err, est.stamps_ns[i_est], i_ref, i_est, T, c, p_est, p_ref)


def _span(s: PoseSeries | Trajectory) -> str:
    if len(s) == 0:
        return "empty"
    return f"{s.stamps_ns[0] * 1e-9:.3f}–{s.stamps_ns[-1] * 1e-9:.3f} s"


@dataclass(frozen=True)
class OffsetResult:
    """Result of :func:`estimate_offset`.

    Attributes:
        t_offset: best offset (s) to add to the estimate's stamps; latency = ``-t_offset``.
        rmse: position RMSE at that offset (m); rmse_at_zero: at offset 0.
        n: estimate samples used (the same set for every offset tried).
        observable: False when the truth barely moves, so no offset is preferred.
        curve: (K, 2) the coarse grid (offset s, rmse m) for plotting.
    """

    t_offset: float
    rmse: float
    rmse_at_zero: float
    n: int
    observable: bool
    curve: np.ndarray

    @property
    def latency(self) -> float:
        """Delay of the estimate behind the truth (s)."""
        return -self.t_offset


def estimate_offset(
    ref: PoseSeries,
    est: PoseSeries,
    max_offset: float = 0.5,
    align: bool = False,
    axes: tuple[int, ...] = (0, 1, 2),
    tol: float = 1e-5,
    exclude_ns: np.ndarray | None = None,
    min_motion: float = 0.02,
) -> OffsetResult:
    """The offset (s) in ``[-max_offset, max_offset]`` minimising the position RMSE of
    ``est(t)`` against ``ref(t + offset)`` (ref positions interpolated linearly).

    Args:
        ref, est: truth and estimate.
        max_offset: search half-width (s).
        align: Umeyama SE(3) alignment at every offset tried (for estimates in their own frame).
        axes: position axes compared ((0, 1) for horizontal error).
        tol: final resolution of the golden-section search (s).
        exclude_ns: (G, 2) ns intervals of the truth (gaps) in which nothing is interpolated.
        min_motion: below this RMS displacement of the truth over the window (m) the offset is
            reported unobservable.

    Raises :class:`TrackingError` when the two do not overlap long enough.
    """
    if len(ref) < 2 or len(est) < 2:
        raise TrackingError("offset estimation needs at least 2 poses in each trajectory")
    prob = _offset_problem(ref, est, max_offset, list(axes), align, exclude_ns)
    cost = prob.cost
    grid, vals = _offset_grid(prob, max_offset)
    k = int(np.argmin(vals))
    lo = grid[max(k - 1, 0)]
    hi = grid[min(k + 1, len(grid) - 1)]
    tau = _golden(cost, lo, hi, tol)
    best = cost(tau)
    if vals[k] < best:
        tau, best = float(grid[k]), float(vals[k])
    p0 = prob.interp(0.0)
    motion = float(np.sqrt(np.mean(np.sum((p0 - p0.mean(axis=0)) ** 2, axis=1))))
    return OffsetResult(
        t_offset=float(tau),
        rmse=best,
        rmse_at_zero=cost(0.0) if -max_offset <= 0.0 <= max_offset else float("nan"),
        n=len(prob.te),
        observable=motion >= min_motion,
        curve=np.stack([grid, vals], axis=1),
    )


@dataclass(frozen=True, eq=False)
class _OffsetProblem:
    """Truth ``(tr, pr)`` and the estimate samples ``(te, pe)`` that stay inside it at every offset
    tried (seconds from the truth's first stamp; positions on the compared axes)."""

    tr: np.ndarray
    pr: np.ndarray
    te: np.ndarray
    pe: np.ndarray
    dt_est: float
    align: bool

    def interp(self, tau: float) -> np.ndarray:
        """Truth positions at the estimate stamps shifted by ``tau`` (linear interpolation)."""
        q = self.te + tau
        return np.stack([np.interp(q, self.tr, self.pr[:, k]) for k in range(self.pr.shape[1])], axis=1)

    def cost(self, tau: float) -> float:
        """Position RMSE at offset ``tau`` (after Umeyama SE(3) alignment with ``align``)."""
        p_ref = self.interp(tau)
        p_est = self.pe
        if self.align:
            if self.pr.shape[1] != 3:
                raise ValueError("align needs all 3 axes")
            R, t, _ = umeyama(p_est, p_ref)
            p_est = p_est @ R.T + t
        return float(np.sqrt(np.mean(np.sum((p_est - p_ref) ** 2, axis=1))))


def _offset_problem(
    ref: PoseSeries,
    est: PoseSeries,
    max_offset: float,
    ax: list[int],
    align: bool,
    exclude_ns: np.ndarray | None,
) -> _OffsetProblem:
    """The samples :func:`estimate_offset` compares; raises :class:`TrackingError` when fewer than
    3 estimate poses stay inside the truth's span (and out of its gaps) at every offset."""
    base = int(ref.stamps_ns[0])
    tr = (ref.stamps_ns - base).astype(float) * 1e-9
    te = (est.stamps_ns - base).astype(float) * 1e-9
    use = (te - max_offset >= tr[0]) & (te + max_offset <= tr[-1])
    if exclude_ns is not None and len(exclude_ns):
        g = (np.asarray(exclude_ns, dtype=np.int64) - base).astype(float) * 1e-9
        for a, b in g:
            use &= ~((te + max_offset > a) & (te - max_offset < b))
    if use.sum() < 3:
        raise TrackingError(
            f"offset estimation: only {int(use.sum())} estimate poses of {est.name or 'estimate'} lie inside "
            f"the truth's time span ±{max_offset} s; need at least 3"
        )
    dt_est = float(np.median(np.diff(te)))
    return _OffsetProblem(tr, ref.positions_xyz[:, ax], te[use], est.positions_xyz[:, ax][use], dt_est, align)


def _offset_grid(prob: _OffsetProblem, max_offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets on a grid over ``[-max_offset, max_offset]`` (the finer of the two sample periods,
    at most 10 ms, at most 4001 points) and the cost at each."""
    dt_ref = float(np.median(np.diff(prob.tr)))
    step = max(min(dt_ref, prob.dt_est, 0.01), 1e-4)
    n_grid = int(np.ceil(2 * max_offset / step)) + 1
    if n_grid > 4001:
        n_grid = 4001
    grid = np.linspace(-max_offset, max_offset, n_grid)
    return grid, np.array([prob.cost(float(g)) for g in grid])


def _golden(f, a: float, b: float, tol: float) -> float:  # noqa: ANN001 - a scalar function
    """Minimum of a unimodal ``f`` on ``[a, b]`` by golden-section search to ``tol``."""
    g = (np.sqrt(5.0) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return float((a + b) / 2)


# ---------------------------------------------------------------------------------------- flights
#: The AgilePilot paper's figures (Khan et al., 2025), printed beside each run. As printed, the
#: obstacle mean (0.19 m) exceeds its RMSE (0.076 m), which no single error series can do; the
#: two figures probably come from different measurements.
PAPER_FIGURES: dict[str, float] = {
    "gate_position_rmse": 0.37,
    "gate_position_mean": 0.22,
    "obstacle_position_rmse": 0.076,
    "obstacle_position_mean": 0.19,
    "gate_yaw_mean": 0.3,
    "delay_max": 0.1,
}

_CLASS_PREFIXES = {"gate": "gate", "cylinder": "cylinder", "obstacle": "cylinder", "pole": "cylinder"}


def class_from_name(name: str) -> str | None:
    """``gate`` / ``cylinder`` from a name such as ``gate_3`` or ``pole_1`` (None if neither)."""
    head = name.split("_")[0].split("/")[-1].lower().rstrip("0123456789")
    return _CLASS_PREFIXES.get(head)


@dataclass(frozen=True, eq=False)
class ObjectEvaluation:
    """Error of the tracks matched to one truth object.

    Attributes:
        name, cls: the truth object and its class (``gate`` / ``cylinder``).
        tracks: names of the tracks matched to it.
        stamps_ns: (M,) estimate stamps evaluated.
        position_errors: (M,) position error (m): 3-D for gates, horizontal (x, y) for cylinders.
        error_axes: ``"xyz"`` or ``"xy"``.
        position: :func:`error_stats` of ``position_errors``.
        yaw_errors: (M,) gate yaw error wrapped to [-pi/2, pi/2) (yaw is known modulo pi), else None.
        yaw: :func:`error_stats` of ``|yaw_errors|`` (gates), else None.
        latency: estimated delay of the estimate behind the truth (s), None when not observable.
        latency_note: why the latency is None, or which track it was measured on.
    """

    name: str
    cls: str
    tracks: tuple[str, ...]
    stamps_ns: np.ndarray
    position_errors: np.ndarray
    error_axes: str
    position: dict[str, float]
    yaw_errors: np.ndarray | None
    yaw: dict[str, float] | None
    latency: float | None
    latency_note: str

    def to_dict(self) -> dict:
        """The JSON form of DESIGN.md (``class``, ``position``, ``yaw`` for gates, ``latency``)."""
        d: dict = {
            "class": self.cls,
            "position": _finite(self.position),
            "error_axes": self.error_axes,
            "tracks": list(self.tracks),
            "latency": self.latency,
            "latency_note": self.latency_note,
        }
        if self.yaw is not None:
            d["yaw"] = _finite(self.yaw)
        return d


def _finite(stats: dict[str, float]) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in stats.items()}


@dataclass(frozen=True, eq=False)
class FlightEvaluation:
    """Per-object evaluation of a flight (see :func:`evaluate_flight`).

    Attributes:
        objects: truth object name → :class:`ObjectEvaluation` (objects no track matched have n = 0).
        unmatched_tracks: track name → why it matched no truth object.
        skipped: track name → estimate samples outside the truth's span or inside its gaps.
    """

    objects: dict[str, ObjectEvaluation]
    unmatched_tracks: dict[str, str]
    skipped: dict[str, int]

    def class_summary(self) -> dict[str, dict]:
        """Per class: position stats pooled over its objects, yaw stats (gates), max latency."""
        out: dict[str, dict] = {}
        for cls in ("gate", "cylinder"):
            objs = [o for o in self.objects.values() if o.cls == cls]
            if not objs:
                continue
            pos = np.concatenate([o.position_errors for o in objs])
            d: dict = {"objects": len(objs), "position": _finite(error_stats(pos))}
            d["error_axes"] = "xyz" if cls == "gate" else "xy"
            if cls == "gate":
                yaws = [np.abs(o.yaw_errors) for o in objs if o.yaw_errors is not None]
                d["yaw"] = _finite(error_stats(np.concatenate(yaws) if yaws else np.zeros(0)))
            lat = [o.latency for o in objs if o.latency is not None]
            d["latency_max"] = max(lat) if lat else None
            d["latency_mean"] = float(np.mean(lat)) if lat else None
            out[cls] = d
        return out

    def to_dict(self) -> dict:
        """JSON layout of DESIGN.md, plus ``classes``, ``unmatched_tracks``, ``skipped`` and ``paper``."""
        return {
            "objects": {k: v.to_dict() for k, v in self.objects.items()},
            "classes": self.class_summary(),
            "unmatched_tracks": dict(self.unmatched_tracks),
            "skipped": dict(self.skipped),
            "paper": dict(PAPER_FIGURES),
        }


def _in_gaps(stamps_ns: np.ndarray, gaps: np.ndarray | None) -> np.ndarray:
    bad = np.zeros(len(stamps_ns), dtype=bool)
    if gaps is None:
        return bad
    for a, b in np.asarray(gaps, dtype=np.int64).reshape(-1, 2):
        bad |= (stamps_ns > a) & (stamps_ns < b)
    return bad


def _truth_at(
    truth: PoseSeries, stamps_ns: np.ndarray, gaps: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    if len(truth) == 1:
        ok = stamps_ns == truth.stamps_ns[0]
        return np.repeat(truth.T, len(stamps_ns), axis=0), ok
    T, ok = truth.interpolate(stamps_ns)
    return T, ok & ~_in_gaps(stamps_ns, gaps)


def _pos_error(T_est: np.ndarray, T_true: np.ndarray, cls: str) -> np.ndarray:
    ax = slice(0, 2) if cls == "cylinder" else slice(0, 3)
    return np.linalg.norm(T_est[:, ax, 3] - T_true[:, ax, 3], axis=1)


def _yaw_error(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    ye = np.arctan2(T_est[:, 1, 0], T_est[:, 0, 0])
    yt = np.arctan2(T_true[:, 1, 0], T_true[:, 0, 0])
    return np.asarray(wrap_angle_pi(ye - yt), dtype=float)


def evaluate_flight(
    truth: FlightLog,
    tracks: FlightLog | dict[str, PoseSeries],
    max_match_distance: float = 2.0,
    estimate_latency: bool = True,
    max_latency: float = 0.3,
    max_shared_fraction: float = 0.2,
) -> FlightEvaluation:
    """Per-object pose error of tracks against the mocap truth of a flight.

    Each track is matched to the truth object of its class (from its name, ``gate_3`` /
    ``cylinder_1``; any class when the name says neither) with the smallest mean distance over the
    track's samples; tracks farther than ``max_match_distance`` (m) stay unmatched. Several tracks
    of one object one after the other (fragments) are pooled; a track that shares more than
    ``max_shared_fraction`` of its stamps with a closer track of the same object is a duplicate
    (a false track beside the true one) and is listed as unmatched instead. Errors are taken at
    the estimate stamps with the truth interpolated there; samples outside the truth's span or in
    its gaps are skipped and counted.

    Args:
        truth: a :class:`~agilesight.flightlog.FlightLog` with truth poses (and ``objects``).
        tracks: a FlightLog (its ``estimates``) or a dict track name → :class:`PoseSeries`.
        max_match_distance: largest mean distance (m) for a track to count as an object's.
        estimate_latency: also estimate each object's latency (:func:`estimate_offset`).
        max_latency: search half-width of the latency estimate (s).

    Convention: gate position error is 3-D, cylinder error horizontal (x, y); gate yaw error is
    wrapped modulo pi.

    Raises :class:`TrackingError` when there are no tracks, no truth objects, or no track overlaps
    the truth in time.
    """
    est: dict[str, PoseSeries] = dict(tracks if isinstance(tracks, dict) else tracks.estimates)
    poses: dict[str, PoseSeries] = truth.poses
    gaps: dict[str, np.ndarray] = getattr(truth, "pose_gaps", {})
    objects = _truth_objects(truth)
    if not est:
        raise TrackingError("no tracks (estimates) to evaluate")
    m = _match_tracks(est, objects, poses, gaps, max_match_distance)
    _drop_duplicates(m, max_shared_fraction)
    out: dict[str, ObjectEvaluation] = {}
    for oname, ocls in objects:
        names = tuple(m.matched[oname])
        latency, note = None, "no track"
        if names and estimate_latency:
            longest = max(names, key=lambda n: len(m.samples[n][0]))
            latency, note = _latency(poses[oname], est[longest], longest, ocls, max_latency, gaps.get(oname))
        elif names:
            note = "not estimated"
        out[oname] = _object_evaluation(oname, ocls, names, m.samples, latency, note)
    return FlightEvaluation(out, m.unmatched, m.skipped)


def _truth_objects(truth: FlightLog) -> list[tuple[str, str]]:
    """``(name, class)`` of the truth's objects with poses (the log's objects, else the mocap bodies
    other than the drone whose names tell their class); raises :class:`TrackingError` if none."""
    poses = truth.poses
    drone = getattr(truth, "drone", "drone")
    objects = [(o.name, o.cls) for o in getattr(truth, "objects", []) if o.name in poses and o.cls != "drone"]
    if not objects:
        objects = [(n, c) for n in poses if n != drone and (c := class_from_name(n)) is not None]
    if not objects:
        raise TrackingError(
            f"{getattr(truth, 'path', 'truth')}: no truth objects "
            "(mocap bodies other than the drone) to evaluate"
        )
    return objects


@dataclass(frozen=True, eq=False)
class _Matches:
    """Tracks matched to truth objects: per object its track names; per unmatched track why; per
    matched track the samples skipped (outside the truth), its mean distance, and its samples
    ``(stamps, T_est, T_true)``."""

    matched: dict[str, list[str]]
    unmatched: dict[str, str]
    skipped: dict[str, int]
    mean_err: dict[str, float]
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]


def _nearest_object(
    ts: PoseSeries,
    tcls: str | None,
    objects: list[tuple[str, str]],
    poses: dict[str, PoseSeries],
    gaps: dict[str, np.ndarray],
) -> tuple[tuple[float, str] | None, bool]:
    """``((mean distance, name) of the nearest object of the track's class or None, whether any of
    them overlaps the track in time)``."""
    best: tuple[float, str] | None = None
    overlap = False
    for oname, ocls in objects:
        if tcls is not None and ocls != tcls:
            continue
        T_true, ok = _truth_at(poses[oname], ts.stamps_ns, gaps.get(oname))
        if not ok.any():
            continue
        overlap = True
        d = float(np.mean(_pos_error(ts.T[ok], T_true[ok], ocls)))
        if best is None or d < best[0]:
            best = (d, oname)
    return best, overlap


def _match_tracks(
    est: dict[str, PoseSeries],
    objects: list[tuple[str, str]],
    poses: dict[str, PoseSeries],
    gaps: dict[str, np.ndarray],
    max_match_distance: float,
) -> _Matches:
    """Each track to the nearest truth object of its class within ``max_match_distance``; raises
    :class:`TrackingError` when no track overlaps the truth in time."""
    m = _Matches({n: [] for n, _ in objects}, {}, {}, {}, {})
    any_overlap = False
    for tname, ts in est.items():
        best, overlap = _nearest_object(ts, class_from_name(tname), objects, poses, gaps)
        any_overlap |= overlap
        if best is None:
            m.unmatched[tname] = "no truth object of its class overlaps it in time"
            continue
        if best[0] > max_match_distance:
            m.unmatched[tname] = (
                f"nearest {class_from_name(best[1]) or ''} {best[1]} is {best[0]:.2f} m away on average"
            )
            continue
        oname = best[1]
        m.matched[oname].append(tname)
        m.mean_err[tname] = best[0]
        T_true, ok = _truth_at(poses[oname], ts.stamps_ns, gaps.get(oname))
        m.skipped[tname] = int((~ok).sum())
        m.samples[tname] = (ts.stamps_ns[ok], ts.T[ok], T_true[ok])
    if not any_overlap:
        raise TrackingError("no track overlaps the truth in time (check that tracks and truth share a clock)")
    return m


def _drop_duplicates(m: _Matches, max_shared_fraction: float) -> None:
    """One object, one track at a time: a track that runs alongside a better one on the same
    object is a false (duplicate) track, not a fragment; it moves from ``matched`` to
    ``unmatched``."""
    for oname, names in m.matched.items():
        kept: list[str] = []
        for tname in sorted(names, key=lambda n: m.mean_err[n]):
            st = m.samples[tname][0]
            taken = np.concatenate([m.samples[k][0] for k in kept]) if kept else np.zeros(0, np.int64)
            shared = np.isin(st, taken).mean() if len(st) else 0.0
            if shared > max_shared_fraction:
                m.unmatched[tname] = (
                    f"duplicate of {kept[0]} on {oname}: runs alongside it ({shared:.0%} of its stamps), "
                    f"{m.mean_err[tname]:.2f} m away on average"
                )
                m.skipped.pop(tname, None)
                continue
            kept.append(tname)
        m.matched[oname] = sorted(kept, key=names.index)


def _latency(
    truth: PoseSeries,
    track: PoseSeries,
    name: str,
    cls: str,
    max_latency: float,
    gaps: np.ndarray | None,
) -> tuple[float | None, str]:
    """The latency of one track against its object's truth (None when it cannot be told), and a
    note on how it was found."""
    try:
        r = estimate_offset(
            truth,
            track,
            max_offset=max_latency,
            axes=(0, 1) if cls == "cylinder" else (0, 1, 2),
            exclude_ns=gaps,
        )
    except TrackingError as e:
        return None, f"not estimated: {e}"
    if r.observable:
        return r.latency, f"from track {name} ({r.n} samples)"
    return None, "not observable: the object barely moves while tracked"


def _object_evaluation(
    oname: str,
    ocls: str,
    names: tuple[str, ...],
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    latency: float | None,
    note: str,
) -> ObjectEvaluation:
    """The errors of one object over the samples of its tracks, in stamp order."""
    if names:
        st = np.concatenate([samples[n][0] for n in names])
        Te = np.concatenate([samples[n][1] for n in names])
        Tt = np.concatenate([samples[n][2] for n in names])
        order = np.argsort(st, kind="stable")
        st, Te, Tt = st[order], Te[order], Tt[order]
    else:
        st, Te, Tt = np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
    perr = _pos_error(Te, Tt, ocls)
    yerr = _yaw_error(Te, Tt) if ocls == "gate" else None
    return ObjectEvaluation(
        name=oname,
        cls=ocls,
        tracks=names,
        stamps_ns=st,
        position_errors=perr,
        error_axes="xy" if ocls == "cylinder" else "xyz",
        position=error_stats(perr),
        yaw_errors=yerr,
        yaw=error_stats(np.abs(yerr)) if yerr is not None else None,
        latency=latency,
        latency_note=note,
    )
