"""Detector (or oracle keypoints) → pose → tracker over a flight log, written as a track log.

For every image of the flight log:

1. keypoints: the detector's (``agilesight.vision.detect.Detector``), or — oracle mode — the log's
   ``/truth/keypoints`` plus Gaussian pixel noise of ``oracle_noise_px`` (drawn from a generator
   seeded with ``seed``, so a run replays exactly);
2. camera pose at the exposure time through the frame chain
   (:func:`agilesight.vision.pose.camera_poses_at`: drone mocap pose interpolated to the image
   stamp, then the camera extrinsics ``T_B_C``);
3. pose per object: :func:`agilesight.vision.pose.solve_gate` (with the camera attitude ``R_W_C``
   and, when a confirmed track projects near the keypoints, that track's predicted pose as the
   prior) or :func:`agilesight.vision.pose.solve_cylinder`;
4. conversion to a world-frame measurement with :func:`agilesight.vision.pose.to_world`
   (``[x, y, z, yaw]`` for gates, ``[x, y, z_base]`` for cylinders, covariance carried through the
   frame chain), stamped with the exposure time;
5. :meth:`MultiObjectTracker.update` at the image stamp.

The output log holds the camera info and extrinsics, ``/detections`` (the keypoints used, per
image), and ``/estimates/<track>`` (``PoseWithCovarianceStamped``) for every confirmed track at
every image stamp while it was updated within ``publish_coast`` seconds.

Convention: estimates are stamped with the image exposure time they refer to (no added latency).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agilesight.datasets.annotate import SceneBody, annotate_frame
from agilesight.detection import KeypointObject
from agilesight.errors import FlightLogError, TrackingError, VisionError
from agilesight.flightlog import FlightLog, FlightLogWriter
from agilesight.geometry import invert_T
from agilesight.objects import cylinder_keypoints, gate_keypoints_seen_from
from agilesight.tracking.metrics import gospa, identity_metrics
from agilesight.tracking.tracker import MultiObjectTracker, TrackerConfig
from agilesight.tracking.types import Track
from agilesight.vision.detect import Detector
from agilesight.vision.nms import box_iou_matrix
from agilesight.vision.pose import camera_poses_at, solve_cylinder, solve_gate, to_world
from agilesight.vision.pose.cylinder import CylinderResult
from agilesight.vision.pose.gate import GateResult

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera

__all__ = [
    "FrameResult",
    "HintGate",
    "TrackRunConfig",
    "TrackRunResult",
    "noisy_keypoints",
    "replay",
    "run_tracking",
    "score_against_truth",
    "track_hints",
    "truth_visibility",
]

TRUTH_TOPIC = "/truth/keypoints"


@dataclass(frozen=True)
class TrackRunConfig:
    """Settings of one ``agilesight track`` run.

    Attributes:
        oracle_noise_px: use the log's true keypoints plus this Gaussian noise (px std per
            coordinate) instead of the detector; None runs the detector.
        model: detector model file (None: the shipped one); ignored in oracle mode.
        refiner, corners: second-stage files as :meth:`agilesight.vision.detect.Detector.load`
            takes them ("auto": the shipped ones with the shipped detector, None: without).
        seed: seed of the oracle noise generator.
        sigma_px: keypoint noise the pose covariance assumes (px); None: the oracle noise (at
            least 0.3 px), or with the detector each detection's own keypoint spread, at least
            1.5 px (:func:`object_sigma_px`).
        tracker: tracker settings.
        publish_coast: write a confirmed track's estimate while its last update is at most this old (s).
        prior_radius_px: a confirmed track is used as a gate's pose prior when its centre projects
            within this many pixels of the keypoints' centroid.
        min_score: detections below this confidence are ignored.
        upright: solve gates in 4 DoF (x, y, z, yaw) with the gate upright in the world, the camera
            attitude coming from the drone's mocap pose (else a full 6-DoF solve).
        operating_point: keyword arguments of
            :meth:`agilesight.vision.detect.Detector.set_operating_point` (what the refiner is
            handed: ``max_candidates``, ``candidate_conf``, ``second_pass_min``); empty: the defaults.
        track_hints: hand the detector's second stage, besides the first stage's candidates, where
            each confirmed track projects in the image (:func:`track_hints`), so that a tracked
            object the first stage misses can still be found; only tracks the first stage saw within
            15 frames get them (:class:`HintGate`). With 30 % of the first stage's candidates lost,
            gate recall over tracked frames goes from 0.83 to 0.95; on flights the first stage
            sees whole it adds false positives (0.20 → 0.30 per frame), so it is off by default
            (``benchmarks/bench_track_hints.py``).
    """

    oracle_noise_px: float | None = None
    model: str | None = None
    refiner: str | None = "auto"
    corners: str | None = "auto"
    seed: int = 0
    sigma_px: float | None = None
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    publish_coast: float = 0.3
    prior_radius_px: float = 40.0
    min_score: float = 0.25
    upright: bool = True
    operating_point: dict = field(default_factory=dict)
    track_hints: bool = False


@dataclass(frozen=True)
class TrackRunResult:
    """Summary of a run.

    Attributes:
        frames: images processed; skipped: images without a drone pose at their stamp.
        keypoint_objects: keypoint objects seen; measurements: poses that reached the tracker.
        pose_failures: reason → count of failed pose solves.
        estimates: track id → number of estimates written.
        tracker_stats: the tracker's counters.
        out: the written track log.
        truth: when the log has mocap truth of its objects, per class ``{"id_switches",
            "fragmentations", "mota", "motp", "objects", "tracks"}`` (CLEAR MOT over the published
            estimates against the truth objects in view, match threshold 0.5 m), ``"gospa"``
            (mean per-image GOSPA, c = 1 m, p = 1, both classes) and ``"visibility"``, how the
            objects in view were known (:func:`truth_visibility`: ``"truth_keypoints"``,
            ``"projected"`` or ``"unknown"``) with ``"visibility_note"``; empty otherwise.
    """

    frames: int
    skipped: int
    keypoint_objects: int
    measurements: int
    pose_failures: dict[str, int]
    estimates: dict[str, int]
    tracker_stats: dict[str, int]
    out: Path
    truth: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "skipped": self.skipped,
            "keypoint_objects": self.keypoint_objects,
            "measurements": self.measurements,
            "pose_failures": dict(self.pose_failures),
            "tracks": dict(self.estimates),
            "tracker": dict(self.tracker_stats),
            "out": str(self.out),
            "truth": self.truth,
        }


# -- keypoints ----------------------------------------------------------------------------------
def noisy_keypoints(
    objects: Iterable[KeypointObject], sigma_px: float, rng: np.random.Generator
) -> list[KeypointObject]:
    """Copies of ``objects`` with Gaussian noise (std ``sigma_px`` per coordinate) on labelled keypoints.

    Convention: keypoints with ``v = 0`` stay as they are; boxes are not changed.
    """
    out = []
    for o in objects:
        kp = o.keypoints.copy()
        lab = kp[:, 2] > 0
        kp[lab, :2] += rng.normal(0.0, sigma_px, (int(lab.sum()), 2))
        out.append(replace(o, keypoints=kp, meta=dict(o.meta)))
    return out


# -- the run --------------------------------------------------------------------------------------
def _detector(
    model: str | None,
    refiner: str | None = "auto",
    corners: str | None = "auto",
    operating_point: dict | None = None,
) -> Callable[[np.ndarray, Sequence[KeypointObject]], list[KeypointObject]]:
    for f, what in ((model, "detector model"), (refiner, "refiner"), (corners, "corner model")):
        if f not in (None, "auto") and not (Path(f).is_file() or (f is model and Path(f).is_dir())):
            raise TrackingError(f"{f}: {what} not found")
    try:
        det = Detector.load(model, refiner=refiner, corners=corners)
        det.set_operating_point(**(operating_point or {}))
    except VisionError as e:
        raise TrackingError(f"detector: {e}") from None
    except Exception as e:  # noqa: BLE001 - a corrupt model file is bad input: one line, not a traceback
        raise TrackingError(f"{model}: cannot load the detector model ({type(e).__name__}: {e})") from None
    return det.detect


def track_hints(
    tracks: Iterable[Track],
    camera: Camera,
    T_C_W: np.ndarray,
    gate_size: float = 1.5,
    cylinder_length: float = 1.0,
    margin: float = 0.15,
) -> list[KeypointObject]:
    """Where each confirmed track's object projects in the image, as second-stage candidates.

    Per track: its object's keypoints (gate corners in the order seen from the camera, cylinder
    top / middle / bottom) at the track's pose, projected through ``camera``; a track with a
    keypoint behind the camera or fewer than two inside the image gives none. The box holds the
    projected keypoints, grown by ``margin`` of its larger side (and by 4 px) on each side.
    Hints are named after their track, score 0, ``meta["hint"]`` True.
    """
    W, H = int(camera.width), int(camera.height)
    out = []
    for tk in tracks:
        if not tk.is_confirmed:
            continue
        T_C_O = T_C_W @ tk.T_W_O()
        if tk.class_name == "gate":
            P_O = gate_keypoints_seen_from(invert_T(T_C_O)[:3, 3], gate_size)
            cls = 0
        else:
            P_O = cylinder_keypoints(cylinder_length)
            cls = 1
        P_C = P_O @ T_C_O[:3, :3].T + T_C_O[:3, 3]
        if (P_C[:, 2] <= 0.05).any():
            continue
        uv = camera.project(P_C)
        inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        if inside.sum() < 2:
            continue
        lo, hi = np.nanmin(uv, axis=0), np.nanmax(uv, axis=0)
        grow = margin * float(max(hi - lo)) + 4.0
        box = np.clip(np.r_[lo - grow, hi + grow], 0.0, [W - 1, H - 1, W - 1, H - 1])
        kp = np.c_[uv, np.where(inside, 2.0, 0.0)]
        out.append(KeypointObject(cls, box, kp, score=0.0, name=tk.id, meta={"hint": True}))
    return out


class HintGate:
    """Which confirmed tracks hand the detector's second stage a hint (:func:`track_hints`): those
    that a detection from the first stage's own candidates overlapped within the last ``max_gap``
    frames. A true object the first stage misses for a few frames is still looked for where its
    track predicts it; a false track, which only the hints would keep alive, stops getting them.

    Per frame: :meth:`hints` before the detector runs, :meth:`observe` with its detections.
    """

    def __init__(self, max_gap: int = 15, iou: float = 0.3) -> None:
        self.max_gap, self.iou = int(max_gap), float(iou)
        self._frame = 0
        self._seen: dict[str, int] = {}
        self._predicted: list[KeypointObject] = []

    def hints(
        self,
        tracks: Iterable[Track],
        camera: Camera,
        T_C_W: np.ndarray,
        gate_size: float = 1.5,
        cylinder_length: float = 1.0,
    ) -> list[KeypointObject]:
        """The hints of this frame's confirmed ``tracks`` that the first stage saw recently."""
        self._frame += 1
        self._predicted = track_hints(tracks, camera, T_C_W, gate_size, cylinder_length)
        for h in self._predicted:  # a track the gate has not met yet was confirmed by detections
            self._seen.setdefault(str(h.name), self._frame - 1)
        return [h for h in self._predicted if self._frame - self._seen[str(h.name)] <= self.max_gap]

    def observe(self, detections: Iterable[KeypointObject]) -> None:
        """Mark the tracks whose predicted box a detection not born of a hint overlaps."""
        own = [d for d in detections if not d.meta.get("hint")]
        for h in self._predicted:
            boxes = [d.box_xyxy for d in own if d.class_id == h.class_id]
            if boxes and float(box_iou_matrix(h.box_xyxy, np.array(boxes)).max()) >= self.iou:
                self._seen[str(h.name)] = self._frame


