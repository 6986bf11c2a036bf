"""A simple quadrotor fed velocity commands (pure numpy), and the camera mount.

One model, :func:`step_arrays`, over N drones at once: :class:`BatchDrone` flies many (the policy
trainer), :class:`DroneModel` one, on :class:`DroneState` values (``data flight``, ``agilesight
fly``, the demo).

First-order velocity response (time constants ``tau_xy``, ``tau_z``) to commands limited to
±3 m/s in x and y and ±2 m/s in z; horizontal acceleration limited so the tilt stays below
``tilt_max``; the attitude is the one a quadrotor needs for that acceleration (thrust along
body z = a + g·ẑ) with the commanded heading, so the camera tilts as a real one's.

Convention: world W z up; body B x forward, y left, z up; ``R_W_B`` maps body vectors into the
world; camera C OpenCV; ``T_B_C`` maps camera points into the body frame. Yaw in radians about
world z; rates in rad/s; times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agilesight.geometry import R_B_C_FORWARD, make_T, wrap_angle

__all__ = [
    "BatchDrone",
    "DroneModel",
    "DroneParams",
    "DroneState",
    "attitude_from_acceleration",
    "attitude_rpy",
    "default_T_B_C",
    "step_arrays",
]

_G = 9.81


def default_T_B_C(
    pitch_up_deg: float = 10.0, offset_m: tuple[float, float, float] = (0.08, 0.0, 0.02)
) -> np.ndarray:
    """Forward-looking camera mount (``R_B_C_FORWARD``) pitched up by ``pitch_up_deg``, ``offset_m``
    ahead of the body centre."""
    a = np.deg2rad(-pitch_up_deg)  # a rotation about body y by −θ raises the optical axis
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return make_T(Ry @ R_B_C_FORWARD, offset_m)


@dataclass(frozen=True)
class DroneParams:
    """Limits and time constants of the velocity-controlled quadrotor."""

    tau_xy: float = 0.35
    tau_z: float = 0.3
    v_max_xy: float = 3.0
    v_max_z: float = 2.0
    tilt_max: float = np.deg2rad(35.0)
    a_max_z: float = 6.0
    yaw_rate_max: float = 2.5
    yaw_gain: float = 3.0


@dataclass(frozen=True, eq=False)
class DroneState:
    """State of the drone.

    Attributes:
        t: time (s).
        p: (3,) position in the world (m).
        v: (3,) velocity in the world (m/s).
        a: (3,) acceleration of the last step (m/s²).
        yaw: heading (rad).
        yaw_rate: last yaw rate (rad/s).
        R_W_B: (3, 3) attitude.
    """

    t: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: float
    yaw_rate: float
    R_W_B: np.ndarray

    @property
    def T_W_B(self) -> np.ndarray:
        """Body pose (4×4)."""
        return make_T(self.R_W_B, self.p)


def attitude_from_acceleration(a: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """R_W_B whose z axis is along ``a + g·ẑ`` and whose heading is ``yaw``.

    Shapes: ``a`` (3,) and a float ``yaw`` give (3, 3); ``a`` (N, 3) and ``yaw`` (N,) give (N, 3, 3).
    """
    a = np.asarray(a, dtype=float)
    one = a.ndim == 1
    a2 = a.reshape(-1, 3)
    yaw2 = np.asarray(yaw, dtype=float).reshape(len(a2))
    z = a2 + np.array([0.0, 0.0, _G])
    z /= np.sqrt((z * z).sum(axis=1, keepdims=True))
    xc = np.zeros_like(z)  # the heading direction, horizontal
    xc[:, 0], xc[:, 1] = np.cos(yaw2), np.sin(yaw2)
    R = np.empty((len(z), 3, 3))  # columns x, y, z
    y = _cross(z, xc)
    y /= np.sqrt((y * y).sum(axis=1, keepdims=True))
    R[:, :, 0], R[:, :, 1], R[:, :, 2] = _cross(y, z), y, z
    return R[0] if one else R


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (N, 3) arrays (``np.cross``'s arithmetic, without its overhead)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty_like(a)
    out[:, 0], out[:, 1], out[:, 2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def attitude_rpy(a: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (N, 3) of ``attitude_from_acceleration(a, yaw)`` (``a`` (N, 3), ``yaw``
    (N,)), as ``DroneKinematics.rpy`` reads them (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    R = attitude_from_acceleration(np.asarray(a, float).reshape(-1, 3), yaw)
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    roll = np.arctan2(y[:, 2], z[:, 2])
    pitch = np.arcsin(np.clip(-x[:, 2], -1.0, 1.0))
    yaw_r = np.arctan2(x[:, 1], x[:, 0])
    return np.stack([roll, pitch, yaw_r], 1)


def step_arrays(
    P: DroneParams,
    p: np.ndarray,
    v: np.ndarray,
    yaw: np.ndarray,
    cmd_v: np.ndarray,
    dt: float,
    cmd_yaw: np.ndarray | None = None,
    cmd_yaw_rate: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The model's one step for N drones: (p, v, a, yaw, yaw_rate) after ``dt`` (s).

    ``p``, ``v``, ``cmd_v`` (N, 3) world frame; ``yaw`` (N,). The heading turns towards ``cmd_yaw``
    (N,) (proportional, rate-limited) when it is given, else at ``cmd_yaw_rate`` (N,) (rate-limited).
    """
    lim = np.array([P.v_max_xy, P.v_max_xy, P.v_max_z])
    c = np.minimum(np.maximum(cmd_v, -lim), lim)
    tau = np.array([P.tau_xy, P.tau_xy, P.tau_z])
    v_target = c + (v - c) * np.exp(-dt / tau)
    a = (v_target - v) / dt
    a_xy_max = _G * np.tan(P.tilt_max)
    n = np.hypot(a[:, 0], a[:, 1])
    k = np.where(n > a_xy_max, a_xy_max / np.maximum(n, 1e-300), 1.0)
    a[:, 0] *= k
    a[:, 1] *= k
    a[:, 2] = np.minimum(np.maximum(a[:, 2], -P.a_max_z), P.a_max_z)
    v_new = v + a * dt
    p_new = p + 0.5 * (v + v_new) * dt
    if cmd_yaw is not None:
        rate = P.yaw_gain * wrap_angle(cmd_yaw - yaw)
    else:
        rate = np.asarray(cmd_yaw_rate, dtype=float)
    rate = np.minimum(np.maximum(rate, -P.yaw_rate_max), P.yaw_rate_max)
    yaw_new = wrap_angle(yaw + rate * dt)
    return p_new, v_new, a, yaw_new, rate


