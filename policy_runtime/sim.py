"""Closed-loop flights: planner + watchdog in the loop with a scene, drone dynamics and perception.

One episode: the scene's objects move as the scenario says (``Scenario.object_poses(t)``), the
drone follows the commanded velocity through the synthetic dynamics
(``DroneModel.step(state, cmd_v_xyz, yaw, dt)``), and perception gives the planner object
estimates at the control rate:

- ``truth``: the true object poses (velocities by finite differences);
- ``oracle``: the true keypoints projected through the fisheye camera, plus pixel noise, through
  the pose solvers and the multi-object tracker (when those modules are installed).

Outcome of an episode (all judged on the *true* geometry, independently of the planner's own
target sequencing, by :func:`judge_step`, which judges N episodes at once: one for ``Episode``,
many for the trainer's ``BatchFlightEnv``):

- collision: the drone sphere (``drone_radius``) touches a cylinder, a gate's frame bars (the
  gate object's ``size``, ``bar_width`` and ``depth``) or the floor;
- gate passed: the drone crossed the gate plane in the passage direction inside the opening
  (shrunk by the drone radius); crossing the plane outside it ends the episode as ``missed_gate``;
- success: no collision, gate passed, then the final target reached (within ``reach_radius``)
  before ``time_limit``; ``time`` is then the time to complete, and ``tracking_error`` the distance
  from the gate centre at which the drone crossed the gate plane.

Convention: world frame W (z up), SI units, float seconds from the episode start.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple, Protocol

import numpy as np

from agilesight.objects import GateSpec
from agilesight.policy_runtime.loop import ControlLoop
from agilesight.policy_runtime.observation import (
    Crossings,
    DroneKinematics,
    GateCrossing,
    ObjectEstimate,
    cylinder_distances,
    gate_crossings,
    gate_frame_hits,
    passage_headings,
)

__all__ = [
    "Episode",
    "EpisodeResult",
    "SimConfig",
    "SimObject",
    "World",
    "CaseSummary",
    "CylinderArrays",
    "GateArrays",
    "Judgement",
    "gate_frame_collision",
    "judge_step",
    "run_episode",
    "summarise",
    "truth_estimates",
]


@dataclass(frozen=True)
class SimObject:
    """A scene object: ``cls`` ``"gate"`` (``size`` = opening side, ``bar_width``, ``depth``) or
    ``"cylinder"`` (``size`` = diameter, ``length``)."""

    name: str
    cls: str
    size: float
    length: float = 1.0
    bar_width: float = GateSpec.bar_width
    depth: float = GateSpec.depth


class World(Protocol):
    """What an episode needs of a scenario (see :mod:`agilesight.policy_runtime.scenario_adapter`)."""

    name: str
    gate_name: str
    time_limit: float

    @property
    def objects(self) -> Sequence[SimObject]:
        """The scene's objects."""
        ...

    def poses(self, t: float) -> Mapping[str, np.ndarray]:
        """``{object name: T_W_O (4, 4)}`` at time ``t``."""
        ...

    def final_target(self, t: float) -> np.ndarray:
        """(3,) final target point at time ``t``."""
        ...

    def initial_state(self) -> Any:
        """The drone's initial state, in the form the dynamics model takes."""
        ...


@dataclass(frozen=True)
class SimConfig:
    """Episode settings.

    Attributes:
        rate_hz: control (and truth perception) rate, 30–50 Hz.
        sim_dt: dynamics step (s); the control period is a whole number of these.
        drone_radius: collision sphere (m).
        reach_radius: the final target counts as reached within this distance (m).
        time_limit: overrides the scenario's limit when set (s).
        floor_z: below this height the drone has crashed (m).
    """

    rate_hz: float = 40.0
    sim_dt: float = 1.0 / 240.0
    drone_radius: float = 0.15
    reach_radius: float = 0.3
    time_limit: float | None = None
    floor_z: float = 0.05


@dataclass
class EpisodeResult:
    """Outcome of one episode (see the module docstring)."""

    success: bool
    outcome: str  # success | collision:<name> | missed_gate | timeout | timeout_stuck
    time: float
    gate_passed: bool
    tracking_error: float | None
    watchdog_events: int
    min_obstacle_distance: float
    times: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    positions: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    quats_xyzw: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4)))


def gate_frame_collision(p_G: np.ndarray, obj: SimObject, radius: float) -> bool:
    """Does a sphere at ``p_G`` (3,, gate frame) touch the frame bars of gate ``obj``?
    (:func:`~agilesight.policy_runtime.observation.gate_frame_hits` of one point.)"""
    hit = gate_frame_hits(np.asarray(p_G, float).reshape(1, 3), obj.size, obj.bar_width, obj.depth, radius)
    return bool(hit[0])


