"""Reading flight logs (ours, and with a :class:`~agilesight.profile.LogProfile` other people's).

One streaming pass over the MCAP decodes every pose-carrying message (``PoseStamped``,
``PoseWithCovarianceStamped``, ``TransformStamped``, ``TFMessage``, ``Odometry``,
``PointStamped``), camera info, static transforms, twists and the metadata record; images and
keypoints are read lazily by later passes. Streaming (rather than the summary index) lets a
truncated file — a recording cut short — be read up to the cut, with a warning saying so.

Bad input never gives a silently wrong series: non-finite poses are dropped, unsorted stamps
sorted and duplicate stamps dropped, each with a :class:`FlightLogWarning` naming the topic and
the count; gaps in a series are reported and recorded in :attr:`FlightLog.pose_gaps`. What
cannot be read raises :class:`~agilesight.errors.FlightLogError` with one line naming the file
and topic.

Convention: stamps are header stamps in int64 ns (the log time where a header stamp is zero);
``FlightLog.poses[name]`` is ``T_W_O``, the object (or body) frame in the log's world frame, with
the profile's ``T_M_O`` already applied.
"""

from __future__ import annotations

import json
import re
import struct
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.calib.camera import Camera, camera_from_camera_info
from agilesight.detection import KeypointObject
from agilesight.errors import CameraFileError, FlightLogError
from agilesight.flightlog_msgs import (
    KEYPOINT_ARRAY,
    METADATA_NAME,
    T_from_pose_msg,
    T_from_transform_msg,
    stamp_ns_of,
)
from agilesight.profile import LogProfile, ObjectInfo, TopicSpec
from agilesight.trajectory import PoseSeries

__all__ = ["FlightLog", "FlightLogWarning", "POSE_TYPES", "clean_pose_series", "read_pose_topic"]

#: Message types a pose series can be read from.
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PointStamped",
)
_IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
_TWIST_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist")
_DEFAULT_IMAGE_TOPIC = "/camera/image/compressed"
_MOCAP_RE = re.compile(r"^/mocap/([^/]+)$")
_ESTIMATE_RE = re.compile(r"^/estimates/([^/]+)$")
_TWIST_RE = re.compile(r"^/mocap/([^/]+)/twist$")


class FlightLogWarning(UserWarning):
    """Something in a log was skipped or repaired; the message says exactly what."""


def _warn(msg: str) -> None:
    warnings.warn(msg, FlightLogWarning, stacklevel=3)


