"""Observation layout, normalisation, target sequencing and nearest-obstacle selection."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.policy_runtime.observation import (
    OBS_CLIP,
    OBS_LAYOUT,
    OBS_SIZE,
    DroneKinematics,
    ObjectEstimate,
    ObservationBuilder,
    TargetSequencer,
    build_observation,
    cylinder_distance,
    gate_crossing,
    layout_string,
    nearest_obstacle,
    passage_heading,
)


def _field(obs: np.ndarray, name: str) -> np.ndarray:
    i = 0
    for k, n in OBS_LAYOUT:
        if k == name:
            return obs[i : i + n]
        i += n
    raise KeyError(name)


def _gate(x=4.0, y=0.0, z=1.5, yaw=0.0, v=(0, 0, 0)) -> ObjectEstimate:
    return ObjectEstimate("gate_1", "gate", [x, y, z], yaw, 1.5, v)


def _cyl(name, x, y, d=0.1) -> ObjectEstimate:
    return ObjectEstimate(name, "cylinder", [x, y, 0.0], 0.0, d, np.zeros(3), 1.0)


def test_layout_is_fixed_and_named() -> None:
    assert OBS_SIZE == 30 == sum(n for _, n in OBS_LAYOUT)
    assert len({k for k, _ in OBS_LAYOUT}) == len(OBS_LAYOUT)
    s = layout_string()
    assert s.startswith("v1 (30 values: drone_position[3], drone_rpy[3]") and "obstacle_present[1]" in s


def test_fields_hold_scaled_values() -> None:
    q = Rotation.from_euler("xyz", [0.1, -0.2, 0.5]).as_quat()
    drone = DroneKinematics([1.0, 2.0, 1.5], q, [0.3, 0.0, -0.6], [0.0, 0.0, np.pi])
    gate = _gate(x=6.0, y=2.0, z=2.0, yaw=np.pi, v=(0.0, 1.5, 0.0))
    cyl = _cyl("c", 3.0, 2.0, d=0.3)
    obs = build_observation(drone, gate, cyl)
    assert obs.shape == (OBS_SIZE,) and obs.dtype == np.float32
    np.testing.assert_allclose(_field(obs, "drone_position"), [0.2, 0.4, 0.3], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "drone_rpy"), np.array([0.1, -0.2, 0.5]) / np.pi, atol=1e-6)
    np.testing.assert_allclose(_field(obs, "drone_velocity"), [0.1, 0.0, -0.2], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "drone_angular_velocity"), [0, 0, 0.5], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "target_rel_position"), [1.0, 0.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "target_size"), [1.0])
    # yaw pi is the same gate as yaw 0; the passage heading points away from the drone (+x)
    np.testing.assert_allclose(_field(obs, "target_heading"), [1.0, 0.0], atol=1e-6)
    assert _field(obs, "target_is_gate")[0] == 1.0
    np.testing.assert_allclose(_field(obs, "target_velocity"), [0, 0.5, 0], atol=1e-6)
    # obstacle position is its axis midpoint relative to the drone
    np.testing.assert_allclose(_field(obs, "obstacle_rel_position"), [0.4, 0.0, -0.2], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "obstacle_size"), [0.2], atol=1e-6)
    assert _field(obs, "obstacle_present")[0] == 1.0


def test_no_obstacle_and_final_target_encoding() -> None:
    drone = DroneKinematics([0.0, 0.0, 1.0])
    tgt = ObjectEstimate("final", "target", [3.0, 0.0, 1.0], size=0.0)
    obs = build_observation(drone, tgt, None)
    assert _field(obs, "target_is_gate")[0] == 0.0
    np.testing.assert_array_equal(_field(obs, "target_heading"), [0, 0])
    np.testing.assert_array_equal(_field(obs, "obstacle_present"), [0])
    np.testing.assert_array_equal(_field(obs, "obstacle_rel_position"), [0, 0, 0])


def test_far_values_are_clipped_and_nan_kept() -> None:
    drone = DroneKinematics([100.0, 0.0, 1.0])
    obs = build_observation(drone, _gate(), None)
    assert obs.max() <= OBS_CLIP and obs.min() >= -OBS_CLIP
    bad = DroneKinematics([np.nan, 0.0, 1.0])
    assert np.isnan(build_observation(bad, _gate(), None)).any()


@pytest.mark.parametrize(
    "gate_yaw, ref, want",
    [(0.0, 0.1, 0.0), (np.pi, 0.1, 0.0), (0.0, 3.0, np.pi), (np.pi / 2, -1.2, -np.pi / 2)],
)
def test_passage_heading_picks_the_normal_nearest_the_reference(gate_yaw, ref, want) -> None:
    h = passage_heading(gate_yaw, ref)
    assert np.isclose(np.cos(h), np.cos(want)) and np.isclose(np.sin(h), np.sin(want), atol=1e-12)


def test_gate_crossing_inside_and_outside() -> None:
    c = np.array([4.0, 0.0, 1.5])
    inside = gate_crossing(np.array([3.9, 0.2, 1.6]), np.array([4.1, 0.2, 1.6]), c, 0.0, 1.5)
    assert inside is not None and inside.inside
    assert np.isclose(inside.lateral, 0.2) and np.isclose(inside.vertical, 0.1)
    assert np.isclose(inside.error, np.hypot(0.2, 0.1))
    outside = gate_crossing(np.array([3.9, 1.0, 1.6]), np.array([4.1, 1.0, 1.6]), c, 0.0, 1.5)
    assert outside is not None and not outside.inside
    # backwards or not reaching the plane: no crossing
    assert gate_crossing(np.array([4.1, 0, 1.5]), np.array([3.9, 0, 1.5]), c, 0.0, 1.5) is None
    assert gate_crossing(np.array([3.0, 0, 1.5]), np.array([3.5, 0, 1.5]), c, 0.0, 1.5) is None


def test_sequencer_switches_after_passing_inside_the_opening() -> None:
    seq = TargetSequencer("gate_1", np.array([8.0, 0.0, 1.0]))
    est = [_gate()]
    assert seq.update(np.array([3.0, 0.0, 1.5]), est).cls == "gate"
    assert seq.update(np.array([3.95, 0.1, 1.5]), est).cls == "gate"
    t = seq.update(np.array([4.05, 0.1, 1.5]), est)
    assert t.cls == "target" and seq.phase == "final" and np.isclose(seq.passed.error, 0.1)
    # stays on the final target, even if it flies back through the gate
    assert seq.update(np.array([3.0, 0.0, 1.5]), est).cls == "target"


def test_sequencer_keeps_the_gate_when_crossing_outside() -> None:
    seq = TargetSequencer("gate_1", np.array([8.0, 0.0, 1.0]))
    est = [_gate()]
    seq.update(np.array([3.9, 2.0, 1.5]), est)
    assert seq.update(np.array([4.1, 2.0, 1.5]), est).cls == "gate"
    assert seq.phase == "gate" and len(seq.missed) == 1


def test_sequencer_reports_lost_gate() -> None:
    seq = TargetSequencer("gate_1", np.array([8.0, 0.0, 1.0]))
    assert seq.update(np.zeros(3), [_cyl("c", 1, 1)]) is None


def test_sequencer_survives_a_yaw_flip_of_the_estimate() -> None:
    seq = TargetSequencer(None, np.array([8.0, 0.0, 1.0]))
    seq.update(np.array([3.0, 0.0, 1.5]), [_gate(yaw=0.05)])
    h0 = seq.heading
    seq.update(np.array([3.5, 0.0, 1.5]), [_gate(yaw=0.05 - np.pi)])  # same gate, yaw mod pi
    assert np.isclose(np.cos(seq.heading - h0), 1.0)


def test_nearest_obstacle_uses_surface_distance() -> None:
    p = np.array([0.0, 0.0, 0.5])
    thin_near = _cyl("a", 1.0, 0.0, d=0.1)  # surface at 0.95
    fat_far = _cyl("b", 0.0, 1.3, d=1.0)  # surface at 0.8
    assert nearest_obstacle(p, [thin_near, fat_far, _gate()]).name == "b"
    assert nearest_obstacle(p, [_gate()]) is None
    assert np.isclose(cylinder_distance(np.array([1.0, 0.0, 2.0]), thin_near), 1.0)  # above the top
    assert cylinder_distance(np.array([1.0, 0.0, 0.5]), thin_near) < 0  # inside


def test_builder_returns_nan_observation_when_target_lost() -> None:
    b = ObservationBuilder(TargetSequencer("gate_1", np.array([8.0, 0, 1])))
    o = b.observe(DroneKinematics([0, 0, 1]), [])
    assert o.target is None and np.isnan(o.obs).all()
    o = b.observe(DroneKinematics([0, 0, 1]), [_gate(), _cyl("c", 2, 0)])
    assert o.target.name == "gate_1" and o.obstacle.name == "c" and np.isfinite(o.obs).all()


def test_drone_kinematics_adapter_reads_other_state_types() -> None:
    class S:
        pos = np.array([1.0, 2.0, 3.0])
        vel = np.array([0.1, 0.2, 0.3])
        yaw = 0.7

    k = DroneKinematics.from_state(S())
    np.testing.assert_allclose(k.position, [1, 2, 3])
    np.testing.assert_allclose(k.velocity, [0.1, 0.2, 0.3])
    assert np.isclose(k.yaw, 0.7)


def test_rpy_matches_scipy(rng) -> None:
    for q in Rotation.random(50, random_state=1).as_quat():
        k = DroneKinematics(np.zeros(3), q)
        np.testing.assert_allclose(k.rpy, Rotation.from_quat(q).as_euler("xyz"), atol=1e-9)


def test_layout_slices_cover_every_field_once() -> None:
    # every field of OBS_LAYOUT written by build_observation from a distinct input
    drone = DroneKinematics([0.5, 1.0, 1.5], [0, 0, 0, 1], [0.3, 0.6, 0.9], [0.1, 0.2, 0.3])
    obs = build_observation(drone, _gate(v=(0.3, 0.6, 0.9)), _cyl("c", 2.0, 1.0, d=0.3))
    np.testing.assert_allclose(_field(obs, "drone_velocity"), [0.1, 0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(_field(obs, "target_velocity"), [0.1, 0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(
        _field(obs, "drone_angular_velocity"), np.array([0.1, 0.2, 0.3]) / (2 * np.pi), atol=1e-6
    )
    assert _field(obs, "obstacle_present")[0] == 1.0 and _field(obs, "target_is_gate")[0] == 1.0


def test_sequencer_counts_a_gate_estimate_that_jumps_past_the_drone() -> None:
    """A tracked gate whose range estimate is corrected backwards past the drone was passed: the
    crossing is relative (drone vs gate at both instants), not against the newest plane only."""
    from agilesight.policy_runtime.observation import ObjectEstimate, TargetSequencer, gate_crossing

    seq = TargetSequencer("g", np.array([8.0, 0.0, 1.5]))
    gate = ObjectEstimate("g", "gate", np.array([4.0, 0.0, 1.5]), 0.0, 1.5)
    assert seq.update(np.array([3.5, 0.1, 1.5]), [gate]).cls == "gate"
    jumped = ObjectEstimate("g", "gate", np.array([3.4, 0.0, 1.5]), 0.0, 1.5)  # now behind the drone
    assert seq.update(np.array([3.6, 0.1, 1.5]), [jumped]).cls == "target"
    assert seq.passed is not None and abs(seq.passed.lateral - 0.1) < 1e-9
    # against the newest plane only, the drone (3.5 → 3.6) never crossed x = 3.4
    assert gate_crossing(np.array([3.5, 0, 1.5]), np.array([3.6, 0, 1.5]), jumped.position, 0.0, 1.5) is None


def test_batched_observations_equal_one_drone_at_a_time(rng) -> None:
    """``build_observations`` over N drones is ``build_observation`` row by row (the trainer's and
    the runtime's observation are one function)."""
    from agilesight.policy_runtime.observation import build_observations

    n = 8
    p, v = rng.uniform(-4, 4, (n, 3)), rng.uniform(-3, 3, (n, 3))
    q = Rotation.from_euler("xyz", rng.uniform(-0.5, 0.5, (n, 3))).as_quat()
    w = rng.uniform(-2, 2, (n, 3))
    tgt, tv = rng.uniform(-6, 6, (n, 3)), rng.uniform(-1, 1, (n, 3))
    size, yaw, head = rng.uniform(0.5, 2, n), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    ob, od, ol, ov = (
        rng.uniform(-5, 5, (n, 3)),
        rng.uniform(0.1, 0.3, n),
        rng.uniform(0.5, 2, n),
        rng.normal(0, 1, (n, 3)),
    )
    gate, has = np.arange(n) % 2 == 0, np.arange(n) % 3 != 0
    drones = [DroneKinematics(p[i], q[i], v[i], w[i]) for i in range(n)]
    rpy = np.array([d.rpy for d in drones])
    got = build_observations(
        p, rpy, v, w, tgt, gate, size, head, np.where(gate[:, None], tv, 0.0), ob, od, ol, ov, has
    )
    for i in range(n):
        t = ObjectEstimate(
            "t", "gate" if gate[i] else "target", tgt[i], yaw[i], size[i], tv[i] if gate[i] else np.zeros(3)
        )
        o = ObjectEstimate("c", "cylinder", ob[i], 0.0, od[i], ov[i], ol[i]) if has[i] else None
        np.testing.assert_array_equal(
            got[i], build_observation(drones[i], t, o, head[i] if gate[i] else None)
        )
    assert got.dtype == np.float32 and got.shape == (n, OBS_SIZE)
    assert set(np.unique(got[:, 18])) == {0.0, 1.0} and set(np.unique(got[:, 29])) == {0.0, 1.0}