class GateArrays(NamedTuple):
    """G gates of N scenes at one instant (world frame W).

    Attributes:
        centre: (N, G, 3) opening centres (m).
        R_W_G: (N, G, 3, 3) attitudes (gate x = its normal).
        size, bar_width, depth: (N, G) opening side, frame bar width and depth (m).
        yaw: (N, G) yaw of the normal (rad), as the passage heading reads it.
    """

    centre: np.ndarray
    R_W_G: np.ndarray
    size: np.ndarray
    bar_width: np.ndarray
    depth: np.ndarray
    yaw: np.ndarray


class CylinderArrays(NamedTuple):
    """K vertical cylinder slots of N scenes at one instant: ``base`` (N, K, 3) base centres,
    ``diameter``, ``length`` (N, K) (m), ``present`` (N, K) which slots hold one."""

    base: np.ndarray
    diameter: np.ndarray
    length: np.ndarray
    present: np.ndarray


class Judgement(NamedTuple):
    """The rules' verdict on N episodes after one dynamics step (see :func:`judge_step`).

    Attributes:
        code: (N,) 0 going on, −1 the gate passed now, 1 success, 2 collision, 3 gate missed
            (0 for inactive episodes).
        floor: (N,) below ``floor_z``.
        clearance: (N, K) distance from the drone sphere to each cylinder (m, negative: touching).
        cylinder_hit, gate_hit: (N, K) and (N, G) which objects the sphere touches.
        heading: (N,) the passage heading after this step (NaN: not yet set).
        crossing: the crossings of the passage gate's plane in this step (empty arrays when no
            episode was still to pass its gate).
    """

    code: np.ndarray
    floor: np.ndarray
    clearance: np.ndarray
    cylinder_hit: np.ndarray
    gate_hit: np.ndarray
    heading: np.ndarray
    crossing: Crossings


_NO_CROSSINGS = Crossings(*(np.zeros(0) for _ in range(5)))
_ONE_ACTIVE = np.ones(1, bool)


def judge_step(
    config: SimConfig,
    p_prev: np.ndarray,
    p: np.ndarray,
    gates: GateArrays,
    cylinders: CylinderArrays,
    passage: int,
    target: np.ndarray,
    passed: np.ndarray,
    heading: np.ndarray,
    active: np.ndarray,
) -> Judgement:
    """The episode rules (module docstring) for N drones that moved from ``p_prev`` to ``p`` (N, 3).

    Args:
        config: ``floor_z``, ``drone_radius``, ``reach_radius``.
        gates, cylinders: the scene now; gate ``passage`` is the one to fly through.
        target: (N, 3) final target.
        passed: (N,) the gate was passed before this step.
        heading: (N,) passage heading so far (NaN: unset; then set from the direction ``p_prev`` →
            gate centre).
        active: (N,) episodes still running.
    """
    r = config.drone_radius
    floor = p[:, 2] < config.floor_z
    clearance = cylinder_distances(p, cylinders.base, cylinders.diameter, cylinders.length) - r
    cyl_hit = (clearance < 0) & cylinders.present
    p_G = np.matmul((p[:, None] - gates.centre)[..., None, :], gates.R_W_G)[..., 0, :]  # R_W_Gᵀ (p − c)
    gate_hit = gate_frame_hits(p_G, gates.size, gates.bar_width, gates.depth, r)
    hit = floor | cyl_hit.any(axis=1) | gate_hit.any(axis=1)
    going = active & ~hit
    todo = going & ~passed
    code = np.where(active & hit, 2, 0)
    if todo.any():
        c = gates.centre[:, passage]
        rel0 = c - p_prev
        h0 = np.where(np.isnan(heading), np.arctan2(rel0[:, 1], rel0[:, 0]), heading)
        h = np.where(todo, passage_headings(gates.yaw[:, passage], h0), heading)
        x = gate_crossings(p_prev, p, c, h, gates.size[:, passage], r)
        code[todo & x.crossed] = 3
        code[todo & x.inside] = -1
    else:
        h, x = heading, _NO_CROSSINGS
    done = going & passed
    if done.any():
        d = p - target
        code[done & (np.sqrt((d * d).sum(axis=1)) <= config.reach_radius)] = 1
    return Judgement(code, floor, clearance, cyl_hit, gate_hit, h, x)


def truth_estimates(
    world: World, poses: Mapping[str, np.ndarray], prev: Mapping[str, np.ndarray] | None, dt: float
) -> list[ObjectEstimate]:
    """Estimates straight from the true poses (velocity = finite difference over ``dt``)."""
    out = []
    for o in world.objects:
        T = poses[o.name]
        p = T[:3, 3]
        v = (p - prev[o.name][:3, 3]) / dt if prev is not None else np.zeros(3)
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        out.append(ObjectEstimate(o.name, o.cls, p, yaw, o.size, v, o.length))
    return out


