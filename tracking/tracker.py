"""The multi-object tracker: predictor, hypothesiser, associator, updater, initiator and deleter
wired together (Stone Soup's ``MultiTargetTracker`` shape), driven by ``update(t, measurements)``
(live runtime) or by iterating over ``(t, measurements)`` frames (replaying a log).

Timing: every measurement is applied at its own exposure time (``stamp_ns``); measurements with
the same stamp form one scan (one image). Late (out-of-order) measurements are handled by
re-filtering: the tracker keeps the scans of the last ``history`` seconds together with a snapshot
of every track taken just before each scan; a scan older than the newest one already applied rolls
the tracker back to the snapshot before it, inserts (or merges) it, and re-applies the later
scans — so the result is exactly what in-order arrival would have given. A measurement older than
the window is dropped and counted in :attr:`MultiObjectTracker.stats` (``late_dropped``).
This costs one snapshot per scan (a copy of each track's state and covariance), which is cheaper
than retrodiction bookkeeping and is exact for association as well as for the filters.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from agilesight.errors import TrackingError
from agilesight.tracking.association import GNNAssociator, MahalanobisHypothesiser, chi2_gate
from agilesight.tracking.deleter import TimeCovarianceDeleter
from agilesight.tracking.filters import EKFPredictor, EKFUpdater, ObjectEKF, predict_state
from agilesight.tracking.initiator import MofNInitiator
from agilesight.tracking.models import (
    CylinderModel,
    CylinderModelConfig,
    GateModel,
    GateModelConfig,
    ObjectModel,
)
from agilesight.tracking.types import MeasurementLike, Track, TrackStatus

__all__ = ["MultiObjectTracker", "TrackerConfig", "track_frames"]

#: times closer than this (s) are the same instant (float seconds vs int nanosecond stamps).
_EPS = 1e-6


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (SI units).

    Attributes:
        gate: gate motion model (process noise, priors).
        cylinder: cylinder motion model.
        gate_probability: chi-square gate probability for Mahalanobis gating.
        confirm_m: hits needed within ``confirm_n`` scans to confirm a track.
        confirm_n: window of the M-of-N confirmation.
        min_init_distance: no new track within this distance (m) of a live one of its class.
        tentative_timeout: a tentative track is deleted after this long without a hit (s).
        confirmed_timeout: a confirmed track coasts this long without a hit before deletion (s).
        max_position_std: delete when a position std along a world axis grows beyond this (m).
        history: window (s) of scans kept for re-filtering late measurements.
        angle_gate_probability: a gate-yaw innovation outside this 1-D chi-square probability is
            an outlier: that update applies the position only.
        angle_reset_after: after this many consecutive yaw outliers the yaw is re-initialised.
        maneuver_velocity_std: std (m/s) of the unmodelled velocity change assumed when a track
            manoeuvres (an object stopping, turning or reversing: 0–1 m/s objects change velocity
            by up to ~1 m/s at once); 0 turns manoeuvre handling off.
        maneuver_age: how long ago (s) that change is taken to have happened.
        maneuver_probability: a measurement whose squared distance exceeds this chi-square
            quantile is a manoeuvre sign: the track's covariance is inflated before the update.

    Manoeuvres: association runs in two passes. The first gates with the predicted covariance;
    a pair accepted with a distance beyond ``maneuver_probability`` gets the manoeuvre covariance
    (:meth:`ObjectModel.maneuver_covariance`) added before its update. The second pass offers
    the measurements nobody took to the confirmed tracks that got nothing in this scan nor in the
    one before (a single stray measurement is not a manoeuvre), gated with the inflated
    covariance and no farther than ``min_init_distance`` — so a gate that reverses at 0.6 m/s is
    re-acquired within a frame or two instead of being lost, while the process noise can stay low
    enough to average the noisy measurements of distant objects.
    """

    gate: GateModelConfig = field(default_factory=GateModelConfig)
    cylinder: CylinderModelConfig = field(default_factory=CylinderModelConfig)
    gate_probability: float = 0.9999
    confirm_m: int = 3
    confirm_n: int = 5
    min_init_distance: float = 0.5
    tentative_timeout: float = 0.5
    confirmed_timeout: float = 2.0
    max_position_std: float = 1.0
    history: float = 0.5
    angle_gate_probability: float = 0.999
    angle_reset_after: int = 3
    maneuver_velocity_std: float = 1.0
    maneuver_age: float = 0.2
    maneuver_probability: float = 0.999

    def __post_init__(self) -> None:
        if not 1 <= self.confirm_m <= self.confirm_n:
            raise ValueError(f"need 1 <= confirm_m <= confirm_n, got {self.confirm_m} and {self.confirm_n}")
        for name in ("gate_probability", "angle_gate_probability", "maneuver_probability"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        for name in ("tentative_timeout", "confirmed_timeout", "max_position_std", "history"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.min_init_distance < 0 or self.angle_reset_after < 1:
            raise ValueError("min_init_distance must be >= 0 and angle_reset_after >= 1")
        if self.maneuver_velocity_std < 0 or self.maneuver_age < 0:
            raise ValueError("maneuver_velocity_std and maneuver_age must be >= 0")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "tracker config") -> TrackerConfig:
        """Settings from a mapping (e.g. a YAML file's content); nested ``gate:`` / ``cylinder:``
        mappings set the model configs. Unknown keys and non-numeric values raise
        :class:`TrackingError` naming ``where`` and the field."""
        if not isinstance(d, Mapping):
            raise TrackingError(f"{where}: expected a mapping of settings, got {type(d).__name__}")
        kw: dict[str, Any] = {}
        models = {"gate": GateModelConfig, "cylinder": CylinderModelConfig}
        for key, value in d.items():
            if key in models:
                kw[key] = _dataclass_from(models[key], value, f"{where}: {key}")
            else:
                kw[key] = value
        base = _dataclass_from(cls, {k: v for k, v in kw.items() if k not in models}, where)
        return replace(base, **{k: v for k, v in kw.items() if k in models})


class _Record:
    """Mutable per-track bookkeeping (internal)."""

    __slots__ = ("id", "serial", "model", "ekf", "status", "history", "scans", "hits", "last_update")

    def __init__(self, serial: int, model: ObjectModel, ekf: ObjectEKF, history: deque[bool]) -> None:
        self.serial = serial
        self.id = f"tentative_{serial}"
        self.model = model
        self.ekf = ekf
        self.status = TrackStatus.TENTATIVE
        self.history = history
        self.scans = 1
        self.hits = 1
        self.last_update = ekf.t


@dataclass
class _Scan:
    stamp_ns: int
    measurements: list[MeasurementLike]
    snapshot: tuple | None = None


class MultiObjectTracker:
    """One EKF per gate / cylinder, GNN association per class, M-of-N lifecycle.

    Example:
        >>> tracker = MultiObjectTracker()
        >>> tracks = tracker.update(0.0, [Measurement(z, R, "gate", 0)])  # doctest: +SKIP
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = c = config or TrackerConfig()
        self.models: dict[str, ObjectModel] = {
            "gate": GateModel(c.gate),
            "cylinder": CylinderModel(c.cylinder),
        }
        self.predictor = EKFPredictor()
        self.updater = EKFUpdater(chi2_gate(c.angle_gate_probability, 1), c.angle_reset_after)
        self.hypothesiser = MahalanobisHypothesiser(c.gate_probability)
        self.associator = GNNAssociator()
        self._maneuver = {
            cls: m.maneuver_covariance(c.maneuver_velocity_std, c.maneuver_age)
            for cls, m in self.models.items()
        }
        self.initiator = MofNInitiator(c.confirm_m, c.confirm_n, c.min_init_distance)
        self.deleter = TimeCovarianceDeleter(c.tentative_timeout, c.confirmed_timeout, c.max_position_std)
        self._records: list[_Record] = []
        self._serial = 0
        self._counters = dict.fromkeys(self.models, 0)
        self._scans: list[_Scan] = []
        self._last_ns: int | None = None
        #: counters: ``scans``, ``late_refiltered`` (scans re-applied for late data),
        #: ``late_dropped`` (measurements older than the window), ``rejected`` (NaN input),
        #: ``deleted`` (tracks deleted), ``maneuvers`` (updates with an inflated covariance).
        self.stats: dict[str, int] = dict.fromkeys(
            ("scans", "late_refiltered", "late_dropped", "rejected", "deleted", "maneuvers"), 0
        )

    # -- public API -------------------------------------------------------------------------
    def update(self, t: float, measurements: Iterable[MeasurementLike]) -> list[Track]:
        """Apply measurements (each at its own exposure time) and return the live tracks at ``t``.

        Args:
            t: current time (s), e.g. the exposure time of the image just processed or "now".
            measurements: world-frame measurements (:class:`~agilesight.tracking.types.MeasurementLike`);
                those sharing a ``stamp_ns`` form one scan. An empty list is an image at ``t`` in which
                nothing was detected (every track gets a miss); use :meth:`tracks` to only read.

        Returns:
            Tentative, confirmed and coasting tracks, states predicted to ``t`` (or to their last
            update when that is later).

        Raises:
            TrackingError: a measurement of an unknown class or of an unsupported length.
        """
        groups: dict[int, list[MeasurementLike]] = {}
        for m in measurements:
            if self._validate(m):
                groups.setdefault(int(m.stamp_ns), []).append(m)
        if not groups:  # an image in which nothing was detected: an empty scan at t
            groups[int(round(t * 1e9))] = []
        for s in sorted(groups):
            self._ingest(s, groups[s])
        self._delete_stale(t)
        return self.tracks(t)

    def tracks(self, t: float | None = None) -> list[Track]:
        """Snapshots of the live tracks, predicted to ``t`` (s) when given and later than their time."""
        out = []
        for r in self._records:
            x, P, ts = r.ekf.x, r.ekf.P, r.ekf.t
            if t is not None and t - ts > _EPS:
                x, P = predict_state(r.model, x, P, t - ts)
                ts = t
            out.append(
                Track(
                    r.id, r.model.class_name, x.copy(), P.copy(), r.status, ts, r.last_update, r.hits, r.model
                )
            )
        return out

    def confirmed(self, t: float | None = None) -> list[Track]:
        """Confirmed and coasting tracks only."""
        return [tr for tr in self.tracks(t) if tr.is_confirmed]

    def run(
        self, frames: Iterable[tuple[float, Sequence[MeasurementLike]]]
    ) -> Iterator[tuple[float, list[Track]]]:
        """Iterator driver: for each ``(t, measurements)`` frame yield ``(t, tracks)``."""
        for t, ms in frames:
            yield t, self.update(t, ms)

    # -- internals --------------------------------------------------------------------------
    def _validate(self, m: MeasurementLike) -> bool:
        model = self.models.get(m.class_name)
        if model is None:
            raise TrackingError(f"measurement class {m.class_name!r}: expected one of {sorted(self.models)}")
        z = np.asarray(m.z)
        if z.ndim != 1 or len(z) not in model.measurement_dims:
            raise TrackingError(
                f"{m.class_name} measurement z has shape {z.shape}: "
                f"expected length in {model.measurement_dims}"
            )
        if np.asarray(m.R).shape != (len(z), len(z)):
            raise TrackingError(
                f"{m.class_name} measurement R has shape {np.shape(m.R)}: expected {len(z)}×{len(z)}"
            )
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(m.R))):
            self.stats["rejected"] += 1
            return False
        return True

    def _ingest(self, stamp_ns: int, ms: list[MeasurementLike]) -> None:
        if self._last_ns is None or stamp_ns > self._last_ns:
            scan = _Scan(stamp_ns, list(ms), self._snapshot())
            self._scans.append(scan)
            self._process(scan)
            self._last_ns = stamp_ns
            self._prune()
            return
        # Late: roll back to the snapshot before the first scan not older than it, re-apply.
        k = next(i for i, sc in enumerate(self._scans) if sc.stamp_ns >= stamp_ns) if self._scans else 0
        if not self._scans or (k == 0 and not self._restorable(self._scans[0], stamp_ns)):
            self.stats["late_dropped"] += len(ms)
            return
        if self._scans[k].stamp_ns == stamp_ns:
            self._scans[k].measurements.extend(ms)
        else:
            self._scans.insert(k, _Scan(stamp_ns, list(ms), self._scans[k].snapshot))
        snap = self._scans[k].snapshot
        assert snap is not None  # each scan is stored with the snapshot taken before it
        self._restore(snap)
        for sc in self._scans[k:]:
            sc.snapshot = self._snapshot()
            self._process(sc)
            self.stats["late_refiltered"] += 1

    def _restorable(self, first: _Scan, stamp_ns: int) -> bool:
        """A snapshot may take a scan only if no track in it is newer than that scan."""
        snap = first.snapshot
        return snap is not None and all(row[5] <= stamp_ns * 1e-9 for row in snap[0])

    def _prune(self) -> None:
        assert self._last_ns is not None  # called after a scan is taken
        horizon = self._last_ns - int(self.config.history * 1e9)
        while len(self._scans) > 1 and self._scans[0].stamp_ns < horizon:
            self._scans.pop(0)

    def _snapshot(self) -> tuple:
        rows = tuple(
            (r.serial, r.id, r.model.class_name, r.ekf.x.copy(), r.ekf.P.copy(), r.ekf.t, r.status,
             tuple(r.history), r.scans, r.hits, r.last_update, r.ekf.angle_outliers)
            for r in self._records
        )  # fmt: skip
        return rows, dict(self._counters), self._serial

    def _restore(self, snap: tuple) -> None:
        rows, counters, serial = snap
        records = []
        for sid, tid, cls, x, P, t, status, hist, scans, hits, last, outliers in rows:
            model = self.models[cls]
            rec = _Record(sid, model, ObjectEKF(model, x, P, t), deque(hist, maxlen=self.config.confirm_n))
            rec.ekf.angle_outliers = outliers
            rec.id, rec.status, rec.scans, rec.hits, rec.last_update = tid, status, scans, hits, last
            records.append(rec)
        self._records = records
        self._counters = dict(counters)
        self._serial = serial

    def _process(self, scan: _Scan) -> None:
        ts = scan.stamp_ns * 1e-9
        self.stats["scans"] += 1
        old = list(self._records)
        for r in old:
            self.predictor.predict(r.ekf, ts)
        hit: set[int] = set()
        for cls, model in self.models.items():
            recs = [r for r in old if r.model is model]
            ms = [m for m in scan.measurements if m.class_name == cls]
            if not ms:
                continue
            zs = [np.asarray(m.z, dtype=float) for m in ms]
            Rs = [np.asarray(m.R, dtype=float) for m in ms]
            leftovers = self._associate(model, recs, zs, Rs, ts, hit) if recs else tuple(range(len(ms)))
            positions = [model.position(r.ekf.x) for r in recs]
            for j in leftovers:
                x0, P0 = model.initiate(zs[j], Rs[j])
                p0 = model.position(x0)
                if not self.initiator.may_initiate(p0, np.array(positions).reshape(-1, 3)):
                    continue
                self._serial += 1
                rec = _Record(self._serial, model, ObjectEKF(model, x0, P0, ts), self.initiator.new_history())
                self._records.append(rec)
                positions.append(p0)
                self._review(rec)
        for r in old:
            r.history.append(r.serial in hit)
            r.scans += 1
            self._review(r)
        self._delete_stale(ts)

    def _associate(
        self,
        model: ObjectModel,
        recs: list[_Record],
        zs: list[np.ndarray],
        Rs: list[np.ndarray],
        ts: float,
        hit: set[int],
    ) -> tuple[int, ...]:
        """Two-pass GNN (see :class:`TrackerConfig`): updates the tracks hit, returns unused measurements."""
        M = self._maneuver[model.class_name]
        maneuvers = self.config.maneuver_velocity_std > 0
        xs = np.stack([r.ekf.x for r in recs])
        Ps = np.stack([r.ekf.P for r in recs])
        d2, gate = self.hypothesiser.distances(model, xs, Ps, zs, Rs)
        a = self.associator.associate(d2, gate)
        pairs = list(a.pairs)
        p_man = self.config.maneuver_probability
        inflate = [
            maneuvers and d2[i, j] > chi2_gate(p_man, model.association_dims(len(zs[j]))) for i, j in pairs
        ]
        leftovers = a.unassigned_measurements
        # Second pass: confirmed tracks that missed this scan and the one before (one stray
        # measurement is not a manoeuvre), against the measurements nobody took.
        free = [
            i
            for i in a.unassigned_tracks
            if recs[i].status is not TrackStatus.TENTATIVE and not recs[i].history[-1]
        ]
        if maneuvers and free and leftovers:
            d2b, gate_b = self.hypothesiser.distances(
                model, xs[free], Ps[free] + M, [zs[j] for j in leftovers], [Rs[j] for j in leftovers]
            )
            for fi, i in enumerate(free):
                p = model.position(xs[i])
                for lj, j in enumerate(leftovers):
                    k = min(3, len(zs[j]))  # the position part of the measurement
                    if np.linalg.norm(zs[j][:k] - p[:k]) > self.config.min_init_distance:
                        d2b[fi, lj] = np.inf
            b = self.associator.associate(d2b, gate_b)
            pairs += [(free[fi], leftovers[lj]) for fi, lj in b.pairs]
            inflate += [True] * len(b.pairs)
            leftovers = tuple(leftovers[lj] for lj in b.unassigned_measurements)
        for (i, j), infl in zip(pairs, inflate, strict=True):
            rec = recs[i]
            if infl:
                rec.ekf.P = rec.ekf.P + M
                self.stats["maneuvers"] += 1
            self.updater.update(rec.ekf, zs[j], Rs[j])
            rec.last_update = ts
            rec.hits += 1
            hit.add(rec.serial)
        return leftovers

    def _review(self, r: _Record) -> None:
        new = self.initiator.review(r.status, r.history, r.scans)
        if r.status is TrackStatus.TENTATIVE and new is TrackStatus.CONFIRMED:
            cls = r.model.class_name
            self._counters[cls] += 1
            r.id = f"{cls}_{self._counters[cls]}"
        r.status = new

    def _delete_stale(self, t: float) -> None:
        keep = []
        for r in self._records:
            if r.status is not TrackStatus.DELETED:
                P = r.ekf.P
                if t - r.ekf.t > _EPS:
                    P = predict_state(r.model, r.ekf.x, P, t - r.ekf.t)[1]
                if self.deleter.reason(r.status, r.last_update, t, r.model.position_variances(P)) is None:
                    keep.append(r)
                    continue
            self.stats["deleted"] += 1
        self._records = keep


def _dataclass_from(klass: type, d: Any, where: str) -> Any:
    if not isinstance(d, Mapping):
        raise TrackingError(f"{where}: expected a mapping, got {type(d).__name__}")
    names = {f.name: f for f in fields(klass)}
    kw = {}
    for key, value in d.items():
        f = names.get(key)
        if f is None:
            known = ", ".join(n for n in names if n not in ("gate", "cylinder"))
            raise TrackingError(f"{where}: unknown field {key!r} (known: {known})")
        default = getattr(klass(), key)
        if isinstance(default, bool) or not isinstance(default, int | float):
            kw[key] = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise TrackingError(f"{where}: field {key!r} must be a number, got {value!r}")
        if isinstance(default, int) and float(value) != int(value):
            raise TrackingError(f"{where}: field {key!r} must be an integer, got {value!r}")
        kw[key] = int(value) if isinstance(default, int) else float(value)
    try:
        return klass(**kw)
    except (TypeError, ValueError) as e:
        raise TrackingError(f"{where}: {e}") from None


def track_frames(
    frames: Iterable[tuple[float, Sequence[MeasurementLike]]], config: TrackerConfig | None = None
) -> Iterator[tuple[float, list[Track]]]:
    """Replay frames of ``(t, measurements)`` through a fresh tracker, yielding ``(t, tracks)``."""
    yield from MultiObjectTracker(config).run(frames)
