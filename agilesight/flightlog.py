"""Flight logs: MCAP files with ROS 2 (CDR) messages of standard types, readable by ROS 2 tools,
Foxglove and evo.

Topics written by :class:`FlightLogWriter` (DESIGN.md "Flight log"):

==============================  ===========================================  ======================
topic                           type                                          stamp
==============================  ===========================================  ======================
``/camera/image/compressed``    ``sensor_msgs/msg/CompressedImage`` (jpeg/png)  exposure time
``/camera/camera_info``         ``sensor_msgs/msg/CameraInfo``                 -
``/tf_static``                  ``tf2_msgs/msg/TFMessage`` (camera extrinsics)  -
``/mocap/<name>``               ``geometry_msgs/msg/PoseStamped``, frame world  mocap sample time
``/mocap/<name>/twist``         ``geometry_msgs/msg/TwistStamped``             mocap sample time
``/estimates/<track>``          ``geometry_msgs/msg/PoseWithCovarianceStamped``  measurement time
``/cmd_vel``                    ``geometry_msgs/msg/TwistStamped``             command time
``/truth/keypoints``            ``agilesight_msgs/msg/KeypointArray`` (own)     image stamp
``/detections``                 ``agilesight_msgs/msg/KeypointArray`` (own)     image stamp
==============================  ===========================================  ======================

Scene metadata (scenario, seed, drone name, objects) is an MCAP metadata record named
``agilesight`` whose values are JSON text.

Convention: every message's log time equals its header stamp (int64 ns). ``T_W_X`` maps points
of body X into the world W; camera models follow :mod:`agilesight.calib.camera`.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agilesight.calib.camera import Camera
from agilesight.calib.formats import camera_info_fields
from agilesight.fileio import json_default
from agilesight.flightlog_msgs import (
    KEYPOINT_ARRAY,
    METADATA_NAME,
    header,
    msgdef,
    pose_dict,
    transform_dict,
)
from agilesight.flightlog_read import FlightLog, FlightLogWarning
from agilesight.profile import LogProfile, ObjectInfo, TopicSpec

__all__ = [
    "FlightLog",
    "FlightLogWarning",
    "FlightLogWriter",
    "LogProfile",
    "METADATA_NAME",
    "ObjectInfo",
    "TopicSpec",
]

_IMAGE_EXT = {"jpeg": ".jpg", "jpg": ".jpg", "png": ".png"}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_T(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"{what} must be a 4×4 pose, got shape {T.shape}")
    return T


class FlightLogWriter:
    """Write a flight log; the file appears at ``path`` only when the writer is closed cleanly.

    Use as a context manager. On an exception inside the ``with`` block the partial file is
    removed and ``path`` is left as it was.

    Args:
        path: output ``.mcap`` file.
        chunk_size: MCAP chunk size in bytes.
        compression: ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    """

    def __init__(
        self, path: str | os.PathLike[str], chunk_size: int = 1024 * 1024, compression: str = "zstd"
    ):
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self._tmp = Path(tmp)
        self._file = os.fdopen(fd, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp[compression])
        self._schemas: dict[str, Any] = {}
        self._metadata: dict[str, Any] = {}
        self._static: dict[tuple[str, str], dict[str, Any]] = {}
        self._closed = False

    # ------------------------------------------------------------------ plumbing
    def _schema(self, name: str) -> Any:
        s = self._schemas.get(name)
        if s is None:
            s = self._writer.register_msgdef(name, msgdef(name))
            self._schemas[name] = s
        return s

    def _write(
        self, topic: str, type_name: str, msg: dict[str, Any], stamp_ns: int, log_time_ns: int | None = None
    ) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        t = int(stamp_ns)
        if t < 0:
            raise ValueError(f"stamp_ns must be >= 0, got {t}")
        lt = t if log_time_ns is None else int(log_time_ns)
        self._writer.write_message(topic, self._schema(type_name), msg, log_time=lt, publish_time=lt)

    def close(self) -> None:
        """Finish the file and move it into place (atomically)."""
        if self._closed:
            return
        if self._metadata:
            self._writer.add_metadata(
                METADATA_NAME, {k: json.dumps(v, default=json_default) for k, v in self._metadata.items()}
            )
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.chmod(self._tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        os.replace(self._tmp, self.path)
        self._closed = True

    def abort(self) -> None:
        """Discard everything written; ``path`` is left as it was."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self._file.close()
        with contextlib.suppress(FileNotFoundError):
            self._tmp.unlink()

    def __del__(self) -> None:
        # A writer dropped without close() leaves no temporary file behind (and no output).
        if not getattr(self, "_closed", True):
            self.abort()

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # ------------------------------------------------------------------ records
    def set_metadata(
        self,
        scenario: str = "",
        seed: int | None = None,
        drone: str = "drone",
        objects: list[ObjectInfo] | tuple[ObjectInfo, ...] = (),
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Scene description (written as the ``agilesight`` metadata record on close).

        ``extra`` adds further JSON-serialisable keys (e.g. renderer settings).
        """
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        md: dict[str, Any] = {
            "scenario": scenario,
            "seed": seed,
            "drone": drone,
            "objects": [o.to_dict() for o in objects],
        }
        for k, v in (extra or {}).items():
            if k in md:
                raise ValueError(f"metadata key {k!r} is reserved")
            md[k] = v
        self._metadata = md

    def camera_info(
        self, stamp_ns: int, camera: Camera, topic: str = "/camera/camera_info", frame_id: str = "camera"
    ) -> None:
        """``sensor_msgs/msg/CameraInfo`` of a camera (:func:`agilesight.calib.formats.camera_info_fields`:
        a FisheyeCamera ``equidistant``, d = k1..k4; a PinholeCamera ``plumb_bob``, zeros)."""
        msg = {
            "header": header(stamp_ns, frame_id),
            **camera_info_fields(camera),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        self._write(topic, "sensor_msgs/msg/CameraInfo", msg, stamp_ns)

    def tf_static(self, stamp_ns: int, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        """A static transform on ``/tf_static`` (each message repeats all static transforms so far,
        as a latched ROS publisher does)."""
        T = _check_T(T_parent_child, "T_parent_child")
        self._static[(parent, child)] = {
            "header": header(stamp_ns, parent),
            "child_frame_id": child,
            "transform": transform_dict(T),
        }
        self._write(
            "/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": list(self._static.values())}, stamp_ns
        )

    def image(
        self,
        stamp_ns: int,
        img: np.ndarray,
        topic: str = "/camera/image/compressed",
        fmt: str = "jpeg",
        quality: int = 90,
        frame_id: str = "camera",
    ) -> None:
        """``sensor_msgs/msg/CompressedImage`` of a uint8 mono (H×W) or BGR (H×W×3) image.

        ``stamp_ns`` is the exposure time. ``fmt`` is ``jpeg`` or ``png`` (lossless).
        """
        import cv2

        img = np.asarray(img)
        if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3))):
            raise ValueError(f"image must be uint8 H×W or H×W×3, got {img.dtype} {img.shape}")
        ext = _IMAGE_EXT.get(fmt)
        if ext is None:
            raise ValueError(f"fmt must be jpeg or png, got {fmt!r}")
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if ext == ".jpg" else []
        ok, buf = cv2.imencode(ext, img, params)
        if not ok:  # pragma: no cover - cv2 failure
            raise ValueError(f"could not encode the image as {fmt}")
        fmt_name = "jpeg" if ext == ".jpg" else "png"
        msg = {"header": header(stamp_ns, frame_id), "format": fmt_name, "data": buf.tobytes()}
        self._write(topic, "sensor_msgs/msg/CompressedImage", msg, stamp_ns)

    def raw_image(
        self,
        stamp_ns: int,
        img: np.ndarray,
        topic: str,
        frame_id: str = "camera",
        log_time_ns: int | None = None,
    ) -> None:
        """``sensor_msgs/msg/Image`` of a uint8 mono (``mono8``) or BGR (``bgr8``) image, as
        realsense-ros publishes its fisheye streams; ``log_time_ns`` is when the recorder got it."""
        img = np.ascontiguousarray(img)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
            raise ValueError(f"image must be uint8 H×W or H×W×3, got {img.dtype} {img.shape}")
        h, w = img.shape[:2]
        channels = 1 if img.ndim == 2 else 3
        msg = {
            "header": header(stamp_ns, frame_id),
            "height": h,
            "width": w,
            "encoding": "mono8" if channels == 1 else "bgr8",
            "is_bigendian": 0,
            "step": w * channels,
            "data": img.tobytes(),
        }
        self._write(topic, "sensor_msgs/msg/Image", msg, stamp_ns, log_time_ns)

    def transform(
        self,
        stamp_ns: int,
        T_parent_child: np.ndarray,
        topic: str,
        parent: str = "world",
        child: str = "body",
        log_time_ns: int | None = None,
    ) -> None:
        """``geometry_msgs/msg/TransformStamped`` on ``topic``, as vicon_bridge publishes a body
        (``/vicon/<body>/<body>``); ``log_time_ns`` is when the recorder got it."""
        T = _check_T(T_parent_child, "T_parent_child")
        msg = {"header": header(stamp_ns, parent), "child_frame_id": child, "transform": transform_dict(T)}
        self._write(topic, "geometry_msgs/msg/TransformStamped", msg, stamp_ns, log_time_ns)

    def pose(self, stamp_ns: int, T_W_X: np.ndarray, name: str = "drone", frame_id: str = "world") -> None:
        """Mocap pose of body ``name`` on ``/mocap/<name>`` (``geometry_msgs/msg/PoseStamped``)."""
        T = _check_T(T_W_X, "T_W_X")
        self._write(
            f"/mocap/{name}",
            "geometry_msgs/msg/PoseStamped",
            {"header": header(stamp_ns, frame_id), "pose": pose_dict(T)},
            stamp_ns,
        )

    def twist(
        self, stamp_ns: int, name: str, v_xyz: ArrayLike, w_xyz: ArrayLike, frame_id: str = "world"
    ) -> None:
        """Body velocity on ``/mocap/<name>/twist`` (``geometry_msgs/msg/TwistStamped``)."""
        self._write(
            f"/mocap/{name}/twist",
            "geometry_msgs/msg/TwistStamped",
            _twist(stamp_ns, v_xyz, w_xyz, frame_id),
            stamp_ns,
        )

    def cmd_vel(
        self, stamp_ns: int, v_xyz: np.ndarray, yaw_rate: float = 0.0, frame_id: str = "world"
    ) -> None:
        """Velocity command on ``/cmd_vel`` (``geometry_msgs/msg/TwistStamped``; yaw rate = angular z)."""
        self._write(
            "/cmd_vel",
            "geometry_msgs/msg/TwistStamped",
            _twist(stamp_ns, v_xyz, [0.0, 0.0, float(yaw_rate)], frame_id),
            stamp_ns,
        )

    def estimate(
        self,
        stamp_ns: int,
        track_name: str,
        T_W_X: np.ndarray,
        cov6x6: np.ndarray | None = None,
        frame_id: str = "world",
    ) -> None:
        """Track estimate on ``/estimates/<track>`` (``geometry_msgs/msg/PoseWithCovarianceStamped``).

        Convention: ``cov6x6`` is over (x, y, z, rot x, rot y, rot z) as ROS defines it, row-major;
        None writes zeros (unknown).
        """
        T = _check_T(T_W_X, "T_W_X")
        cov = np.zeros((6, 6)) if cov6x6 is None else np.asarray(cov6x6, dtype=float)
        if cov.shape != (6, 6):
            raise ValueError(f"cov6x6 must be 6×6, got {cov.shape}")
        msg = {
            "header": header(stamp_ns, frame_id),
            "pose": {"pose": pose_dict(T), "covariance": [float(v) for v in cov.reshape(-1)]},
        }
        self._write(f"/estimates/{track_name}", "geometry_msgs/msg/PoseWithCovarianceStamped", msg, stamp_ns)

    def keypoints(
        self, stamp_ns: int, objects: list[Any], topic: str = "/truth/keypoints", frame_id: str = "camera"
    ) -> None:
        """Keypoint objects of one image (``agilesight_msgs/msg/KeypointArray``), stamped with the image."""
        out = []
        for o in objects:
            box = np.asarray(o.box_xyxy, dtype=float).reshape(4)
            out.append(
                {
                    "name": str(o.name),
                    "class_id": int(o.class_id),
                    "score": float(o.score),
                    "x1": float(box[0]),
                    "y1": float(box[1]),
                    "x2": float(box[2]),
                    "y2": float(box[3]),
                    "keypoints": [float(v) for v in np.asarray(o.keypoints, dtype=float).reshape(-1)],
                    "meta_json": _meta_json(o),
                }
            )
        self._write(topic, KEYPOINT_ARRAY, {"header": header(stamp_ns, frame_id), "objects": out}, stamp_ns)


def _meta_json(o: Any) -> str:
    """An object's ``meta`` as the message's JSON text, its keypoint confidences and spreads (when it
    has them) first under ``kpt_conf`` and ``kpt_spread``; "" when there is nothing."""
    d: dict[str, Any] = {}
    for k in ("kpt_conf", "kpt_spread"):
        v = getattr(o, k, None)
        if v is not None:
            d[k] = [float(x) for x in np.asarray(v, dtype=float).reshape(-1)]
    d.update(o.meta or {})
    return json.dumps(d, default=json_default) if d else ""


def _twist(stamp_ns: int, v: Any, w: Any, frame_id: str) -> dict[str, Any]:
    v = np.asarray(v, dtype=float).reshape(3)
    w = np.asarray(w, dtype=float).reshape(3)
    return {
        "header": header(stamp_ns, frame_id),
        "twist": {
            "linear": {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])},
            "angular": {"x": float(w[0]), "y": float(w[1]), "z": float(w[2])},
        },
    }