Dynamics = Callable[[Any, np.ndarray, float, float], Any]
Perception = Callable[
    [float, DroneKinematics, Mapping[str, np.ndarray]], tuple[list[ObjectEstimate], float | None]
]


class Episode:
    """One closed-loop episode, stepped one control period at a time (what a trainer's gym
    environment wraps: ``perceive`` → its observation/action → ``advance``).

    Args:
        world: the scenario.
        dynamics: ``step(state, cmd_v_xyz (3,), yaw, dt) -> state`` (``DroneModel.step``).
        config: episode settings (``rate_hz`` = control rate).
        perception: ``(t, drone, true poses) -> (estimates, stamp)``; None = truth.
        record: keep ``(t, position, quaternion)`` of the drone at every control tick.
    """

    def __init__(
        self,
        world: World,
        dynamics: Dynamics,
        config: SimConfig = SimConfig(),
        perception: Perception | None = None,
        record: bool = False,
    ) -> None:
        self.world = world
        self.dynamics = dynamics
        self.config = config
        self.perception = perception
        self.record = record
        self.n_sub = max(1, int(round(1.0 / (config.rate_hz * config.sim_dt))))
        self.dt = self.n_sub * config.sim_dt
        self.time_limit = config.time_limit if config.time_limit is not None else world.time_limit
        self._gates = [o for o in world.objects if o.cls == "gate"]
        self._cylinders = [o for o in world.objects if o.cls == "cylinder"]
        self._passage = next(i for i, o in enumerate(self._gates) if o.name == world.gate_name)
        g_size, g_bar_width, g_depth = (
            np.array([[float(getattr(o, a)) for o in self._gates]]) for a in ("size", "bar_width", "depth")
        )
        self._gate_geometry = (g_size, g_bar_width, g_depth)
        k = len(self._cylinders)
        self._cylinder_geometry = (
            np.array([o.size for o in self._cylinders], float).reshape(1, k),
            np.array([o.length for o in self._cylinders], float).reshape(1, k),
            np.ones((1, k), bool),
        )
        seen = {"gate": 0, "cylinder": 0}
        self._order: list[tuple[str, int, str]] = []  # (class, index among its class, name)
        for o in world.objects:
            if o.cls in seen:
                self._order.append((o.cls, seen[o.cls], o.name))
                seen[o.cls] += 1
        self.reset()

    def reset(self) -> None:
        self.state = self.world.initial_state()
        self.drone = DroneKinematics.from_state(self.state)
        self.i_sub = 0
        self.passed: Any = None
        self.heading: float | None = None
        self.min_obstacle_distance = float(np.inf)
        self.result: EpisodeResult | None = None
        self._prev_poses: Mapping[str, np.ndarray] | None = None
        self._stuck_since: float | None = None
        self._track = [(0.0, self.drone.position.copy(), self.drone.quat_xyzw.copy())]

    @property
    def t(self) -> float:
        """Episode time (s), an integer number of dynamics steps."""
        return self.i_sub * self.config.sim_dt

    def perceive(self) -> tuple[list[ObjectEstimate], float | None]:
        """Object estimates and their stamp at the current time."""
        poses = self.world.poses(self.t)
        if self.perception is None:
            est: list[ObjectEstimate] = truth_estimates(self.world, poses, self._prev_poses, self.dt)
            stamp: float | None = self.t
        else:
            est, stamp = self.perception(self.t, self.drone, poses)
        self._prev_poses = poses
        return est, stamp

    def advance(self, cmd: Any) -> EpisodeResult | None:
        """Fly one control period under ``cmd`` (``v_xyz``, ``yaw``); the result once it ends."""
        if self.result is not None:
            return self.result
        cfg = self.config
        p_prev = self.drone.position.copy()
        for _ in range(self.n_sub):
            self.state = self.dynamics(self.state, cmd.v_xyz, cmd.yaw, cfg.sim_dt)
            self.i_sub += 1
            p = _position_of(self.state)
            outcome = self._judge(p_prev, p)
            if outcome:
                self.drone = DroneKinematics.from_state(self.state)
                return self._finish(outcome)
            p_prev = p.copy()
        self.drone = DroneKinematics.from_state(self.state)
        if self.record:
            self._track.append((self.t, self.drone.position.copy(), self.drone.quat_xyzw.copy()))
        if float(np.linalg.norm(self.drone.velocity)) < 0.05:
            self._stuck_since = self.t if self._stuck_since is None else self._stuck_since
        else:
            self._stuck_since = None
        if self.t >= self.time_limit - 1e-9:
            stuck = self._stuck_since is not None and self.t - self._stuck_since > 2.0
            return self._finish("timeout_stuck" if stuck else "timeout")
        return None

    def _judge(self, p_prev: np.ndarray, p: np.ndarray) -> str:
        t = self.t
        poses = self.world.poses(t)
        T_g = np.array([[poses[o.name] for o in self._gates]])
        gates = GateArrays(
            T_g[..., :3, 3],
            T_g[..., :3, :3],
            *self._gate_geometry,
            np.arctan2(T_g[..., 1, 0], T_g[..., 0, 0]),
        )
        base = np.array([poses[o.name][:3, 3] for o in self._cylinders]).reshape(1, -1, 3)
        passed = self.passed is not None
        target = np.asarray(self.world.final_target(t), float).reshape(1, 3) if passed else p[None]
        j = judge_step(
            self.config,
            p_prev[None],
            p[None],
            gates,
            CylinderArrays(base, *self._cylinder_geometry),
            self._passage,
            target,
            np.array([passed]),
            np.array([np.nan if self.heading is None else self.heading]),
            _ONE_ACTIVE,
        )
        if j.floor[0]:
            return "collision:floor"
        for kind, k, name in self._order:  # the first object touched, in the world's order
            if kind == "cylinder":
                self.min_obstacle_distance = min(self.min_obstacle_distance, float(j.clearance[0, k]))
                if j.cylinder_hit[0, k]:
                    return f"collision:{name}"
            elif j.gate_hit[0, k]:
                return f"collision:{name}"
        h = float(j.heading[0])
        self.heading = None if np.isnan(h) else h
        code = int(j.code[0])
        if code == 3:
            return "missed_gate"
        if code == -1:
            x = j.crossing
            self.passed = GateCrossing(x.point[0], float(x.lateral[0]), float(x.vertical[0]), True)
        return "success" if code == 1 else ""

    def _finish(self, outcome: str) -> EpisodeResult:
        tr = self._track if self.record else []
        self.result = EpisodeResult(
            success=outcome == "success",
            outcome=outcome,
            time=float(self.t),
            gate_passed=self.passed is not None,
            tracking_error=None if self.passed is None else self.passed.error,
            watchdog_events=0,
            min_obstacle_distance=float(self.min_obstacle_distance),
            times=np.array([x[0] for x in tr]),
            positions=np.array([x[1] for x in tr]).reshape(-1, 3),
            quats_xyzw=np.array([x[2] for x in tr]).reshape(-1, 4),
        )
        return self.result


