"""The end-to-end main job: render a flight, run detector → pose → tracker → policy over it,
evaluate against the mocap truth, and write a report and a rerun recording.

Stages and the files they leave in the output folder:

1. ``flight.mcap`` — a synthetic flight (``agilesight data flight``): fisheye images, camera info,
   extrinsics, mocap truth at 100 Hz, true keypoints.
2. ``tracks.mcap`` — the shipped detector → IPPE pose → EKF tracker over every image
   (``agilesight track``), with the policy runtime in the same loop: at each frame the planner
   (the shipped PPO policy; ``--planner apf`` for the potential field) turns the confirmed
   tracks and the drone's state into a velocity command, written to ``/cmd_vel`` beside
   ``/estimates/<track>`` and ``/detections``.
3. ``report.md`` + ``*.png`` — pose error per object against the mocap truth, beside the paper's
   figures (``agilesight eval``).
4. ``demo.rrd`` — the rerun recording of all of it (``agilesight view``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.app.viewer import error_series, write_recording
from agilesight.datasets.synth.flight import FlightConfig, render_flight
from agilesight.errors import TrackingError
from agilesight.fileio import atomic_write_text, json_dumps
from agilesight.flightlog import FlightLog
from agilesight.policy_runtime.fly import make_planner
from agilesight.policy_runtime.loop import ControlLoop
from agilesight.policy_runtime.observation import DroneKinematics, ObservationBuilder, TargetSequencer
from agilesight.policy_runtime.tracks import estimates_from_tracks
from agilesight.tracking.eval_report import flight_tables, plot_flight_errors
from agilesight.tracking.evaluation import FlightEvaluation, evaluate_flight
from agilesight.tracking.pipeline import TrackRunConfig, run_tracking

__all__ = ["DemoConfig", "DemoResult", "PolicyReplay", "run_demo"]


@dataclass(frozen=True)
class DemoConfig:
    """Settings of ``agilesight demo``.

    Attributes:
        scenario: flight scenario (``agilesight data flight --scenario``).
        seed: scenario seed.
        seconds: flight length (s); None = the scenario's own duration.
        model: detector model (None = the one shipped in the package).
        oracle_noise: use the true keypoints plus this pixel noise instead of the detector.
        planner: ``apf``, ``policy`` (the shipped policy) or ``policy:PATH``.
        image_stride: log every N-th image into the rerun recording.
        track_hints: also hand the detector's second stage where each confirmed track projects.
        mono: render the flight's frames 8-bit grey, as the T265 gives them (and as the shipped
            detector's training renders and ``agilesight fly`` are); False: colour frames.
    """

    scenario: str = "real2"
    seed: int = 0
    seconds: float | None = 10.0
    model: str | None = None
    oracle_noise: float | None = None
    planner: str = "policy"
    image_stride: int = 1
    track_hints: bool = False
    mono: bool = True


@dataclass(frozen=True)
class DemoResult:
    """What the demo wrote and measured."""

    out: Path
    flight: Path
    tracks: Path
    report: Path
    recording: Path
    evaluation: dict
    commands: dict
    timings: dict = field(default_factory=dict)
    table: str = ""


class PolicyReplay:
    """The policy runtime inside the tracking loop: tracks + drone state → velocity command.

    Called once per frame with the tracker's output; runs the control loop's watchdog (stale
    perception, lost target, NaN → brake/hover) and writes every command to the track log's
    ``/cmd_vel``. The drone's state comes from the flight's mocap (velocity by central
    differences).
    """

    def __init__(self, flight: Any, planner: str = "policy") -> None:

        scen = flight.metadata.get("scenario_def", {}) or {}
        target = np.asarray(scen.get("target", [0.0, 0.0, 1.0]), dtype=float)

        plan = make_planner(planner)  # apf, policy (the shipped one) or policy:PATH
        self.loop = ControlLoop(plan, ObservationBuilder(TargetSequencer(None, target)), rate_hz=30.0)
        self.drone = flight.poses[flight.drone]
        self._t_s = self.drone.t
        self._p = self.drone.positions_xyz
        self._v = np.gradient(self._p, self._t_s, axis=0)
        self.sizes = {o.cls: (o.size if o.cls == "gate" else o.diameter) for o in flight.objects}
        self.commands: list[tuple[int, np.ndarray, float, str]] = []
        self._last_perception: float | None = None

    def _kinematics(self, stamp_ns: int):

        T, _ = self.drone.interpolate(np.array([stamp_ns], dtype=np.int64))
        t = stamp_ns * 1e-9
        v = np.array([np.interp(t, self._t_s, self._v[:, k]) for k in range(3)])
        q = Rotation.from_matrix(T[0, :3, :3]).as_quat()
        return DroneKinematics(T[0, :3, 3], q, v, np.zeros(3))

    def __call__(self, frame: Any, writer: Any) -> None:

        stamp = int(frame.stamp_ns)
        t = stamp * 1e-9
        tracks = [tk for tk in (frame.tracks or []) if tk.is_confirmed]
        if frame.measurements:
            self._last_perception = t
        est = estimates_from_tracks(tracks, sizes=self.sizes)
        cmd = self.loop.step(t, self._kinematics(stamp), est, self._last_perception)
        writer.cmd_vel(stamp, cmd.v_xyz, cmd.yaw_rate)
        self.commands.append((stamp, np.asarray(cmd.v_xyz, dtype=float), float(cmd.yaw_rate), cmd.reason))

    def summary(self) -> dict:
        safe = sum(1 for c in self.commands if c[3])
        speeds = [float(np.linalg.norm(c[1])) for c in self.commands]
        reasons: dict[str, int] = {}
        for c in self.commands:
            if c[3]:
                k = c[3].split(" (")[0]
                reasons[k] = reasons.get(k, 0) + 1
        return {
            "commands": len(self.commands),
            "safe_commands": safe,
            "safe_reasons": reasons,
            "speed_mean": float(np.mean(speeds)) if speeds else 0.0,
            "speed_max": float(np.max(speeds)) if speeds else 0.0,
        }


def run_demo(
    out: str | Path,
    config: DemoConfig | None = None,
    progress: Callable[[Iterable[Any], str, int | None], Iterable[Any]] | None = None,
    log: Callable[[str], None] = print,
) -> DemoResult:
    """Run the whole pipeline into ``out`` (created); see the module docstring for the stages."""

    c = config or DemoConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    flight_path, tracks_path = out / "flight.mcap", out / "tracks.mcap"

    t0 = time.perf_counter()
    log(f"[1/4] rendering flight '{c.scenario}' (seed {c.seed}) → {flight_path}")
    summary = render_flight(
        flight_path, FlightConfig(scenario=c.scenario, seed=c.seed, seconds=c.seconds, mono=c.mono)
    )
    timings["render_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    flight = FlightLog.read(flight_path)
    replay = PolicyReplay(flight, c.planner)
    source = "oracle keypoints" if c.oracle_noise is not None else "detector"
    log(f"[2/4] {source} → pose → tracker → {c.planner} planner → {tracks_path}")
    result = run_tracking(
        flight_path,
        tracks_path,
        TrackRunConfig(model=c.model, oracle_noise_px=c.oracle_noise, seed=c.seed, track_hints=c.track_hints),
        progress=progress,
        on_frame=replay,
    )
    timings["track_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log(f"[3/4] evaluating against the mocap truth → {out / 'report.md'}")
    tracks = FlightLog.read(tracks_path)
    ev: FlightEvaluation | None = None
    try:
        found = evaluate_flight(flight, tracks)
    except TrackingError as e:  # e.g. the detector found nothing to track: say so in the report
        pngs, table = [], f"No pose error to report: {e}."
    else:
        ev = found
        pngs = plot_flight_errors(found, out)
        table = flight_tables(found)
    timings["eval_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rrd = out / "demo.rrd"
    log(f"[4/4] writing the rerun recording → {rrd}")
    write_recording(
        flight, rrd, tracks=tracks, errors=error_series(flight, tracks), image_stride=c.image_stride
    )
    timings["view_s"] = time.perf_counter() - t0

    commands = replay.summary()
    evaluation = ev.to_dict() if ev is not None else {"objects": {}, "error": table}
    report = out / "report.md"
    atomic_write_text(report, _report(c, summary, result.to_dict(), commands, table, pngs, timings))
    atomic_write_text(
        out / "demo.json",
        json_dumps(
            {
                "config": asdict(c),
                "flight": summary,
                "tracking": result.to_dict(),
                "commands": commands,
                "evaluation": evaluation,
                "timings": timings,
            }
        )
        + "\n",
    )
    return DemoResult(out, flight_path, tracks_path, report, rrd, evaluation, commands, timings, table)


def _report(
    c: DemoConfig, flight: dict, tracking: dict, commands: dict, table: str, pngs: list[Path], timings: dict
) -> str:
    src = (
        f"true keypoints + {c.oracle_noise} px noise"
        if c.oracle_noise is not None
        else "the shipped detector"
    )
    written = ", ".join(f"{k} ({v})" for k, v in tracking.get("tracks", {}).items()) or "none"
    lines = [
        "# agilesight demo",
        "",
        f"Scenario `{c.scenario}`, seed {c.seed}: {flight.get('images', '?')} fisheye images over "
        f"{flight.get('seconds', 0):.1f} s; the scripted drone passed the gate: {flight.get('passed_gate')}, "
        f"reached the target: {flight.get('reached_target')}.",
        "",
        f"Keypoints from {src} → IPPE pose → EKF tracker → {c.planner} planner.",
        "",
        "## Pose error against the mocap truth",
        "",
        table.strip(),
        "",
        "## Pipeline",
        "",
        "| stage | figure |",
        "|---|---|",
        f"| frames processed | {tracking.get('frames')} |",
        f"| keypoint objects | {tracking.get('keypoint_objects')} |",
        f"| pose measurements to the tracker | {tracking.get('measurements')} |",
        f"| pose failures | {sum(tracking.get('pose_failures', {}).values())} |",
        f"| tracks written (estimates) | {written} |",
        f"| velocity commands | {commands['commands']} (safe/hover: {commands['safe_commands']}) |",
        f"| command speed mean / max (m/s) | {commands['speed_mean']:.2f} / {commands['speed_max']:.2f} |",
        "",
        "Timings (s): " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in timings.items()) + ".",
        "",
    ]
    if pngs:
        lines += ["## Per-frame errors", ""] + [f"![{p.stem}]({p.name})" for p in pngs] + [""]
    lines += ["Open the recording with `rerun demo.rrd`.", ""]
    return "\n".join(lines)
