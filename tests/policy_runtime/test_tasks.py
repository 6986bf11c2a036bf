"""Training tasks: the paper's randomisation, the cases as tasks, the mix."""

from __future__ import annotations

import numpy as np
import pytest

from agilesight.datasets.synth.scenarios import make_scenario
from agilesight.errors import PolicyError
from agilesight.policy_runtime.tasks import DEFAULT_MIX, TaskWorld, parse_mix, sample_task, task_from_scenario


@pytest.mark.parametrize("kind", ["case1", "case2", "case4", "case5", "real2", "real3"])
def test_case_tasks_move_their_objects_as_the_scenario(kind: str) -> None:
    scn = make_scenario(kind, np.random.default_rng(5))
    world = TaskWorld(task_from_scenario(scn, kind, 12.0))
    names = [o.name for o in world.objects]
    assert names == [o.name for o in scn.objects]
    for t in np.arange(0.0, 12.0, 0.37):
        t = round(t * 240) / 240  # on the dynamics grid
        want = scn.object_poses(t)
        got = world.poses(t)
        for n in names:
            np.testing.assert_allclose(got[n], want[n], atol=1e-9, err_msg=f"{kind} {n} t={t}")
    np.testing.assert_allclose(world.final_target(0.0), scn.target)


def test_paper_tasks_follow_the_randomisation() -> None:
    rng = np.random.default_rng(0)
    tasks = [sample_task(rng, {"paper": 1.0}) for _ in range(300)]
    starts = np.array([t.start for t in tasks])
    assert starts[:, :2].min() >= -4 and starts[:, :2].max() <= 4
    assert starts[:, 2].min() >= 0.3 and starts[:, 2].max() <= 4.0
    assert np.ptp(starts[:, 0]) > 6  # spread over the range
    for t in tasks:
        g = t.p0[0]
        d_gate = np.linalg.norm(g[:2] - t.start[:2])
        assert 2.5 - 1e-9 <= d_gate <= 5 + 1e-9
        to_gate = np.arctan2(*(g[:2] - t.start[:2])[::-1])
        off = (t.yaw0 - to_gate + np.pi) % (2 * np.pi) - np.pi
        assert abs(off) <= np.pi / 2 + 1e-9
        for j, (a, b) in ((1, (t.start, g)), (2, (g, t.target))):
            if not t.present[j]:
                continue
            L = b[:2] - a[:2]
            rel = t.p0[j, :2] - a[:2]
            along = rel @ L / (L @ L)
            u = L / np.linalg.norm(L)
            lateral = abs(u[0] * rel[1] - u[1] * rel[0])
            assert 0.3 - 1e-9 <= along <= 0.8 + 1e-9 and lateral <= 1 + 1e-9
            assert 0.0 <= t.p0[j, 2] <= 2.0
    assert 0.75 < np.mean([t.present[1] for t in tasks]) < 0.95
    moving = TaskWorld(tasks[0]).positions(3.0) - tasks[0].p0
    assert np.abs(moving[:, 2]).max() == 0.0  # objects move in x and y only


def test_mix_parsing_and_draws() -> None:
    assert parse_mix(None) == DEFAULT_MIX
    assert parse_mix("paper:1,case1:3") == {"paper": 0.25, "case1": 0.75}
    assert parse_mix("case2") == {"case2": 1.0}
    rng = np.random.default_rng(1)
    kinds = [sample_task(rng, parse_mix("paper:1,case1:1")).kind for _ in range(200)]
    assert 60 < kinds.count("case1") < 140 and set(kinds) == {"paper", "case1"}
    for bad in ("walk:1", "paper:-1", "paper:0", "paper:x"):
        with pytest.raises(PolicyError, match="--mix"):
            parse_mix(bad)


def test_random_walk_scenario_is_refused_as_a_task() -> None:
    with pytest.raises(PolicyError, match="RandomWalk, not Static/Bounce"):
        task_from_scenario(make_scenario("random", np.random.default_rng(0)), "random", 12.0)
