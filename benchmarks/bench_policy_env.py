"""Training-environment throughput: the batched flight environment against the exact one.

Prints environment steps per second (control steps of 25 ms, 6 dynamics steps each) of
``BatchFlightEnv`` (16 and 64 drones, numpy) and of ``FlightEnv`` (one episode through
``sim.Episode``, the code ``agilesight fly`` runs: the anchor, measured in the same run), and their
ratio. Random actions; episodes reset as they end. The PPO update, not the environment, bounds
``agilesight policy train`` (its steps/s is in the run's progress.csv).

    .venv/bin/python benchmarks/bench_policy_env.py
"""

from __future__ import annotations

import time

import numpy as np

from agilesight.policy_runtime.env import BatchFlightEnv, FlightEnv


def exact_steps_per_s(seconds: float = 3.0) -> float:
    env = FlightEnv()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4))
        n += 1
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0)


def batch_steps_per_s(num_envs: int, seconds: float = 3.0) -> float:
    env = BatchFlightEnv(num_envs, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(rng.uniform(-1, 1, (num_envs, 4)))
        n += num_envs
    return n / (time.perf_counter() - t0)


def main() -> None:
    anchor = exact_steps_per_s()
    print(f"FlightEnv (sim.Episode, exact, anchor): {anchor:8.0f} steps/s")
    for n in (16, 64):
        b = batch_steps_per_s(n)
        print(f"BatchFlightEnv, {n:2d} drones:           {b:8.0f} steps/s  ({b / anchor:.1f}× the anchor)")


if __name__ == "__main__":
    main()