class _Frames:
    """Yields ``(stamp_ns, keypoint objects)`` per image in stamp order."""

    def __init__(self, log: Any, config: TrackRunConfig) -> None:
        self.log, self.config = log, config

    def __len__(self) -> int:
        if self.config.oracle_noise_px is not None:
            return len(set(self._truth()) | {int(s) for s in self.log.image_stamps_ns})
        return len(self.log.image_stamps_ns)

    def _truth(self) -> dict[int, list[KeypointObject]]:
        try:
            return self.log.keypoints(TRUTH_TOPIC)
        except FlightLogError:
            raise TrackingError(
                f"{self.log.path}: no {TRUTH_TOPIC} topic — --oracle-noise needs the log's true keypoints"
            ) from None

    def truth_visible(self) -> dict[int, set[str]] | None:
        """Per image stamp the names of objects with a visible true keypoint (None: no truth)."""
        try:
            truth = self.log.keypoints(TRUTH_TOPIC)
        except FlightLogError:
            return None
        return {
            int(s): {o.name for o in objs if o.name and (o.keypoints[:, 2] > 0).any()}
            for s, objs in truth.items()
        }

    def __iter__(self):
        """``(stamp_ns, keypoints)`` with ``keypoints(hints)`` the frame's keypoint objects, the
        detector's second stage also handed ``hints`` (oracle keypoints ignore them)."""
        c = self.config
        if c.oracle_noise_px is not None:
            truth = self._truth()
            rng = np.random.default_rng(c.seed)
            stamps = sorted(set(truth) | {int(s) for s in self.log.image_stamps_ns})
            for s in stamps:
                objs = noisy_keypoints(truth.get(s, []), c.oracle_noise_px, rng)
                yield s, (lambda hints, objs=objs: objs)
            return
        detect = _detector(c.model, c.refiner, c.corners, c.operating_point)
        for s, img in self.log.iter_images():
            yield int(s), (lambda hints, img=img: [o for o in detect(img, hints) if o.score >= c.min_score])


