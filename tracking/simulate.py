"""Synthetic world-frame scenes for testing and benchmarking the tracker (no camera involved).

Objects move on straight lines at constant velocity (optionally a constant yaw rate); each frame
yields noisy world measurements in the tracker's layout (gates ``[x, y, z, yaw]`` with yaw modulo
pi, cylinders ``[x, y, z_base]``). Randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.calib.camera import FisheyeCamera
from agilesight.detection import KeypointObject, box_from_keypoints
from agilesight.flightlog import FlightLogWriter, ObjectInfo
from agilesight.geometry import R_B_C_FORWARD, invert_T, make_T, rot_z, transform_points, wrap_angle_pi
from agilesight.objects import CLASS_IDS, cylinder_keypoints, gate_keypoints_seen_from
from agilesight.tracking.types import Measurement

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera

__all__ = [
    "LinearObject",
    "crossing_scene",
    "drone_pose",
    "measure",
    "simulate",
    "truth_keypoints",
    "write_flight_log",
]


@dataclass(frozen=True)
class LinearObject:
    """An object moving at constant velocity.

    Attributes:
        name: truth name; class_name: ``"gate"`` or ``"cylinder"``.
        p0: (3,) position at t = 0 (gate centre / cylinder base); v: (3,) velocity (m/s).
        yaw0: yaw at t = 0 (rad); yaw_rate: rad/s.
    """

    name: str
    class_name: str
    p0: tuple[float, float, float]
    v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw0: float = 0.0
    yaw_rate: float = 0.0

    def position(self, t: float) -> np.ndarray:
        return np.asarray(self.p0, dtype=float) + t * np.asarray(self.v, dtype=float)

    def yaw(self, t: float) -> float:
        return float(wrap_angle_pi(self.yaw0 + self.yaw_rate * t))


def crossing_scene(speed: float = 0.5) -> list[LinearObject]:
    """Two gates passing each other 0.6 m apart and two cylinders whose paths cross, at ``speed``.

    Gates: one moving +x at y = 0, the other −x at y = 0.6 (closest approach at t = 4 s, centres
    0.6 m apart); cylinders: one moving +y, the other −x, both through (0, 3) at t = 4 s with
    0.3 m between them in time-shifted passes.
    """
    s = speed
    return [
        LinearObject("gate_a", "gate", (-2.0 * s * 4 / 2, 0.0, 1.5), (s, 0.0, 0.0), yaw0=0.1),
        LinearObject("gate_b", "gate", (2.0 * s * 4 / 2, 0.6, 1.5), (-s, 0.0, 0.0), yaw0=-0.2),
        LinearObject("pole_a", "cylinder", (0.0, 3.0 - s * 4, 0.0), (0.0, s, 0.0)),
        LinearObject("pole_b", "cylinder", (s * 4 + 0.3, 3.0, 0.0), (-s, 0.0, 0.0)),
    ]


def measure(
    obj: LinearObject,
    t: float,
    rng: np.random.Generator,
    pos_std: float = 0.05,
    yaw_std: float = 0.03,
    stamp_ns: int | None = None,
) -> Measurement:
    """One noisy measurement of ``obj`` at time ``t`` (s), with its true covariance."""
    stamp = int(round(t * 1e9)) if stamp_ns is None else stamp_ns
    p = obj.position(t) + rng.normal(0.0, pos_std, 3)
    if obj.class_name == "gate":
        z = np.array([*p, float(wrap_angle_pi(obj.yaw(t) + rng.normal(0.0, yaw_std)))])
        R = np.diag([pos_std**2] * 3 + [yaw_std**2])
    else:
        z, R = p, np.eye(3) * pos_std**2
    return Measurement(z, R, obj.class_name, stamp, source=obj.name)


def simulate(
    objects: Sequence[LinearObject],
    times: np.ndarray,
    rng: np.random.Generator,
    pos_std: float = 0.05,
    yaw_std: float = 0.03,
    p_detect: float = 1.0,
    shuffle: bool = True,
) -> list[tuple[float, list[Measurement]]]:
    """Frames ``(t, measurements)`` of the scene at ``times`` (s), each object detected with ``p_detect``.

    Measurement order within a frame is shuffled (association must not rely on it).
    """
    frames = []
    for t in np.asarray(times, dtype=float):
        ms = [measure(o, float(t), rng, pos_std, yaw_std) for o in objects if rng.random() < p_detect]
        if shuffle:
            ms = [ms[i] for i in rng.permutation(len(ms))]
        frames.append((float(t), ms))
    return frames


def drone_pose(t: float, start: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Drone body pose: straight line with a small yaw wobble and the pitch of a forward-flying quadrotor."""
    yaw = float(np.arctan2(velocity[1], velocity[0])) + 0.08 * np.sin(1.3 * t)
    R = Rotation.from_euler("ZYX", [yaw, 0.06 + 0.03 * np.sin(2.1 * t), 0.04 * np.sin(1.7 * t)]).as_matrix()
    return make_T(R, start + t * velocity)