def _norm_type(name: str) -> str:
    """``pkg/Type`` → ``pkg/msg/Type`` (some writers drop the ``msg`` part)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


# ---------------------------------------------------------------------------------------- streaming
@dataclass
class _Channel:
    topic: str
    type: str
    encoding: str
    schema: Any


def _iter_messages(path: Path, topics: set[str] | None = None) -> Iterator[tuple[_Channel, Any]]:
    """Yield ``(channel, message record)`` in file order; a truncated tail gives one warning."""
    from mcap.exceptions import InvalidMagic
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    if not path.exists():
        raise FlightLogError(f"{path}: flight log not found")
    if not path.is_file():
        raise FlightLogError(f"{path}: not a file")
    schemas: dict[int, Any] = {}
    channels: dict[int, _Channel] = {}
    n = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or (topics is not None and ch.topic not in topics):
                        continue
                    n += 1
                    yield ch, rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    sc = schemas.get(rec.schema_id)
                    channels[rec.id] = _Channel(
                        rec.topic, _norm_type(sc.name) if sc else "", rec.message_encoding, sc
                    )
                elif isinstance(rec, Metadata):
                    yield _Channel("", "__metadata__", "", None), rec
        except InvalidMagic:
            raise FlightLogError(f"{path}: not an MCAP file (bad magic bytes)") from None
        except Exception as e:  # noqa: BLE001 - any decode failure of the tail means a cut file
            pos = f.tell()
            if n == 0 and not channels:
                raise FlightLogError(
                    f"{path}: truncated or corrupt MCAP "
                    f"(no readable message; {type(e).__name__} near byte {pos})"
                ) from None
            _warn(
                f"{path}: truncated or corrupt MCAP near byte {pos} ({type(e).__name__}): "
                f"kept the {n} messages before it, the rest of the file is skipped"
            )


class _Decoders:
    def __init__(self) -> None:
        from mcap_ros2.decoder import DecoderFactory

        self._factory = DecoderFactory()
        self._cache: dict[int, Any] = {}

    def decode(self, ch: _Channel, data: bytes) -> Any:
        fn = self._cache.get(ch.schema.id)
        if fn is None:
            fn = self._factory.decoder_for(ch.encoding, ch.schema)
            if fn is None:
                raise FlightLogError(f"topic {ch.topic}: cannot decode encoding {ch.encoding!r}")
            self._cache[ch.schema.id] = fn
        return fn(data)


def _cdr_header_stamp(data: bytes) -> int | None:
    """Header stamp (ns) of a CDR message whose first field is a ``std_msgs/Header``."""
    if len(data) < 12 or data[0] != 0:
        return None
    fmt = "<iI" if data[1] in (1, 3) else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec


# ---------------------------------------------------------------------------------------- series
@dataclass
class _Series:
    stamps: list[int] = field(default_factory=list)
    T: list[np.ndarray] = field(default_factory=list)
    cov: list[np.ndarray] = field(default_factory=list)
    zero_stamps: int = 0
    parent: str = ""


def _pose_samples(
    type_name: str, msg: Any
) -> list[tuple[str | None, str, Any, np.ndarray, np.ndarray | None]]:
    """``[(child or None, parent frame, stamp msg, T 4×4, cov 6×6 or None)]`` of one pose-carrying message."""
    if type_name == "geometry_msgs/msg/PoseStamped":
        return [(None, msg.header.frame_id, msg.header.stamp, T_from_pose_msg(msg.pose), None)]
    if type_name in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"):
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        return [(None, msg.header.frame_id, msg.header.stamp, T_from_pose_msg(msg.pose.pose), cov)]
    if type_name == "geometry_msgs/msg/TransformStamped":
        return [(None, msg.header.frame_id, msg.header.stamp, T_from_transform_msg(msg.transform), None)]
    if type_name == "tf2_msgs/msg/TFMessage":
        return [
            (t.child_frame_id, t.header.frame_id, t.header.stamp, T_from_transform_msg(t.transform), None)
            for t in msg.transforms
        ]
    if type_name == "geometry_msgs/msg/PointStamped":
        T = np.eye(4)
        T[:3, 3] = (msg.point.x, msg.point.y, msg.point.z)
        return [(None, msg.header.frame_id, msg.header.stamp, T, None)]
    return []


def clean_pose_series(
    stamps_ns: np.ndarray,
    T: np.ndarray,
    name: str,
    cov: np.ndarray | None = None,
    where: str = "",
) -> tuple[PoseSeries, np.ndarray | None]:
    """Drop non-finite poses, sort, drop duplicate stamps — each with a warning naming the count.

    Args:
        stamps_ns: (N,) int64 stamps. T: (N, 4, 4). cov: (N, 6, 6) or None.
        name: the series name. where: what to name in warnings (file and topic).

    Returns:
        ``(PoseSeries, cov (M, 6, 6) or None)``.
    """
    s = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    where = where or name
    finite = np.isfinite(T).all(axis=(1, 2))
    if cov is not None:
        cov = np.asarray(cov, dtype=float).reshape(-1, 6, 6)
    if not finite.all():
        _warn(f"{where}: skipped {int((~finite).sum())} of {len(s)} poses with NaN/inf or invalid quaternion")
        s, T = s[finite], T[finite]
        cov = None if cov is None else cov[finite]
    if len(s) > 1 and np.any(np.diff(s) < 0):
        n_bad = int(np.sum(np.diff(s) < 0))
        _warn(f"{where}: {n_bad} timestamps out of order; sorted {len(s)} poses by stamp")
        order = np.argsort(s, kind="stable")
        s, T = s[order], T[order]
        cov = None if cov is None else cov[order]
    if len(s) > 1 and np.any(np.diff(s) == 0):
        keep = np.concatenate([[True], np.diff(s) != 0])
        _warn(
            f"{where}: dropped {int((~keep).sum())} poses with duplicate timestamps (kept the first of each)"
        )
        s, T = s[keep], T[keep]
        cov = None if cov is None else cov[keep]
    return PoseSeries(s, T, name), cov


def find_gaps(stamps_ns: np.ndarray, gap_s: float | None = None) -> np.ndarray:
    """Intervals ``(G, 2)`` int64 ns between consecutive samples longer than the gap threshold.

    The default threshold is ``max(10 × median sample interval, 0.1 s)``.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    if len(s) < 3:
        return np.zeros((0, 2), dtype=np.int64)
    d = np.diff(s)
    thr = gap_s * 1e9 if gap_s is not None else max(10.0 * float(np.median(d)), 0.1e9)
    idx = np.nonzero(d > thr)[0]
    return np.stack([s[idx], s[idx + 1]], axis=1) if len(idx) else np.zeros((0, 2), dtype=np.int64)


