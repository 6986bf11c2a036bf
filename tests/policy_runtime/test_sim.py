"""Closed-loop episode logic on a small hand-made world with first-order dynamics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from agilesight.geometry import make_T, rot_z
from agilesight.policy_runtime.action import VelocityCommand
from agilesight.policy_runtime.apf import ApfPlanner
from agilesight.policy_runtime.loop import ControlLoop, Planner
from agilesight.policy_runtime.observation import (
    DroneKinematics,
    ObservationBuilder,
    TargetSequencer,
)
from agilesight.policy_runtime.sim import (
    SimConfig,
    SimObject,
    gate_frame_collision,
    run_episode,
    summarise,
)


@dataclass
class State:
    position: np.ndarray
    velocity: np.ndarray
    yaw: float = 0.0


def first_order(state: State, v_cmd: np.ndarray, yaw: float, dt: float, tau: float = 0.1) -> State:
    v = state.velocity + (np.asarray(v_cmd) - state.velocity) * min(1.0, dt / tau)
    return State(state.position + v * dt, v, yaw)


class ToyWorld:
    name = "test"
    gate_name = "gate_1"
    time_limit = 20.0

    def __init__(
        self, cylinders=(), gate_xy=(4.0, 0.0), gate_yaw=0.0, target=(8.0, 0.0, 1.5), bar_width=0.15
    ):
        self.objects = [SimObject("gate_1", "gate", 1.5, bar_width=bar_width)] + [
            SimObject(f"cylinder_{i}", "cylinder", 0.1, 1.0) for i in range(len(cylinders))
        ]
        self._T = {"gate_1": make_T(rot_z(gate_yaw), [*gate_xy, 1.5])}
        for i, (x, y) in enumerate(cylinders):
            self._T[f"cylinder_{i}"] = make_T(np.eye(3), [x, y, 1.0])  # base at 1 m: spans 1–2 m
        self._target = np.array(target, float)

    def poses(self, t):
        return self._T

    def final_target(self, t):
        return self._target

    def initial_state(self):
        return State(np.array([0.0, 0.0, 1.5]), np.zeros(3))


class Straight(Planner):
    def __init__(self, v):
        self.v = np.asarray(v, float)

    def command(self, observed, drone, estimates):
        return VelocityCommand(self.v, 0.0, 0.0)


def _loop(world, planner) -> ControlLoop:
    seq = TargetSequencer(world.gate_name, world.final_target(0.0))
    return ControlLoop(planner, ObservationBuilder(seq), rate_hz=40)


def test_apf_flies_through_the_gate_to_the_target() -> None:
    w = ToyWorld(cylinders=[(6.0, 1.0)])
    r = run_episode(w, _loop(w, ApfPlanner()), first_order)
    assert r.success and r.outcome == "success" and r.gate_passed
    assert r.tracking_error < 0.05 and 5.0 < r.time < 20.0 and r.watchdog_events == 0


def test_apf_gets_stuck_behind_an_obstacle_on_the_line() -> None:
    w = ToyWorld(cylinders=[(2.0, 0.0)])
    r = run_episode(w, _loop(w, ApfPlanner()), first_order, config=SimConfig(time_limit=8.0))
    assert not r.success and r.outcome == "timeout_stuck" and not r.gate_passed
    assert r.min_obstacle_distance > 0


def test_flying_into_a_cylinder_is_a_collision() -> None:
    w = ToyWorld(cylinders=[(2.0, 0.0)])
    r = run_episode(w, _loop(w, Straight([1.5, 0, 0])), first_order)
    assert r.outcome == "collision:cylinder_0" and 1.0 < r.time < 1.5


def test_flying_into_the_gate_bar_is_a_collision() -> None:
    w = ToyWorld()
    r = run_episode(w, _loop(w, Straight([1.5, 0.0, 0.0])), first_order, config=SimConfig())
    assert r.success and r.tracking_error < 1e-9  # straight through the centre, on to the target
    w2 = ToyWorld(gate_xy=(4.0, 0.8))  # the bar at y = 0.75..0.9 lies on the path
    r2 = run_episode(w2, _loop(w2, Straight([1.5, 0.0, 0.0])), first_order)
    assert r2.outcome == "collision:gate_1"


def test_passing_beside_the_gate_is_missed_gate() -> None:
    w = ToyWorld(gate_xy=(4.0, 2.0))
    r = run_episode(w, _loop(w, Straight([1.5, 0.0, 0.0])), first_order)
    assert r.outcome == "missed_gate" and not r.gate_passed


def test_stale_perception_brakes_in_closed_loop() -> None:
    w = ToyWorld()

    def frozen(t, drone, poses):
        from agilesight.policy_runtime.sim import truth_estimates

        return truth_estimates(w, poses, None, 0.025), 0.0  # stamp never advances

    r = run_episode(w, _loop(w, ApfPlanner()), first_order, perception=frozen, config=SimConfig(time_limit=3))
    assert not r.success and r.watchdog_events > 0 and r.outcome == "timeout_stuck"


@pytest.mark.parametrize(
    "p, hit",
    [
        ((0.0, 0.0, 0.0), False),  # centre of the opening
        ((0.0, 0.8, 0.0), True),  # on the right bar
        ((0.0, 0.62, 0.0), True),  # sphere of 0.15 reaches the inner edge at 0.75
        ((0.0, 0.55, 0.0), False),
        ((0.3, 0.8, 0.0), False),  # in front of the bar, beyond depth/2 + radius
        ((0.0, 1.1, 0.0), False),  # beyond the outer edge 0.9 + 0.15
    ],
)
def test_gate_frame_collision_geometry(p, hit) -> None:
    assert gate_frame_collision(np.array(p), SimObject("g", "gate", 1.5), 0.15) is hit


def test_summary_means_over_successes() -> None:
    w = ToyWorld()
    ok = run_episode(w, _loop(w, ApfPlanner()), first_order)
    bad = run_episode(ToyWorld(gate_xy=(4.0, 2.0)), _loop(w, Straight([1.5, 0, 0])), first_order)
    s = summarise([ok, bad])
    assert s.success_rate == 0.5 and s.time_mean == pytest.approx(ok.time)
    assert s.outcomes == {"success": 1, "missed_gate": 1}


def test_drone_kinematics_from_sim_state() -> None:
    k = DroneKinematics.from_state(State(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0, 0]), 0.4))
    assert np.isclose(k.yaw, 0.4) and k.velocity[0] == 0.5


def test_episode_steps_like_a_gym_env() -> None:
    """The trainer's pattern: perceive → ObservationBuilder → action → action_to_command → advance."""
    from agilesight.policy_runtime.action import action_to_command
    from agilesight.policy_runtime.observation import OBS_SIZE
    from agilesight.policy_runtime.sim import Episode

    w = ToyWorld()
    ep = Episode(w, first_order, SimConfig(rate_hz=40))
    builder = ObservationBuilder(TargetSequencer(w.gate_name, w.final_target(0.0)))
    n = 0
    while True:
        est, _ = ep.perceive()
        o = builder.observe(ep.drone, est)
        assert o.obs.shape == (OBS_SIZE,) and np.isfinite(o.obs).all()
        r = ep.advance(action_to_command(np.array([1.0, 0.0, 0.0, 0.5]), ep.drone.yaw))
        n += 1
        if r is not None:
            break
    assert r.success and builder.sequencer.phase == "final"
    assert (n - 1) * ep.dt < ep.t <= n * ep.dt + 1e-9 and np.isclose(r.time, ep.t)  # ends mid-period


