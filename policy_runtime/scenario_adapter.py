"""The bridge from ``datasets.synth`` (scenarios, drone dynamics) and the perception stack to the
closed-loop simulator of :mod:`agilesight.policy_runtime.sim`.

- :func:`load_world` wraps ``datasets.synth.scenarios.make_scenario(name, rng)`` as a
  :class:`~agilesight.policy_runtime.sim.World`;
- :func:`load_dynamics` gives ``DroneModel().step`` of ``datasets.synth.dynamics``;
- :func:`make_perception` builds the ``truth`` / ``oracle`` / ``detector`` estimate source.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

import agilesight.vision.pose as pose
from agilesight.calib.camera import FisheyeCamera
from agilesight.datasets.synth import flight, render, scene
from agilesight.datasets.synth.dynamics import DroneModel
from agilesight.datasets.synth.scenarios import make_scenario
from agilesight.errors import AgilesightError, PolicyError, UsageError
from agilesight.geometry import R_B_C_FORWARD, T_from_pose7, invert_T, make_T
from agilesight.objects import GateSpec, cylinder_keypoints, gate_keypoints_seen_from
from agilesight.policy_runtime.observation import DroneKinematics, ObjectEstimate
from agilesight.policy_runtime.sim import SimObject
from agilesight.policy_runtime.tracks import estimates_from_tracks
from agilesight.tracking import MultiObjectTracker
from agilesight.tracking.pipeline import HintGate, object_sigma_px
from agilesight.vision.detect import Detector

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera
    from agilesight.vision.pose import CylinderResult, GateResult

__all__ = [
    "DetectorPerception",
    "OraclePerception",
    "ScenarioWorld",
    "load_dynamics",
    "load_world",
    "make_perception",
]


def _get(obj: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(obj, Mapping) and n in obj:
            return obj[n]
        v = getattr(obj, n, None)
        if v is not None:
            return v
    return default


def _as_T(x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape == (4, 4):
        return a
    if a.shape == (3,):
        return make_T(np.eye(3), a)
    if a.shape == (7,):
        return T_from_pose7(a)
    raise PolicyError(f"scenario pose of shape {a.shape}: expected 4×4, (3,) or a 7-number pose")


class ScenarioWorld:
    """A ``datasets.synth`` scenario seen as a :class:`~agilesight.policy_runtime.sim.World`."""

    def __init__(self, scenario: Any, name: str, model: Any) -> None:
        self.scenario = scenario
        self.name = name
        self.model = model
        self.objects: list[SimObject] = self._objects(scenario)
        gates = [o.name for o in self.objects if o.cls == "gate"]
        if not gates:
            raise PolicyError(f"scenario {name}: has no gate to fly through")
        self.gate_name = str(_get(scenario, "gate_name", default=gates[0]))
        # the scenario's ``duration`` is its nominal flight length (15 s); an episode gets twice that
        self.time_limit = 2.0 * float(_get(scenario, "duration", default=15.0))

    @staticmethod
    def _objects(scn: Any) -> list[SimObject]:
        items = _get(scn, "objects")
        if items is None:
            spec = _get(scn, "scene", "spec")
            items = list(_get(spec, "gates", default=[]) or []) + list(
                _get(spec, "cylinders", default=[]) or []
            )
        out = []
        for it in items:
            name = str(_get(it, "name"))
            cls = _get(it, "cls", "class_name", "kind")
            spec = _get(it, "spec")
            if cls is None:
                cls = "gate" if type(it).__name__.lower().startswith("gate") else "cylinder"
            cls = str(cls)
            if cls == "gate":
                size = float(_get(spec, "size", default=_get(it, "size", default=1.5)))
                bw = float(_get(spec, "bar_width", default=_get(it, "bar_width", default=GateSpec.bar_width)))
                depth = float(_get(spec, "depth", default=_get(it, "depth", default=GateSpec.depth)))
                out.append(SimObject(name, "gate", size, 1.0, bw, depth))
            elif cls == "cylinder":
                d = float(_get(spec, "diameter", default=_get(it, "diameter", default=0.1)))
                length = float(_get(spec, "length", default=_get(it, "length", default=1.0)))
                out.append(SimObject(name, "cylinder", d, length))
        return out

    def poses(self, t: float) -> Mapping[str, np.ndarray]:
        raw = self.scenario.object_poses(float(t))
        return {o.name: _as_T(raw[o.name]) for o in self.objects}

    def final_target(self, t: float) -> np.ndarray:
        scn = self.scenario
        fn = getattr(scn, "target_position", None) or getattr(scn, "final_target_at", None)
        if callable(fn):
            return np.asarray(fn(float(t)), dtype=float).reshape(3)
        tgt = _get(scn, "final_target", "target", "goal", "target_position")
        if tgt is None:
            raise PolicyError(f"scenario {self.name}: has no final target")
        return np.asarray(tgt, dtype=float).reshape(3)

    def initial_state(self) -> Any:
        """Hovering at the scenario's ``drone_start`` with heading ``drone_yaw``
        (``DroneModel.initial_state``)."""
        scn = self.scenario
        start = _get(scn, "drone_start", "start")
        if start is None:
            raise PolicyError(f"scenario {self.name}: has no drone_start")
        return self.model.initial_state(np.asarray(start, float), float(_get(scn, "drone_yaw", default=0.0)))

    @property
    def T_B_C(self) -> np.ndarray:
        """Camera mount of the drone model (``DroneModel.T_B_C``)."""
        T = getattr(self.model, "T_B_C", None)
        return make_T(R_B_C_FORWARD, [0.1, 0.0, 0.0]) if T is None else np.asarray(T, float)


def _model() -> Any:
    return DroneModel()


def load_world(name: str, rng: np.random.Generator) -> ScenarioWorld:
    """``make_scenario(name, rng)`` of ``datasets.synth.scenarios`` as a World (with its drone model)."""
    try:
        scn = make_scenario(name, rng)
    except AgilesightError as e:
        raise UsageError(f"--scenario {name}: {e}") from None
    return ScenarioWorld(scn, name, _model())


def load_dynamics() -> Callable[[], Callable[[Any, np.ndarray, float, float], Any]]:
    """A factory of fresh ``DroneModel().step`` callables ``(state, v_xyz, yaw, dt) -> state``: the
    heading turns toward the commanded yaw (rate-limited by the model)."""
    _model()

    def factory() -> Callable[[Any, np.ndarray, float, float], Any]:
        m = _model()
        return lambda s, v, yaw, dt: m.step(s, np.asarray(v, float), dt=float(dt), yaw=float(yaw))

    return factory


#: a confirmed track is written to the flight log while its last update is at most this old (s), as
#: ``agilesight track`` publishes (``TrackRunConfig.publish_coast``)
PUBLISH_COAST_S = 0.3


class _TrackedPerception:
    """Shared tail of the oracle and detector paths: pose results → world measurements → tracker →
    :class:`ObjectEstimate` list, refreshed at ``rate_hz`` (camera rate).

    Between frames the latest estimates are returned with the stamp of the frame they came from,
    so the watchdog sees their age. The stamp is that of the newest processed frame: perception is
    alive even when nothing is in view; objects out of view coast in the tracker until it deletes
    them (then the watchdog reports a lost target).
    """

    camera: Camera  # each subclass sets its own

    def __init__(self, world: ScenarioWorld, rng: np.random.Generator, rate_hz: float) -> None:
        self.pose = pose
        self.world = world
        self.rng = rng
        self.period = 1.0 / rate_hz
        self.T_B_C = world.T_B_C
        self.tracker = MultiObjectTracker()
        self._next = 0.0
        self._stamp: float | None = None
        self._est: list[ObjectEstimate] = []
        #: a FlightLogWriter the confirmed tracks are written to (``/estimates/<track>``, stamped
        #: ``t + log_t0`` s), as ``agilesight track`` writes them; None: not written
        self.log_writer: Any = None
        self.log_t0 = 0.0

    def __call__(
        self, t: float, drone: DroneKinematics, poses: Mapping[str, np.ndarray]
    ) -> tuple[list[ObjectEstimate], float | None]:
        if t + 1e-9 >= self._next:
            self._next += self.period
            T_W_B = make_T(Rotation.from_quat(drone.quat_xyzw).as_matrix(), drone.position)
            T_W_C = T_W_B @ self.T_B_C
            ms = self._measurements(t, T_W_C, poses)
            self._track(t, ms)
        return self._est, self._stamp

    def close(self) -> None:
        pass

    def _measurements(self, t: float, T_W_C: np.ndarray, poses: Mapping[str, np.ndarray]) -> list[Any]:
        raise NotImplementedError  # pragma: no cover

    def _solve(
        self,
        cls: str,
        uv: np.ndarray,
        size: float,
        length: float,
        T_W_C: np.ndarray,
        t: float,
        src: str,
        sigma_px: float,
    ) -> Any:
        R_W_C = T_W_C[:3, :3]
        r: GateResult | CylinderResult
        if cls == "gate":
            # upright: the gate's 4 DoF (x, y, z, yaw) with the camera attitude, as `agilesight track`
            r = self.pose.solve_gate(uv, self.camera, size=size, R_W_C=R_W_C, sigma_px=sigma_px, upright=True)
        else:
            r = self.pose.solve_cylinder(uv, self.camera, length=length, R_W_C=R_W_C, sigma_px=sigma_px)
        if not r.ok:
            return None
        return self.pose.to_world(r, T_W_C, stamp_ns=int(round(t * 1e9)), source=src)

    def _track(self, t: float, ms: list[Any]) -> None:
        tracks = self.tracker.update(t, ms)
        self._stamp = t
        if self.log_writer is not None:
            stamp = int(round((t + self.log_t0) * 1e9))
            for tr in tracks:
                if tr.is_confirmed and t - tr.last_update <= PUBLISH_COAST_S:
                    self.log_writer.estimate(stamp, tr.id, tr.T_W_O(), tr.pose_covariance())
        est = []
        # The gate to fly through is the gate track updated most recently (then: with most hits):
        # a track that lost its measurements to a newer one coasts on a stale velocity.
        gates = [tr for tr in tracks if getattr(tr, "class_name", "") == "gate" and tr.is_confirmed]
        best = max(gates, key=lambda tr: (tr.last_update, tr.hits), default=None)
        if best is not None:
            tracks = [best] + [tr for tr in tracks if tr is not best]
        for e in estimates_from_tracks(tracks):
            spec = next((o for o in self.world.objects if o.cls == e.cls), None)
            size = spec.size if spec is not None else e.size
            length = spec.length if spec is not None else e.length
            est.append(ObjectEstimate(e.name, e.cls, e.position, e.yaw, size, e.velocity, length))
        self._est = self._rename_gate(est)

    def _rename_gate(self, est: Sequence[ObjectEstimate]) -> list[ObjectEstimate]:
        """The sequencer looks for the scenario's gate name: give it to the first gate track (the
        best one, see :meth:`_track`)."""
        out = []
        renamed = False
        for e in est:
            if e.cls == "gate" and not renamed:
                g = ObjectEstimate(self.world.gate_name, "gate", e.position, e.yaw, e.size, e.velocity)
                out.append(g)
                renamed = True
            elif e.name == self.world.gate_name:  # another track the tracker happened to call so
                out.append(ObjectEstimate(f"{e.name}_other", e.cls, e.position, e.yaw, e.size, e.velocity))
            else:
                out.append(e)
        return out


class OraclePerception(_TrackedPerception):
    """True keypoints → fisheye pixels + Gaussian noise (``noise_px``) → ``solve_gate`` /
    ``solve_cylinder`` → ``to_world`` → ``MultiObjectTracker`` → estimates, at ``rate_hz``.

    A keypoint outside the image (2 px margin) is missing (NaN); objects with fewer than 2 visible
    keypoints are not measured.
    """

    def __init__(
        self,
        world: ScenarioWorld,
        rng: np.random.Generator,
        noise_px: float = 1.0,
        rate_hz: float = 30.0,
        camera: Camera | None = None,
    ) -> None:
        super().__init__(world, rng, rate_hz)
        self.noise_px = float(noise_px)
        self.camera = camera or FisheyeCamera.t265()

    def _measurements(self, t: float, T_W_C: np.ndarray, poses: Mapping[str, np.ndarray]) -> list[Any]:
        T_C_W = invert_T(T_W_C)
        ms = []
        for o in self.world.objects:
            T_W_O = poses[o.name]
            T_C_O = T_C_W @ T_W_O
            if o.cls == "gate":
                p_G_cam = (invert_T(T_W_O) @ np.append(T_W_C[:3, 3], 1.0))[:3]
                P_O = gate_keypoints_seen_from(p_G_cam, o.size)
            else:
                P_O = cylinder_keypoints(o.length)
            P_C = P_O @ T_C_O[:3, :3].T + T_C_O[:3, 3]
            vis = np.asarray(self.camera.visible(P_C, 2.0), dtype=bool)
            if vis.sum() < 2:
                continue
            uv = np.full((len(P_C), 2), np.nan)
            uv[vis] = self.camera.project(P_C[vis]) + self.rng.normal(0.0, self.noise_px, (int(vis.sum()), 2))
            m = self._solve(o.cls, uv, o.size, o.length, T_W_C, t, o.name, self.noise_px)
            if m is not None:
                ms.append(m)
        return ms


class DetectorPerception(_TrackedPerception):
    """Rendered fisheye frames (``datasets.synth`` renderer, the scene of ``flight_scene``) →
    ``vision.detect.Detector`` → pose solvers → tracker → estimates, at ``rate_hz``.

    Args:
        model: detector model folder or one-stage file (.pt / .onnx); None = the shipped detector.
        refiner, corners: its second stage and corner model as :meth:`Detector.load` takes them
            ("auto": the shipped refiner with the shipped detector, the shipped corner model with
            the shipped refiner; None: without; or a file).
        rate_hz: camera rate (15 Hz by default: rendering and detection dominate the run time).
        mono: render 8-bit grey frames as the T265 (the detector converts channels as it needs).
        sigma_px: keypoint noise assumed by the pose covariances, at least (a detection's own
            keypoint spreads when larger: :func:`agilesight.tracking.pipeline.object_sigma_px`).
        min_gate_range: gate measurements closer than this (m, camera to gate centre) get their
            covariance multiplied by ``close_gate_inflation``: closer, the shipped detector's corners
            drift (measured in case2: the gate centre came out 0.2–0.3 m too far and too high from
            1.8 m on, and the track's velocity then led the drone away from the gate), so they keep
            the track alive while its estimate coasts. Dropping them instead lets the tracker
            delete the gate in front of the drone.
        min_score: detection confidence thresholds (gate, cylinder), set when the detector was one
            stage and scored true poles 0.05–0.25 (gates 0.4–0.8); kept with the two-stage detector
            (93 % against 81 % in the detector loop, docs/experiments/policy.md); the tracker's M-of-N
            confirmation filters the odd false pole.
    """

    def __init__(
        self,
        world: ScenarioWorld,
        rng: np.random.Generator,
        model: str | None = None,
        rate_hz: float = 15.0,
        mono: bool = True,
        sigma_px: float = 1.5,
        min_gate_range: float = 2.0,
        close_gate_inflation: float = 25.0,
        min_score: tuple[float, float] = (0.25, 0.08),
        refiner: str | None = "auto",
        corners: str | None = "auto",
        track_hints: bool = False,
    ) -> None:
        super().__init__(world, rng, rate_hz)
        self.detector = Detector.load(model, refiner=refiner, corners=corners)
        self.camera = FisheyeCamera.t265()
        self._flight_scene = flight.flight_scene
        self.renderer = render.FisheyeRenderer(self.camera)
        self.light = render.Lighting()
        self.scene = scene.PyBulletScene()
        self.mono = mono
        self.sigma_px = sigma_px
        self.min_gate_range = float(min_gate_range)
        self.close_gate_inflation = float(close_gate_inflation)
        self.min_score = (float(min_score[0]), float(min_score[1]))
        self.detector.set_operating_point(conf=min(self.min_score))
        self.track_hints = bool(track_hints)
        self.hint_gate = HintGate() if self.track_hints else None
        self._app_seed = int(rng.integers(0, 2**31 - 1))

    def close(self) -> None:
        self.scene.close()

    def _measurements(self, t: float, T_W_C: np.ndarray, poses: Mapping[str, np.ndarray]) -> list[Any]:
        import cv2

        spec = self._flight_scene(self.world.scenario, float(t), np.random.default_rng(self._app_seed))
        self.scene.build(spec)
        frame = self.renderer.render(
            T_W_C, self.scene.client, self.light, background_rgb=spec.environment.sky_rgb
        )
        img = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY) if self.mono else frame.image[..., ::-1].copy()
        sizes = {o.cls: o for o in self.world.objects}
        # The course description says how many objects of each class exist: keep only that many
        # detections per class, best score first (a pole next to the gate, taken for a second gate,
        # would otherwise become a gate track the sequencer may pick).
        left = {c: sum(o.cls == c for o in self.world.objects) for c in sizes}
        hints = []
        if self.hint_gate is not None:
            g, c = sizes.get("gate"), sizes.get("cylinder")
            live = [tk for tk in self.tracker.tracks(t) if tk.is_confirmed]
            hints = self.hint_gate.hints(
                live, self.camera, invert_T(T_W_C), g.size if g else 1.5, c.length if c else 1.0
            )
        found = self.detector.detect(img, hints)
        if self.hint_gate is not None:
            self.hint_gate.observe(found)
        ms = []
        dets = sorted(
            (d for d in found if d.score >= self.min_score[min(int(d.class_id), 1)]),
            key=lambda d: -float(d.score),
        )
        for k, obj in enumerate(dets):
            cls = "gate" if obj.class_id == 0 else "cylinder"
            spec_o = sizes.get(cls)
            if spec_o is None or left[cls] <= 0:
                continue
            left[cls] -= 1
            kp = np.asarray(obj.keypoints, float)
            sigma = object_sigma_px(obj, self.sigma_px)  # the detector's own spreads, when it has them
            m = self._solve(cls, kp, spec_o.size, spec_o.length, T_W_C, t, f"detection_{k}", sigma)
            if m is None:
                continue
            if cls == "gate" and np.linalg.norm(m.z[:3] - T_W_C[:3, 3]) < self.min_gate_range:
                m = replace(m, R=m.R * self.close_gate_inflation)
            ms.append(m)
        return ms


def make_perception(
    kind: str,
    world: ScenarioWorld,
    rng: np.random.Generator,
    model: str | None = None,
    refiner: str | None = "auto",
    corners: str | None = "auto",
    track_hints: bool = False,
) -> Any:
    """None for ``truth`` (the simulator reads the true poses), :class:`OraclePerception` for
    ``oracle``, :class:`DetectorPerception` for ``detector`` (``model`` or the shipped detector,
    behind ``refiner`` / ``corners`` as :meth:`Detector.load` takes them; ``track_hints``: its second
    stage also handed where each confirmed track projects)."""
    if kind == "truth":
        return None
    if kind == "oracle":
        return OraclePerception(world, rng)
    if kind == "detector":
        return DetectorPerception(
            world, rng, model, refiner=refiner, corners=corners, track_hints=track_hints
        )
    raise UsageError(f"--perception: unknown mode {kind!r} (expected truth, oracle or detector)")