# ---------------------------------------------------------------------------------------- the log
class FlightLog:
    """A flight log read into memory (images and keypoints stay on disk until asked for).

    Attributes:
        path: the MCAP file.
        camera: the camera model (profile camera file, else CameraInfo) or None.
        T_B_C: (4, 4) camera in body from ``/tf_static`` (else the profile's) or None.
        drone: name of the drone in :attr:`poses`.
        objects: scene objects (metadata, or the profile's).
        poses: name → world-frame truth series ``T_W_O`` of every mocap body.
        pose_gaps: name → ``(G, 2)`` int64 ns intervals where the series has a gap.
        estimates: track name → estimated series; estimate_covariances: name → (N, 6, 6).
        image_topic: the topic images are read from (None when the log has none).
        image_stamps_ns: (M,) int64 exposure stamps, sorted.
        cmd_vel: ``(stamps_ns (K,), v (K, 3), yaw_rate (K,))``.
        twists: body name → ``(stamps_ns (K,), v (K, 3), w (K, 3))`` from ``/mocap/<name>/twist``.
        metadata: the ``agilesight`` metadata record (JSON-decoded values).
        topics: topic → message type of everything in the file.
    """

    def __init__(self, path: Path, profile: LogProfile | None) -> None:
        self.path = path
        self.profile = profile
        self.camera: Camera | None = None
        self.T_B_C: np.ndarray | None = None
        self.drone = "drone"
        self.objects: list[ObjectInfo] = []
        self.poses: dict[str, PoseSeries] = {}
        self.pose_gaps: dict[str, np.ndarray] = {}
        self.estimates: dict[str, PoseSeries] = {}
        self.estimate_covariances: dict[str, np.ndarray] = {}
        self.image_topic: str | None = None
        self.image_stamps_ns = np.zeros(0, dtype=np.int64)
        self.cmd_vel: tuple[np.ndarray, np.ndarray, np.ndarray] = (
            np.zeros(0, dtype=np.int64),
            np.zeros((0, 3)),
            np.zeros(0),
        )
        self.twists: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.metadata: dict[str, Any] = {}
        self.topics: dict[str, str] = {}
        self._keypoint_cache: dict[str, dict[int, list[Any]]] = {}

    # ------------------------------------------------------------------ reading
    @classmethod
    def read(
        cls, path: str | Path, profile: LogProfile | None = None, gap_s: float | None = None
    ) -> FlightLog:
        """Read a flight log; ``profile`` maps other people's topics onto the contract.

        ``gap_s`` is the gap threshold in seconds (default: 10 × the median sample interval, at
        least 0.1 s). Raises :class:`FlightLogError` (one line) on a file that cannot be read.
        """
        log = cls(Path(path), profile)
        log._load(gap_s)
        return log

    def _load(self, gap_s: float | None) -> None:
        dec = _Decoders()
        series: dict[tuple[str, str | None], _Series] = {}
        cam_infos: dict[str, Any] = {}
        static: list[tuple[str, str, np.ndarray]] = []
        images: dict[str, list[int]] = {}
        twists: dict[str, list[tuple[int, list[float], list[float]]]] = {}
        skipped_enc: dict[str, str] = {}
        bad_msgs: dict[str, int] = {}
        wanted = self._wanted_pose_topics()
        for ch, rec in _iter_messages(self.path):
            if ch.type == "__metadata__":
                if rec.name == METADATA_NAME:
                    self.metadata = _decode_metadata(rec.metadata, self.path)
                continue
            self.topics.setdefault(ch.topic, ch.type)
            if ch.encoding != "cdr":
                skipped_enc[ch.topic] = ch.encoding
                continue
            if ch.type in _IMAGE_TYPES:
                st = _cdr_header_stamp(rec.data)
                images.setdefault(ch.topic, []).append(st if st else rec.log_time)
                continue
            if ch.type == KEYPOINT_ARRAY:
                continue
            is_pose = ch.type in POSE_TYPES and wanted(ch.topic)
            if not (is_pose or ch.type == "sensor_msgs/msg/CameraInfo" or ch.type in _TWIST_TYPES):
                continue
            if ch.type == "sensor_msgs/msg/CameraInfo" and ch.topic in cam_infos:
                continue
            try:
                msg = dec.decode(ch, rec.data)
            except FlightLogError:
                raise
            except Exception:  # noqa: BLE001 - a corrupt message is counted and reported
                bad_msgs[ch.topic] = bad_msgs.get(ch.topic, 0) + 1
                continue
            if ch.type == "sensor_msgs/msg/CameraInfo":
                cam_infos[ch.topic] = msg
            elif ch.type in _TWIST_TYPES:
                if ch.type == "geometry_msgs/msg/Twist":
                    st, tw = rec.log_time, msg
                else:
                    st, tw = stamp_ns_of(msg.header.stamp) or rec.log_time, msg.twist
                twists.setdefault(ch.topic, []).append(
                    (st, [tw.linear.x, tw.linear.y, tw.linear.z], [tw.angular.x, tw.angular.y, tw.angular.z])
                )
            elif ch.topic == "/tf_static" and ch.type == "tf2_msgs/msg/TFMessage":
                for t in msg.transforms:
                    static.append((t.header.frame_id, t.child_frame_id, T_from_transform_msg(t.transform)))
            if is_pose:
                for child, parent, stamp, T, cov in _pose_samples(ch.type, msg):
                    key = (ch.topic, child)
                    ser = series.setdefault(key, _Series(parent=parent))
                    st = stamp_ns_of(stamp)
                    if st == 0:
                        ser.zero_stamps += 1
                        st = rec.log_time
                    ser.stamps.append(st)
                    ser.T.append(T)
                    ser.cov.append(cov if cov is not None else np.zeros((6, 6)))
        for topic, enc in skipped_enc.items():
            _warn(f"{self.path}: topic {topic} has encoding {enc!r}, not ROS 2 CDR; skipped")
        for topic, n in bad_msgs.items():
            _warn(f"{self.path}: topic {topic}: skipped {n} messages that could not be decoded")
        self._series = series
        self._static = static
        self._assemble(series, cam_infos, static, images, twists, gap_s)

    def _wanted_pose_topics(self) -> Any:
        """Predicate: is a pose-carrying topic needed (so worth decoding)?"""
        prof = self.profile
        fixed = {"/tf_static"}
        if prof is not None:
            fixed |= {spec.topic for _, spec in prof.objects} | {spec.topic for _, spec in prof.estimates}
            if prof.drone is not None:
                fixed.add(prof.drone.topic)
        mocap = not (prof and (prof.drone or prof.objects))
        estimates = not (prof and prof.estimates)

        def wanted(topic: str) -> bool:
            return (
                topic in fixed
                or (mocap and _MOCAP_RE.match(topic) is not None)
                or (estimates and _ESTIMATE_RE.match(topic) is not None)
            )

        return wanted

    def _missing(self, topic: str, field_name: str) -> FlightLogError:
        known = ", ".join(sorted(self.topics)) or "none"
        src = (
            f" (profile {self.profile.path}, field {field_name})"
            if self.profile and self.profile.path
            else ""
        )
        return FlightLogError(f"{self.path}: topic {topic} not in the log{src}; topics: {known}")

    def _series_for(self, spec: TopicSpec, field_name: str, name: str) -> tuple[PoseSeries, np.ndarray]:
        """Cleaned series (and covariances) of a profile topic spec."""
        if spec.topic not in self.topics:
            raise self._missing(spec.topic, field_name)
        typ = self.topics[spec.topic]
        if typ not in POSE_TYPES:
            raise FlightLogError(
                f"{self.path}: topic {spec.topic} is {typ}, not a pose type ({', '.join(POSE_TYPES)})"
            )
        child = spec.child
        if typ == "tf2_msgs/msg/TFMessage":
            children = sorted(c for (t, c) in self._series if t == spec.topic and c is not None)
            if child is None:
                if len(children) != 1:
                    raise FlightLogError(
                        f"{self.path}: topic {spec.topic} carries frames {', '.join(children) or 'none'}; "
                        f"name one as {spec.topic}:FRAME ({field_name})"
                    )
                child = children[0]
            elif child not in children and spec.parent is None:
                raise FlightLogError(
                    f"{self.path}: no transform to child frame {child!r} on {spec.topic} "
                    f"(frames: {', '.join(children) or 'none'})"
                )
        if typ == "tf2_msgs/msg/TFMessage" and spec.parent is not None:
            chain = self._tf_chain(spec.topic, spec.parent, str(child), name)
            return chain, np.zeros((len(chain), 6, 6))
        ser = self._series.get((spec.topic, child))
        where = f"{self.path}:{spec.topic}" + (f" child {child}" if child else "")
        if ser is None or not ser.stamps:
            raise FlightLogError(f"{where}: no messages")
        if ser.zero_stamps:
            _warn(f"{where}: {ser.zero_stamps} messages with a zero header stamp; used their log time")
        ps, cov = clean_pose_series(np.array(ser.stamps), np.array(ser.T), name, np.array(ser.cov), where)
        if len(ps) == 0:
            raise FlightLogError(f"{where}: no valid poses")
        assert cov is not None  # clean_pose_series keeps the rows of the covariances it is given
        return ps, cov

    def _tf_chain(self, topic: str, parent: str, child: str, name: str) -> PoseSeries:
        """``T_parent_child`` over time through the transform tree of ``topic`` and ``/tf_static``,
        at the stamps of the first moving link above ``child`` (the others interpolated)."""
        where = f"{self.path}:{topic}:{parent}.{child}"
        dynamic = {
            c: ser for (t, c), ser in self._series.items() if t == topic and c is not None and ser.stamps
        }
        static = {c: (p, T) for p, c, T in self._static}
        links: list[tuple[str, PoseSeries | np.ndarray]] = []
        frame = child
        while frame != parent:
            if frame in dynamic:
                ser = dynamic[frame]
                ps, _ = clean_pose_series(
                    np.array(ser.stamps), np.array(ser.T), frame, where=f"{where} link {frame}"
                )
                links.append((frame, ps))
                frame = ser.parent
            elif frame in static:
                links.append((frame, static[frame][1]))
                frame = static[frame][0]
            else:
                raise FlightLogError(
                    f"{where}: no transform chain from {parent!r} to {child!r}: "
                    f"frame {frame!r} has no parent on {topic} or /tf_static"
                )
            if len(links) > 64:
                raise FlightLogError(f"{where}: the transform tree has a loop")
        moving = [ps for _, ps in links if isinstance(ps, PoseSeries)]
        if not moving:
            raise FlightLogError(f"{where}: every link from {parent!r} to {child!r} is static")
        base = moving[0]
        stamps = base.stamps_ns
        T = np.tile(np.eye(4), (len(stamps), 1, 1))
        ok = np.ones(len(stamps), dtype=bool)
        for _, link in reversed(links):  # from the parent down to the child
            if isinstance(link, PoseSeries):
                if link is base:
                    Ti = link.T
                elif len(link) == 1:
                    Ti, v = np.repeat(link.T, len(stamps), axis=0), np.ones(len(stamps), dtype=bool)
                    ok &= v
                else:
                    Ti, v = link.interpolate(stamps)
                    ok &= v
            else:
                Ti = link
            T = T @ Ti
        if not ok.all():
            _warn(
                f"{where}: skipped {int((~ok).sum())} of {len(ok)} poses outside the time span "
                "of another link of the chain"
            )
        if not ok.any():
            raise FlightLogError(f"{where}: the links of the transform chain do not overlap in time")
        return PoseSeries(stamps[ok], T[ok], name)

    def _assemble(
        self,
        series: dict[tuple[str, str | None], _Series],
        cam_infos: dict[str, Any],
        static: list[tuple[str, str, np.ndarray]],
        images: dict[str, list[int]],
        twists: dict[str, list[tuple[int, list[float], list[float]]]],
        gap_s: float | None,
    ) -> None:
        prof = self.profile
        md = self.metadata
        # --- scene
        self.drone = prof.drone_name if prof and prof.drone else str(md.get("drone") or "drone")
        if prof and prof.objects:
            self.objects = prof.object_infos
        else:
            self.objects = [
                ObjectInfo.from_dict(o, f"{self.path}: metadata objects[{i}]")
                for i, o in enumerate(md.get("objects", []))
            ]
        self._assemble_poses(gap_s)
        self._assemble_estimates()
        self._assemble_camera(cam_infos)
        # --- extrinsics
        self.T_B_C = _static_chain(static, ("body", "base_link", self.drone), "camera")
        if self.T_B_C is None and prof is not None and prof.T_B_C is not None:
            self.T_B_C = prof.T_B_C
        self._assemble_images(images)
        # --- commands and body velocities
        for topic, tw in twists.items():
            tw.sort(key=lambda r: r[0])
            st = np.array([r[0] for r in tw], dtype=np.int64)
            v = np.array([r[1] for r in tw], dtype=float)
            w = np.array([r[2] for r in tw], dtype=float)
            if topic == "/cmd_vel":
                self.cmd_vel = (st, v, w[:, 2])
            elif (m := _TWIST_RE.match(topic)) is not None:
                self.twists[m.group(1)] = (st, v, w)

    def _pose_specs(self) -> list[tuple[str, TopicSpec, np.ndarray, str]]:
        """``(name, topic, T_M_O, field)`` of every truth pose: the profile's drone and objects, or
        else every mocap pose topic of the log."""
        prof = self.profile
        pose_specs: list[tuple[str, TopicSpec, np.ndarray, str]] = []
        if prof and prof.drone:
            pose_specs.append((self.drone, prof.drone, prof.drone_T_M_B, "drone"))
        if prof and prof.objects:
            pose_specs += [(o.name, spec, o.T_M_O, f"objects ({o.name})") for o, spec in prof.objects]
        if not pose_specs:
            T_M_O_of = {o.name: o.T_M_O for o in self.objects}
            for topic, typ in self.topics.items():
                m = _MOCAP_RE.match(topic)
                if m and typ in POSE_TYPES and typ != "tf2_msgs/msg/TFMessage":
                    name = m.group(1)
                    pose_specs.append((name, TopicSpec(topic), T_M_O_of.get(name, np.eye(4)), topic))
        return pose_specs

    def _assemble_poses(self, gap_s: float | None) -> None:
        """The truth poses and their gaps (a warning for each series with gaps)."""
        for name, spec, T_M_O, fld in self._pose_specs():
            ps, _ = self._series_for(spec, fld, name)
            if not np.allclose(T_M_O, np.eye(4)):
                ps = PoseSeries(ps.stamps_ns, ps.T @ T_M_O, name)
            self.poses[name] = ps
            gaps = find_gaps(ps.stamps_ns, gap_s)
            self.pose_gaps[name] = gaps
            if len(gaps):
                dur = (gaps[:, 1] - gaps[:, 0]) * 1e-9
                k = int(np.argmax(dur))
                _warn(
                    f"{self.path}:{spec}: {len(gaps)} gaps in the poses (largest {dur[k]:.3f} s after "
                    f"t = {(gaps[k, 0] - ps.stamps_ns[0]) * 1e-9:.3f} s); nothing is interpolated across them"
                )

    def _assemble_estimates(self) -> None:
        """The estimated poses and covariances: the profile's, or else every estimate topic's."""
        prof = self.profile
        est_specs: list[tuple[str, TopicSpec]] = list(prof.estimates) if prof and prof.estimates else []
        if not est_specs:
            for topic, typ in self.topics.items():
                m = _ESTIMATE_RE.match(topic)
                if m and typ in POSE_TYPES and typ != "tf2_msgs/msg/TFMessage":
                    est_specs.append((m.group(1), TopicSpec(topic)))
        for name, spec in est_specs:
            ps, cov = self._series_for(spec, f"estimates.{name}", name)
            self.estimates[name] = ps
            self.estimate_covariances[name] = cov

    def _assemble_camera(self, cam_infos: dict[str, Any]) -> None:
        """The camera: the profile's camera file, or else a CameraInfo topic's (the profile's, else
        ``/camera/camera_info``, else the first)."""
        prof = self.profile
        if prof and prof.camera is not None:
            self.camera = Camera.load(prof.camera)
            return
        topic = prof.camera_info_topic if prof and prof.camera_info_topic else None
        if topic is not None and topic not in cam_infos:
            raise self._missing(topic, "camera_info_topic")
        if topic is None and cam_infos:
            topic = "/camera/camera_info" if "/camera/camera_info" in cam_infos else sorted(cam_infos)[0]
        if topic is not None:
            self.camera = _camera_from_info(cam_infos[topic], f"{self.path}:{topic}")

    def _assemble_images(self, images: dict[str, list[int]]) -> None:
        """The image topic (the profile's, else the default one, else the only one) and its stamps."""
        prof = self.profile
        if prof and prof.image_topic:
            if prof.image_topic not in self.topics:
                raise self._missing(prof.image_topic, "image_topic")
            if self.topics[prof.image_topic] not in _IMAGE_TYPES:
                raise FlightLogError(
                    f"{self.path}: topic {prof.image_topic} is "
                    f"{self.topics[prof.image_topic]}, not an image type"
                )
            self.image_topic = prof.image_topic
        elif _DEFAULT_IMAGE_TOPIC in images:
            self.image_topic = _DEFAULT_IMAGE_TOPIC
        elif len(images) == 1:
            self.image_topic = next(iter(images))
        if self.image_topic is not None:
            st = np.array(images.get(self.image_topic, []), dtype=np.int64)
            self.image_stamps_ns = np.sort(st)

    # ------------------------------------------------------------------ lazy parts
    def iter_images(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(stamp_ns, image)``: uint8 mono H×W or BGR H×W×3, in file order."""
        if self.image_topic is None:
            return
        import cv2

        dec = _Decoders()
        for ch, rec in _iter_messages(self.path, {self.image_topic}):
            if ch.type == "__metadata__":
                continue
            msg = dec.decode(ch, rec.data)
            stamp = stamp_ns_of(msg.header.stamp) or rec.log_time
            if ch.type == "sensor_msgs/msg/CompressedImage":
                img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise FlightLogError(
                        f"{self.path}:{ch.topic}: image at {stamp} ns cannot be decoded ({msg.format})"
                    )
                if img.dtype != np.uint8:
                    raise FlightLogError(
                        f"{self.path}:{ch.topic}: image at {stamp} ns is {img.dtype}, not 8-bit"
                    )
                if img.ndim == 3 and img.shape[2] == 4:
                    img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
            else:
                img = _raw_image(msg, f"{self.path}:{ch.topic}")
            yield stamp, img

    def keypoints(self, topic: str = "/truth/keypoints") -> dict[int, list[Any]]:
        """Keypoint objects per image stamp (``KeypointObject`` lists) from a KeypointArray topic."""
        if topic in self._keypoint_cache:
            return self._keypoint_cache[topic]
        if topic not in self.topics:
            raise self._missing(topic, "keypoints")
        if self.topics[topic] != KEYPOINT_ARRAY:
            raise FlightLogError(f"{self.path}: topic {topic} is {self.topics[topic]}, not {KEYPOINT_ARRAY}")
        dec = _Decoders()
        out: dict[int, list[Any]] = {}
        for ch, rec in _iter_messages(self.path, {topic}):
            if ch.type == "__metadata__":
                continue
            msg = dec.decode(ch, rec.data)
            stamp = stamp_ns_of(msg.header.stamp) or rec.log_time
            objs = []
            for o in msg.objects:
                kp = np.asarray(o.keypoints, dtype=float).reshape(-1, 3)
                meta = json.loads(o.meta_json) if o.meta_json else {}
                kpt_conf, kpt_spread = meta.pop("kpt_conf", None), meta.pop("kpt_spread", None)
                objs.append(
                    KeypointObject(
                        class_id=o.class_id,
                        box_xyxy=np.array([o.x1, o.y1, o.x2, o.y2]),
                        keypoints=kp,
                        score=o.score,
                        name=o.name,
                        meta=meta,
                        kpt_conf=kpt_conf,
                        kpt_spread=kpt_spread,
                    )
                )
            out.setdefault(stamp, []).extend(objs)
        self._keypoint_cache[topic] = out
        return out

    @property
    def object_names(self) -> list[str]:
        """Names of the scene objects that have truth poses."""
        return [o.name for o in self.objects if o.name in self.poses]


def _decode_metadata(raw: dict[str, str], path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in raw.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            raise FlightLogError(f"{path}: metadata field {k!r} is not JSON") from None
    return out


def _camera_from_info(msg: Any, where: str) -> Any:
    """The camera of a CameraInfo message (:func:`agilesight.calib.camera.camera_from_camera_info`),
    or None with a warning naming what it cannot read."""
    header = getattr(msg, "header", None)
    fields = {
        "k": [float(v) for v in msg.k],
        "d": [float(v) for v in msg.d],
        "distortion_model": str(msg.distortion_model),
        "width": int(msg.width),
        "height": int(msg.height),
        "header": {"frame_id": str(getattr(header, "frame_id", ""))},
    }
    try:
        return camera_from_camera_info(fields, where)
    except CameraFileError as e:
        _warn(f"{e}; no camera model read (give 'camera:' in a profile)")
        return None


def _static_chain(
    static: list[tuple[str, str, np.ndarray]], parents: tuple[str, ...], child: str
) -> np.ndarray | None:
    """``T_parent_child`` through the static transform tree (breadth-first), or None."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for p, c, T in static:
        if np.isfinite(T).all():
            edges.setdefault(p, []).append((c, T))
    for root in parents:
        frontier = [(root, np.eye(4))]
        seen = {root}
        while frontier:
            nxt = []
            for frame, T in frontier:
                for c, Tc in edges.get(frame, []):
                    if c in seen:
                        continue
                    T2 = T @ Tc
                    if c == child:
                        return T2
                    seen.add(c)
                    nxt.append((c, T2))
            frontier = nxt
    return None


def _raw_image(msg: Any, where: str) -> np.ndarray:
    import cv2

    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    chans = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4}.get(enc)
    if chans is None:
        raise FlightLogError(
            f"{where}: image encoding {msg.encoding!r} not supported (mono8, bgr8, rgb8, bgra8, rgba8)"
        )
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    if step < w * chans or buf.size < step * h:
        raise FlightLogError(
            f"{where}: image data of {buf.size} bytes too short for {w}×{h} {enc} (step {step})"
        )
    img: np.ndarray = buf[: step * h].reshape(h, step)[:, : w * chans]
    img = img.reshape(h, w) if chans == 1 else img.reshape(h, w, chans)
    if enc == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif enc == "bgra8":
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif enc == "rgba8":
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
    return np.ascontiguousarray(img)


def read_pose_topic(path: str | Path, topic: str, name: str | None = None) -> PoseSeries:
    """The pose series of one topic (``TOPIC`` or ``TOPIC:CHILD`` for TFMessage) of any MCAP log."""
    prof = LogProfile(drone=TopicSpec.parse(topic, "topic"), drone_name=name or topic)
    return FlightLog.read(path, prof).poses[name or topic]
