"""``agilesight fly`` as a library function: cases × episodes of closed-loop flight, summarised.

``fly(FlyOptions(...)) -> FlyResult``; :func:`format_table` prints it beside the AgilePilot paper's
Tables I (success rate) and II (time to complete, tracking error); :func:`result_json` gives the
``{"cases": {CASE: {"success_rate", "time_mean", "tracking_error_mean"}}}`` of DESIGN.md.
"""

from __future__ import annotations

import contextlib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.datasets.synth.scenarios import SCENARIOS
from agilesight.errors import PolicyError, UsageError
from agilesight.flightlog import FlightLogWriter, ObjectInfo
from agilesight.geometry import make_T
from agilesight.policy_runtime.apf import ApfPlanner
from agilesight.policy_runtime.loop import ControlLoop, PolicyPlanner
from agilesight.policy_runtime.observation import ObservationBuilder, TargetSequencer
from agilesight.policy_runtime.policy import load_policy
from agilesight.policy_runtime.scenario_adapter import load_dynamics, load_world, make_perception
from agilesight.policy_runtime.sim import CaseSummary, EpisodeResult, SimConfig, run_episode, summarise
from agilesight.policy_runtime.sinks import FlightLogSink
from agilesight.progress import progress
from agilesight.vision.detect import shipped_model_path

__all__ = [
    "CASES",
    "PAPER_SUCCESS_DRL",
    "PAPER_TIME",
    "FlyOptions",
    "FlyResult",
    "SHIPPED_POLICY",
    "fly",
    "format_table",
    "make_planner",
    "known_scenarios",
    "parse_scenarios",
    "result_json",
]

CASES: tuple[str, ...] = ("case1", "case2", "case3", "case4", "case5")
#: The paper's Table I, DRL (AgilePilot) success rates per case.
PAPER_SUCCESS_DRL: dict[str, float] = {"case1": 1.0, "case2": 1.0, "case3": 0.9, "case4": 0.8, "case5": 0.8}
#: The paper's Table II, typical time to complete (s): DRL about 5 s, APF about 15 s.
PAPER_TIME: dict[str, float] = {"policy": 5.0, "apf": 15.0}
#: Log time of the episode start (s): a zero stamp would read as "unset" in a flight log.
LOG_T0_S: float = 1.0
#: The PPO policy shipped inside the package (``agilesight policy train``; see models/POLICY_CARD.md).
SHIPPED_POLICY: Path = Path(__file__).resolve().parent / "models" / "policy.zip"


def known_scenarios() -> tuple[str, ...]:
    """``datasets.synth.scenarios.SCENARIOS``: case1..case5, real1..real3, random."""
    return tuple(SCENARIOS)


def parse_scenarios(text: str) -> tuple[str, ...]:
    """``case3`` / ``case1,real2`` / ``case1..case5`` / ``all`` (the five paper cases) → names.

    Raises:
        UsageError: an unknown name (the message lists the known ones).
    """
    t = text.strip()
    if t in ("all", "case1..case5"):
        return CASES
    if ".." in t and "," not in t:
        a, _, b = t.partition("..")
        if a in CASES and b in CASES and CASES.index(a) <= CASES.index(b):
            return CASES[CASES.index(a) : CASES.index(b) + 1]
    names = tuple(s.strip() for s in t.split(",") if s.strip())
    known = known_scenarios()
    bad = [n for n in names if n not in known]
    if bad or not names:
        name = bad[0] if bad else t
        raise UsageError(f"--scenario: unknown scenario {name!r} (expected one of {', '.join(known)} or all)")
    return names


@dataclass(frozen=True)
class FlyOptions:
    """What ``agilesight fly`` was asked for."""

    scenarios: tuple[str, ...]
    planner: str = "apf"
    perception: str = "truth"
    episodes: int = 15
    seed: int = 0
    rate_hz: float = 40.0
    time_limit: float | None = None
    log_path: str | None = None
    model: str | None = None
    #: the detector's second stage and corner model (as ``Detector.load`` takes them: "auto" = the
    #: shipped refiner with the shipped detector and the shipped corner model with the shipped
    #: refiner, None = without, or a file)
    refiner: str | None = "auto"
    corners: str | None = "auto"
    #: hand the detector's second stage where each confirmed track projects (``--perception detector``)
    track_hints: bool = False