def _sizes(log: Any) -> tuple[dict[str, float], float, dict[str, float], float]:
    gates = {o.name: o.size for o in log.objects if o.cls == "gate"}
    cyls = {o.name: o.length for o in log.objects if o.cls == "cylinder"}
    g0 = next(iter(gates.values()), 1.5)
    c0 = next(iter(cyls.values()), 1.0)
    return gates, g0, cyls, c0


@dataclass(frozen=True, eq=False)
class FrameResult:
    """What one image gave.

    Attributes:
        stamp_ns: exposure time of the image.
        keypoints: the keypoint objects used (noisy truth or detections).
        measurements: world-frame measurements that reached the tracker
            (:class:`agilesight.vision.pose.WorldMeasurement`).
        failures: one reason per keypoint object whose pose solve failed.
        tracks: the tracker's live tracks after this image (all statuses), at ``stamp_ns``;
            None when the image had no drone pose (skipped).
    """

    stamp_ns: int
    keypoints: list[KeypointObject]
    measurements: list[Any]
    failures: list[str]
    tracks: list[Track] | None


def _check_log(log: Any, where: str | Path) -> None:
    if log.camera is None:
        raise TrackingError(f"{where}: no camera model (camera_info topic or profile 'camera')")
    if log.T_B_C is None:
        raise TrackingError(f"{where}: no camera extrinsics (/tf_static body→camera or profile 'T_B_C')")
    drone = log.poses.get(log.drone)
    if drone is None or len(drone.stamps_ns) < 2:
        raise TrackingError(f"{where}: no mocap pose series for the drone {log.drone!r}")


