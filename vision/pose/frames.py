"""The frame chain camera → body → world, with uncertainty, shared by the tracker and the evaluation.

``T_W_C = T_W_B(t) · T_B_C``: the drone's mocap pose interpolated to the image exposure time,
times the camera extrinsics. :func:`to_world` turns a camera-frame pose result into a
:class:`WorldMeasurement` in the tracker's state space, carrying the covariance through the
Jacobians of the composition (and the camera-pose uncertainty when given).

Convention: a pose covariance here is 6×6 over ``[δp (3, metres, in the pose's parent frame),
δφ (3, radians, rotation vector in the parent frame)]`` with the perturbation
``p ← p + δp``, ``R ← exp([δφ]×)·R`` — the left perturbation that
:func:`agilesight.vision.pose.solve_gate` uses in the camera frame. (ROS's
``PoseWithCovariance`` orders x, y, z, then rotation about X, Y, Z as well; for small angles the
two agree when the rotation is expressed in the parent frame.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.errors import PoseError
from agilesight.geometry import invert_T, wrap_angle_pi
from agilesight.trajectory import PoseSeries
from agilesight.vision.pose.cylinder import CylinderResult, solve_cylinder
from agilesight.vision.pose.gate import GateResult, solve_gate

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera

__all__ = [
    "WorldMeasurement",
    "camera_covariance",
    "camera_pose_at",
    "camera_poses_at",
    "measure_object",
    "to_world",
]


@dataclass(frozen=True, eq=False)
class WorldMeasurement:
    """One object measurement in the world frame, in the tracker's state space.

    Attributes:
        stamp_ns: exposure time of the image (int64 nanoseconds, log time base).
        class_name: 'gate' or 'cylinder' (:data:`agilesight.objects.CLASS_NAMES`).
        z: the measurement vector. Gate: ``[x, y, z, yaw]`` (4,) — the gate centre in the world
            (metres) and the yaw of its x axis (``atan2(R_W_G[1,0], R_W_G[0,0])``) wrapped to
            ``[-π/2, π/2)``, since gate yaw is only observable modulo π. Cylinder: ``[x, y, z]`` (3,)
            — the base centre in the world (metres).
        R: covariance of ``z`` (4×4 or 3×3, SI units², radians for yaw), including the keypoint
            noise and, when given to :func:`to_world`, the camera-pose uncertainty.
        T_W_O: 4×4 object pose in the world consistent with ``z`` (gate: ``T_W_G`` with its x axis
            at the wrapped yaw; cylinder: base centre, z along the estimated axis), or None.
        source: how it was measured, e.g. ``'gate/upright'`` (solver/criterion) or
            ``'cylinder/vertical'``.
        reprojection_error: RMS pixel error of the pose fit (px).
        meta: free-form extras (detection score, track hints, the camera-frame result …).
    """

    stamp_ns: int
    class_name: str
    z: np.ndarray
    R: np.ndarray
    T_W_O: np.ndarray | None = None
    source: str = ""
    reprojection_error: float = math.nan
    meta: dict = field(default_factory=dict)


def camera_poses_at(
    drone: PoseSeries, T_B_C: np.ndarray, stamps_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera poses ``T_W_C`` (M, 4, 4) at ``stamps_ns`` (M,) and a validity mask (M,).

    The drone pose is interpolated (linear position, slerp rotation) in ``drone``; stamps outside
    its span are clamped and flagged invalid.
    """
    if len(drone) < 2:
        raise PoseError(f"drone pose series {drone.name!r} has {len(drone)} samples (need >= 2)")
    T_B_C = np.asarray(T_B_C, dtype=float)
    if T_B_C.shape != (4, 4) or not np.isfinite(T_B_C).all():
        raise PoseError(f"T_B_C must be a finite 4×4 pose, got shape {T_B_C.shape}")
    T_W_B, valid = drone.interpolate(np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64)))
    return T_W_B @ T_B_C, valid


def camera_pose_at(drone: PoseSeries, T_B_C: np.ndarray, stamp_ns: int) -> np.ndarray:
    """Camera pose ``T_W_C`` (4×4) at one exposure time; :class:`PoseError` outside the drone's log.

    Convention: ``T_W_C = T_W_B(stamp_ns) · T_B_C``; ``T_B_C`` maps camera points into the body.
    """
    T, valid = camera_poses_at(drone, T_B_C, np.array([stamp_ns]))
    if not valid[0]:
        t0, t1 = int(drone.stamps_ns[0]), int(drone.stamps_ns[-1])
        raise PoseError(
            f"stamp {int(stamp_ns)} ns is outside the drone pose series {drone.name!r} [{t0}, {t1}] ns"
        )
    return T[0]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def camera_covariance(T_W_B: np.ndarray, T_B_C: np.ndarray, cov_T_W_B: np.ndarray) -> np.ndarray:
    """Covariance (6×6) of ``T_W_C = T_W_B·T_B_C`` from that of the body pose (extrinsics exact).

    ``δp_C = δp_B − [R_W_B p_B_C]× δφ``, ``δφ_C = δφ_B`` (module convention).
    """
    J = np.eye(6)
    J[:3, 3:] = -_skew(np.asarray(T_W_B, dtype=float)[:3, :3] @ np.asarray(T_B_C, dtype=float)[:3, 3])
    return J @ np.asarray(cov_T_W_B, dtype=float) @ J.T


