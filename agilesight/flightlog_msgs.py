"""ROS 2 message definitions used in flight logs, and conversions to and from their dicts.

Standard types come from the ``rosbags`` typestore (ROS 2 Humble), so the definition text
embedded in the MCAP is exactly what ROS 2 tools, Foxglove and evo expect. Keypoints use a
message type of our own, ``agilesight_msgs/msg/KeypointArray``, embedded in the file the same way.

Convention: header stamps are ``builtin_interfaces/Time`` (sec int32, nanosec uint32) of int64
nanoseconds; quaternions x, y, z, w; covariances 6×6 row-major over (x, y, z, rot x, rot y, rot z)
as ROS defines them.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "KEYPOINT_ARRAY",
    "KEYPOINT_ARRAY_MSGDEF",
    "METADATA_NAME",
    "header",
    "msgdef",
    "pose_dict",
    "stamp_ns_of",
    "T_from_pose_msg",
    "T_from_transform_msg",
    "transform_dict",
]

KEYPOINT_ARRAY = "agilesight_msgs/msg/KeypointArray"
#: Name of the MCAP metadata record holding the scene description (values are JSON text).
METADATA_NAME = "agilesight"

_SEP = "=" * 80

#: Definition text of ``agilesight_msgs/msg/KeypointArray`` (with its dependencies, ROS 2 style).
KEYPOINT_ARRAY_MSGDEF = f"""\
# Keypoint objects seen in one image (truth projections or detections).
# Convention: pixels, OpenCV pixel-centre convention (top-left pixel centre = 0, 0);
# keypoints flat [x0 y0 v0 x1 y1 v1 ...], v as COCO (0 unlabelled, 1 occluded, 2 visible);
# class_id 0 gate (TL TR BR BL as seen from the camera), 1 cylinder (top middle bottom).
std_msgs/Header header
agilesight_msgs/KeypointObject[] objects
{_SEP}
MSG: agilesight_msgs/KeypointObject
string name
int32 class_id
float32 score
float64 x1
float64 y1
float64 x2
float64 y2
float64[] keypoints
string meta_json
{_SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{_SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


@functools.cache
def msgdef(name: str) -> str:
    """Definition text of a message type (ROS 2 form, dependencies appended)."""
    if name == KEYPOINT_ARRAY:
        return KEYPOINT_ARRAY_MSGDEF
    from rosbags.typesys import Stores, get_typestore

    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(name, ros_version=2)
    return text


def header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """``std_msgs/Header`` dict for an int64 nanosecond stamp."""
    s = int(stamp_ns)
    return {"stamp": {"sec": s // 1_000_000_000, "nanosec": s % 1_000_000_000}, "frame_id": frame_id}


def stamp_ns_of(stamp: Any) -> int:
    """Int nanoseconds of a decoded ``builtin_interfaces/Time``."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_dict(T: np.ndarray) -> dict[str, Any]:
    """``geometry_msgs/Pose`` dict of a 4×4 pose."""
    q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    p = np.asarray(T)[:3, 3]
    return {
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def transform_dict(T: np.ndarray) -> dict[str, Any]:
    """``geometry_msgs/Transform`` dict of a 4×4 pose."""
    d = pose_dict(T)
    return {"translation": d["position"], "rotation": d["orientation"]}


def _T(px: float, py: float, pz: float, qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """4×4 from position and quaternion; NaN-filled if the quaternion is not finite and non-zero."""
    q = np.array([qx, qy, qz, qw], dtype=float)
    n = float(np.linalg.norm(q))
    T = np.eye(4)
    if not np.isfinite(n) or n < 1e-9 or not np.all(np.isfinite([px, py, pz])):
        T[:3, :] = np.nan
        return T
    T[:3, :3] = Rotation.from_quat(q / n).as_matrix()
    T[:3, 3] = (px, py, pz)
    return T


def T_from_pose_msg(pose: Any) -> np.ndarray:
    """4×4 from a decoded ``geometry_msgs/Pose`` (NaN-filled if invalid)."""
    p, q = pose.position, pose.orientation
    return _T(p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def T_from_transform_msg(tf: Any) -> np.ndarray:
    """4×4 from a decoded ``geometry_msgs/Transform`` (NaN-filled if invalid)."""
    p, q = tf.translation, tf.rotation
    return _T(p.x, p.y, p.z, q.x, q.y, q.z, q.w)