def test_the_gate_frame_is_the_gate_objects_own() -> None:
    """The frame's bar width comes from the gate object: 1.2 m beside the centre the default 0.15 m
    bar leaves the drone clear (a crossing outside the opening), a 0.5 m bar is hit."""
    w = ToyWorld(gate_xy=(4.0, 1.2))
    assert run_episode(w, _loop(w, Straight([1.5, 0, 0])), first_order).outcome == "missed_gate"
    wide = ToyWorld(gate_xy=(4.0, 1.2), bar_width=0.5)
    assert run_episode(wide, _loop(wide, Straight([1.5, 0, 0])), first_order).outcome == "collision:gate_1"


def test_judge_step_judges_each_episode_on_its_own_scene() -> None:
    """N episodes in one call: each against its own gate geometry and cylinders."""
    from agilesight.policy_runtime.sim import CylinderArrays, GateArrays, judge_step

    n = 4
    p_prev = np.array([[3.9, 1.2 - 1.2, 1.5], [3.9, 0.0, 1.5], [3.9, 0.0, 1.5], [1.0, 0.0, 0.02]])
    p = p_prev + [0.2, 0.0, 0.0]
    centre = np.array([[[4.0, 1.2, 1.5]], [[4.0, 1.2, 1.5]], [[4.0, 0.0, 1.5]], [[4.0, 0.0, 1.5]]])
    bar = np.array([[0.15], [0.5], [0.15], [0.15]])
    gates = GateArrays(
        centre,
        np.tile(np.eye(3), (n, 1, 1, 1)),
        np.full((n, 1), 1.5),
        bar,
        np.full((n, 1), 0.03),
        np.zeros((n, 1)),
    )
    cyl = CylinderArrays(np.zeros((n, 0, 3)), np.zeros((n, 0)), np.zeros((n, 0)), np.zeros((n, 0), bool))
    j = judge_step(
        SimConfig(),
        p_prev,
        p,
        gates,
        cyl,
        0,
        np.zeros((n, 3)),
        np.zeros(n, bool),
        np.full(n, np.nan),
        np.ones(n, bool),
    )
    assert j.code.tolist() == [3, 2, -1, 2]  # missed, hit the wide bar, passed, the floor
    assert j.gate_hit[:, 0].tolist() == [False, True, False, False] and j.floor.tolist() == [False] * 3 + [
        True
    ]
    assert np.isnan(j.heading[[1, 3]]).all() and np.allclose(j.heading[[0, 2]], 0.0)