def replay(log: Any, config: TrackRunConfig | None = None, tracker: MultiObjectTracker | None = None):
    """Iterator driver: keypoints → pose → tracker over a read flight log, one :class:`FrameResult`
    per image, in stamp order.

    Args:
        log: a :class:`agilesight.flightlog.FlightLog`.
        config: run settings.
        tracker: the tracker to drive (a new one from ``config.tracker`` when None).
    """
    c = config or TrackRunConfig()
    _check_log(log, log.path)
    drone = log.poses[log.drone]
    sigma = (
        c.sigma_px
        if c.sigma_px is not None
        else (max(c.oracle_noise_px, 0.3) if c.oracle_noise_px is not None else 1.5)
    )
    gate_size, gate_size0, cyl_len, cyl_len0 = _sizes(log)
    tracker = tracker or MultiObjectTracker(c.tracker)
    camera, T_B_C = log.camera, log.T_B_C
    gate = HintGate() if c.track_hints and c.oracle_noise_px is None else None
    for stamp, keypoints in _Frames(log, c):
        T_W_Cs, valid = camera_poses_at(drone, T_B_C, np.array([stamp], dtype=np.int64))
        if not bool(valid[0]):
            yield FrameResult(stamp, keypoints(()), [], [], None)
            continue
        T_W_C = T_W_Cs[0]
        T_C_W = invert_T(T_W_C)
        t = stamp * 1e-9
        live = [tk for tk in tracker.tracks(t) if tk.is_confirmed]
        hints = gate.hints(live, camera, T_C_W, gate_size0, cyl_len0) if gate is not None else []
        objects = keypoints(hints)
        if gate is not None:
            gate.observe(objects)
        ms: list[Any] = []
        fails: list[str] = []
        for o in objects:
            size = gate_size.get(o.name, gate_size0)
            length = cyl_len.get(o.name, cyl_len0)
            s = sigma if c.sigma_px is not None else object_sigma_px(o, sigma)
            m, why = _measure(o, camera, T_W_C, T_C_W, live, stamp, s, c, size, length)
            if m is None:
                fails.append(why)
            else:
                ms.append(m)
        yield FrameResult(stamp, objects, ms, fails, tracker.update(t, ms))


