"""rerun recordings of a flight: fisheye image with keypoints, 3D world, tracks, commands, errors.

rerun's Pinhole has no fisheye model, so keypoints are drawn in image space (``camera/image``)
and objects in 3D world space (``world/...``); the two are linked by time only.

Entity layout (timeline ``time``, seconds since the log's first image or pose):

- ``camera/image`` the fisheye frame; ``camera/image/truth/{points,outline}`` the true keypoints
  (the log's ``/truth/keypoints``, else the mocap objects' keypoints projected through the
  camera as ``data annotate`` labels them, else none), one colour per object;
  ``camera/image/detections/{points,outline,boxes}`` detected keypoints and boxes (orange).
  Each logged image replaces both sets; an image without any clears them (``rr.Clear``).
- ``world/drone`` drone pose with its axes (x red, y green, z blue), ``world/drone/path`` its
  trajectory; ``world/truth/<name>`` gates (square opening) and cylinders from the mocap
  truth, with their axes, one colour per object.
- ``world/tracks/<id>`` track position with its 3σ covariance ellipsoid and id label, one
  colour per track id; ``world/tracks/<id>/pose`` its pose axes. A track is cleared at the
  first frame of the track log (its ``/detections`` stamps) at which it is no longer published
  (without ``/detections``: two sample intervals after a sample followed by a longer gap).
- ``cmd/vel/{x,y,z}`` velocity commands; ``error/<object>/position`` per-object error (m).
"""

from __future__ import annotations

import colorsys
import os
import re
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.datasets.annotate import truth_keypoints_of_log
from agilesight.detection import KeypointObject
from agilesight.errors import TrackingError
from agilesight.fileio import default_file_mode
from agilesight.objects import cylinder_keypoints, gate_corners
from agilesight.tracking.evaluation import evaluate_flight

__all__ = [
    "RecordingSummary",
    "blueprint",
    "end_stamps",
    "error_series",
    "object_color",
    "write_recording",
]

TRUTH_COLOR = (60, 200, 80)
DETECTION_COLOR = (255, 150, 30)
DETECTIONS_TOPIC = "/detections"
_NEVER = np.iinfo(np.int64).max


def object_color(name: str) -> tuple[int, int, int]:
    """A colour of its own for each object or track id, the same in every recording.

    The hue steps by the golden ratio with the number ending the name (``gate_1``, ``gate_2``
    … get well separated hues), offset by a hash of the rest (CRC-32, not Python's salted hash).
    """
    m = re.search(r"(\d+)$", name)
    stem, num = (name[: m.start()], int(m.group(1))) if m else (name, 0)
    hue = (0.618033988749895 * num + (zlib.crc32(stem.encode()) % 997) / 997) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


@dataclass(frozen=True)
class RecordingSummary:
    """What :func:`write_recording` wrote.

    Attributes:
        path: the .rrd file. images: images logged. truth: where the true keypoints came from
        (``/truth/keypoints``, ``mocap`` or ``none``) and ``truth_note`` why none.
        truth_images / detection_images: logged images with true / detected keypoints.
        tracks: tracks drawn. clears: ``rr.Clear`` calls logged (ended detections and tracks).
    """

    path: Path
    images: int
    truth: str
    truth_note: str
    truth_images: int
    detection_images: int
    tracks: int
    clears: int


