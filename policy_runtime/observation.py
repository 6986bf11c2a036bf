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
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "OBS_CLIP",
    "OBS_LAYOUT",
    "OBS_LAYOUT_VERSION",
    "OBS_SIZE",
    "ObsScales",
    "DroneKinematics",
    "Crossings",
    "GateCrossing",
    "ObjectEstimate",
    "ObservationBuilder",
    "Observed",
    "TargetSequencer",
    "build_observation",
    "build_observations",
    "cylinder_distance",
    "cylinder_distances",
    "gate_crossing",
    "gate_crossings",
    "gate_frame_hits",
    "layout_string",
    "nearest_obstacle",
    "passage_heading",
    "passage_headings",
    "sequence_gate",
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


def passage_headings(gate_yaw: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The gate normal direction (``gate_yaw`` or ``gate_yaw + pi``) closest to ``reference``, for
    arrays of any (matching) shape (rad).

    Gate yaw is observable modulo pi (DESIGN.md); the passage direction is made continuous by
    choosing, of the two normals, the one nearer to the previous heading (or, at first, to the
    direction from the drone to the gate).
    """
    d = (gate_yaw - reference + np.pi) % (2 * np.pi) - np.pi  # in [-pi, pi)
    return reference + d - np.pi * np.sign(d) * (np.abs(d) > np.pi / 2)


def passage_heading(gate_yaw: float, reference: float) -> float:
    """:func:`passage_headings` of one gate (rad)."""
    return float(
        passage_headings(np.asarray(gate_yaw, dtype=np.float64), np.asarray(reference, dtype=np.float64))
    )


class Crossings(NamedTuple):
    """Gate-plane crossings of N drones between two instants (see :func:`gate_crossings`).

    Attributes:
        crossed: (N,) the drone went from behind the plane to its front in the passage direction.
        inside: (N,) crossed, and the crossing point lies inside the opening (minus the margin).
        point: (N, 3) world crossing point, and ``lateral``, ``vertical`` (N,) its offsets from
            the gate centre in the gate plane (m); meaningful where ``crossed``.
    """

    crossed: np.ndarray
    inside: np.ndarray
    point: np.ndarray
    lateral: np.ndarray
    vertical: np.ndarray


def gate_crossings(
    p_prev: np.ndarray,
    p_now: np.ndarray,
    centre: np.ndarray,
    heading: np.ndarray,
    size: np.ndarray,
    margin: float = 0.0,
    centre_prev: np.ndarray | None = None,
) -> Crossings:
    """Did N drones cross their gate's plane in the passage direction between two instants?

    Args:
        p_prev, p_now: (N, 3) drone positions in W (a NaN ``p_prev``: no crossing).
        centre: (N, 3) gate centres in W now; ``centre_prev`` at the previous instant (default: the
            same). With both, the crossing is relative: a gate estimate that jumps past the drone
            (a range correction of a tracked gate) counts as crossed, as it was.
        heading: (N,) passage headings (rad), see :func:`passage_headings`.
        size: (N,) opening sides (m); ``margin`` shrinks them on every side (e.g. the drone radius).
    """
    cos, sin = np.cos(heading), np.sin(heading)
    c1 = centre
    c0 = c1 if centre_prev is None else centre_prev
    s0 = cos * (p_prev[:, 0] - c0[:, 0]) + sin * (p_prev[:, 1] - c0[:, 1])
    s1 = cos * (p_now[:, 0] - c1[:, 0]) + sin * (p_now[:, 1] - c1[:, 1])
    crossed = (s0 < 0.0) & (s1 >= 0.0)
    if not crossed.any():  # the common case, answered without the rest
        zero = np.zeros_like(s0)
        return Crossings(crossed, crossed, p_now, zero, zero)
    f = np.divide(s0, s0 - s1, out=np.zeros_like(s0), where=crossed)[:, None]
    p = p_prev + f * (p_now - p_prev)
    rel = p - (c1 if centre_prev is None else c0 + f * (c1 - c0))
    lat = cos * rel[:, 1] - sin * rel[:, 0]
    vert = rel[:, 2]
    h = size / 2 - margin
    inside = crossed & (np.abs(lat) <= h) & (np.abs(vert) <= h)
    return Crossings(crossed, inside, p, lat, vert)


def gate_crossing(
    p_prev: np.ndarray,
    p_now: np.ndarray,
    centre: np.ndarray,
    heading: float,
    size: float,
    margin: float = 0.0,
    centre_prev: np.ndarray | None = None,
) -> GateCrossing | None:
    """:func:`gate_crossings` of one drone: a :class:`GateCrossing` when it went from behind the
    plane (negative side) to its front in the passage direction, else None (shapes (3,))."""
    x = gate_crossings(
        np.asarray(p_prev, float).reshape(1, 3),
        np.asarray(p_now, float).reshape(1, 3),
        np.asarray(centre, float).reshape(1, 3),
        np.array([heading], float),
        np.array([size], float),
        margin,
        None if centre_prev is None else np.asarray(centre_prev, float).reshape(1, 3),
    )
    if not x.crossed[0]:
        return None
    return GateCrossing(x.point[0], float(x.lateral[0]), float(x.vertical[0]), bool(x.inside[0]))


def cylinder_distances(
    p: np.ndarray, base: np.ndarray, diameter: np.ndarray, length: np.ndarray
) -> np.ndarray:
    """Distances (N, K) from points ``p`` (N, 3) to the surfaces of vertical cylinders with base
    centres ``base`` (N, K, 3), ``diameter`` and ``length`` (N, K) (negative inside; metres)."""
    rel = p[:, None, :] - base
    radial = np.hypot(rel[..., 0], rel[..., 1]) - diameter / 2
    dz = np.maximum(np.maximum(-rel[..., 2], rel[..., 2] - length), 0.0)  # outside the z span
    return np.where(dz == 0.0, radial, np.hypot(np.maximum(radial, 0.0), dz))


def cylinder_distance(p: np.ndarray, cyl: ObjectEstimate) -> float:
    """:func:`cylinder_distances` from one point ``p`` (3,) to one cylinder estimate (m)."""
    d = cylinder_distances(
        np.asarray(p, float).reshape(1, 3),
        cyl.position.reshape(1, 1, 3),
        np.array([[cyl.size]]),
        np.array([[cyl.length]]),
    )
    return float(d[0, 0])


def gate_frame_hits(
    p_G: np.ndarray,
    size: np.ndarray | float,
    bar_width: np.ndarray | float,
    depth: np.ndarray | float,
    radius: float,
) -> np.ndarray:
    """Do spheres of ``radius`` at ``p_G`` (..., 3), each in its gate's frame, touch the frame bars?

    The frame is the square ring between the opening (side ``size``) and the outer edge
    (``size + 2·bar_width``), ``depth`` thick along the gate normal x; ``size``, ``bar_width``,
    ``depth`` have the shape of ``p_G[..., 0]`` (or broadcast to it). Returns a bool array of it.
    """
    a = np.abs(p_G)
    x, ay, az = a[..., 0], a[..., 1], a[..., 2]
    half_depth = depth / 2
    near = x <= half_depth + radius
    if not near.any():  # every sphere clear of every gate plane
        return near
    h_in = size / 2
    h_out = h_in + bar_width
    dx = np.maximum(x - half_depth, 0.0)
    oy, oz = np.maximum(ay - h_out, 0.0), np.maximum(az - h_out, 0.0)
    # distance to the ring in the (y, z) plane: to the outer square from outside it, to the inner
    # edge from inside the opening, 0 within the bars (one term is 0 wherever the other is not)
    d_plane = np.hypot(oy, oz) + np.maximum(np.minimum(h_in - ay, h_in - az), 0.0)
    return near & (np.hypot(d_plane, dx) < radius)


def sequence_gate(
    heading: np.ndarray,
    p_prev: np.ndarray,
    g_prev: np.ndarray,
    p: np.ndarray,
    g: np.ndarray,
    gate_yaw: np.ndarray,
    size: np.ndarray,
    margin: float = 0.0,
) -> tuple[np.ndarray, Crossings]:
    """One step of N target sequencers whose gate is not passed yet: the passage headings (N,) and
    the crossings of the gate planes since the previous step.

    Args:
        heading: (N,) passage headings so far (NaN: none yet; then set from the direction drone →
            gate).
        p_prev, g_prev: (N, 3) drone and gate positions at the previous step (NaN rows: none).
        p, g: (N, 3) drone and gate positions now (a non-finite gate crosses nothing).
        gate_yaw, size: (N,) gate normal yaw (rad) and opening side (m); ``margin`` shrinks it.
    """
    ref = np.where(np.isnan(heading), np.arctan2(g[:, 1] - p[:, 1], g[:, 0] - p[:, 0]), heading)
    h = passage_headings(gate_yaw, ref)
    finite = np.isfinite(g).all(axis=1)
    p0 = np.where(finite[:, None], p_prev, np.nan)
    g0 = np.where(np.isnan(g_prev), g, g_prev)
    return h, gate_crossings(p0, p, g, h, size, margin, g0)


def nearest_obstacle(p: np.ndarray, estimates: Iterable[ObjectEstimate]) -> ObjectEstimate | None:
    """The cylinder whose surface is closest to ``p`` (3,), or None when there is none (the first
    NaN estimate wins: it must reach the watchdog, not be skipped)."""
    cyl = [e for e in estimates if e.cls == "cylinder"]
    if not cyl:
        return None
    d = cylinder_distances(
        np.asarray(p, float).reshape(1, 3),
        np.stack([e.position for e in cyl])[None],
        np.array([[e.size for e in cyl]]),
        np.array([[e.length for e in cyl]]),
    )[0]
    i = int(np.argmin(d))
    return cyl[i] if np.isnan(d[i]) or d[i] < np.inf else None


def build_observations(
    position: np.ndarray,
    rpy: np.ndarray,
    velocity: np.ndarray,
    angular_velocity: np.ndarray,
    target_position: np.ndarray,
    target_is_gate: np.ndarray,
    target_size: np.ndarray,
    target_heading: np.ndarray,
    target_velocity: np.ndarray,
    obstacle_position: np.ndarray,
    obstacle_size: np.ndarray,
    obstacle_length: np.ndarray,
    obstacle_velocity: np.ndarray,
    obstacle_present: np.ndarray,
    scales: ObsScales = ObsScales(),
) -> np.ndarray:
    """Observation vectors (N, ``OBS_SIZE``) float32 of N drones, in the order of ``OBS_LAYOUT``.

    Args:
        position, rpy, velocity, angular_velocity: (N, 3) drone state in W (rad, m/s, rad/s).
        target_position: (N, 3) gate centre or final target point; ``target_is_gate`` (N,) bool.
        target_size, target_heading: (N,) gate opening side (m) and passage heading (rad); unused
            (written 0) where the target is not a gate.
        target_velocity: (N, 3) world velocity of the target (m/s).
        obstacle_position: (N, 3) base centre of the nearest cylinder; ``obstacle_size`` (diameter),
            ``obstacle_length`` (N,) (m); ``obstacle_velocity`` (N, 3); all unused (written 0)
            where ``obstacle_present`` (N,) is False.
        scales: normalisation divisors.
    """
    s = scales
    gate = np.asarray(target_is_gate, bool)
    has = np.asarray(obstacle_present, bool)
    centre = np.array(obstacle_position, dtype=float)  # the axis midpoint
    centre[:, 2] += obstacle_length / 2
    obs = np.empty((len(position), OBS_SIZE))
    obs[:, 0:3] = position / s.position
    obs[:, 3:6] = rpy / s.angle
    obs[:, 6:9] = velocity / s.velocity
    obs[:, 9:12] = angular_velocity / s.angular_velocity
    obs[:, 12:15] = (target_position - position) / s.position
    obs[:, 15] = np.where(gate, target_size / s.size, 0.0)
    obs[:, 16] = np.where(gate, np.cos(target_heading), 0.0)
    obs[:, 17] = np.where(gate, np.sin(target_heading), 0.0)
    obs[:, 18] = gate
    obs[:, 19:22] = target_velocity / s.velocity
    obs[:, 22:25] = np.where(has[:, None], (centre - position) / s.position, 0.0)
    obs[:, 25] = np.where(has, obstacle_size / s.size, 0.0)
    obs[:, 26:29] = np.where(has[:, None], obstacle_velocity / s.velocity, 0.0)
    obs[:, 29] = has
    return np.minimum(np.maximum(obs, -OBS_CLIP), OBS_CLIP).astype(np.float32)  # NaN stays NaN


def build_observation(
    drone: DroneKinematics,
    target: ObjectEstimate,
    obstacle: ObjectEstimate | None,
    heading: float | None = None,
    scales: ObsScales = ObsScales(),
) -> np.ndarray:
    """:func:`build_observations` of one drone: the vector (``OBS_SIZE``,) float32.

    Args:
        drone: drone state in W.
        target: the current target: a gate (``cls == "gate"``) or the final target point.
        obstacle: the nearest obstacle, or None.
        heading: the gate's passage heading (rad); by default the gate normal nearest to the
            direction from the drone to the gate.
        scales: normalisation divisors.
    """
    is_gate = target.cls == "gate"
    if is_gate and heading is None:
        rel_t = target.position - drone.position
        heading = passage_heading(target.yaw, float(np.arctan2(rel_t[1], rel_t[0])))
    o = obstacle
    z3 = np.zeros((1, 3))
    obs = build_observations(
        drone.position[None],
        drone.rpy[None],
        drone.velocity[None],
        drone.angular_velocity[None],
        target.position[None],
        np.array([is_gate]),
        np.array([target.size]),
        np.array([heading if is_gate else 0.0], float),
        target.velocity[None],
        z3 if o is None else o.position[None],
        np.array([0.0 if o is None else o.size]),
        np.array([0.0 if o is None else o.length]),
        z3 if o is None else o.velocity[None],
        np.array([o is not None]),
        scales,
    )
    return obs[0]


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
            nan3 = np.full((1, 3), np.nan)
            h, x = sequence_gate(
                np.array([np.nan if self.heading is None else self.heading]),
                nan3 if self._p_prev is None else self._p_prev[None],
                nan3 if self._g_prev is None else self._g_prev[None],
                p[None],
                gate.position[None],
                np.array([gate.yaw]),
                np.array([gate.size]),
                self.margin,
            )
            self.heading = float(h[0])
            if x.crossed[0]:
                c = GateCrossing(x.point[0], float(x.lateral[0]), float(x.vertical[0]), bool(x.inside[0]))
                if c.inside:
                    self.passed = c
                else:
                    self.missed.append(c)
            self._p_prev = p
            self._g_prev = gate.position.copy() if bool(np.all(np.isfinite(gate.position))) else None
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
