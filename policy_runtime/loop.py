"""The fixed-rate control loop with its safety watchdog.

Each step: the latest object estimates and drone state → :class:`ObservationBuilder` (target
sequencing, nearest obstacle, observation) → planner (policy or APF) → command → every sink.
The watchdog replaces the planner's command by a safe one (zero velocity: brake, then hover) when

- perception is stale: the newest estimate is older than ``stale_after`` (200 ms by default) or
  there has been none;
- the target is lost: the gate (or the final target) is not among the estimates;
- anything is NaN/inf: drone state, observation, action or command.

Every safe command is logged (``logging`` warning on each change of reason) and kept in
``ControlLoop.events``. The loop is driven either by the caller (``step(t, ...)`` at its own fixed
rate, as the simulator does) or in real time by :meth:`ControlLoop.run`.

Convention: times are float seconds on one clock (the perception stamps' clock).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from agilesight.errors import PolicyError
from agilesight.policy_runtime.action import VelocityCommand, action_to_command, hover_command
from agilesight.policy_runtime.observation import (
    DroneKinematics,
    ObjectEstimate,
    ObservationBuilder,
    Observed,
)

__all__ = ["ControlLoop", "Planner", "PolicyPlanner", "WatchdogEvent", "STALE_AFTER_S"]

LOG = logging.getLogger("agilesight.policy_runtime")
STALE_AFTER_S: float = 0.2


class Planner:
    """What the loop calls: ``command(observed, drone, estimates) -> VelocityCommand``."""

    name: str = "planner"

    def reset(self) -> None:  # pragma: no cover - interface
        pass

    def command(
        self, observed: Observed, drone: DroneKinematics, estimates: Sequence[ObjectEstimate]
    ) -> VelocityCommand:  # pragma: no cover - interface
        raise NotImplementedError


class Actor(Protocol):
    """A trained policy: an action (4,) in [-1, 1] for an observation (see :mod:`.env`)."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class PolicyPlanner(Planner):
    """The DRL actor: ``policy.act(obs)`` → :func:`action_to_command` (speed limit in m/s)."""

    name = "policy"

    def __init__(self, policy: Actor, speed_limit: float = 3.0) -> None:
        self.policy = policy
        self.speed_limit = speed_limit

    def command(
        self, observed: Observed, drone: DroneKinematics, estimates: Sequence[ObjectEstimate]
    ) -> VelocityCommand:
        a = np.asarray(self.policy.act(observed.obs), dtype=np.float64)
        if not np.all(np.isfinite(a)):
            return hover_command(drone.yaw, "NaN in action")
        cmd = action_to_command(a, drone.yaw, self.speed_limit)
        cmd.extra["action"] = a
        return cmd


def _kind(reason: str) -> str:
    """A reason without its figures ("stale perception (250 ms > 200 ms)" → "stale perception")."""
    return reason.split(" (")[0]


@dataclass(frozen=True)
class WatchdogEvent:
    """A safe command: when (s) and why."""

    t: float
    reason: str


class ControlLoop:
    """Observation → planner → watchdog → sinks, at ``rate_hz`` (30–50 Hz).

    Args:
        planner: :class:`PolicyPlanner`, :class:`~agilesight.policy_runtime.apf.ApfPlanner`, ...
        builder: the observation builder (owns the target sequencer).
        sinks: receivers of every command.
        rate_hz: loop rate; must lie in [30, 50].
        stale_after: perception age (s) beyond which the watchdog brakes.
    """

    def __init__(
        self,
        planner: Planner,
        builder: ObservationBuilder,
        sinks: Sequence[object] = (),
        rate_hz: float = 40.0,
        stale_after: float = STALE_AFTER_S,
    ) -> None:
        if not 30.0 <= rate_hz <= 50.0:
            raise PolicyError(f"control rate {rate_hz} Hz: must lie in [30, 50] Hz")
        self.planner = planner
        self.builder = builder
        self.sinks = list(sinks)
        self.rate_hz = float(rate_hz)
        self.stale_after = float(stale_after)
        self.events: list[WatchdogEvent] = []
        self.last_observed: Observed | None = None
        self._last_reason = ""

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def reset(self) -> None:
        self.builder.reset()
        self.planner.reset()
        self.events.clear()
        self.last_observed = None
        self._last_reason = ""

    def step(
        self,
        t: float,
        drone: DroneKinematics,
        estimates: Sequence[ObjectEstimate],
        perception_stamp: float | None,
    ) -> VelocityCommand:
        """One control step at time ``t`` (s); ``perception_stamp`` = time of the newest estimate."""
        observed = self.builder.observe(drone, estimates)
        self.last_observed = observed
        reason = self._check(t, drone, observed, perception_stamp)
        cmd = None
        if not reason:
            cmd = self.planner.command(observed, drone, estimates)
            if cmd.safe:
                reason = cmd.reason
            elif not (np.all(np.isfinite(cmd.v_xyz)) and np.isfinite(cmd.yaw) and np.isfinite(cmd.yaw_rate)):
                reason = "NaN in command"
        if reason:
            yaw = drone.yaw
            cmd = hover_command(yaw if np.isfinite(yaw) else 0.0, reason)
            self.events.append(WatchdogEvent(float(t), reason))
            if _kind(reason) != _kind(self._last_reason):
                LOG.warning("watchdog at t=%.3f s: %s -> brake/hover", t, reason)
        elif self._last_reason:
            LOG.info("watchdog at t=%.3f s: cleared (%s)", t, self._last_reason)
        self._last_reason = reason
        assert cmd is not None
        for s in self.sinks:
            s.send(t, cmd)  # type: ignore[attr-defined]
        return cmd

    def _check(
        self, t: float, drone: DroneKinematics, observed: Observed, perception_stamp: float | None
    ) -> str:
        if perception_stamp is None or not np.isfinite(perception_stamp):
            return "no perception"
        age = t - perception_stamp
        if age > self.stale_after:
            return f"stale perception ({age * 1000:.0f} ms > {self.stale_after * 1000:.0f} ms)"
        for name in ("position", "quat_xyzw", "velocity", "angular_velocity"):
            if not np.all(np.isfinite(getattr(drone, name))):
                return f"NaN in drone {name}"
        if observed.target is None:
            return f"lost target ({observed.phase})"
        if not np.all(np.isfinite(observed.obs)):
            return "NaN in observation"
        return ""

    def run(
        self,
        source: Callable[[], tuple[DroneKinematics, Sequence[ObjectEstimate], float | None]],
        duration: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> int:
        """Real-time loop for ``duration`` seconds of ``clock``: at each tick, ``source()`` gives
        ``(drone, estimates, perception_stamp)`` (stamps on ``clock``). Returns the step count.

        Ticks are scheduled on absolute times ``t0 + k·dt`` (no drift); a late tick is run at once
        and the following ones keep the grid.
        """
        t0 = clock()
        k = 0
        while True:
            t_tick = t0 + k * self.dt
            if t_tick - t0 > duration:
                return k
            now = clock()
            if now < t_tick:
                sleep(t_tick - now)
            drone, est, stamp = source()
            self.step(clock(), drone, est, stamp)
            k += 1