def blueprint():
    """Default layout: fisheye image and 3D world side by side, time series below."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="camera/image", name="fisheye image"),
                rrb.Spatial3DView(origin="world", name="world"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="error", name="position error (m)"),
                rrb.TimeSeriesView(origin="cmd", name="velocity command (m/s)"),
            ),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


#: rerun puts a pixel's centre at (0.5, 0.5); agilesight (OpenCV) at (0, 0).
RERUN_PIXEL_OFFSET = 0.5


def _keypoint_entities(
    rr,
    path: str,
    objects: list[KeypointObject],
    color: tuple[int, int, int] | None,
    boxes: bool,
    drawn: bool,
) -> bool:
    """Log one image's keypoint objects under ``path`` (a colour per object name unless
    ``color``); with no object, clear ``path`` when the previous image ``drawn`` some.
    Returns whether this image draws any."""
    if not objects:
        if drawn:
            rr.log(path, rr.Clear(recursive=True))
        return False
    pts, pcols, strips, scols, slabels, bx, bcols = [], [], [], [], [], [], []
    for o in objects:
        col = color or (object_color(o.name) if o.name else TRUTH_COLOR)
        vis = o.keypoints[:, 2] > 0
        kp = o.keypoints[:, :2] + RERUN_PIXEL_OFFSET
        pts.extend(kp[vis].tolist())
        pcols.extend([col] * int(vis.sum()))
        strip = None
        if o.class_id == 0 and vis.all():
            strip = np.vstack([kp, kp[:1]])
        elif o.class_id == 1 and vis.sum() >= 2:
            strip = kp[vis]
        if strip is not None:
            strips.append(strip)
            scols.append(col)
            slabels.append(o.name or o.class_name)
        bx.append(o.box_xyxy + RERUN_PIXEL_OFFSET)
        bcols.append(col)
    rr.log(f"{path}/points", rr.Points2D(np.asarray(pts).reshape(-1, 2), colors=pcols, radii=2.0))
    rr.log(f"{path}/outline", rr.LineStrips2D(strips, colors=scols, labels=slabels, radii=0.7))
    if boxes:
        rr.log(
            f"{path}/boxes",
            rr.Boxes2D(array=np.asarray(bx).reshape(-1, 4), array_format=rr.Box2DFormat.XYXY, colors=bcols),
        )
    return True


def _object_geometry(rr, entity: str, info) -> None:
    """Static geometry of a truth object in its own frame."""
    col = object_color(info.name)
    if info.cls == "gate":
        c = gate_corners(info.size)
        rr.log(entity, rr.LineStrips3D([np.vstack([c, c[:1]])], colors=col, radii=0.03), static=True)
    else:
        k = cylinder_keypoints(info.length)
        rr.log(
            entity,
            rr.Cylinders3D(lengths=[info.length], radii=[info.diameter / 2], centers=[k[1]], colors=col),
            static=True,
        )


def _transform(rr, T: np.ndarray):

    return rr.Transform3D(
        translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=Rotation.from_matrix(T[:3, :3]).as_quat())
    )


def end_stamps(stamps_ns: np.ndarray, clock_ns: np.ndarray | None = None) -> np.ndarray:
    """Stamps (ns) at which something seen at ``stamps_ns`` is no longer there.

    With a ``clock`` (the frames at which it could have been seen): the first clock tick after
    a stamp that comes before the next stamp. Without: two median sample intervals after each
    stamp followed by a longer gap, and after the last.
    """
    s = np.unique(np.asarray(stamps_ns, dtype=np.int64))
    if len(s) == 0:
        return s
    nxt = np.append(s[1:], _NEVER)
    if clock_ns is not None and len(clock_ns):
        c = np.unique(np.asarray(clock_ns, dtype=np.int64))
        j = np.searchsorted(c, s, side="right")
        tick = np.where(j < len(c), c[np.minimum(j, len(c) - 1)], _NEVER)
        return tick[(tick < nxt) & (tick != _NEVER)]
    tol = max(1, int(2 * np.median(np.diff(s)))) if len(s) > 1 else 100_000_000
    return (s + tol)[nxt - s > tol]


def write_recording(
    flight,
    out: str | Path,
    tracks=None,
    errors: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    max_images: int | None = None,
    image_stride: int = 1,
    jpeg_quality: int = 80,
    spawn: bool = False,
    until_s: float | None = None,
) -> RecordingSummary:
    """Write a rerun recording of a flight (and optionally its tracks) to ``out`` (.rrd).

    Args:
        flight: a :class:`agilesight.flightlog.FlightLog` (images, truth, extrinsics), read with
            the log's profile if it has one.
        out: the .rrd path (written atomically).
        tracks: an optional FlightLog with ``/estimates/*`` and ``/detections`` (and ``/cmd_vel``);
            without it, the flight's own estimates, detections and commands are drawn.
        errors: optional per-object error series ``{name: (stamps_ns, error_m)}``.
        max_images / image_stride: limit and subsample the images logged.
        spawn: also open a viewer (needs a display).
        until_s: leave out everything later than this many seconds after the log's start (the
            viewer opens at the last logged time, so this picks the moment it shows first).
    """

    import rerun as rr

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("agilesight")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        with rec:
            rec.save(tmp, default_blueprint=blueprint())
            counts = _log_all(rr, flight, tracks, errors, max_images, image_stride, jpeg_quality, until_s)
            rec.flush()
        rec.disconnect()
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if spawn:
        rr.spawn(connect=False)
    return RecordingSummary(out, **counts)


@dataclass(frozen=True)
class _Timeline:
    """The recording's time axis: ``t0`` (ns) is time 0; nothing after ``end`` (ns) is logged."""

    rr: Any
    t0: int
    end: int

    def at(self, stamp_ns: int) -> None:
        self.rr.set_time("time", duration=(int(stamp_ns) - self.t0) * 1e-9)

    def upto(self, stamps_ns: np.ndarray) -> int:
        """How many of ``stamps_ns`` (sorted) fall on or before ``end``."""
        return int(np.searchsorted(stamps_ns, self.end, side="right"))


def _log_all(rr, flight, tracks, errors, max_images, image_stride, jpeg_quality, until_s) -> dict:
    src = tracks if tracks is not None else flight
    stamps = np.asarray(flight.image_stamps_ns, dtype=np.int64)
    all_stamps = (
        [stamps]
        + [s.stamps_ns for s in flight.poses.values()]
        + [s.stamps_ns for s in src.estimates.values()]
    )
    firsts = [int(s[0]) for s in all_stamps if len(s)]
    t0 = min(firsts) if firsts else 0
    time = _Timeline(rr, t0, _NEVER if until_s is None else t0 + int(until_s * 1e9))
    rr.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_truth_poses(rr, flight, time)
    det_kp = src.keypoints(DETECTIONS_TOPIC) if DETECTIONS_TOPIC in src.topics else None
    counts = _log_images(rr, flight, det_kp, time, max_images, image_stride, jpeg_quality)
    counts["clears"] += _log_tracks(rr, src, det_kp, time)
    _log_scalars(rr, flight, src, errors, time)
    return {**counts, "tracks": len(src.estimates)}


def _log_truth_poses(rr, flight, time: _Timeline) -> None:
    """The drone's and the objects' mocap poses, the objects' shapes and the drone's path."""
    infos = {o.name: o for o in flight.objects}
    for name, series in flight.poses.items():
        stride = max(1, len(series) // 1000)
        if name in infos:
            _object_geometry(rr, f"world/truth/{name}/shape", infos[name])
            ent = f"world/truth/{name}"
            rr.log(ent, rr.TransformAxes3D(0.5), static=True)
        else:
            ent = f"world/{name}"
            rr.log(ent, rr.TransformAxes3D(0.3), static=True)
            if name == flight.drone:
                rr.log(
                    f"{ent}/path",
                    rr.LineStrips3D([series.positions_xyz[::stride]], colors=(200, 200, 200)),
                    static=True,
                )
                rr.log(
                    f"{ent}/body",
                    rr.Boxes3D(half_sizes=[0.15, 0.15, 0.04], colors=(220, 220, 220)),
                    static=True,
                )
        for i in range(0, time.upto(series.stamps_ns), stride):
            time.at(series.stamps_ns[i])
            rr.log(ent, _transform(rr, series.T[i]))


def _log_images(rr, flight, det_kp, time: _Timeline, max_images, image_stride, jpeg_quality) -> dict:
    """The camera images with their true and detected keypoints; the counts of the summary."""
    truth_at, truth_src, truth_note = truth_keypoints_of_log(flight)
    n = n_truth = n_det = clears = 0
    truth_drawn = det_drawn = False
    for k, (stamp, img) in enumerate(flight.iter_images()):
        if k % image_stride:
            continue
        if (max_images is not None and n >= max_images) or stamp > time.end:
            break
        n += 1
        time.at(stamp)
        rr.log(
            "camera/image", rr.Image(img, color_model="L" if img.ndim == 2 else "BGR").compress(jpeg_quality)
        )
        objs = truth_at(stamp)
        n_truth += bool(objs)
        clears += truth_drawn and not objs
        truth_drawn = _keypoint_entities(rr, "camera/image/truth", objs, None, False, truth_drawn)
        if det_kp is not None:
            objs = det_kp.get(int(stamp), [])
            n_det += bool(objs)
            clears += det_drawn and not objs
            det_drawn = _keypoint_entities(
                rr, "camera/image/detections", objs, DETECTION_COLOR, True, det_drawn
            )
    return {
        "images": n,
        "truth": truth_src,
        "truth_note": truth_note,
        "truth_images": n_truth,
        "detection_images": n_det,
        "clears": clears,
    }


def _log_tracks(rr, src, det_kp, time: _Timeline) -> int:
    """Tracks with covariance ellipsoids and pose axes, cleared when they end; returns the clears."""
    clears = 0
    covs = src.estimate_covariances
    clock = np.array(sorted(det_kp), dtype=np.int64) if det_kp else None
    for name, series in src.estimates.items():
        cov = covs.get(name)
        col = object_color(name)
        ent = f"world/tracks/{name}"
        for i in range(time.upto(series.stamps_ns)):
            time.at(series.stamps_ns[i])
            half, rot = _ellipsoid(rr, None if cov is None else cov[i][:3, :3])
            rr.log(
                ent,
                rr.Ellipsoids3D(
                    centers=[series.positions_xyz[i]],
                    half_sizes=[half],
                    quaternions=rot,
                    colors=col,
                    labels=[name],
                    show_labels=True,
                ),
            )
            rr.log(f"{ent}/pose", _transform(rr, series.T[i]), rr.TransformAxes3D(0.4))
        for s in end_stamps(series.stamps_ns, clock):
            if s <= time.end:
                time.at(s)
                rr.log(ent, rr.Clear(recursive=True))
                clears += 1
    return clears


def _ellipsoid(rr, cov: np.ndarray | None) -> tuple[np.ndarray, list | None]:
    """Half sizes (3 σ) and rotation of a position covariance's ellipsoid; a 5 cm ball without one."""
    if cov is None or not np.all(np.isfinite(cov)) or not np.any(cov):
        return np.full(3, 0.05), None
    w, V = np.linalg.eigh(cov)
    if np.linalg.det(V) < 0:
        V[:, 0] *= -1
    return 3.0 * np.sqrt(np.clip(w, 1e-8, None)), [rr.Quaternion(xyzw=Rotation.from_matrix(V).as_quat())]


def _log_scalars(rr, flight, src, errors, time: _Timeline) -> None:
    """The velocity commands and the per-object position errors as time series."""
    cs, v, _ = src.cmd_vel if len(src.cmd_vel[0]) else flight.cmd_vel
    for i in range(time.upto(cs)):
        time.at(cs[i])
        for j, axis in enumerate("xyz"):
            rr.log(f"cmd/vel/{axis}", rr.Scalars(v[i, j]))
    for name, (s, e) in (errors or {}).items():
        for i in range(time.upto(s)):
            if np.isfinite(e[i]):
                time.at(s[i])
                rr.log(f"error/{name}/position", rr.Scalars(e[i]))


def error_series(flight, tracks) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-object position error ``{object: (stamps_ns, error_m)}`` as ``agilesight eval`` pairs
    tracks with the truth (empty when nothing can be paired)."""

    try:
        ev = evaluate_flight(flight, tracks, estimate_latency=False)
    except TrackingError:
        return {}
    return {name: (o.stamps_ns, o.position_errors) for name, o in ev.objects.items() if len(o.stamps_ns)}