def truth_keypoints(
    objects: Sequence[LinearObject],
    t: float,
    T_W_C: np.ndarray,
    camera: Camera,
    gate_size: float = 1.5,
    cylinder_length: float = 1.0,
) -> list:
    """True keypoint objects of the scene seen by ``camera`` at pose ``T_W_C`` (4×4) and time ``t``.

    Convention: keypoints follow :mod:`agilesight.objects` (gate corners as seen from the camera,
    cylinder top / middle / bottom), ``v = 2`` when the point projects inside the image, else the
    point is written ``0 0 0``; objects with no visible keypoint are left out.
    """
    T_C_W = invert_T(T_W_C)
    out = []
    for o in objects:
        T_W_O = make_T(rot_z(o.yaw(t)), o.position(t))
        if o.class_name == "gate":
            p_O_cam = transform_points(invert_T(T_W_O), T_W_C[:3, 3][None])[0]
            P_O = gate_keypoints_seen_from(p_O_cam, gate_size)
        else:
            P_O = cylinder_keypoints(cylinder_length)
        P_C = transform_points(T_C_W @ T_W_O, P_O)
        vis = camera.visible(P_C)
        if not vis.any():
            continue
        uv = camera.project(P_C)
        kp = np.zeros((len(P_O), 3))
        kp[vis, :2] = uv[vis]
        kp[vis, 2] = 2.0
        out.append(KeypointObject(CLASS_IDS[o.class_name], box_from_keypoints(kp), kp, 1.0, o.name))
    return out


def write_flight_log(
    path: str,
    objects: Sequence[LinearObject],
    seconds: float = 3.0,
    fps: float = 30.0,
    mocap_hz: float = 100.0,
    drone_start: tuple[float, float, float] = (-4.0, 0.0, 1.5),
    drone_velocity: tuple[float, float, float] = (0.5, 0.0, 0.0),
    image_size: tuple[int, int] = (8, 8),
    t0: float = 1.0,
    truth_keypoints_topic: bool = True,
) -> None:
    """A small synthetic flight log (for tests): drone and object mocap poses, T265 half-resolution
    camera info, extrinsics (forward camera 10 cm ahead of the body), blank images and (unless
    ``truth_keypoints_topic`` is False) the true keypoints of every image, written with
    :class:`agilesight.flightlog.FlightLogWriter`.

    Convention: scene time ``t`` (objects' ``position(t)``) is log time minus ``t0`` seconds.
    """
    camera = FisheyeCamera.t265()
    T_B_C = make_T(R_B_C_FORWARD, [0.1, 0.0, 0.0])
    start, vel = np.asarray(drone_start, float), np.asarray(drone_velocity, float)
    blank = np.zeros(image_size[::-1], dtype=np.uint8)
    with FlightLogWriter(path) as w:
        w.set_metadata(
            scenario="synthetic",
            seed=0,
            drone="drone",
            objects=[ObjectInfo(o.name, o.class_name) for o in objects],
        )
        base = int(round(t0 * 1e9))
        w.camera_info(base, camera)
        w.tf_static(base, "body", "camera", T_B_C)
        for k in range(int(seconds * mocap_hz) + 1):
            t = k / mocap_hz
            s = base + int(round(t * 1e9))
            w.pose(s, drone_pose(t, start, vel), "drone")
            for o in objects:
                w.pose(s, make_T(rot_z(o.yaw(t)), o.position(t)), o.name)
        for k in range(int(seconds * fps)):
            t = 0.005 + k / fps  # exposures between mocap samples
            s = base + int(round(t * 1e9))
            T_W_C = drone_pose(t, start, vel) @ T_B_C
            w.image(s, blank, fmt="png")
            if truth_keypoints_topic:
                w.keypoints(s, truth_keypoints(objects, t, T_W_C, camera))
