"""Synthetic flight logs: fly a scenario on ground truth, render the fisheye camera, log it all.

:func:`simulate_flight` (pure numpy) flies the drone with the scripted planner and returns the
trajectory; :func:`render_flight` renders the camera along it and writes the MCAP log through
:class:`agilesight.flightlog.FlightLogWriter`: JPEG images stamped at exposure time (``fps``),
camera info, ``/tf_static`` body→camera, mocap poses of the drone and every object
(``mocap_rate``, optional Gaussian noise and latency), ``/cmd_vel``, and the true keypoints of
every frame on ``/truth/keypoints``.

With ``FlightConfig.lab`` the log is written the way a lab records one instead
(:func:`lab_profile` describes it): raw ``sensor_msgs/msg/Image`` frames on realsense-ros's
``/camera/fisheye1/image_raw``, each body as vicon_bridge's ``TransformStamped`` on
``/vicon/<body>/<body>`` with its marker frame away from the object frame (see :data:`LAB_T_O_M`),
received a few milliseconds after their stamps, and no camera info, ``/tf_static``, metadata,
commands or true keypoints: a log profile and a camera file (Kalibr) are what read it.

Convention: stamps are int64 nanoseconds from the flight's start (t = 0 → stamp
``t0_ns``); mocap latency means the pose stamped t is the true pose at t − latency.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.calib import Camera, FisheyeCamera
from agilesight.datasets.synth.dynamics import DroneModel, DroneState
from agilesight.datasets.synth.labels import label_objects
from agilesight.datasets.synth.planner import ScriptedPlanner
from agilesight.datasets.synth.randomize import random_appearance, random_color
from agilesight.datasets.synth.render import FisheyeRenderer, Lighting
from agilesight.datasets.synth.scenarios import Scenario, make_scenario
from agilesight.datasets.synth.scene import (
    CylinderObject,
    Environment,
    GateObject,
    PyBulletScene,
    SceneSpec,
)
from agilesight.errors import RenderError
from agilesight.flightlog import FlightLogWriter
from agilesight.geometry import T_from_pose7, interpolate_poses, pose7_from_T
from agilesight.objects import CylinderSpec, GateSpec

__all__ = [
    "FlightConfig",
    "FlightTrajectory",
    "ScenarioRenderer",
    "flight_scene",
    "lab_profile",
    "render_flight",
    "simulate_flight",
]


@dataclass(frozen=True)
class FlightConfig:
    """Settings of a synthetic flight log."""

    scenario: str = "case1"
    seed: int = 0
    gate_size: float = 1.5
    seconds: float | None = None
    mono: bool = False
    fps: float = 30.0
    mocap_rate: float = 100.0
    mocap_noise: float = 0.0
    mocap_latency: float = 0.0
    jpeg_quality: int = 90
    lab: bool = False
    sim_rate: float = 600.0
    cmd_rate: float = 50.0
    t0_ns: int = 1_000_000_000


@dataclass(frozen=True, eq=False)
class FlightTrajectory:
    """The simulated flight: ``t`` (N,) seconds, body poses ``T_W_B`` (N, 4, 4), velocities
    (N, 3), commands ``cmd_v`` (N, 3), and the planner's outcome."""

    t: np.ndarray
    T_W_B: np.ndarray
    v: np.ndarray
    cmd_v: np.ndarray
    cmd_yaw_rate: np.ndarray
    reached_target: bool
    passed_gate: bool

    def pose_at(self, t: np.ndarray) -> np.ndarray:
        """Body poses (M, 4, 4) at times ``t`` (interpolated; clamped to the flight)."""
        return interpolate_poses(np.atleast_1d(t), self.t, self.T_W_B)[0]


def simulate_flight(
    scenario: Scenario, seconds: float, model: DroneModel | None = None, sim_rate: float = 600.0
) -> FlightTrajectory:
    """Fly ``scenario`` for ``seconds`` with the scripted planner (pure numpy)."""
    model = model or DroneModel()
    planner = ScriptedPlanner(scenario)
    dt = 1.0 / sim_rate
    n = int(round(seconds * sim_rate)) + 1
    state: DroneState = model.initial_state(scenario.drone_start, scenario.drone_yaw)
    ts = np.arange(n) * dt
    T = np.empty((n, 4, 4))
    V = np.empty((n, 3))
    C = np.zeros((n, 3))
    W = np.zeros(n)
    for k in range(n):
        T[k] = state.T_W_B
        V[k] = state.v
        cmd, heading = planner.command(state, state.t)
        C[k] = model.clip_command(cmd)
        state = model.step(state, cmd, dt=dt, yaw=heading)
        W[k] = state.yaw_rate
    return FlightTrajectory(ts, T, V, C, W, planner.reached_target, planner.passed_gate)


