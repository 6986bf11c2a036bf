"""The batched training environment against the runtime's exact episode code, side by side."""

from __future__ import annotations

import numpy as np
import pytest

from agilesight.policy_runtime.env import BatchFlightEnv, EnvConfig, FlightEnv, RewardConfig
from agilesight.policy_runtime.observation import OBS_SIZE
from agilesight.policy_runtime.tasks import sample_task

KINDS = ("paper", "case1", "case2", "case3", "case4", "case5", "real2")


def _steer(obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """A crude pilot: fly at the current target (obs 12:15), with noise so episodes differ."""
    a = np.concatenate([obs[..., 12:15], np.ones(obs.shape[:-1] + (1,))], -1)
    return a + rng.normal(0.0, noise, a.shape)


def _tasks(kind: str, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [sample_task(rng, {kind: 1.0}, time_limit=6.0) for _ in range(n)]


@pytest.mark.parametrize("kind", KINDS)
def test_batched_env_flies_exactly_as_sim_episode(kind: str) -> None:
    tasks = _tasks(kind, 3, seed=7)
    cfg = EnvConfig(time_limit=6.0)
    outcomes = []
    for i, task in enumerate(tasks):
        env = FlightEnv(cfg, task_fn=lambda rng, t=task: t)
        benv2 = BatchFlightEnv(num_envs=1, config=cfg, task_fn=lambda rng, t=task: t)
        o_e, _ = env.reset()
        o_b = benv2.reset()
        assert o_e.shape == (OBS_SIZE,)
        np.testing.assert_allclose(o_b[0], o_e, atol=2e-6)
        rng_i = np.random.default_rng(100 + i)
        for k in range(int(6.0 * cfg.rate_hz) + 2):
            a = np.clip(_steer(o_e, rng_i, 0.3), -1, 1)
            o_e, r_e, term, trunc, info_e = env.step(a)
            o_b, r_b, d_b, info_b = benv2.step(a[None])
            if d_b[0]:
                o_b_cmp = info_b[0]["terminal_observation"]
            else:
                o_b_cmp = o_b[0]
            np.testing.assert_allclose(o_b_cmp, o_e, atol=2e-5, err_msg=f"{kind} task {i} step {k}")
            assert r_b[0] == pytest.approx(r_e, abs=1e-4), f"{kind} task {i} step {k}"
            assert bool(d_b[0]) == (term or trunc), f"{kind} task {i} step {k}: {info_e} {info_b[0]}"
            if d_b[0]:
                o = info_e["outcome"]
                want = (
                    "collision"
                    if o.startswith("collision")
                    else ("timeout" if o.startswith("timeout") else o)
                )
                assert info_b[0]["outcome"] == want
                assert info_b[0]["TimeLimit.truncated"] == trunc
                outcomes.append(want)
                break
    assert outcomes


def test_reward_rewards_progress_and_penalises_failure() -> None:
    from agilesight.policy_runtime.env import reward

    cfg = RewardConfig()
    z = np.zeros(1)
    f = np.zeros(1, bool)
    closer = reward(cfg, np.array([5.0]), np.array([4.9]), np.array([2.0]), z, f, f, f)
    farther = reward(cfg, np.array([5.0]), np.array([5.1]), np.array([2.0]), z, f, f, f)
    assert closer[0] > farther[0]
    crash = reward(cfg, np.array([5.0]), np.array([5.0]), np.array([0.0]), z, f, f, ~f)
    assert crash[0] < -cfg.c_penal + 0.2


def test_flight_env_passes_the_gymnasium_checker() -> None:
    from gymnasium.utils.env_checker import check_env

    env = FlightEnv(EnvConfig(time_limit=2.0))
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)


def _beside_the_gate(bar_width: float):
    """A task whose drone flies straight past the gate 1.2 m beside its centre."""
    from agilesight.policy_runtime.tasks import Task

    p0 = np.array([[4.0, 1.2, 1.5], [1e3, 1e3, 0.0], [2e3, 1e3, 0.0]])
    return Task(
        kind="test",
        start=np.array([0.0, 0.0, 1.5]),
        yaw0=0.0,
        target=np.array([8.0, 0.0, 1.5]),
        present=np.array([True, False, False]),
        size=np.array([1.5, 0.1, 0.1]),
        length=np.ones(3),
        yaw=np.zeros(3),
        p0=p0,
        v=np.zeros((3, 3)),
        lo=p0,
        hi=p0,
        walk=np.zeros(3),
        time_limit=6.0,
        gate_bar_width=bar_width,
    )


def test_both_envs_take_the_gate_frame_from_the_task() -> None:
    """One batch holding a default gate and one with a 0.5 m bar: the first is passed beside (gate
    missed), the second hit, in the batched env and in the exact one alike."""
    tasks = iter([_beside_the_gate(0.15), _beside_the_gate(0.5)])
    cfg = EnvConfig(time_limit=6.0)
    benv = BatchFlightEnv(num_envs=2, config=cfg, task_fn=lambda rng: next(tasks, _beside_the_gate(0.15)))
    benv.reset()
    got = [None, None]
    for _ in range(200):
        _, _, done, infos = benv.step(np.array([[1.0, 0.0, 0.0, 0.5]] * 2))
        for i in np.flatnonzero(done):
            got[i] = got[i] or infos[i]["outcome"]
        if all(got):
            break
    assert got == ["missed_gate", "collision"]
    for bar, want in ((0.15, "missed_gate"), (0.5, "collision:gate_1")):
        env = FlightEnv(cfg, task_fn=lambda rng, b=bar: _beside_the_gate(b))
        env.reset()
        for _ in range(200):
            _, _, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0, 0.5]))
            if term or trunc:
                break
        assert info["outcome"] == want