def run_tracking(
    log_path: str | Path,
    out_path: str | Path,
    config: TrackRunConfig | None = None,
    profile: Any = None,
    progress: Callable[[Iterable[Any], str, int | None], Iterable[Any]] | None = None,
    on_frame: Callable[[FrameResult, Any], None] | None = None,
) -> TrackRunResult:
    """Run keypoints → pose → tracker over the flight log at ``log_path``; write ``out_path``.

    Args:
        log_path: input flight log (MCAP).
        out_path: output track log (MCAP, written atomically).
        config: run settings.
        profile: a :class:`agilesight.profile.LogProfile` for other people's logs.
        progress: optional wrapper ``progress(iterable, desc, total)`` (a progress bar).
        on_frame: called as ``on_frame(frame_result, writer)`` after each tracked image, with the
            open :class:`~agilesight.flightlog.FlightLogWriter` of ``out_path`` — where the policy
            runtime of ``agilesight demo`` plans on the fresh tracks and writes ``/cmd_vel``.

    Raises:
        TrackingError / FlightLogError: one line naming the file and the missing piece.
    """
    c = config or TrackRunConfig()
    if c.oracle_noise_px is not None and not (np.isfinite(c.oracle_noise_px) and c.oracle_noise_px >= 0):
        raise TrackingError(f"--oracle-noise must be a pixel std >= 0, got {c.oracle_noise_px}")
    log = FlightLog.read(log_path, profile)
    _check_log(log, log_path)
    frames = _Frames(log, c)
    total = len(frames)
    tracker = MultiObjectTracker(c.tracker)
    n_frames = skipped = n_obj = n_meas = 0
    failures: dict[str, int] = {}
    estimates: dict[str, int] = {}
    published: list[tuple[int, list[tuple[str, str, np.ndarray]]]] = []
    it: Iterable[FrameResult] = replay(log, c, tracker)
    if progress is not None:
        it = progress(it, "track", total)
    with FlightLogWriter(out_path) as w:
        _write_metadata(w, log, log_path, c)
        for fr in it:
            stamp = fr.stamp_ns
            if n_frames == 0:
                assert log.camera is not None and log.T_B_C is not None  # _check_log
                w.camera_info(stamp, log.camera)
                w.tf_static(stamp, "body", "camera", log.T_B_C)
            w.keypoints(stamp, fr.keypoints, topic="/detections")
            n_frames += 1
            if fr.tracks is None:
                skipped += 1
                continue
            n_obj += len(fr.keypoints)
            n_meas += len(fr.measurements)
            for why in fr.failures:
                failures[why] = failures.get(why, 0) + 1
            published.append((stamp, _publish(w, fr, c.publish_coast, estimates)))
            if on_frame is not None:
                on_frame(fr, w)
    visible, how = truth_visibility(log, [st for st, _ in published], frames.truth_visible())
    truth = score_against_truth(log, published, visible, visibility=how)
    return TrackRunResult(
        n_frames, skipped, n_obj, n_meas, failures, estimates, dict(tracker.stats), Path(out_path), truth
    )


def _write_metadata(w: FlightLogWriter, log: Any, log_path: str | Path, c: TrackRunConfig) -> None:
    """The track log's metadata: the flight's scenario, drone and objects, and how it was tracked."""
    w.set_metadata(
        scenario=str(log.metadata.get("scenario", "")),
        seed=log.metadata.get("seed"),
        drone=log.drone,
        objects=list(log.objects),
        extra={
            "source": str(log_path),
            "keypoints": "oracle" if c.oracle_noise_px is not None else "detector",
            "oracle_noise_px": c.oracle_noise_px,
            "oracle_seed": c.seed,
            "model": c.model,
            "refiner": c.refiner,
            "corners": c.corners,
            "track_hints": c.track_hints and c.oracle_noise_px is None,
            **({"operating_point": c.operating_point} if c.operating_point else {}),
        },
    )


