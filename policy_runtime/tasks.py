"""Training tasks of the DRL planner: one gate, up to two cylinders, a final target, a drone start.

A :class:`Task` is the whole episode as arrays (objects move by a constant velocity reflected at
bounds plus a random walk), so the batched trainer (:mod:`agilesight.policy_runtime.env`) and the
exact single-episode simulator (:class:`TaskWorld` behind ``sim.Episode``) fly identical scenes.

Task kinds (:func:`sample_task`):

- ``paper``: the AgilePilot training randomisation. Drone start x, y ~ U(−4, 4) m, z ~ U(0.3, 4) m,
  yaw within ±pi/2 of the bearing to the gate; the gate 2.5–5 m away facing the drone within
  ±30°, its centre at 1.2–1.8 m; the target 2.5–5 m beyond the gate along its passage direction
  (lateral ±1 m, height 0.6–2.2 m); each cylinder (present with probability 0.85) placed by a
  longitudinal fraction and a lateral offset (±1 m, lateral = normalised L × Z) along the
  drone→gate and gate→target lines, base z ~ U(0, 2) m, diameter 0.1–0.3 m. Objects move each
  control step by Δp ~ U(−vmax, vmax)·dt in x and y (vmax ~ U(0, 0.6) m/s per task) on top of a
  constant drift of up to vmax (reflected ±2 m around the start).
- ``case1`` … ``case5``, ``real1`` … ``real3``: ``datasets.synth.scenarios.make_scenario(kind,
  rng)``, the scenes ``agilesight fly`` judges (a trainer draws them with its own seeds).

Convention: world W z up; the gate is object 0, cylinders follow; a cylinder's position is its
base centre; SI units.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from agilesight.datasets.synth.dynamics import DroneModel
from agilesight.datasets.synth.scenarios import Bounce, Static, make_scenario
from agilesight.errors import PolicyError
from agilesight.geometry import make_T, rot_z
from agilesight.objects import GateSpec
from agilesight.policy_runtime.sim import SimObject

__all__ = [
    "DEFAULT_MIX",
    "N_OBJECTS",
    "Task",
    "TaskWorld",
    "move_objects",
    "parse_mix",
    "sample_task",
    "task_from_scenario",
]

#: Objects per task: the gate, then two cylinder slots (``present`` says which exist).
N_OBJECTS: int = 3
#: Default training mix: task kind → probability.
DEFAULT_MIX: dict[str, float] = {
    "paper": 0.4,
    "case1": 0.15,
    "case2": 0.1,
    "case3": 0.1,
    "case4": 0.1,
    "case5": 0.15,
}
_SCENARIO_KINDS = ("case1", "case2", "case3", "case4", "case5", "real1", "real2", "real3")
_FAR = 1e3  # where an absent cylinder sits (never the nearest obstacle)


@dataclass(frozen=True, eq=False)
class Task:
    """One episode's scene.

    Attributes:
        kind: task kind (``paper``, ``case1``, ...).
        start, yaw0: drone start position (3,) and heading (rad).
        target: (3,) final target.
        present: (M,) object exists; object 0 is the gate.
        size: (M,) gate opening side / cylinder diameter (m).
        length: (M,) cylinder length (m; 1.0 for the gate).
        yaw: (M,) object yaw (the gate normal; rad).
        p0, v: (M, 3) initial position and drift velocity (m, m/s).
        lo, hi: (M, 3) reflection bounds of the motion.
        walk: (M,) random-walk amplitude vmax (m/s): Δp ~ U(−walk, walk)·dt in x, y each control step.
        walk_seed: seed of the random-walk draws.
        time_limit: episode length (s).
        gate_bar_width, gate_depth: the gate frame's bar width and depth (m).
    """

    kind: str
    start: np.ndarray
    yaw0: float
    target: np.ndarray
    present: np.ndarray
    size: np.ndarray
    length: np.ndarray
    yaw: np.ndarray
    p0: np.ndarray
    v: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    walk: np.ndarray
    walk_seed: int = 0
    time_limit: float = 12.0
    names: tuple[str, ...] = field(default=("gate_1", "cylinder_1", "cylinder_2"))
    gate_bar_width: float = GateSpec.bar_width
    gate_depth: float = GateSpec.depth

    def walk_table(self, steps: int) -> np.ndarray:
        """(steps, M, 3) random-walk velocities (m/s) of every control step (z stays 0)."""
        rng = np.random.default_rng(self.walk_seed)
        u = rng.uniform(-1.0, 1.0, (steps, N_OBJECTS, 3)) * self.walk[None, :, None]
        u[..., 2] = 0.0
        return u


def move_objects(
    p: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, u: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """One motion step: ``p += (v + u)·dt``, mirrored at ``lo``/``hi`` (the drift ``v`` flips sign)."""
    p = p + (v + u) * dt
    over, under = p > hi, p < lo
    p = np.where(over, 2 * hi - p, np.where(under, 2 * lo - p, p))
    return p, np.where(over | under, -v, v)


def _u(rng: np.random.Generator, a: float, b: float) -> float:
    return float(rng.uniform(a, b))


def _paper_task(rng: np.random.Generator, time_limit: float) -> Task:
    start = np.array([_u(rng, -4, 4), _u(rng, -4, 4), _u(rng, 0.3, 4.0)])
    bearing = _u(rng, -np.pi, np.pi)
    dist = _u(rng, 2.5, 5.0)
    gate = np.array([start[0] + dist * np.cos(bearing), start[1] + dist * np.sin(bearing), _u(rng, 1.2, 1.8)])
    heading = bearing + _u(rng, -np.pi / 6, np.pi / 6)  # the passage direction, facing the drone
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    lat = np.array([-d[1], d[0], 0.0])
    target = gate + _u(rng, 2.5, 5.0) * d + _u(rng, -1.0, 1.0) * lat
    target[2] = _u(rng, 0.6, 2.2)
    yaw_gate = heading if rng.random() < 0.5 else heading + np.pi  # observable modulo pi only
    present = np.array([True, rng.random() < 0.85, rng.random() < 0.85])
    p0 = np.zeros((N_OBJECTS, 3))
    p0[0] = gate
    for j, (a, b) in enumerate(((start, gate), (gate, target)), start=1):
        L = b[:2] - a[:2]
        Ln = L / max(np.linalg.norm(L), 1e-9)
        lat_dir = np.array([Ln[1], -Ln[0]])  # normalised L × Z
        xy = a[:2] + _u(rng, 0.3, 0.8) * L + _u(rng, -1.0, 1.0) * lat_dir
        p0[j] = [xy[0], xy[1], _u(rng, 0.0, 2.0)] if present[j] else [_FAR * j, _FAR, 0.0]
    vmax = _u(rng, 0.0, 0.6)
    v = np.zeros((N_OBJECTS, 3))
    v[:, :2] = rng.uniform(-vmax, vmax, (N_OBJECTS, 2))
    span = np.array([2.0, 2.0, 0.0])
    return Task(
        kind="paper",
        start=start,
        yaw0=float(bearing + _u(rng, -np.pi / 2, np.pi / 2)),
        target=target,
        present=present,
        size=np.array([1.5, _u(rng, 0.1, 0.3), _u(rng, 0.1, 0.3)]),
        length=np.array([1.0, 1.0, 1.0]),
        yaw=np.array([yaw_gate, 0.0, 0.0]),
        p0=p0,
        v=v,
        lo=p0 - span,
        hi=p0 + span,
        walk=np.full(N_OBJECTS, vmax),
        walk_seed=int(rng.integers(0, 2**31 - 1)),
        time_limit=time_limit,
    )


def task_from_scenario(scn: object, kind: str, time_limit: float) -> Task:
    """A ``datasets.synth.scenarios.Scenario`` (static and bouncing objects) as a :class:`Task`.

    Raises:
        PolicyError: a motion law other than Static/Bounce, more than two cylinders, or no gate.
    """
    objs = list(scn.objects)  # type: ignore[attr-defined]
    gates = [o for o in objs if o.cls == "gate"]
    cyls = [o for o in objs if o.cls == "cylinder"]
    if len(gates) != 1 or len(cyls) > N_OBJECTS - 1:
        raise PolicyError(f"scenario {kind}: a task takes one gate and at most {N_OBJECTS - 1} cylinders")
    present = np.zeros(N_OBJECTS, bool)
    size, length, yaw = np.zeros(N_OBJECTS), np.ones(N_OBJECTS), np.zeros(N_OBJECTS)
    p0, v = np.zeros((N_OBJECTS, 3)), np.zeros((N_OBJECTS, 3))
    lo, hi = np.zeros((N_OBJECTS, 3)), np.zeros((N_OBJECTS, 3))
    names = ["gate_1", "cylinder_1", "cylinder_2"]
    for j, o in enumerate([gates[0], *cyls]):
        m = o.motion
        if isinstance(m, Static):
            p0[j] = m.p0
            lo[j] = hi[j] = m.p0
        elif isinstance(m, Bounce):
            p0[j], v[j], lo[j], hi[j] = m.p0, m.v, m.lo, m.hi
        else:
            raise PolicyError(f"scenario {kind}: {o.name} moves by {type(m).__name__}, not Static/Bounce")
        present[j] = True
        size[j] = o.size if o.cls == "gate" else o.diameter
        length[j] = o.length
        yaw[j] = o.yaw
        names[j] = o.name
    for j in range(1 + len(cyls), N_OBJECTS):
        p0[j] = lo[j] = hi[j] = [_FAR * j, _FAR, 0.0]
        size[j] = 0.1
    return Task(
        kind=kind,
        start=np.asarray(scn.drone_start, np.float64).copy(),  # type: ignore[attr-defined]
        yaw0=float(scn.drone_yaw),  # type: ignore[attr-defined]
        target=np.asarray(scn.target, np.float64).copy(),  # type: ignore[attr-defined]
        present=present,
        size=size,
        length=length,
        yaw=yaw,
        p0=p0,
        v=v,
        lo=lo,
        hi=hi,
        walk=np.zeros(N_OBJECTS),
        time_limit=time_limit,
        names=tuple(names),
        gate_bar_width=float(gates[0].bar_width),
        gate_depth=float(gates[0].depth),
    )


def parse_mix(text: str | Mapping[str, float] | None) -> dict[str, float]:
    """``"paper:0.4,case1:0.2,..."`` (or a mapping) → normalised ``{kind: probability}``.

    Raises:
        PolicyError: an unknown kind, a negative weight or an all-zero mix.
    """
    if text is None:
        return dict(DEFAULT_MIX)
    if isinstance(text, Mapping):
        items = [(str(k), float(v)) for k, v in text.items()]
    else:
        items = []
        for part in str(text).split(","):
            if not part.strip():
                continue
            k, sep, w = part.partition(":")
            try:
                items.append((k.strip(), float(w) if sep else 1.0))
            except ValueError:
                raise PolicyError(f"--mix: weight {w!r} of {k.strip()!r} is not a number") from None
    known = ("paper", *_SCENARIO_KINDS)
    for k, weight in items:
        if k not in known:
            raise PolicyError(f"--mix: unknown task kind {k!r} (expected {', '.join(known)})")
        if not np.isfinite(weight) or weight < 0:
            raise PolicyError(f"--mix: weight of {k!r} must be >= 0, got {weight}")
    total = sum(w for _, w in items)
    if total <= 0:
        raise PolicyError("--mix: all weights are zero")
    return {k: w / total for k, w in items}


def sample_task(
    rng: np.random.Generator, mix: Mapping[str, float] | None = None, time_limit: float = 12.0
) -> Task:
    """A task drawn from ``mix`` (default :data:`DEFAULT_MIX`) with ``rng``."""
    mix = DEFAULT_MIX if mix is None else mix
    kinds = list(mix)
    kind = kinds[int(rng.choice(len(kinds), p=np.array([mix[k] for k in kinds], float)))]
    if kind == "paper":
        return _paper_task(rng, time_limit)
    return task_from_scenario(make_scenario(kind, rng), kind, time_limit)


class TaskWorld:
    """A :class:`Task` as a ``sim.World`` for ``sim.Episode`` (the exact single-episode path).

    Object positions are integrated once, at every dynamics step, with :func:`move_objects` and
    the task's random-walk table, exactly as the batched environment integrates them online.
    """

    def __init__(self, task: Task, sim_dt: float = 1.0 / 240.0, rate_hz: float = 40.0, model: object = None):
        if model is None:
            model = DroneModel()
        self.task = task
        self.model = model
        self.name = task.kind
        self.gate_name = task.names[0]
        self.time_limit = float(task.time_limit)
        self.sim_dt = float(sim_dt)
        gate = SimObject(
            task.names[0], "gate", float(task.size[0]), bar_width=task.gate_bar_width, depth=task.gate_depth
        )
        self.objects: Sequence[SimObject] = [gate] + [
            SimObject(task.names[j], "cylinder", float(task.size[j]), float(task.length[j]))
            for j in range(1, N_OBJECTS)
            if task.present[j]
        ]
        n_sub = max(1, int(round(1.0 / (rate_hz * sim_dt))))
        n = int(np.ceil(self.time_limit / sim_dt)) + 2 * n_sub + 1
        u = task.walk_table(n // n_sub + 2)
        traj = np.empty((n, N_OBJECTS, 3))
        p, v = task.p0.astype(float), task.v.astype(float)
        traj[0] = p
        for i in range(1, n):
            p, v = move_objects(p, v, task.lo, task.hi, u[(i - 1) // n_sub], sim_dt)
            traj[i] = p
        self._traj = traj
        self._R = [rot_z(float(y)) for y in task.yaw]
        self._index = {nm: j for j, nm in enumerate(task.names)}

    def positions(self, t: float) -> np.ndarray:
        """(M, 3) object positions at time ``t`` (s), on the dynamics-step grid."""
        i = int(round(float(t) / self.sim_dt))
        return self._traj[min(max(i, 0), len(self._traj) - 1)]

    def poses(self, t: float) -> Mapping[str, np.ndarray]:
        P = self.positions(t)
        return {o.name: make_T(self._R[self._index[o.name]], P[self._index[o.name]]) for o in self.objects}

    def final_target(self, t: float) -> np.ndarray:
        return self.task.target

    def initial_state(self) -> object:
        return self.model.initial_state(self.task.start, self.task.yaw0)  # type: ignore[attr-defined]