def _yaw_jacobian(R_W_G: np.ndarray) -> np.ndarray:
    """d yaw / d φ (3,) for the left perturbation ``R ← exp([φ]×) R`` (φ in the world frame)."""
    a, b, c = R_W_G[:, 0]
    h = a * a + b * b
    if h < 1e-12:
        raise PoseError("gate x axis is vertical: yaw undefined")
    return np.array([-a * c / h, -b * c / h, 1.0])


def to_world(
    result: GateResult | CylinderResult,
    T_W_C: np.ndarray,
    cov_T_W_C: np.ndarray | None = None,
    *,
    stamp_ns: int = 0,
    source: str = "",
    meta: dict | None = None,
) -> WorldMeasurement:
    """World-frame measurement from a camera-frame gate or cylinder result.

    Args:
        result: an ``ok`` :class:`GateResult` or :class:`CylinderResult`.
        T_W_C: camera pose at the exposure time (4×4), e.g. from :func:`camera_pose_at`.
        cov_T_W_C: optional 6×6 covariance of ``T_W_C`` (module convention); added through the
            Jacobian of the composition w.r.t. the camera pose.
        stamp_ns: exposure time to stamp the measurement with.
        source: overrides the default ``'gate/<criterion>'`` / ``'cylinder/<method>'``.
        meta: extras to carry.

    Returns:
        :class:`WorldMeasurement` (gate: ``z = [x, y, z, yaw]``, 4×4 ``R``; cylinder: base
        ``[x, y, z]``, 3×3 ``R``).

    Raises:
        PoseError: the result is not ok, or a pose / covariance has the wrong shape.
    """
    if not result.ok:
        raise PoseError(f"to_world: the pose result is not ok ({result.reason})")
    T_W_C, cov_T_W_C = _checked_camera_pose(T_W_C, cov_T_W_C)
    meta = dict(meta or {})
    if isinstance(result, GateResult):
        return _gate_to_world(result, T_W_C, cov_T_W_C, int(stamp_ns), source, meta)
    if isinstance(result, CylinderResult):
        return _cylinder_to_world(result, T_W_C, cov_T_W_C, int(stamp_ns), source, meta)
    raise PoseError(f"to_world: unsupported result type {type(result).__name__}")


