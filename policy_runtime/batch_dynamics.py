"""The drone model of ``datasets.synth.dynamics.DroneModel``, vectorised over many drones.

One :meth:`BatchDrone.step` advances N drones by ``dt`` exactly as ``DroneModel.step(state, cmd,
dt=dt, yaw=yaw)`` advances one (first-order velocity response, tilt-limited horizontal
acceleration, clipped vertical acceleration, rate-limited proportional heading), so a trainer can
fly thousands of drones per second with the dynamics ``agilesight fly`` and the renderer's
flights use. ``tests/policy_runtime/test_batch_dynamics.py`` checks it against ``DroneModel``.

Convention: world W z up; arrays (N, 3) in metres, m/s, m/s²; yaw (N,) in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BatchDrone", "attitude_rpy"]

_G = 9.81


@dataclass
class BatchDrone:
    """N drones: position ``p``, velocity ``v``, acceleration of the last step ``a``, ``yaw``,
    ``yaw_rate`` (all float64 arrays, first axis N). ``params`` is a ``DroneParams``."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    params: object

    @classmethod
    def hovering(cls, p: np.ndarray, yaw: np.ndarray, params: object | None = None) -> BatchDrone:
        """N drones hovering at ``p`` (N, 3) with heading ``yaw`` (N,)."""
        if params is None:
            from agilesight.datasets.synth.dynamics import DroneParams

            params = DroneParams()
        p = np.array(p, dtype=float).reshape(-1, 3)
        n = len(p)
        z = np.zeros((n, 3))
        return cls(p, z.copy(), z.copy(), np.array(yaw, float).reshape(n), np.zeros(n), params)

    def set(self, i: np.ndarray, p: np.ndarray, yaw: np.ndarray) -> None:
        """Put drones ``i`` (indices) hovering at ``p`` with heading ``yaw``."""
        self.p[i] = p
        self.v[i] = 0.0
        self.a[i] = 0.0
        self.yaw[i] = yaw
        self.yaw_rate[i] = 0.0

    def step(self, cmd_v: np.ndarray, cmd_yaw: np.ndarray, dt: float, mask: np.ndarray | None = None) -> None:
        """Advance every drone (or those where ``mask`` is True) by ``dt`` under world-frame velocity
        commands ``cmd_v`` (N, 3) and heading targets ``cmd_yaw`` (N,)."""
        P = self.params
        lim = np.array([P.v_max_xy, P.v_max_xy, P.v_max_z])  # type: ignore[attr-defined]
        c = np.clip(cmd_v, -lim, lim)
        tau = np.array([P.tau_xy, P.tau_xy, P.tau_z])  # type: ignore[attr-defined]
        v0 = self.v
        v_target = c + (v0 - c) * np.exp(-dt / tau)
        a = (v_target - v0) / dt
        a_xy_max = _G * np.tan(P.tilt_max)  # type: ignore[attr-defined]
        n = np.hypot(a[:, 0], a[:, 1])
        k = np.where(n > a_xy_max, a_xy_max / np.maximum(n, 1e-300), 1.0)
        a[:, 0] *= k
        a[:, 1] *= k
        a[:, 2] = np.clip(a[:, 2], -P.a_max_z, P.a_max_z)  # type: ignore[attr-defined]
        v = v0 + a * dt
        p = self.p + 0.5 * (v0 + v) * dt
        err = (cmd_yaw - self.yaw + np.pi) % (2 * np.pi) - np.pi
        rate = np.clip(P.yaw_gain * err, -P.yaw_rate_max, P.yaw_rate_max)  # type: ignore[attr-defined]
        yaw = (self.yaw + rate * dt + np.pi) % (2 * np.pi) - np.pi
        if mask is None:
            self.p, self.v, self.a, self.yaw, self.yaw_rate = p, v, a, yaw, rate
        else:
            m = np.asarray(mask, bool)
            self.p[m], self.v[m], self.a[m], self.yaw[m], self.yaw_rate[m] = p[m], v[m], a[m], yaw[m], rate[m]

    def rpy(self) -> np.ndarray:
        """(N, 3) roll, pitch, yaw of the attitude a quadrotor needs for the last acceleration."""
        return attitude_rpy(self.a, self.yaw)


def attitude_rpy(a: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (N, 3) of ``attitude_from_acceleration(a, yaw)`` (thrust along ``a + g·ẑ``,
    heading ``yaw``), as ``DroneKinematics.rpy`` reads them (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    z = np.asarray(a, float) + np.array([0.0, 0.0, _G])
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], 1)
    y = np.cross(z, xc)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    roll = np.arctan2(y[:, 2], z[:, 2])
    pitch = np.arcsin(np.clip(-x[:, 2], -1.0, 1.0))
    yaw_r = np.arctan2(x[:, 1], x[:, 0])
    return np.stack([roll, pitch, yaw_r], 1)