@dataclass
class FlyResult:
    """Per-case summaries and every episode."""

    options: FlyOptions
    planner_kind: str
    cases: dict[str, CaseSummary] = field(default_factory=dict)
    episodes: dict[str, list[EpisodeResult]] = field(default_factory=dict)


def make_planner(spec: str) -> Any:
    """``apf`` → :class:`ApfPlanner`; ``policy[:PATH]`` → :class:`PolicyPlanner` over ``load_policy``."""
    if spec == "apf":
        return ApfPlanner()
    if spec == "policy":
        if not SHIPPED_POLICY.is_file():
            raise PolicyError(
                "--planner policy: no policy ships with this install "
                f"({SHIPPED_POLICY.name} not found in agilesight/policy_runtime/models); "
                "pass a trained one as --planner policy:PATH"
            )
        return PolicyPlanner(load_policy(SHIPPED_POLICY))
    if spec.startswith("policy:"):
        path = spec[len("policy:") :]
        if not path:
            raise UsageError("--planner policy:PATH needs a path")
        return PolicyPlanner(load_policy(path))
    raise UsageError(f"--planner: unknown planner {spec!r} (expected apf, policy or policy:PATH)")


def _episode_rng(seed: int, case: str, k: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(case.encode()), int(k)])


def fly(opts: FlyOptions) -> FlyResult:
    """Run every case's episodes (see :mod:`agilesight.policy_runtime.sim` for the outcome rules)."""

    if opts.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {opts.episodes}")
    if not 30.0 <= opts.rate_hz <= 50.0:
        raise UsageError(f"--rate must lie in [30, 50] Hz, got {opts.rate_hz}")
    if opts.time_limit is not None and opts.time_limit <= 0:
        raise UsageError(f"--time-limit must be > 0, got {opts.time_limit}")
    for opt, v in (("--refiner", opts.refiner), ("--corners", opts.corners)):
        if v != "auto" and opts.perception != "detector":
            raise UsageError(f"{opt}: only with --perception detector")
        if v not in ("auto", None) and not Path(v).is_file():
            raise UsageError(f"{opt} {v}: file not found")
    if opts.perception == "detector" and opts.model is None:
        shipped_model_path()  # one line (VisionError) when no detector ships and no --model is given
    if opts.log_path is not None:
        lp = Path(opts.log_path)
        if lp.is_dir():
            raise UsageError(f"--log {lp}: is a directory; it wants a .mcap file")
        if not lp.parent.is_dir():
            raise UsageError(f"--log {lp}: folder {lp.parent} not found")
    planner = make_planner(opts.planner)
    dynamics_factory = load_dynamics()
    res = FlyResult(opts, getattr(planner, "name", "planner"))
    cfg = SimConfig(rate_hz=opts.rate_hz, time_limit=opts.time_limit)
    jobs = [(c, k) for c in opts.scenarios for k in range(opts.episodes)]
    for case, k in progress(jobs, desc="fly", total=len(jobs)):
        rng = _episode_rng(opts.seed, case, k)
        world = load_world(case, rng)
        perception = make_perception(
            opts.perception, world, rng, opts.model, opts.refiner, opts.corners, opts.track_hints
        )
        seq = TargetSequencer(world.gate_name, world.final_target(0.0))
        sinks: list[Any] = []
        with contextlib.ExitStack() as stack:
            if perception is not None:
                stack.callback(perception.close)
            writer = None
            if opts.log_path and not res.episodes and k == 0:
                writer = stack.enter_context(_open_log(opts.log_path, case, opts.seed, world))
                sinks.append(FlightLogSink(writer, t0_s=LOG_T0_S))
                if perception is not None:  # the tracks the planner flew on, as `agilesight track` logs them
                    perception.log_writer, perception.log_t0 = writer, LOG_T0_S
            loop = ControlLoop(planner, ObservationBuilder(seq), sinks, rate_hz=opts.rate_hz)
            r = run_episode(world, loop, dynamics_factory(), perception, cfg, record=writer is not None)
            if writer is not None:
                _log_truth(writer, world, r)
        res.episodes.setdefault(case, []).append(r)
    for case, eps in res.episodes.items():
        res.cases[case] = summarise(eps)
    return res