def flight_scene(scenario: Scenario, t: float, rng: np.random.Generator):
    """The :class:`SceneSpec` of ``scenario`` at time ``t``; appearance drawn from ``rng`` (use a
    fresh Generator from the same seed for every frame so the appearance stays fixed)."""
    gates, cyls = [], []
    for o in scenario.objects:
        app = random_appearance(rng, 0.3)
        if o.cls == "gate":
            spec = GateSpec(size=o.size, bar_width=o.bar_width, depth=o.depth)
            gates.append(GateObject(o.name, o.T_W_O(t), spec, app, stand=False))
        else:
            cyls.append(CylinderObject(o.name, o.T_W_O(t), CylinderSpec(o.length, o.diameter), app))
    env = Environment(
        floor=random_appearance(rng, 1.0),
        floor_tile_m=float(rng.uniform(0.5, 2.0)),
        walls=True,
        wall=random_appearance(rng, 0.8),
        room_size=24.0,
        wall_height=5.0,
        sky_rgb=random_color(rng),
    )
    return SceneSpec(tuple(gates), tuple(cyls), (), env)


class ScenarioRenderer:
    """Camera images and true keypoints of a scenario at any time and camera pose (for logs and
    closed-loop flights). Appearance is fixed by ``seed``; holds one PyBullet client.

    Example::

        with ScenarioRenderer(scenario, seed=0, mono=True) as r:
            img, objects = r.render(t, model.T_W_C(state))
    """

    def __init__(
        self,
        scenario: Scenario,
        camera: Camera | None = None,
        seed: int = 0,
        mono: bool = False,
        noise_sigma: float = 2.0,
    ) -> None:
        self.scenario = scenario
        self.camera = camera if camera is not None else FisheyeCamera.t265()
        self.seed = int(seed)
        self.mono = bool(mono)
        self.noise_sigma = float(noise_sigma)
        self.renderer = FisheyeRenderer(self.camera)
        self.scene = PyBulletScene()
        self.lighting = Lighting()

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> ScenarioRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, t: float, T_W_C: np.ndarray) -> tuple[np.ndarray, list]:
        """``(image, objects)`` at time ``t`` from ``T_W_C``: a uint8 image (mono H×W, or BGR
        H×W×3 as OpenCV and the flight log want it) and the labelled :class:`KeypointObject` s."""
        import cv2

        spec = flight_scene(self.scenario, float(t), np.random.default_rng([self.seed, 1]))
        self.scene.build(spec)
        frame = self.renderer.render(
            T_W_C, self.scene.client, self.lighting, background_rgb=spec.environment.sky_rgb
        )
        objs = label_objects(spec, T_W_C, self.camera, frame, self.scene.body_of)
        img = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY) if self.mono else frame.image[..., ::-1]
        if self.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, 3, int(round(float(t) * 1e6))])
            img = np.clip(img + rng.normal(0.0, self.noise_sigma, img.shape), 0, 255).astype(np.uint8)
            img *= self.renderer.inside if img.ndim == 2 else self.renderer.inside[..., None]
        return np.ascontiguousarray(img), objs


#: Where a lab's mocap marker frame M sits in the object frame O, by class (``T_O_M``): a gate's
#: body on its top bar, turned 90° about z; a cylinder's on its top. The profile's ``T_M_O``
#: is the inverse.
LAB_T_O_M = {
    "gate": lambda o: _T(0.0, 0.0, o.size / 2.0 + 0.05, yaw=np.pi / 2.0),
    "cylinder": lambda o: _T(0.0, 0.0, o.length, yaw=0.0),
}
LAB_IMAGE_TOPIC = "/camera/fisheye1/image_raw"
_LAB_IMAGE_DELAY_NS = 6_000_000
_LAB_MOCAP_DELAY_NS = 2_000_000