def _position_of(state: Any) -> np.ndarray:
    """(3,) position of a dynamics state without the full :class:`DroneKinematics` conversion."""
    for name in ("p", "position", "pos"):
        v = getattr(state, name, None)
        if v is not None:
            return np.asarray(v, dtype=float).reshape(3)
    return DroneKinematics.from_state(state).position


def run_episode(
    world: World,
    loop: ControlLoop,
    dynamics: Dynamics,
    perception: Perception | None = None,
    config: SimConfig = SimConfig(),
    record: bool = False,
) -> EpisodeResult:
    """Fly one episode with ``loop`` (reset first) at the loop's rate; see :class:`Episode`."""
    loop.reset()
    ep = Episode(world, dynamics, replace(config, rate_hz=loop.rate_hz), perception, record)
    while True:
        est, stamp = ep.perceive()
        cmd = loop.step(ep.t, ep.drone, est, stamp)
        r = ep.advance(cmd)
        if r is not None:
            r.watchdog_events = len(loop.events)
            return r


@dataclass(frozen=True)
class CaseSummary:
    """Per-case figures: success rate, mean time to complete and mean gate tracking error
    (over successful episodes; None when there are none), outcome counts and the number of control
    steps the watchdog replaced by a safe command (all episodes)."""

    episodes: int
    success_rate: float
    time_mean: float | None
    tracking_error_mean: float | None
    outcomes: dict[str, int]
    watchdog_events: int = 0


def summarise(results: Sequence[EpisodeResult]) -> CaseSummary:
    ok = [r for r in results if r.success]
    outcomes: dict[str, int] = {}
    for r in results:
        key = r.outcome.split(":")[0]
        outcomes[key] = outcomes.get(key, 0) + 1
    errs = [r.tracking_error for r in ok if r.tracking_error is not None]
    return CaseSummary(
        episodes=len(results),
        success_rate=len(ok) / len(results) if results else 0.0,
        time_mean=float(np.mean([r.time for r in ok])) if ok else None,
        tracking_error_mean=float(np.mean(errs)) if errs else None,
        outcomes=outcomes,
        watchdog_events=int(sum(r.watchdog_events for r in results)),
    )
