"""The policy's observation: a fixed, versioned vector built from object estimates and drone state.

The layout follows the AgilePilot paper's input: drone position, orientation, linear velocity,
angular velocity, then the current target (3D position, size, orientation) and the nearest
obstacle (relative position, size). Target and obstacle velocities (from the tracker's state)
and two presence flags are appended so that a policy can lead moving objects and tell a gate
from the final target. The same function serves the runtime, the closed-loop simulator and a
trainer's environment, so a policy sees identical numbers in training and in flight.

Convention: world frame W (z up), SI units. Positions of target and obstacle are *relative to
the drone* in W (``p_object - p_drone``), not body-frame. Orientation is roll, pitch, yaw
(scipy ``xyz`` extrinsic = ROS rpy). The target orientation is the *passage heading*: the unit
xy direction in which the drone should fly through the gate, written ``(cos h, sin h)``; it is
``(0, 0)`` for the final target, which is a point.

Normalisation (every field divided by its scale, then clipped to ``[-OBS_CLIP, OBS_CLIP]``):

======================  =====  ================================================
field                   size   scale
======================  =====  ================================================
drone_position          3      5 m
drone_rpy               3      pi rad
drone_velocity          3      3 m/s
drone_angular_velocity  3      2 pi rad/s
target_rel_position     3      5 m
target_size             1      1.5 m (gate opening side; 0 for the final target)
target_heading          2      1 (cos, sin)
target_is_gate          1      1 (1.0 gate, 0.0 final target)
target_velocity         3      3 m/s
obstacle_rel_position   3      5 m (zeros when there is no obstacle)
obstacle_size           1      1.5 m (cylinder diameter)
obstacle_velocity       3      3 m/s
obstacle_present        1      1 (1.0 / 0.0)
======================  =====  ================================================

A NaN in any input stays NaN in the output (clipping keeps NaN), so the watchdog can see it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "OBS_CLIP",
    "OBS_LAYOUT",
    "OBS_LAYOUT_VERSION",
    "OBS_SIZE",
    "ObsScales",
    "DroneKinematics",
    "GateCrossing",
    "ObjectEstimate",
    "ObservationBuilder",
    "Observed",
    "TargetSequencer",
    "build_observation",
    "cylinder_distance",
    "gate_crossing",
    "layout_string",
    "nearest_obstacle",
    "passage_heading",
]

#: Bump when the meaning, order or scaling of any field changes; loaders compare it.
OBS_LAYOUT_VERSION: int = 1

#: (name, size) of each field, in order. ``sum(size) == OBS_SIZE``.
OBS_LAYOUT: tuple[tuple[str, int], ...] = (
    ("drone_position", 3),
    ("drone_rpy", 3),
    ("drone_velocity", 3),
    ("drone_angular_velocity", 3),
    ("target_rel_position", 3),
    ("target_size", 1),
    ("target_heading", 2),
    ("target_is_gate", 1),
    ("target_velocity", 3),
    ("obstacle_rel_position", 3),
    ("obstacle_size", 1),
    ("obstacle_velocity", 3),
    ("obstacle_present", 1),
)
OBS_SIZE: int = sum(n for _, n in OBS_LAYOUT)
OBS_CLIP: float = 3.0


def layout_string(layout: Sequence[tuple[str, int]] | None = None, version: int | None = None) -> str:
    """One-line description of a layout, e.g. ``v1 (30 values: drone_position[3], ...)``."""
    lay = OBS_LAYOUT if layout is None else tuple(layout)
    ver = OBS_LAYOUT_VERSION if version is None and layout is None else version
    n = sum(int(s) for _, s in lay)
    head = f"v{ver} " if ver is not None else ""
    return f"{head}({n} values: " + ", ".join(f"{k}[{s}]" for k, s in lay) + ")"


@dataclass(frozen=True)
class ObsScales:
    """Divisors of the normalisation (see the module docstring)."""

    position: float = 5.0
    angle: float = float(np.pi)
    velocity: float = 3.0
    angular_velocity: float = float(2 * np.pi)
    size: float = 1.5


@dataclass(frozen=True, eq=False)
class ObjectEstimate:
    """What the policy needs to know about one object (from a track or from the truth).

    Attributes:
        name: track or body name.
        cls: ``"gate"``, ``"cylinder"`` or ``"target"`` (a final target point).
        position: (3,) world position: gate centre, cylinder *base* centre, target point.
        yaw: gate: yaw of its normal (object x axis) in W, meaningful modulo pi; else unused.
        size: gate opening side, or cylinder diameter (metres).
        velocity: (3,) world velocity (m/s), zeros when unknown.
        length: cylinder length along z (metres); unused for gates.
    """

    name: str
    cls: str
    position: np.ndarray
    yaw: float = 0.0
    size: float = 1.5
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "velocity", np.asarray(self.velocity, dtype=float).reshape(3))
        object.__setattr__(self, "yaw", float(self.yaw))
        object.__setattr__(self, "size", float(self.size))
        object.__setattr__(self, "length", float(self.length))


@dataclass(frozen=True, eq=False)
class DroneKinematics:
    """Drone state in W: position (3,), quaternion x y z w (4,), velocity (3,), body rates (3,).

    Convention: ``angular_velocity`` is in the world frame (as PyBullet reports it).
    """

    position: np.ndarray
    quat_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "quat_xyzw", np.asarray(self.quat_xyzw, dtype=float).reshape(4))
        object.__setattr__(self, "velocity", np.asarray(self.velocity, dtype=float).reshape(3))
        object.__setattr__(
            self, "angular_velocity", np.asarray(self.angular_velocity, dtype=float).reshape(3)
        )

    @property
    def rpy(self) -> np.ndarray:
        """(3,) roll, pitch, yaw (rad)."""
        q = self.quat_xyzw
        n = float(np.sqrt(q @ q))
        if not np.isfinite(n) or n < 1e-9:
            return np.full(3, np.nan)
        x, y, z, w = (float(c) / n for c in q)
        # = Rotation.from_quat(q).as_euler("xyz") (R = Rz(yaw) Ry(pitch) Rx(roll)), without scipy's cost
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.array([roll, pitch, yaw])

    @property
    def yaw(self) -> float:
        return float(self.rpy[2])

    @classmethod
    def from_state(cls, state: Any) -> DroneKinematics:
        """Adapter from any drone-state object (e.g. ``datasets.synth.dynamics.DroneState``).

        Reads the first attribute present of: position ``position|pos|p``; orientation
        ``quat_xyzw|quat|q`` or ``T``/``T_W_B`` (4×4) or ``rpy`` or ``yaw``; velocity
        ``velocity|vel|v``; body rates ``angular_velocity|omega|w|ang_vel``, else ``(0, 0, yaw_rate)``.
        """
        if isinstance(state, DroneKinematics):
            return state

        def first(*names: str) -> Any:
            for n in names:
                v = getattr(state, n, None)
                if v is not None:
                    return v
            return None

        T = first("T_W_B", "T")
        pos = first("position", "pos", "p", "position_xyz")
        if pos is None and T is not None:
            pos = np.asarray(T)[:3, 3]
        if pos is None:
            raise TypeError(f"{type(state).__name__} has no position attribute")
        q = first("quat_xyzw", "quat", "q", "quaternion_xyzw")
        if q is None:
            if T is not None:
                q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
            elif first("rpy") is not None:
                q = Rotation.from_euler("xyz", np.asarray(first("rpy"), dtype=float)).as_quat()
            elif first("yaw") is not None:
                q = Rotation.from_euler("z", float(first("yaw"))).as_quat()
            else:
                q = np.array([0.0, 0.0, 0.0, 1.0])
        v = first("velocity", "vel", "v", "velocity_xyz")
        w = first("angular_velocity", "omega", "w", "ang_vel")
        if w is None and first("yaw_rate") is not None:
            w = np.array([0.0, 0.0, float(first("yaw_rate"))])
        return cls(pos, q, np.zeros(3) if v is None else v, np.zeros(3) if w is None else w)


def passage_heading(gate_yaw: float, reference: float) -> float:
    """The gate normal direction (``gate_yaw`` or ``gate_yaw + pi``) closest to ``reference`` (rad).

    Gate yaw is observable modulo pi (DESIGN.md); the passage direction is made continuous by
    choosing, of the two normals, the one nearer to the previous heading (or, at first, to the
    direction from the drone to the gate).
    """
    d = (gate_yaw - reference + np.pi) % (2 * np.pi) - np.pi  # in [-pi, pi)
    return float(reference + d - np.pi * np.sign(d) * (abs(d) > np.pi / 2))


@dataclass(frozen=True)
class GateCrossing:
    """The drone crossed a gate's plane between two positions.

    Attributes:
        point: (3,) world crossing point.
        lateral: offset from the gate centre along the gate plane, horizontal (m).
        vertical: offset from the gate centre, vertical (m).
        inside: whether the crossing point lies inside the opening (minus ``margin``).
        error: ``hypot(lateral, vertical)``: the gate tracking error (m).
    """

    point: np.ndarray
    lateral: float
    vertical: float
    inside: bool

    @property
    def error(self) -> float:
        return float(np.hypot(self.lateral, self.vertical))


def gate_crossing(
    p_prev: np.ndarray,
    p_now: np.ndarray,
    centre: np.ndarray,
    heading: float,
    size: float,
    margin: float = 0.0,
    centre_prev: np.ndarray | None = None,
) -> GateCrossing | None:
    """Did the drone cross the gate plane in the passage direction between two instants?

    Args:
        p_prev, p_now: (3,) drone positions in W.
        centre: (3,) gate centre in W now; ``centre_prev`` at the previous instant (default: the
            same). With both, the crossing is relative: a gate estimate that jumps past the drone
            (a range correction of a tracked gate) counts as crossed, as it was.
        heading: passage heading (rad), see :func:`passage_heading`.
        size: opening side (m); ``margin`` shrinks it on every side (e.g. the drone radius).

    Returns:
        A :class:`GateCrossing` when the drone went from behind the plane (negative side) to its
        front in the passage direction, else None.
    """
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    c1 = np.asarray(centre, float)
    c0 = c1 if centre_prev is None else np.asarray(centre_prev, float)
    s0 = float(d @ (np.asarray(p_prev, float) - c0))
    s1 = float(d @ (np.asarray(p_now, float) - c1))
    if not (s0 < 0.0 <= s1):
        return None
    f = s0 / (s0 - s1)
    p = np.asarray(p_prev, float) + f * (np.asarray(p_now, float) - np.asarray(p_prev, float))
    c = c0 + f * (c1 - c0)
    lat_dir = np.array([-d[1], d[0], 0.0])
    lat = float(lat_dir @ (p - c))
    vert = float(p[2] - c[2])
    h = size / 2 - margin
    return GateCrossing(p, lat, vert, bool(abs(lat) <= h and abs(vert) <= h))


def cylinder_distance(p: np.ndarray, cyl: ObjectEstimate) -> float:
    """Distance (m) from point ``p`` (3,) to the surface of a vertical cylinder (negative inside)."""
    base = cyl.position
    radial = float(np.hypot(p[0] - base[0], p[1] - base[1])) - cyl.size / 2
    dz = max(float(base[2] - p[2]), float(p[2] - base[2] - cyl.length), 0.0)
    if dz == 0.0:
        return radial
    return dz if radial <= 0.0 else float(np.hypot(radial, dz))


def nearest_obstacle(p: np.ndarray, estimates: Iterable[ObjectEstimate]) -> ObjectEstimate | None:
    """The cylinder whose surface is closest to ``p`` (3,), or None when there is none."""
    best, best_d = None, np.inf
    for e in estimates:
        if e.cls != "cylinder":
            continue
        d = cylinder_distance(p, e)
        if np.isnan(d):
            return e  # a NaN estimate must reach the watchdog, not be skipped
        if d < best_d:
            best, best_d = e, d
    return best


def build_observation(
    drone: DroneKinematics,
    target: ObjectEstimate,
    obstacle: ObjectEstimate | None,
    heading: float | None = None,
    scales: ObsScales = ObsScales(),
) -> np.ndarray:
    """The observation vector (``OBS_SIZE``,) float32 in the order of ``OBS_LAYOUT``.

    Args:
        drone: drone state in W.
        target: the current target: a gate (``cls == "gate"``) or the final target point.
        obstacle: the nearest obstacle, or None.
        heading: the gate's passage heading (rad); by default the gate normal nearest to the
            direction from the drone to the gate.
        scales: normalisation divisors.
    """
    s = scales
    is_gate = target.cls == "gate"
    rel_t = target.position - drone.position
    if is_gate:
        if heading is None:
            heading = passage_heading(target.yaw, float(np.arctan2(rel_t[1], rel_t[0])))
        head = (np.cos(heading), np.sin(heading))
        tsize = target.size / s.size
    else:
        head = (0.0, 0.0)
        tsize = 0.0
    if obstacle is not None:
        centre = obstacle.position + np.array([0.0, 0.0, obstacle.length / 2])
        rel_o = (centre - drone.position) / s.position
        osize, ovel, opresent = obstacle.size / s.size, obstacle.velocity / s.velocity, 1.0
    else:
        rel_o, osize, ovel, opresent = np.zeros(3), 0.0, np.zeros(3), 0.0
    obs = np.empty(OBS_SIZE)
    obs[0:3] = drone.position / s.position
    obs[3:6] = drone.rpy / s.angle
    obs[6:9] = drone.velocity / s.velocity
    obs[9:12] = drone.angular_velocity / s.angular_velocity
    obs[12:15] = rel_t / s.position
    obs[15] = tsize
    obs[16:18] = head
    obs[18] = 1.0 if is_gate else 0.0
    obs[19:22] = target.velocity / s.velocity
    obs[22:25] = rel_o
    obs[25] = osize
    obs[26:29] = ovel
    obs[29] = opresent
    return np.clip(obs, -OBS_CLIP, OBS_CLIP).astype(np.float32)


class TargetSequencer:
    """Which target the drone flies to: the gate, then the final target.

    It switches to the final target when the drone crosses the gate plane, in the passage
    direction, inside the opening. A crossing outside the opening is recorded in ``missed`` and the
    gate stays the target.

    Args:
        gate_name: name of the gate estimate to fly through (None: the first gate seen).
        final_target: (3,) world point, or the name of a ``"target"`` estimate.
        margin: shrinks the opening on every side for the "inside" test (m).
    """

    def __init__(self, gate_name: str | None, final_target: np.ndarray | str, margin: float = 0.0) -> None:
        self.gate_name = gate_name
        self.final_target = final_target
        self.margin = margin
        self.reset()

    def reset(self) -> None:
        self.passed: GateCrossing | None = None
        self.missed: list[GateCrossing] = []
        self.heading: float | None = None
        self._p_prev: np.ndarray | None = None
        self._g_prev: np.ndarray | None = None

    @property
    def phase(self) -> str:
        """``"gate"`` before the gate is passed, ``"final"`` after."""
        return "final" if self.passed is not None else "gate"

    def _gate(self, estimates: Sequence[ObjectEstimate]) -> ObjectEstimate | None:
        for e in estimates:
            if e.cls == "gate" and (self.gate_name is None or e.name == self.gate_name):
                return e
        return None

    def _final(self, estimates: Sequence[ObjectEstimate]) -> ObjectEstimate | None:
        if isinstance(self.final_target, str):
            for e in estimates:
                if e.name == self.final_target:
                    return e
            return None
        return ObjectEstimate("final_target", "target", np.asarray(self.final_target, float), size=0.0)

    def update(self, p_drone: np.ndarray, estimates: Sequence[ObjectEstimate]) -> ObjectEstimate | None:
        """Advance with the drone position (3,) and the latest estimates; returns the current
        target, or None when it is not among the estimates (a lost target)."""
        p = np.asarray(p_drone, dtype=float)
        if self.passed is None:
            gate = self._gate(estimates)
            if gate is None:
                self._p_prev = p
                return None
            ref = self.heading
            if ref is None:
                rel = gate.position - p
                ref = float(np.arctan2(rel[1], rel[0]))
            self.heading = passage_heading(gate.yaw, ref)
            finite = bool(np.all(np.isfinite(gate.position)))
            if self._p_prev is not None and finite:
                c = gate_crossing(
                    self._p_prev, p, gate.position, self.heading, gate.size, self.margin, self._g_prev
                )
                if c is not None:
                    if c.inside:
                        self.passed = c
                    else:
                        self.missed.append(c)
            self._p_prev = p
            self._g_prev = gate.position.copy() if finite else None
            if self.passed is None:
                return gate
        self._p_prev = p
        return self._final(estimates)


@dataclass(frozen=True, eq=False)
class Observed:
    """One observation and what it was built from."""

    obs: np.ndarray
    target: ObjectEstimate | None
    obstacle: ObjectEstimate | None
    phase: str
    heading: float | None


class ObservationBuilder:
    """Sequencer + nearest-obstacle selection + :func:`build_observation`, one call per step.

    ``observe`` returns ``Observed`` with ``obs`` full of NaN when the target is lost, so the
    caller (the watchdog) turns it into a safe command.
    """

    def __init__(self, sequencer: TargetSequencer, scales: ObsScales = ObsScales()) -> None:
        self.sequencer = sequencer
        self.scales = scales

    def reset(self) -> None:
        self.sequencer.reset()

    def observe(self, drone: DroneKinematics, estimates: Sequence[ObjectEstimate]) -> Observed:
        target = self.sequencer.update(drone.position, estimates)
        obstacle = nearest_obstacle(drone.position, estimates)
        phase = self.sequencer.phase
        if target is None:
            return Observed(np.full(OBS_SIZE, np.nan, np.float32), None, obstacle, phase, None)
        heading = self.sequencer.heading if phase == "gate" else None
        obs = build_observation(drone, target, obstacle, heading, self.scales)
        return Observed(obs, target, obstacle, phase, heading)