def _T(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def _vicon_topic(name: str) -> str:
    return f"/vicon/{name}/{name}"


def lab_profile(scenario: Scenario, T_B_C: np.ndarray, camera_file: str) -> dict[str, Any]:
    """The log profile that reads a lab-style flight log of ``scenario`` (see the module doc)."""

    def seven(T: np.ndarray) -> list[float]:
        return [round(float(v), 12) + 0.0 for v in pose7_from_T(T)]

    objects = []
    for o in scenario.object_infos():
        entry: dict[str, Any] = {"name": o.name, "topic": _vicon_topic(o.name), "class": o.cls}
        if o.cls == "gate":
            entry["size"] = o.size
        else:
            entry.update(length=o.length, diameter=o.diameter)
        entry["T_M_O"] = seven(np.linalg.inv(LAB_T_O_M[o.cls](o)))
        objects.append(entry)
    return {
        "image_topic": LAB_IMAGE_TOPIC,
        "camera": camera_file,
        "T_B_C": seven(T_B_C),
        "drone": _vicon_topic("drone"),
        "objects": objects,
    }


def render_flight(
    out: Path,
    config: FlightConfig,
    camera: Camera | None = None,
    progress: Callable[[Iterable[Any], int], Iterable[Any]] | None = None,
) -> dict[str, Any]:
    """Simulate and render a flight; write the MCAP log to ``out`` (atomically).

    ``progress(iterable, total)`` wraps the image loop (e.g. a tqdm bar). Camera info is written
    with every image (as ROS drivers publish it).

    Returns a summary: ``out``, ``images``, ``seconds``, ``reached_target``, ``passed_gate``.

    Raises:
        RenderError: unknown scenario or an unwritable output.
    """
    camera = camera if camera is not None else FisheyeCamera.t265()
    scenario = make_scenario(config.scenario, np.random.default_rng([config.seed, 0]), config.gate_size)
    seconds = float(config.seconds if config.seconds is not None else scenario.duration)
    out = Path(out)
    if out.is_dir():
        raise RenderError(f"{out}: is a directory; --out wants a .mcap file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RenderError(f"{out.parent}: cannot create the output folder ({e.strerror})") from None
    model = DroneModel()
    traj = simulate_flight(scenario, seconds, model, config.sim_rate)

    def ns(t: float) -> int:
        return int(config.t0_ns + round(t * 1e9))

    try:
        writer = FlightLogWriter(out)
    except OSError as e:
        raise RenderError(f"{out}: cannot write ({e.strerror})") from None
    write = _write_lab if config.lab else _write_sim
    with writer as w, ScenarioRenderer(scenario, camera, config.seed, config.mono) as sr:
        n_images = write(w, sr, scenario, config, traj, model, ns, seconds, progress)
    return _summary(out, n_images, seconds, traj, scenario)


def _write_sim(w, sr, scenario, config, traj, model, ns, seconds, progress) -> int:
    """The simulator-style records of a flight (see the module doc); returns the image count."""
    t_img = np.arange(0.0, seconds + 1e-9, 1.0 / config.fps)
    t_moc = np.arange(0.0, seconds + 1e-9, 1.0 / config.mocap_rate)
    t_cmd = np.arange(0.0, seconds + 1e-9, 1.0 / config.cmd_rate)
    T_img = traj.pose_at(t_img)
    T_moc = traj.pose_at(np.maximum(t_moc - config.mocap_latency, 0.0))
    w.set_metadata(
        scenario=scenario.name,
        seed=config.seed,
        drone="drone",
        objects=scenario.object_infos(),
        extra={
            "generator": "agilesight.datasets.synth",
            "scenario_def": scenario.to_dict(),
            "reached_target": traj.reached_target,
            "passed_gate": traj.passed_gate,
            "mocap_noise": config.mocap_noise,
            "mocap_latency": config.mocap_latency,
            "mono": config.mono,
        },
    )
    w.camera_info(ns(0.0), sr.camera)
    w.tf_static(ns(0.0), parent="body", child="camera", T_parent_child=model.T_B_C)
    _write_sim_mocap(w, scenario, config, t_moc, T_moc, ns)
    for t in t_cmd:
        i = min(int(round(t * config.sim_rate)), len(traj.t) - 1)
        w.cmd_vel(ns(float(t)), traj.cmd_v[i], float(traj.cmd_yaw_rate[i]))
    for t in t_moc:
        i = min(int(round(max(float(t) - config.mocap_latency, 0.0) * config.sim_rate)), len(traj.t) - 1)
        w.twist(ns(float(t)), "drone", traj.v[i], [0.0, 0.0, float(traj.cmd_yaw_rate[i])])
    n = 0
    wrap = progress or (lambda it, total: it)
    for k, t in wrap(list(enumerate(t_img)), len(t_img)):
        img, objs = sr.render(float(t), T_img[k] @ model.T_B_C)
        st = ns(float(t))
        if k > 0:
            w.camera_info(st, sr.camera)
        w.image(st, img, quality=config.jpeg_quality)
        w.keypoints(st, objs)
        n += 1
    return n


def _write_sim_mocap(w, scenario, config, t_moc, T_moc, ns) -> None:
    """Mocap poses of the drone (``T_moc``, at ``t_moc``) and of every object, with the
    configured latency and Gaussian noise."""
    noise_rng = np.random.default_rng([config.seed, 2])

    def noisy(T: np.ndarray) -> np.ndarray:
        if config.mocap_noise <= 0:
            return T
        p7 = pose7_from_T(T)
        p7[:3] += noise_rng.normal(0.0, config.mocap_noise, 3)
        p7[3:6] += noise_rng.normal(0.0, config.mocap_noise / 2.0, 3)  # ≈ σ rad for σ m at 1 m
        return T_from_pose7(p7)

    for k, t in enumerate(t_moc):
        st = ns(float(t))
        w.pose(st, noisy(T_moc[k]), name="drone")
        for name, T_o in scenario.object_poses(max(float(t) - config.mocap_latency, 0.0)).items():
            w.pose(st, noisy(T_o), name=name)


def _summary(out: Path, n_images: int, seconds: float, traj: FlightTrajectory, scenario: Scenario) -> dict:
    return {
        "out": str(out),
        "images": n_images,
        "seconds": seconds,
        "reached_target": bool(traj.reached_target),
        "passed_gate": bool(traj.passed_gate),
        "scenario": scenario.name,
    }


def _write_lab(w, sr, scenario, config, traj, model, ns, seconds, progress) -> int:
    """The lab-style records of a flight (see the module doc); returns the image count."""
    t_moc = np.arange(0.0, seconds + 1e-9, 1.0 / config.mocap_rate)
    t_img = np.arange(0.0, seconds + 1e-9, 1.0 / config.fps)
    T_moc = traj.pose_at(np.maximum(t_moc - config.mocap_latency, 0.0))
    T_img = traj.pose_at(t_img)
    noise_rng = np.random.default_rng([config.seed, 2])
    T_O_M = {o.name: LAB_T_O_M[o.cls](o) for o in scenario.object_infos()}

    def body(T: np.ndarray) -> np.ndarray:
        if config.mocap_noise <= 0:
            return T
        T = T.copy()
        T[:3, 3] += noise_rng.normal(0.0, config.mocap_noise, 3)
        return T

    for k, t in enumerate(t_moc):
        st = ns(float(t))
        w.transform(
            st, body(T_moc[k]), _vicon_topic("drone"), child="drone", log_time_ns=st + _LAB_MOCAP_DELAY_NS
        )
        for name, T_o in scenario.object_poses(max(float(t) - config.mocap_latency, 0.0)).items():
            w.transform(
                st,
                body(T_o @ T_O_M[name]),
                _vicon_topic(name),
                child=name,
                log_time_ns=st + _LAB_MOCAP_DELAY_NS,
            )
    n = 0
    wrap = progress or (lambda it, total: it)
    for k, t in wrap(list(enumerate(t_img)), len(t_img)):
        img, _ = sr.render(float(t), T_img[k] @ model.T_B_C)
        st = ns(float(t))
        w.raw_image(
            st,
            img,
            LAB_IMAGE_TOPIC,
            frame_id="camera_fisheye1_optical_frame",
            log_time_ns=st + _LAB_IMAGE_DELAY_NS,
        )
        n += 1
    return n