def _publish(
    w: FlightLogWriter, fr: FrameResult, publish_coast: float, estimates: dict[str, int]
) -> list[tuple[str, str, np.ndarray]]:
    """Write the estimate of every confirmed track updated within ``publish_coast`` seconds at the
    frame's stamp (counted in ``estimates``); ``(id, class, position)`` of each."""
    stamp = fr.stamp_ns
    t = stamp * 1e-9
    shown = []
    for tk in fr.tracks or ():
        if tk.is_confirmed and t - tk.last_update <= publish_coast:
            w.estimate(stamp, tk.id, tk.T_W_O(), tk.pose_covariance())
            estimates[tk.id] = estimates.get(tk.id, 0) + 1
            shown.append((tk.id, tk.class_name, tk.position))
    return shown


#: How :func:`truth_visibility` knew which objects were in view, and what the text output says.
VISIBILITY_NOTES = {
    "truth_keypoints": "objects in view: those with a true keypoint in the image "
    "(the log's /truth/keypoints)",
    "projected": "objects in view: those with a keypoint projecting into the image in front of the camera "
    "(mocap poses through the log's camera)",
    "unknown": "objects in view unknown (no true keypoints, no camera): every mocap object counted as in "
    "view, so objects out of view count as misses",
}


def truth_visibility(
    log: Any, stamps_ns: Iterable[int], from_truth: dict[int, set[str]] | None = None
) -> tuple[dict[int, set[str]] | None, str]:
    """Which mocap objects were in view at each image stamp, and how that is known.

    ``"truth_keypoints"`` when ``from_truth`` (the objects with a true keypoint, per stamp) is
    given; else ``"projected"`` when the log has a camera, its extrinsics and the drone's mocap
    poses: each object's keypoints at its mocap pose are projected as ``data annotate`` labels
    them (:func:`agilesight.datasets.annotate.annotate_frame`), and an object is in view when one
    lands in the image in front of the camera (occluded or not, as the true keypoints count it);
    else ``(None, "unknown")``.
    """
    if from_truth is not None:
        return from_truth, "truth_keypoints"
    drone = log.poses.get(log.drone)
    if log.camera is None or log.T_B_C is None or drone is None or len(drone.stamps_ns) < 2:
        return None, "unknown"
    stamps = np.asarray(sorted({int(s) for s in stamps_ns}), dtype=np.int64)
    objs = [o for o in log.objects if o.name in log.poses and o.cls in ("gate", "cylinder")]
    T_B, ok = drone.interpolate(stamps)
    body_T = {o.name: log.poses[o.name].interpolate(stamps) for o in objs}
    visible: dict[int, set[str]] = {}
    for k, st in enumerate(stamps):
        bodies = [
            SceneBody(o.name, o.cls, body_T[o.name][0][k], size=o.size, length=o.length, diameter=o.diameter)
            for o in objs
            if body_T[o.name][1][k]
        ]
        if not ok[k] or not bodies:
            visible[int(st)] = set()
            continue
        T_W_C = T_B[k] @ log.T_B_C
        # one body at a time: whether another body hides a keypoint does not change whether the
        # object is in view, and skips the occlusion ray tests
        visible[int(st)] = {
            o.name for b in bodies for o in annotate_frame(T_W_C, log.camera, [b], keep_occluded=True)
        }
    return visible, "projected"


