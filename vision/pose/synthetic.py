"""Random exact views of gates and cylinders, for tests and benchmarks of the pose solvers.

Convention: camera frame C is OpenCV's; ``R_W_C`` is the camera attitude (world z up) of a
forward-looking drone camera (:data:`agilesight.geometry.R_B_C_FORWARD`) with random yaw and
roll/pitch; the gate is upright in the world (yaw only) with its +x facing the camera side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.geometry import R_B_C_FORWARD, make_T, rot_z
from agilesight.objects import cylinder_keypoints, gate_corners

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera

__all__ = [
    "CylinderView",
    "GateView",
    "gate_yaw_error",
    "pose_error",
    "random_attitude",
    "random_cylinder_view",
    "random_gate_view",
    "rotation_angle",
]


@dataclass(frozen=True, eq=False)
class GateView:
    """A gate seen by a camera: attitude ``R_W_C``, true ``T_C_G`` and exact corner pixels (4×2)."""

    R_W_C: np.ndarray
    T_C_G: np.ndarray
    keypoints_px: np.ndarray


@dataclass(frozen=True, eq=False)
class CylinderView:
    """A vertical pole seen by a camera: ``R_W_C``, base centre ``p_C_base`` and top/mid/bottom pixels."""

    R_W_C: np.ndarray
    p_C_base: np.ndarray
    keypoints_px: np.ndarray


def random_attitude(rng: np.random.Generator, tilt: float = 0.3) -> np.ndarray:
    """``R_W_C`` of a forward camera with uniform yaw and roll/pitch/… each uniform in ±``tilt`` rad."""
    R_W_B = (
        Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
        @ Rotation.from_euler("xyz", rng.uniform(-tilt, tilt, 3)).as_matrix()
    )
    return R_W_B @ R_B_C_FORWARD


def _ray(rng: np.random.Generator, max_off_axis: float) -> np.ndarray:
    ang = rng.uniform(0.0, max_off_axis)
    phi = rng.uniform(0.0, 2 * np.pi)
    return np.array([np.sin(ang) * np.cos(phi), np.sin(ang) * np.sin(phi), np.cos(ang)])


def random_gate_view(
    rng: np.random.Generator,
    camera: Camera,
    distance: tuple[float, float] = (1.0, 8.0),
    max_facing: float = math.radians(60.0),
    max_off_axis: float = math.radians(60.0),
    size: float = 1.5,
    margin_px: float = 2.0,
) -> GateView:
    """An upright gate at a distance in ``distance`` (centre, metres) whose normal is within
    ``max_facing`` of the direction to the camera, centred within ``max_off_axis`` of the optical
    axis, all 4 corners at least ``margin_px`` inside the image."""
    for _ in range(10000):
        t = _ray(rng, max_off_axis) * rng.uniform(*distance)
        R_W_C = random_attitude(rng)
        p_W = R_W_C @ t
        yaw = math.atan2(-p_W[1], -p_W[0]) + rng.uniform(-max_facing, max_facing)
        R_C_G = R_W_C.T @ rot_z(yaw)
        P = gate_corners(size) @ R_C_G.T + t
        # The angle between the gate normal and the line of sight, measured in 3-D.
        if float(R_C_G[:, 0] @ (-t)) / np.linalg.norm(t) < math.cos(max_facing):
            continue
        if camera.visible(P, margin=margin_px).all():
            return GateView(R_W_C, make_T(R_C_G, t), camera.project(P))
    raise RuntimeError("no visible gate pose found")  # pragma: no cover


def random_cylinder_view(
    rng: np.random.Generator,
    camera: Camera,
    distance: tuple[float, float] = (1.0, 8.0),
    max_off_axis: float = math.radians(60.0),
    length: float = 1.0,
    margin_px: float = 2.0,
) -> CylinderView:
    """A vertical pole whose middle is at a distance in ``distance``, all 3 keypoints in the image."""
    for _ in range(10000):
        mid = _ray(rng, max_off_axis) * rng.uniform(*distance)
        R_W_C = random_attitude(rng)
        up = R_W_C[2]  # world up in the camera frame
        base = mid - 0.5 * length * up
        P = base + cylinder_keypoints(length)[:, 2:3] * up
        if camera.visible(P, margin=margin_px).all():
            return CylinderView(R_W_C, base, camera.project(P))
    raise RuntimeError("no visible cylinder pose found")  # pragma: no cover


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) of the rotation ``Ra·Rbᵀ`` between two 3×3 rotations."""
    return float(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1.0) / 2.0, -1.0, 1.0)))


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """(6,) error ``[t_est − t_true, log(R_est·R_trueᵀ)]`` in the order and convention of the
    :func:`agilesight.vision.pose.solve_gate` covariance (left rotation perturbation)."""
    return np.concatenate(
        [
            T_est[:3, 3] - T_true[:3, 3],
            Rotation.from_matrix(T_est[:3, :3] @ T_true[:3, :3].T).as_rotvec(),
        ]
    )


def gate_yaw_error(R_W_C: np.ndarray, R_C_est: np.ndarray, R_C_true: np.ndarray) -> float:
    """Absolute world-yaw difference (rad) of two gate orientations, modulo π."""
    a = (R_W_C @ R_C_est)[:, 0]
    b = (R_W_C @ R_C_true)[:, 0]
    d = math.atan2(a[1], a[0]) - math.atan2(b[1], b[0])
    return abs((d + math.pi / 2) % math.pi - math.pi / 2)