def _checked_camera_pose(T_W_C: object, cov_T_W_C: object) -> tuple[np.ndarray, np.ndarray | None]:
    """``T_W_C`` (finite 4×4) and ``cov_T_W_C`` (finite 6×6, or None) as float arrays; raises
    :class:`PoseError` otherwise."""
    T = np.asarray(T_W_C, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise PoseError(f"T_W_C must be a finite 4×4 pose, got shape {T.shape}")
    if cov_T_W_C is None:
        return T, None
    cov = np.asarray(cov_T_W_C, dtype=float)
    if cov.shape != (6, 6) or not np.isfinite(cov).all():
        raise PoseError(f"cov_T_W_C must be a finite 6×6 covariance, got shape {cov.shape}")
    return T, cov


def _gate_to_world(
    result: GateResult,
    T_W_C: np.ndarray,
    cov_T_W_C: np.ndarray | None,
    stamp_ns: int,
    source: str,
    meta: dict,
) -> WorldMeasurement:
    """The gate's ``[x, y, z, yaw]`` in the world with its 4×4 covariance (see :func:`to_world`)."""
    R_W_C = T_W_C[:3, :3]
    T_W_G = T_W_C @ result.T_C_G
    R_W_G = T_W_G[:3, :3]
    # Observation part: δp_W = R_W_C δt_C, δφ_W = R_W_C δθ_C.
    J = np.zeros((6, 6))
    J[:3, :3] = R_W_C
    J[3:, 3:] = R_W_C
    C6 = J @ result.covariance @ J.T  # type: ignore[operator]
    if cov_T_W_C is not None:
        # Camera pose part: δp_W = δp − [R_W_C t_C]× δφ, δφ_W = δφ.
        Jc = np.eye(6)
        Jc[:3, 3:] = -_skew(R_W_C @ result.T_C_G[:3, 3])  # type: ignore[index]
        C6 = C6 + Jc @ cov_T_W_C @ Jc.T
    H = np.zeros((4, 6))
    H[:3, :3] = np.eye(3)
    H[3, 3:] = _yaw_jacobian(R_W_G)
    R4 = H @ C6 @ H.T
    yaw = math.atan2(R_W_G[1, 0], R_W_G[0, 0])
    yaw_w = float(wrap_angle_pi(yaw))
    if abs(math.remainder(yaw_w - yaw, 2 * math.pi)) > 1.0:  # flipped by π: turn the frame too
        T_W_G = T_W_G.copy()
        T_W_G[:3, :2] *= -1.0
    z = np.array([T_W_G[0, 3], T_W_G[1, 3], T_W_G[2, 3], yaw_w])
    return WorldMeasurement(
        stamp_ns=stamp_ns,
        class_name="gate",
        z=z,
        R=0.5 * (R4 + R4.T),
        T_W_O=T_W_G,
        source=source or f"gate/{result.criterion}",
        reprojection_error=result.reprojection_error,
        meta=meta,
    )


def _cylinder_to_world(
    result: CylinderResult,
    T_W_C: np.ndarray,
    cov_T_W_C: np.ndarray | None,
    stamp_ns: int,
    source: str,
    meta: dict,
) -> WorldMeasurement:
    """The pole's base ``[x, y, z]`` in the world with its 3×3 covariance (see :func:`to_world`)."""
    R_W_C = T_W_C[:3, :3]
    p_C = result.p_C_base
    p_W = R_W_C @ p_C + T_W_C[:3, 3]
    C3 = R_W_C @ result.covariance @ R_W_C.T
    if cov_T_W_C is not None:
        Jc = np.hstack([np.eye(3), -_skew(R_W_C @ p_C)])
        C3 = C3 + Jc @ cov_T_W_C @ Jc.T
    axis_W = R_W_C @ result.axis_C
    T_W_O = np.eye(4)
    T_W_O[:3, :3] = _rotation_z_to(axis_W)
    T_W_O[:3, 3] = p_W
    return WorldMeasurement(
        stamp_ns=stamp_ns,
        class_name="cylinder",
        z=p_W,
        R=0.5 * (C3 + C3.T),
        T_W_O=T_W_O,
        source=source or f"cylinder/{result.method}",
        reprojection_error=result.reprojection_error,
        meta=meta,
    )


def _rotation_z_to(a: np.ndarray) -> np.ndarray:
    """Smallest rotation taking e_z to the unit vector ``a``."""
    a = a / np.linalg.norm(a)
    v = np.array([-a[1], a[0], 0.0])  # e_z × a
    c = float(a[2])
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    K = _skew(v)
    return np.eye(3) + K + K @ K / (1.0 + c)


def measure_object(
    obj: KeypointObject,
    camera: Camera,
    T_W_C: np.ndarray,
    *,
    stamp_ns: int,
    cov_T_W_C: np.ndarray | None = None,
    sigma_px: float = 1.0,
    gate_size: float = 1.5,
    cylinder_length: float = 1.0,
    prior_T_W_O: np.ndarray | None = None,
    upright: bool = False,
) -> tuple[WorldMeasurement | None, GateResult | CylinderResult]:
    """Detection → pose → world in one call: the glue the tracker and ``agilesight track`` share.

    Args:
        obj: a detected (or labelled) :class:`KeypointObject` (gate or cylinder).
        camera: the camera model.
        T_W_C: camera pose at the exposure time (its rotation is the attitude given to the solver).
        stamp_ns: exposure time.
        cov_T_W_C: optional 6×6 camera-pose covariance (module convention).
        sigma_px: keypoint noise (px).
        gate_size, cylinder_length: object dimensions (metres).
        prior_T_W_O: optional predicted gate pose in the world (e.g. from its track) to pick the
            IPPE solution; converted to the camera frame.
        upright: 4-DoF (x, y, z, yaw) gate refinement.

    Returns:
        ``(measurement or None when the solve failed, the camera-frame result)``. The
        measurement's ``meta`` holds ``score``, ``name`` and ``keypoints_px`` of the detection.
    """
    T_W_C = np.asarray(T_W_C, dtype=float)
    if obj.class_name == "gate":
        prior = None if prior_T_W_O is None else invert_T(T_W_C) @ np.asarray(prior_T_W_O, dtype=float)
        res: GateResult | CylinderResult = solve_gate(
            obj.keypoints,
            camera,
            gate_size,
            R_W_C=T_W_C[:3, :3],
            prior_T_C_G=prior,
            sigma_px=sigma_px,
            upright=upright,
        )
    else:
        res = solve_cylinder(obj.keypoints, camera, cylinder_length, R_W_C=T_W_C[:3, :3], sigma_px=sigma_px)
    if not res.ok:
        return None, res
    meta = {"score": obj.score, "name": obj.name, "keypoints_px": obj.keypoints[:, :2].copy()}
    return to_world(res, T_W_C, cov_T_W_C, stamp_ns=stamp_ns, meta=meta), res