def score_against_truth(
    log: Any,
    published: list[tuple[int, list[tuple[str, str, np.ndarray]]]],
    visible: dict[int, set[str]] | None,
    threshold: float = 0.5,
    cutoff: float = 1.0,
    visibility: str | None = None,
) -> dict[str, Any]:
    """Identity metrics and GOSPA of published estimates against the log's mocap truth.

    Args:
        log: the flight log (``objects``, ``poses``).
        published: per image ``(stamp_ns, [(track id, class, position (3,)), ...])``.
        visible: per stamp the names of the objects in view (None: all objects).
        threshold: match distance of the identity metrics (m); cutoff: GOSPA's ``c`` (m).
        visibility: how ``visible`` was known (:func:`truth_visibility`); recorded in the result
            as ``"visibility"`` (by default ``"unknown"`` when ``visible`` is None, else ``"given"``).

    Returns:
        ``{}`` when the log has no truth poses for its objects, else see :class:`TrackRunResult`.
    """
    objs = [o for o in log.objects if o.name in log.poses and o.cls in ("gate", "cylinder")]
    if not objs or not published:
        return {}
    stamps = np.array([s for s, _ in published], dtype=np.int64)
    truth_pos: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for o in objs:
        T, valid = log.poses[o.name].interpolate(stamps)
        truth_pos[o.name] = (T[:, :3, 3], valid)
    out: dict[str, Any] = {}
    gospas: list[float] = []
    for cls in ("gate", "cylinder"):
        names = [o.name for o in objs if o.cls == cls]
        frames = []
        for k, (s, shown) in enumerate(published):
            truth = {
                n: truth_pos[n][0][k]
                for n in names
                if truth_pos[n][1][k] and (visible is None or n in visible.get(int(s), set()))
            }
            est = {i: p for i, c_, p in shown if c_ == cls}
            frames.append((truth, est))
        if not names:
            continue
        m = identity_metrics(frames, threshold)
        out[cls] = {
            "id_switches": m.id_switches,
            "fragmentations": m.fragmentations,
            "mota": m.mota,
            "motp": m.motp,
            "objects": len(names),
            "tracks": sorted({i for _, e in frames for i in e}),
            "assigned": {g: list(v) for g, v in m.assigned.items()},
        }
        for k, (truth, est) in enumerate(frames):
            X = np.array(list(truth.values())).reshape(-1, 3)
            Y = np.array(list(est.values())).reshape(-1, 3)
            if len(gospas) <= k:
                gospas.append(0.0)
            gospas[k] += gospa(X, Y, cutoff, 1).distance
    out["gospa"] = float(np.mean(gospas)) if gospas else float("nan")
    how = visibility or ("unknown" if visible is None else "given")
    out["visibility"] = how
    if how in VISIBILITY_NOTES:
        out["visibility_note"] = VISIBILITY_NOTES[how]
    return out


def object_sigma_px(o: KeypointObject, floor: float) -> float:
    """Keypoint noise (px) the pose covariance of one detection assumes: the RMS of the
    detector's own per-keypoint spreads (``KeypointObject.kpt_spread``, the second stage's heatmap
    standard deviations, which grow with the object's size in the image) over its labelled
    keypoints, at least ``floor``; ``floor`` when the detection has none (one stage, oracle).

    A gate filling half the frame is located to ~5 px, a far one to a fraction of a pixel: with
    one noise figure for both, the EKF takes the near gate's biased corners as seriously as the
    far gate's good ones."""
    if o.kpt_spread is None:
        return floor
    v = o.kpt_spread[o.keypoints[:, 2] > 0]
    v = v[np.isfinite(v)]
    return max(floor, float(np.sqrt(np.mean(v**2)))) if v.size else floor


def _prior_for(
    o: KeypointObject, camera: Camera, T_C_W: np.ndarray, live: list[Track], radius: float
) -> np.ndarray | None:
    """Predicted ``T_C_G`` of the confirmed gate track projecting nearest the keypoints' centroid."""
    vis = o.keypoints[:, 2] > 0
    if not vis.any():
        return None
    centre = o.keypoints[vis, :2].mean(axis=0)
    best, best_d = None, radius
    for tk in live:
        if tk.class_name != "gate":
            continue
        T_C_G = T_C_W @ tk.T_W_O()
        p = T_C_G[:3, 3]
        if p[2] <= 0.05:
            continue
        uv = camera.project(p[None, :])[0]
        d = float(np.hypot(*(uv - centre))) if np.all(np.isfinite(uv)) else np.inf
        if d < best_d:
            best, best_d = T_C_G, d
    return best


def _measure(
    o: KeypointObject,
    camera: Camera,
    T_W_C: np.ndarray,
    T_C_W: np.ndarray,
    live: list[Track],
    stamp: int,
    sigma: float,
    c: TrackRunConfig,
    size: float,
    length: float,
) -> tuple[Any, str]:
    """World measurement of one keypoint object (``vision.pose`` solve + frame chain), or the reason."""
    r: GateResult | CylinderResult
    if o.class_name == "gate":
        prior = _prior_for(o, camera, T_C_W, live, c.prior_radius_px)
        r = solve_gate(
            o.keypoints,
            camera,
            size=size,
            R_W_C=T_W_C[:3, :3],
            prior_T_C_G=prior,
            sigma_px=sigma,
            upright=c.upright,
        )
    else:
        r = solve_cylinder(o.keypoints, camera, length=length, R_W_C=T_W_C[:3, :3], sigma_px=sigma)
    if not r.ok:
        return None, f"{o.class_name}: {r.reason}"
    return to_world(r, T_W_C, stamp_ns=stamp), ""
