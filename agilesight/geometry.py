"""Poses and frames shared by every module.

Convention: a pose ``T_A_B`` is a 4×4 homogeneous matrix mapping points from frame B into frame A
(``p_A = T_A_B @ p_B``). Quaternions are x, y, z, w (ROS / scipy order). The 7-number pose form
used in files and profiles is ``[x, y, z, qx, qy, qz, qw]``. Frames: world W (mocap, z up), body B
(x forward, y left, z up), camera C (OpenCV: x right, y down, z forward).
"""

from __future__ import annotations

from typing import overload

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "R_B_C_FORWARD",
    "interpolate_poses",
    "invert_T",
    "make_T",
    "pose7_from_T",
    "rot_z",
    "T_from_pose7",
    "transform_points",
    "wrap_angle",
    "wrap_angle_pi",
    "yaw_from_R",
]

#: Rotation of a forward-looking camera in the body frame: camera z (optical axis) = body x,
#: camera x (right) = body -y, camera y (down) = body -z.
R_B_C_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_T(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """4×4 pose from a 3×3 rotation and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 pose (``T_B_A`` from ``T_A_B``); also works on stacks (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T_A_B: np.ndarray, points_B: np.ndarray) -> np.ndarray:
    """Map points (N×3) from frame B into frame A."""
    P = np.asarray(points_B, dtype=float)
    return P @ T_A_B[:3, :3].T + T_A_B[:3, 3]


def T_from_pose7(pose7: np.ndarray | list[float]) -> np.ndarray:
    """4×4 pose from ``[x, y, z, qx, qy, qz, qw]`` (the quaternion is normalised)."""
    p = np.asarray(pose7, dtype=float).reshape(7)
    q = p[3:]
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"invalid quaternion {q.tolist()}")
    return make_T(Rotation.from_quat(q / n).as_matrix(), p[:3])


def pose7_from_T(T: np.ndarray) -> np.ndarray:
    """``[x, y, z, qx, qy, qz, qw]`` from a 4×4 pose (qw >= 0)."""
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return np.concatenate([T[:3, 3], q])


def rot_z(yaw: float) -> np.ndarray:
    """3×3 rotation about z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_from_R(R: np.ndarray) -> float:
    """Yaw (rotation about world z) of the x axis of ``R``: ``atan2(R[1,0], R[0,0])``."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle (or array) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@overload
def wrap_angle_pi(a: float) -> float: ...
@overload
def wrap_angle_pi(a: np.ndarray) -> np.ndarray: ...
def wrap_angle_pi(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle to [-pi/2, pi/2): for gate yaw, which is observable only modulo pi."""
    return (np.asarray(a) + np.pi / 2) % np.pi - np.pi / 2


def interpolate_poses(t_query: np.ndarray, t: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate a pose series to query times: linear in position, slerp in rotation.

    Args:
        t_query: (M,) query times (any unit, same as ``t``).
        t: (N,) strictly increasing sample times, N >= 2.
        T: (N, 4, 4) poses.

    Returns:
        ``(T_query (M, 4, 4), valid (M,) bool)``; queries outside ``[t[0], t[-1]]`` are clamped to
        the ends and flagged invalid.
    """
    t = np.asarray(t, dtype=float)
    tq = np.atleast_1d(np.asarray(t_query, dtype=float))
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("pose times must be strictly increasing with at least 2 samples")
    valid = (tq >= t[0]) & (tq <= t[-1])
    tc = np.clip(tq, t[0], t[-1])
    slerp = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))
    out = np.tile(np.eye(4), (len(tq), 1, 1))
    out[:, :3, :3] = slerp(tc).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(tc, t, T[:, k, 3])
    return out, valid
