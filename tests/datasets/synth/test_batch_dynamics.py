"""``BatchDrone`` (N drones) against ``DroneModel`` (one drone, as ``data flight`` and ``fly`` fly)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.datasets.synth.dynamics import BatchDrone, DroneModel
from agilesight.datasets.synth.flight import simulate_flight
from agilesight.datasets.synth.planner import ScriptedPlanner
from agilesight.datasets.synth.scenarios import make_scenario
from agilesight.policy_runtime.observation import DroneKinematics


def _flight_commands(seconds: float, rate: float):
    """The scripted planner's commands of a ``data flight`` (case2, seed 3) at ``rate``, and the
    flight's own positions (``simulate_flight``)."""
    scn = make_scenario("case2", np.random.default_rng(3))
    model = DroneModel()
    planner = ScriptedPlanner(scn)
    s = model.initial_state(scn.drone_start, scn.drone_yaw)
    cmds, yaws, pos = [], [], [s.p.copy()]
    for _ in range(int(round(seconds * rate))):
        c, h = planner.command(s, s.t)
        cmds.append(np.asarray(c, float))
        yaws.append(float(h))
        s = model.step(s, c, dt=1.0 / rate, yaw=h)
        pos.append(s.p.copy())
    traj = simulate_flight(scn, seconds, sim_rate=rate)
    return scn, np.array(cmds), np.array(yaws), np.array(pos), traj


def test_batch_drone_replays_the_data_flight_exactly_at_its_rate() -> None:
    scn, cmds, yaws, pos, traj = _flight_commands(5.0, 600.0)
    np.testing.assert_allclose(pos, traj.T_W_B[:, :3, 3], atol=1e-12)  # the commands are the flight's
    b = BatchDrone.hovering(np.repeat(scn.drone_start[None], 3, 0), np.full(3, scn.drone_yaw))
    out = [b.p[0].copy()]
    for c, h in zip(cmds, yaws, strict=True):
        b.step(np.repeat(c[None], 3, 0), np.full(3, h), 1.0 / 600.0)
        out.append(b.p[0].copy())
    assert np.abs(np.array(out) - pos).max() < 1e-9
    assert np.ptp(b.p, axis=0).max() == 0.0  # every copy the same


def test_batch_drone_at_the_training_rate_tracks_the_flight_within_5cm_over_5s() -> None:
    scn, cmds, yaws, pos, _ = _flight_commands(5.0, 600.0)
    t600 = np.arange(len(cmds)) / 600.0
    dt = 1.0 / 240.0
    b = BatchDrone.hovering(scn.drone_start[None], np.array([scn.drone_yaw]))
    err = 0.0
    for k in range(int(round(5.0 / dt))):
        i = min(int(np.searchsorted(t600, k * dt, side="right")) - 1, len(cmds) - 1)
        b.step(cmds[i][None], np.array([yaws[i]]), dt)
        j = int(round((k + 1) * dt * 600.0))
        err = max(err, float(np.linalg.norm(b.p[0] - pos[j])))
    assert err < 0.05, err
    assert np.linalg.norm(pos[-1] - pos[0]) > 3.0  # it really flew


def test_batch_attitude_equals_the_runtime_kinematics() -> None:
    model = DroneModel()
    rng = np.random.default_rng(0)
    s = model.initial_state(np.zeros(3), 0.3)
    b = BatchDrone.hovering(np.zeros((1, 3)), np.array([0.3]))
    for _ in range(200):
        c, y = rng.uniform(-3, 3, 3), float(rng.uniform(-np.pi, np.pi))
        s = model.step(s, c, dt=1 / 240, yaw=y)
        b.step(c[None], np.array([y]), 1 / 240)
        want = DroneKinematics.from_state(s).rpy
        np.testing.assert_allclose(b.rpy()[0], want, atol=1e-9)
    assert abs(Rotation.from_matrix(s.R_W_B).as_euler("xyz")[0]) > 1e-3  # it tilted


def test_masked_step_leaves_the_others_alone() -> None:
    b = BatchDrone.hovering(np.zeros((2, 3)), np.zeros(2))
    b.step(np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.zeros(2), 0.01, mask=np.array([True, False]))
    assert b.p[0, 0] > 0 and b.p[1, 0] == 0 and b.v[1, 0] == 0
