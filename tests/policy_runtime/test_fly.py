"""Closed-loop flights over the datasets.synth scenarios and drone model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agilesight.app.cli import main
from agilesight.policy_runtime.actor import build_torch_actor
from agilesight.policy_runtime.apf import ApfPlanner
from agilesight.policy_runtime.loop import ControlLoop
from agilesight.policy_runtime.observation import OBS_SIZE, ObservationBuilder, TargetSequencer
from agilesight.policy_runtime.sim import SimConfig, run_episode

scenarios = pytest.importorskip("agilesight.datasets.synth.scenarios")
dynamics = pytest.importorskip("agilesight.datasets.synth.dynamics")


def test_fly_json_has_the_design_keys(capsys) -> None:
    rc = main(["fly", "--scenario", "case2", "--planner", "apf", "--episodes", "1", "--seed", "3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    c = out["cases"]["case2"]
    assert set(c) >= {"success_rate", "time_mean", "tracking_error_mean"}
    assert 0.0 <= c["success_rate"] <= 1.0 and c["episodes"] == 1


def test_fly_table_prints_the_paper_beside_ours(capsys) -> None:
    assert main(["fly", "--scenario", "case3", "--episodes", "1", "--time-limit", "4"]) == 0
    out = capsys.readouterr().out
    assert "paper DRL" in out and "90 %" in out and "Table II" in out


def test_fly_with_a_policy_file_runs_closed_loop(tmp_path, capsys) -> None:
    torch.manual_seed(0)
    p = tmp_path / "actor.pt"
    torch.save(build_torch_actor(OBS_SIZE).state_dict(), p)
    args = ["fly", "--scenario", "case1", "--planner", f"policy:{p}", "--episodes", "1", "--time-limit", "2"]
    assert main([*args, "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["cases"]["case1"]
    assert c["episodes"] == 1  # an untrained actor: it flies, it does not succeed


def test_fly_log_has_commands_and_truth(tmp_path) -> None:
    fl = pytest.importorskip("agilesight.flightlog")
    log = tmp_path / "fly.mcap"
    args = ["fly", "--scenario", "case2", "--episodes", "1", "--time-limit", "1", "--log", str(log)]
    assert main(args) == 0
    f = fl.FlightLog.read(log)
    stamps, v, _ = f.cmd_vel
    assert len(stamps) == 40 and stamps[0] == 1_000_000_000 and np.all(np.diff(stamps) == 25_000_000)
    assert {"drone", "gate_1", "cylinder_1"} <= set(f.poses)
    assert np.abs(v).max() <= 3.0 + 1e-9


def test_apf_stalls_in_the_local_minimum_with_the_obstacle_on_the_line() -> None:
    """The paper's case-1 failure, in the real drone model: gate, then an obstacle exactly on the
    straight line from the gate to the target."""
    from agilesight.policy_runtime.scenario_adapter import ScenarioWorld

    S = scenarios
    objs = (
        S.ScenarioObject("gate_1", "gate", S.Static((3.5, 0.0, 1.5))),
        S.ScenarioObject("cylinder_1", "cylinder", S.Static((5.5, 0.0, 0.7))),
    )
    scn = S.Scenario("line", objs, np.array([7.5, 0.0, 1.3]), np.array([0.0, 0.0, 1.3]))
    world = ScenarioWorld(scn, "line", dynamics.DroneModel())
    model = dynamics.DroneModel()
    loop = ControlLoop(ApfPlanner(), ObservationBuilder(TargetSequencer("gate_1", scn.target)), rate_hz=40)

    def step(s, v, yaw, dt):
        return model.step(s, v, dt=dt, yaw=yaw)

    r = run_episode(world, loop, step, config=SimConfig(time_limit=12.0))
    assert r.gate_passed and not r.success and r.outcome == "timeout_stuck"
    assert r.min_obstacle_distance > 0.2  # stopped in front of it, not crashed


def test_oracle_perception_tracks_the_scene_objects() -> None:
    pose = pytest.importorskip("agilesight.vision.pose")
    if not hasattr(pose, "solve_cylinder") or not hasattr(pose, "to_world"):
        pytest.skip("vision.pose lacks solve_cylinder/to_world")
    from agilesight.policy_runtime.observation import DroneKinematics
    from agilesight.policy_runtime.scenario_adapter import OraclePerception, load_world

    rng = np.random.default_rng(7)
    world = load_world("case2", rng)
    perc = OraclePerception(world, rng, noise_px=0.5)
    state = world.initial_state()
    drone = DroneKinematics.from_state(state)
    est, stamp = [], None
    for k in range(30):  # 1 s of frames at 30 Hz, hovering at the start
        t = k / 30
        est, stamp = perc(t, drone, world.poses(t))
    assert stamp == pytest.approx(29 / 30)
    truth = world.poses(29 / 30)
    gate = next(e for e in est if e.cls == "gate")
    assert gate.name == world.gate_name
    assert np.linalg.norm(gate.position - truth["gate_1"][:3, 3]) < 0.3
    # the gate moves sideways at 0.3 m/s: the tracker's velocity sees it
    assert abs(abs(gate.velocity[1]) - 0.3) < 0.2


@pytest.mark.slow
def test_detector_perception_runs_rendered_frames_through_a_detector(tmp_path, capsys) -> None:
    """The plumbing of --perception detector with an untrained detector: frames are rendered and
    detected, and with nothing found the watchdog holds the drone (lost target)."""
    vm = pytest.importorskip("agilesight.vision.model")
    ck = pytest.importorskip("agilesight.vision.checkpoint")
    torch.manual_seed(0)
    cfg = vm.ModelConfig(scale="p", in_channels=1)
    model = vm.build_model(cfg)
    path = tmp_path / "det.pt"
    ck.save_checkpoint(path, {"config": cfg.to_dict(), "model": model.state_dict()})
    args = ["fly", "--scenario", "case2", "--perception", "detector", "--model", str(path)]
    assert main([*args, "--episodes", "1", "--time-limit", "0.1", "--json"]) == 0  # 2 frames
    c = json.loads(capsys.readouterr().out)["cases"]["case2"]
    assert c["episodes"] == 1 and c["watchdog_events"] >= 1


def test_trainer_pattern_on_the_random_scenario() -> None:
    from agilesight.policy_runtime.action import action_to_command
    from agilesight.policy_runtime.scenario_adapter import load_dynamics, load_world
    from agilesight.policy_runtime.sim import Episode

    world = load_world("random", np.random.default_rng(1))
    ep = Episode(world, load_dynamics()(), SimConfig(rate_hz=40, time_limit=1.0))
    builder = ObservationBuilder(TargetSequencer(world.gate_name, world.final_target(0.0)))
    r = None
    for _ in range(40):
        est, _ = ep.perceive()
        obs = builder.observe(ep.drone, est).obs
        assert obs.shape == (OBS_SIZE,) and np.isfinite(obs).all()
        r = ep.advance(action_to_command(np.array([1.0, 0.0, 0.0, 0.3]), ep.drone.yaw))
        if r is not None:
            break
    assert r is not None and r.outcome == "timeout" and ep.drone.position[0] > 0.3


def test_same_seed_same_flights() -> None:
    from agilesight.policy_runtime.fly import FlyOptions, fly, result_json

    o = FlyOptions(scenarios=("case4",), episodes=2, seed=5, time_limit=3.0)
    ra, rb = fly(o), fly(o)
    assert result_json(ra) == result_json(rb)
    e0, e1 = ra.episodes["case4"]
    assert e0.min_obstacle_distance != e1.min_obstacle_distance  # the two episodes are different draws
    js = json.loads(json.dumps(result_json(ra)))["cases"]["case4"]  # JSON-serialisable as it is
    per = js["per_episode"]
    assert [p["episode"] for p in per] == [0, 1]
    assert [p["outcome"] for p in per] == [e0.outcome, e1.outcome]  # collisions keep the object's name
    counts: dict[str, int] = {}
    for p in per:
        counts[p["outcome"].split(":")[0]] = counts.get(p["outcome"].split(":")[0], 0) + 1
    assert counts == js["outcomes"]
    assert per[1]["min_obstacle_distance"] == e1.min_obstacle_distance


def test_shipped_policy_flies_through_the_shipped_detector(capsys) -> None:
    """Composition: rendered frames → shipped detector → upright pose → tracker → shipped policy
    complete case2 (seed 100, episode 0: a pole beside the gate is also detected as a gate there)."""
    import json

    args = ["fly", "--scenario", "case2", "--planner", "policy", "--perception", "detector"]
    assert main([*args, "--episodes", "1", "--seed", "100", "--json"]) == 0
    case = json.loads(capsys.readouterr().out)["cases"]["case2"]
    assert case["outcomes"] == {"success": 1} and case["time_mean"] < 5.0


def test_detector_perception_takes_the_second_stage_options() -> None:
    """``fly --refiner / --corners`` reach the detector the loop loads (here the shipped one-stage
    file by path, which alone would run one stage, behind the shipped refiner without corners)."""
    from agilesight.policy_runtime.scenario_adapter import load_world, make_perception
    from agilesight.vision.detect import shipped_model_path, shipped_refiner_path

    if shipped_refiner_path() is None:
        pytest.skip("no shipped second stage")
    rng = np.random.default_rng(0)
    world = load_world("case2", rng)
    stage1 = str(shipped_model_path())
    for refiner, corners, has_ref, has_corners in (
        ("auto", "auto", False, False),
        (str(shipped_refiner_path()), "auto", True, True),
        (str(shipped_refiner_path()), None, True, False),
    ):
        p = make_perception("detector", world, rng, stage1, refiner, corners)
        try:
            ref = p.detector.refiner
            assert (ref is not None, ref is not None and ref.corners is not None) == (has_ref, has_corners)
        finally:
            p.close()


def test_fly_log_with_perception_has_the_tracks_it_flew_on(tmp_path) -> None:
    """``fly --perception oracle --log``: the confirmed tracks are in the log as ``/estimates/<track>``
    (what ``agilesight track`` writes), stamped on the log's clock, next to the mocap truth."""
    fl = pytest.importorskip("agilesight.flightlog")
    log = tmp_path / "fly.mcap"
    args = ["fly", "--scenario", "case2", "--episodes", "1", "--time-limit", "2", "--perception", "oracle"]
    assert main([*args, "--log", str(log)]) == 0
    f = fl.FlightLog.read(log)
    est = f.estimates
    gates = [k for k in est if k.startswith("gate")]
    assert gates and any(k.startswith("cylinder") for k in est)
    g = est[gates[0]]
    truth, ok = f.poses["gate_1"].interpolate(g.stamps_ns)
    assert ok.all() and len(g.stamps_ns) > 10
    assert np.median(np.linalg.norm(g.T[:, :3, 3] - truth[:, :3, 3], axis=1)) < 0.1