def _open_log(path: str, case: str, seed: int, world: Any) -> Any:
    w = FlightLogWriter(path)
    objs = [
        ObjectInfo(
            o.name,
            o.cls,
            size=o.size if o.cls == "gate" else 1.5,
            length=o.length,
            diameter=o.size if o.cls == "cylinder" else 0.1,
        )
        for o in world.objects
    ]
    w.set_metadata(scenario=case, seed=seed, drone="drone", objects=objs)
    return w


def _log_truth(writer: Any, world: Any, r: EpisodeResult) -> None:
    """Drone and object truth poses at the control ticks of a recorded episode."""
    for t, p, q in zip(r.times, r.positions, r.quats_xyzw, strict=True):
        stamp = int(round((t + LOG_T0_S) * 1e9))
        R = Rotation.from_quat(q).as_matrix() if np.all(np.isfinite(q)) else np.eye(3)
        writer.pose(stamp, make_T(R, p), name="drone")
        for name, T in world.poses(t).items():
            writer.pose(stamp, T, name=name)


def result_json(res: FlyResult) -> dict[str, Any]:
    """The ``fly`` JSON of DESIGN.md (plus episodes, outcomes, each episode's result and the paper's
    figures)."""
    cases = {}
    for case, s in res.cases.items():
        cases[case] = {
            "success_rate": s.success_rate,
            "time_mean": s.time_mean,
            "tracking_error_mean": s.tracking_error_mean,
            "episodes": s.episodes,
            "outcomes": s.outcomes,
            "watchdog_events": s.watchdog_events,
            "paper_success_rate_drl": PAPER_SUCCESS_DRL.get(case),
            # each episode: what ended it (a collision names the object hit), for finding the failures
            "per_episode": [
                {
                    "episode": k,
                    "outcome": e.outcome,
                    "time": float(e.time),
                    "gate_passed": bool(e.gate_passed),
                    "tracking_error": None if e.tracking_error is None else float(e.tracking_error),
                    "min_obstacle_distance": float(e.min_obstacle_distance),
                    "watchdog_events": int(e.watchdog_events),
                }
                for k, e in enumerate(res.episodes.get(case, []))
            ],
        }
    o = res.options
    return {
        "planner": o.planner,
        "perception": o.perception,
        "seed": o.seed,
        "rate_hz": o.rate_hz,
        "cases": cases,
    }


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f} %"


def _num(x: float | None, unit: str) -> str:
    return "—" if x is None else f"{x:.2f} {unit}"


def format_table(res: FlyResult) -> str:
    """Per-case table beside the paper's Tables I and II."""
    o = res.options
    kind = "apf" if res.planner_kind == "apf" else "policy"
    paper_t = PAPER_TIME[kind]
    lines = [
        f"planner {o.planner}, perception {o.perception}, {o.episodes} episodes per case, seed {o.seed}",
        "",
        f"{'case':6s} {'success':>8s} {'paper DRL':>10s} {'paper APF':>18s} "
        f"{'time':>9s} {'paper':>7s} {'gate err':>9s}  outcomes",
    ]
    for case, s in res.cases.items():
        apf_note = "fails (local min.)" if case == "case1" else "lower than DRL" if case in CASES else "—"
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(s.outcomes.items()))
        lines.append(
            f"{case:6s} {_pct(s.success_rate):>8s} {_pct(PAPER_SUCCESS_DRL.get(case)):>10s} {apf_note:>18s} "
            f"{_num(s.time_mean, 's'):>9s} {'≈' + format(paper_t, '.0f') + ' s':>7s} "
            f"{_num(s.tracking_error_mean, 'm'):>9s}  {outcomes}"
        )
    lines += [
        "",
        "success: no collision, through the gate opening, target reached in time; time and gate error",
        "(distance from the gate centre where the gate plane was crossed) are means over successes.",
        "paper: Table I success rates (DRL), APF lower with case 1 stuck in a local minimum; "
        "Table II time ≈ 5 s (DRL), ≈ 15 s (APF).",
    ]
    return "\n".join(lines)