@dataclass
class BatchDrone:
    """N drones: position ``p``, velocity ``v``, acceleration of the last step ``a``, ``yaw``,
    ``yaw_rate`` (float64 arrays, first axis N), flown by :func:`step_arrays` (what the policy
    trainer steps; :class:`DroneModel` is the same model for one drone)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    params: DroneParams

    @classmethod
    def hovering(cls, p: np.ndarray, yaw: np.ndarray, params: DroneParams | None = None) -> BatchDrone:
        """N drones hovering at ``p`` (N, 3) with heading ``yaw`` (N,)."""
        p = np.array(p, dtype=float).reshape(-1, 3)
        n = len(p)
        z = np.zeros((n, 3))
        yaw = np.array(yaw, float).reshape(n)
        return cls(p, z.copy(), z.copy(), yaw, np.zeros(n), params or DroneParams())

    def set(self, i: np.ndarray | int, p: np.ndarray, yaw: np.ndarray | float) -> None:
        """Put drones ``i`` (indices) hovering at ``p`` with heading ``yaw``."""
        self.p[i] = p
        self.v[i] = 0.0
        self.a[i] = 0.0
        self.yaw[i] = yaw
        self.yaw_rate[i] = 0.0

    def step(self, cmd_v: np.ndarray, cmd_yaw: np.ndarray, dt: float, mask: np.ndarray | None = None) -> None:
        """Advance every drone (or those where ``mask`` is True) by ``dt`` under world-frame velocity
        commands ``cmd_v`` (N, 3) and heading targets ``cmd_yaw`` (N,)."""
        p, v, a, yaw, rate = step_arrays(self.params, self.p, self.v, self.yaw, cmd_v, dt, cmd_yaw=cmd_yaw)
        if mask is None:
            self.p, self.v, self.a, self.yaw, self.yaw_rate = p, v, a, yaw, rate
        else:
            m = np.asarray(mask, bool)
            self.p[m], self.v[m], self.a[m], self.yaw[m], self.yaw_rate[m] = p[m], v[m], a[m], yaw[m], rate[m]

    def rpy(self) -> np.ndarray:
        """(N, 3) roll, pitch, yaw of the attitude a quadrotor needs for the last acceleration."""
        return attitude_rpy(self.a, self.yaw)


class DroneModel:
    """Velocity-commanded quadrotor with a camera mount ``T_B_C``: :func:`step_arrays` for one
    drone, on :class:`DroneState` values (what ``data flight``, ``fly`` and the demo fly)."""

    def __init__(self, params: DroneParams | None = None, T_B_C: np.ndarray | None = None) -> None:
        self.params = params or DroneParams()
        self.T_B_C = default_T_B_C() if T_B_C is None else np.asarray(T_B_C, dtype=float)

    def initial_state(self, p: np.ndarray, yaw: float = 0.0, t: float = 0.0) -> DroneState:
        """Hovering at ``p`` with heading ``yaw``."""
        z3 = np.zeros(3)
        return DroneState(
            float(t),
            np.asarray(p, float).copy(),
            z3,
            z3,
            float(yaw),
            0.0,
            attitude_from_acceleration(z3, yaw),
        )

    def clip_command(self, cmd_v_xyz: np.ndarray) -> np.ndarray:
        """The command limited to ±v_max_xy (x, y) and ±v_max_z (z)."""
        c = np.asarray(cmd_v_xyz, dtype=float).reshape(3)
        P = self.params
        return np.clip(c, [-P.v_max_xy, -P.v_max_xy, -P.v_max_z], [P.v_max_xy, P.v_max_xy, P.v_max_z])

    def step(
        self,
        state: DroneState,
        cmd_v_xyz: np.ndarray,
        cmd_yaw_rate: float = 0.0,
        dt: float = 0.01,
        yaw: float | None = None,
    ) -> DroneState:
        """Advance by ``dt`` under a world-frame velocity command.

        The heading follows ``cmd_yaw_rate``, or, when ``yaw`` is given, turns towards that heading
        (proportional, rate-limited).
        """
        if dt <= 0:
            return state
        p, v, a, new_yaw, rate = step_arrays(
            self.params,
            state.p.reshape(1, 3),
            state.v.reshape(1, 3),
            np.array([state.yaw]),
            np.asarray(cmd_v_xyz, dtype=float).reshape(1, 3),
            dt,
            cmd_yaw=None if yaw is None else np.array([float(yaw)]),
            cmd_yaw_rate=None if yaw is not None else np.array([float(cmd_yaw_rate)]),
        )
        return replace(
            state,
            t=state.t + dt,
            p=p[0],
            v=v[0],
            a=a[0],
            yaw=float(new_yaw[0]),
            yaw_rate=float(rate[0]),
            R_W_B=attitude_from_acceleration(a, new_yaw)[0],
        )

    def T_W_C(self, state: DroneState) -> np.ndarray:
        """Camera pose (4×4) of a state."""
        return state.T_W_B @ self.T_B_C
