"""Flight scenarios of the AgilePilot paper as data: objects with motion laws, a target, a start.

Pure numpy (no rendering): the policy runtime flies the same scenarios closed loop.

Scenarios (``make_scenario(name, rng)``; the Generator moves the initial positions):

- ``case1``: gate moving at 0.3 m/s along the flight direction; two obstacles 0.6 m apart flanking
  the line from the gate to the target (a stable local minimum of the potential-field planner).
- ``case2``: gate at 0.3 m/s, two obstacles off the straight path.
- ``case3``: as case2 with the target height varying (0.6–2.2 m).
- ``case4``: gate and one obstacle moving at 0.3 m/s, varying target height.
- ``case5``: gate at 0.6 m/s.
- ``real1``: slow left-moving gate (0.15–0.25 m/s) with an obstacle and a target.
- ``real2``: fast right-moving gate (0.4–0.7 m/s).
- ``real3``: static gate, obstacle, target.
- ``random``: gate and obstacles take random steps Δp ~ U(−vmax·dt, vmax·dt) per axis every
  ``dt`` (the paper's training randomisation), precomputed so poses are a function of time.

Convention: world W z up; the drone starts near the origin facing +x; gates are upright with
their normal (object x) along world x; cylinders are vertical with the origin at the base centre.
Left is +y. Times in seconds from the start.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from agilesight.geometry import make_T, rot_z
from agilesight.objects import GateSpec

__all__ = [
    "Bounce",
    "MotionLaw",
    "RandomWalk",
    "SCENARIOS",
    "Scenario",
    "ScenarioObject",
    "Static",
    "make_scenario",
]

#: Known scenario names.
SCENARIOS: tuple[str, ...] = (
    "case1",
    "case2",
    "case3",
    "case4",
    "case5",
    "real1",
    "real2",
    "real3",
    "random",
)


class MotionLaw:
    """Position of an object as a function of time (metres, world frame)."""

    def position(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def velocity(self, t: float, h: float = 1e-3) -> np.ndarray:
        """Numerical velocity (m/s)."""
        return (self.position(t + h) - self.position(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))


@dataclass(frozen=True)
class Static(MotionLaw):
    """An object that stays at ``p0``."""

    p0: tuple[float, float, float]

    def position(self, t: float) -> np.ndarray:
        return np.array(self.p0, dtype=float)


@dataclass(frozen=True)
class Bounce(MotionLaw):
    """Constant velocity ``v`` from ``p0``, reflected at the bounds ``lo``/``hi`` (per axis)."""

    p0: tuple[float, float, float]
    v: tuple[float, float, float]
    lo: tuple[float, float, float] = (-1e9, -1e9, -1e9)
    hi: tuple[float, float, float] = (1e9, 1e9, 1e9)

    def position(self, t: float) -> np.ndarray:
        p0, v = np.array(self.p0, float), np.array(self.v, float)
        lo, hi = np.array(self.lo, float), np.array(self.hi, float)
        span = hi - lo
        x = p0 + v * float(t) - lo
        with np.errstate(invalid="ignore", divide="ignore"):
            m = np.mod(x, 2 * span)
            refl = np.where(m > span, 2 * span - m, m)
        return np.where(span > 0, lo + refl, p0)


@dataclass(frozen=True, eq=False)
class RandomWalk(MotionLaw):
    """Piecewise-linear random walk: ``offsets[k]`` (N×3) is the displacement at ``k·dt``."""

    p0: tuple[float, float, float]
    dt: float
    offsets: np.ndarray

    def position(self, t: float) -> np.ndarray:
        k = float(t) / self.dt
        n = len(self.offsets) - 1
        if k >= n:
            return np.array(self.p0) + self.offsets[-1]
        i = int(np.floor(max(k, 0.0)))
        f = max(k, 0.0) - i
        return np.array(self.p0) + (1 - f) * self.offsets[i] + f * self.offsets[i + 1]


@dataclass(frozen=True, eq=False)
class ScenarioObject:
    """A gate or cylinder of a scenario and how it moves (yaw fixed).

    A gate: ``size`` (opening side), ``bar_width`` and ``depth`` of its frame; a cylinder:
    ``length`` and ``diameter`` (metres).
    """

    name: str
    cls: str
    motion: MotionLaw
    yaw: float = 0.0
    size: float = 1.5
    length: float = 1.0
    diameter: float = 0.1
    bar_width: float = GateSpec.bar_width
    depth: float = GateSpec.depth

    def T_W_O(self, t: float) -> np.ndarray:
        """Pose (4×4) of the object at time ``t``."""
        return make_T(rot_z(self.yaw), self.motion.position(t))


@dataclass(frozen=True, eq=False)
class Scenario:
    """A flight scenario.

    Attributes:
        name, seed_note: the scenario's name and a free note of what the seed changed.
        objects: gates and cylinders.
        target: (3,) the position the drone must reach after passing the gate.
        drone_start: (3,) start position; ``drone_yaw`` start heading (rad).
        duration: default flight length (s).
        vmax: the objects' speed scale (m/s) as in the paper.
    """

    name: str
    objects: tuple[ScenarioObject, ...]
    target: np.ndarray
    drone_start: np.ndarray
    drone_yaw: float = 0.0
    duration: float = 15.0
    vmax: float = 0.3
    notes: dict = field(default_factory=dict)

    def object_poses(self, t: float) -> dict[str, np.ndarray]:
        """``{name: T_W_O}`` of every object at time ``t`` (s)."""
        return {o.name: o.T_W_O(t) for o in self.objects}

    @property
    def gates(self) -> tuple[ScenarioObject, ...]:
        return tuple(o for o in self.objects if o.cls == "gate")

    @property
    def cylinders(self) -> tuple[ScenarioObject, ...]:
        return tuple(o for o in self.objects if o.cls == "cylinder")

    def object_infos(self) -> list:
        """:class:`agilesight.flightlog.ObjectInfo` of every object (for a log's metadata)."""
        from agilesight.flightlog import ObjectInfo

        return [
            ObjectInfo(o.name, o.cls, size=o.size, length=o.length, diameter=o.diameter) for o in self.objects
        ]

    def to_dict(self) -> dict:
        """JSON-ready summary (initial poses, velocities, target, start)."""
        return {
            "name": self.name,
            "target": self.target.tolist(),
            "drone_start": self.drone_start.tolist(),
            "drone_yaw": self.drone_yaw,
            "duration": self.duration,
            "vmax": self.vmax,
            "objects": [
                {
                    "name": o.name,
                    "class": o.cls,
                    "p0": o.motion.position(0.0).tolist(),
                    "v0": o.motion.velocity(0.0).tolist(),
                    "motion": type(o.motion).__name__,
                    "yaw": o.yaw,
                }
                for o in self.objects
            ],
            "notes": self.notes,
        }


# Obstacles are mounted at flight height: base at 0.7 m, so the 1 m cylinder spans 0.7–1.7 m.
_OBST_Z = 0.7
_GATE_Z = 1.5
_FLY_Z = 1.3
_Y_BOUND = 1.8


def _gate_bounce(name: str, x: float, y0: float, v: float) -> ScenarioObject:
    return ScenarioObject(
        name,
        "gate",
        Bounce((x, y0, _GATE_Z), (0.0, v, 0.0), (x, -_Y_BOUND, _GATE_Z), (x, _Y_BOUND, _GATE_Z)),
    )


def _cyl(name: str, x: float, y: float, vy: float = 0.0) -> ScenarioObject:
    if vy == 0.0:
        return ScenarioObject(name, "cylinder", Static((x, y, _OBST_Z)))
    return ScenarioObject(
        name,
        "cylinder",
        Bounce((x, y, _OBST_Z), (0.0, vy, 0.0), (x, -_Y_BOUND, _OBST_Z), (x, _Y_BOUND, _OBST_Z)),
    )


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def make_scenario(name: str, rng: np.random.Generator, gate_size: float = 1.5) -> Scenario:
    """The scenario ``name`` with initial positions drawn from ``rng`` (see the module docstring);
    ``gate_size`` is the gates' opening side (m).

    Raises:
        RenderError: an unknown name (the message lists the known ones).
    """
    from agilesight.errors import RenderError

    if name not in SCENARIOS:
        raise RenderError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    if not 0.2 <= gate_size <= 2.5:
        raise RenderError(f"gate size {gate_size} m outside 0.2–2.5 m")
    sc = _make(name, rng)
    if gate_size != 1.5:
        objs = tuple(replace(o, size=float(gate_size)) if o.cls == "gate" else o for o in sc.objects)
        sc = replace(sc, objects=objs)
    return sc


def _make(name: str, rng: np.random.Generator) -> Scenario:
    start = np.array([0.0, rng.uniform(-0.3, 0.3), _FLY_Z])
    gx = 3.5 + rng.uniform(-0.3, 0.3)
    gy = rng.uniform(-0.8, 0.8)
    tx = gx + 4.0 + rng.uniform(-0.3, 0.5)
    target = np.array([tx, rng.uniform(-0.8, 0.8), _FLY_Z])
    notes: dict = {}
    v = 0.3 * _sign(rng)
    if name in ("case3", "case4"):
        target[2] = rng.uniform(0.6, 2.2)
    if name == "case1":
        # Two obstacles flanking the line from the gate's exit to the target, 0.6 m apart: their
        # lateral repulsions cancel on the line and push back towards it off the line, and their
        # sum along the line cancels the attraction, so a potential-field planner is held in a
        # stable local minimum in front of the pair even when it leaves the (moving) gate a few
        # tens of centimetres off the line. The gap (0.5 m between surfaces) is too narrow to fly.
        target[1] = gy
        a = np.array([gx + 1.8, gy])
        u = (target[:2] - a) / np.linalg.norm(target[:2] - a)
        mid = a + 0.55 * (target[:2] - a)
        n = np.array([-u[1], u[0]])
        # The gate moves at 0.3 m/s along the flight direction (x), so a drone that flies through
        # its centre leaves it on the line.
        gate = ScenarioObject(
            "gate_1",
            "gate",
            Bounce((gx, gy, _GATE_Z), (v, 0.0, 0.0), (gx - 0.8, gy, _GATE_Z), (gx + 0.8, gy, _GATE_Z)),
        )
        objs: tuple[ScenarioObject, ...] = (
            gate,
            _cyl("cylinder_1", *(mid + 0.3 * n)),
            _cyl("cylinder_2", *(mid - 0.3 * n)),
        )
        notes["local_minimum_obstacles"] = ["cylinder_1", "cylinder_2"]
    elif name in ("case2", "case3", "case5"):
        speed = 0.6 if name == "case5" else 0.3
        objs = (
            _gate_bounce("gate_1", gx, gy, speed * _sign(rng)),
            _cyl("cylinder_1", gx - 1.7, rng.uniform(0.9, 1.6) * _sign(rng)),
            _cyl("cylinder_2", gx + 2.0, rng.uniform(0.9, 1.6) * _sign(rng)),
        )
    elif name == "case4":
        objs = (
            _gate_bounce("gate_1", gx, gy, v),
            _cyl("cylinder_1", gx - 1.7, rng.uniform(0.6, 1.2) * _sign(rng), vy=-v),
            _cyl("cylinder_2", gx + 2.0, rng.uniform(0.9, 1.6) * _sign(rng)),
        )
    elif name == "real1":
        speed = rng.uniform(0.15, 0.25)
        objs = (
            ScenarioObject(
                "gate_1",
                "gate",
                Bounce((gx, gy - 0.8, _GATE_Z), (0.0, speed, 0.0), (gx, -2.5, _GATE_Z), (gx, 2.5, _GATE_Z)),
            ),
            _cyl("cylinder_1", gx - 1.6, rng.uniform(0.8, 1.3) * _sign(rng)),
        )
        notes["gate_speed"] = speed
    elif name == "real2":
        speed = rng.uniform(0.4, 0.7)
        objs = (
            ScenarioObject(
                "gate_1",
                "gate",
                Bounce((gx, gy + 1.0, _GATE_Z), (0.0, -speed, 0.0), (gx, -3.0, _GATE_Z), (gx, 3.0, _GATE_Z)),
            ),
            _cyl("cylinder_1", gx - 1.6, rng.uniform(0.8, 1.3) * _sign(rng)),
        )
        notes["gate_speed"] = speed
    elif name == "real3":
        objs = (
            ScenarioObject("gate_1", "gate", Static((gx, gy, _GATE_Z))),
            _cyl("cylinder_1", gx - 1.6, rng.uniform(0.8, 1.3) * _sign(rng)),
        )
    else:  # random
        vmax, dt, n_steps = 0.5, 0.1, 1200
        objs_l = []
        for nm, cls, p0 in (
            ("gate_1", "gate", (gx, gy, _GATE_Z)),
            ("cylinder_1", "cylinder", (gx - 1.6, rng.uniform(0.8, 1.5) * _sign(rng), _OBST_Z)),
            ("cylinder_2", "cylinder", (gx + 2.0, rng.uniform(0.8, 1.5) * _sign(rng), _OBST_Z)),
        ):
            steps = rng.uniform(-vmax * dt, vmax * dt, (n_steps, 3)) * [1.0, 1.0, 0.0]
            off = np.vstack([np.zeros(3), np.cumsum(steps, 0)])
            # Keep objects near their start (reflect the walk into ±1.5 m).
            off = 1.5 - np.abs(np.mod(off + 1.5, 6.0) - 3.0)
            objs_l.append(ScenarioObject(nm, cls, RandomWalk(p0, dt, off)))
        objs = tuple(objs_l)
        return Scenario(name, objs, target, start, 0.0, 15.0, vmax, {"step_dt": dt})
    speed_scale = 0.6 if name == "case5" else 0.3
    return Scenario(name, objs, target, start, 0.0, 15.0, speed_scale, notes)
