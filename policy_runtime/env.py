"""The DRL planner's training environment: the AgilePilot task, its reward, batched and exact.

Two implementations of one environment:

- :class:`BatchFlightEnv`, a Stable-Baselines3 ``VecEnv`` that flies N drones at once in numpy
  (:class:`~agilesight.datasets.synth.dynamics.BatchDrone`): what ``agilesight policy
  train`` uses;
- :class:`FlightEnv`, a ``gymnasium.Env`` over ``sim.Episode`` + ``ObservationBuilder`` +
  ``action_to_command``: the exact code path of ``agilesight fly`` and of the runtime.

Both run the same code, over N episodes or one: the dynamics (``datasets.synth.dynamics.step_arrays``),
the rules (:func:`~agilesight.policy_runtime.sim.judge_step`: floor, cylinders, gate frame, gate
crossed outside the opening, success, time limit), the observation
(:func:`~agilesight.policy_runtime.observation.sequence_gate` and ``build_observations``, from truth
estimates: object velocities by finite differences over the control period) and the reward;
``tests/policy_runtime/test_env.py`` flies both side by side.

Reward (:class:`RewardConfig`; the paper's terms, plus shaping that is documented and can be
switched off):

``R = w_goal / (d_goal + c_p) − c_o · exp(−d_obs / r_safety) − c_v · ‖v‖² · [d_obs < r_safety]
+ c_progress · (d_goal,prev − d_goal) + c_gate · [gate passed] + c_success · [target reached]
− c_penal · [collision or gate missed]``

- ``d_goal``: before the gate, the path length through it, ``|p − gate| + |gate − target|``; after,
  ``|p − target|``. The paper's "distance to the goal" with the gate passed first: a plain
  distance to the gate would make passing it (the goal jumps away) a loss.
- ``d_obs``: clearance to the nearest cylinder, treated as infinitely tall (horizontal distance
  minus its radius and the drone's), floored at 0.
- ``c_progress``, ``c_gate``, ``c_success`` are additions to the paper's reward (progress is a
  potential-based shaping term; the bonuses make finishing worth more than hovering next to the
  target, which the ``1/(d + c_p)`` term alone rewards: at γ = 0.99 hovering there is worth
  about ``w_goal / (r_reach + c_p) / (1 − γ)`` ≈ 77, less than ``c_success``). Set them to 0 for
  the paper's reward.
- Scale: per-step rewards are of order 1 (``w_goal = 1`` as the paper's ``1/(d + c_p)``); with
  rewards 10× smaller the paper's entropy coefficient 0.01 outweighs them and the policy's
  action noise grows instead of shrinking (seen in a first run).

Time limits end episodes as truncations (``TimeLimit.truncated``), not failures.

Convention: world W z up, SI units, control at ``rate_hz`` with dynamics steps of ``sim_dt``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from agilesight.datasets.synth.dynamics import BatchDrone, DroneModel, DroneParams
from agilesight.geometry import rot_z
from agilesight.policy_runtime.action import MAX_VXY, MAX_VZ, SPEED_LIMIT, action_to_command
from agilesight.policy_runtime.actor import ACT_SIZE
from agilesight.policy_runtime.observation import (
    OBS_CLIP,
    OBS_SIZE,
    ObservationBuilder,
    ObsScales,
    TargetSequencer,
    build_observations,
    cylinder_distances,
    sequence_gate,
)
from agilesight.policy_runtime.sim import CylinderArrays, Episode, GateArrays, SimConfig, judge_step
from agilesight.policy_runtime.tasks import N_OBJECTS, Task, TaskWorld, move_objects, sample_task

__all__ = [
    "BatchFlightEnv",
    "EnvConfig",
    "FlightEnv",
    "RewardConfig",
    "reward",
]


@dataclass(frozen=True)
class RewardConfig:
    """Reward constants (see the module docstring)."""

    w_goal: float = 1.0
    c_p: float = 1.0
    c_o: float = 1.0
    r_safety: float = 0.5
    c_v: float = 0.1
    c_penal: float = 50.0
    c_progress: float = 10.0
    c_gate: float = 25.0
    c_success: float = 100.0


@dataclass(frozen=True)
class EnvConfig:
    """Episode settings (``sim.SimConfig``'s, which ``agilesight fly`` uses) and the reward."""

    rate_hz: float = 40.0
    sim_dt: float = 1.0 / 240.0
    drone_radius: float = 0.15
    reach_radius: float = 0.3
    floor_z: float = 0.05
    time_limit: float = 12.0
    reward: RewardConfig = RewardConfig()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def reward(
    cfg: RewardConfig,
    d_goal_prev: np.ndarray,
    d_goal: np.ndarray,
    d_obs: np.ndarray,
    speed2: np.ndarray,
    gate_now: np.ndarray,
    success: np.ndarray,
    failed: np.ndarray,
) -> np.ndarray:
    """The reward (N,) of one control step (see the module docstring); all inputs (N,)."""
    r = cfg.w_goal / (d_goal + cfg.c_p)
    r = r - cfg.c_o * np.exp(-d_obs / cfg.r_safety)
    r = r - cfg.c_v * speed2 * (d_obs < cfg.r_safety)
    r = r + cfg.c_progress * (d_goal_prev - d_goal)
    r = r + cfg.c_gate * gate_now + cfg.c_success * success - cfg.c_penal * failed
    return r


# -- the action, over arrays ----------------------------------------------------------------------------


def _commands(actions: np.ndarray, yaw_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``action.action_to_command`` over arrays: (v (N, 3), yaw (N,))."""
    a = np.clip(np.asarray(actions, float), -1.0, 1.0)
    n = np.linalg.norm(a[:, :3], axis=1)
    k = np.where(n > 0, SPEED_LIMIT * np.abs(a[:, 3]) / np.where(n > 0, n, 1.0), 0.0)
    v = np.clip(k[:, None] * a[:, :3], [-MAX_VXY, -MAX_VXY, -MAX_VZ], [MAX_VXY, MAX_VXY, MAX_VZ])
    yaw = np.where(np.hypot(v[:, 0], v[:, 1]) >= 0.1, np.arctan2(v[:, 1], v[:, 0]), yaw_now)
    return v, yaw


def _obs_clearance(p: np.ndarray, base: np.ndarray, diam: np.ndarray, present: np.ndarray, r: float):
    """Clearance (N,) to the nearest present cylinder taken as infinitely tall (floored at 0)."""
    d = np.hypot(p[:, None, 0] - base[..., 0], p[:, None, 1] - base[..., 1]) - diam / 2 - r
    d = np.where(present, d, np.inf)
    return np.maximum(d.min(axis=1), 0.0)


# -- the batched environment --------------------------------------------------------------------------

try:  # SB3 is a hard requirement of training only; the exact env works without it.
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv as _VecEnvBase
except ModuleNotFoundError:  # pragma: no cover
    _VecEnvBase = object  # type: ignore[misc,assignment]


class BatchFlightEnv(_VecEnvBase):
    """``num_envs`` episodes of the task stepped together (a Stable-Baselines3 ``VecEnv``).

    Args:
        num_envs: parallel episodes.
        seed: seeds the task draws (env i draws from its own stream).
        config: episode and reward settings.
        mix: task kind → probability (:data:`~agilesight.policy_runtime.tasks.DEFAULT_MIX`).
        task_fn: ``(rng) -> Task`` instead of :func:`sample_task` (tests use fixed tasks).

    Episodes reset automatically; a finished one reports ``terminal_observation``, ``episode``
    (``r``, ``l``, ``t``), ``is_success``, ``outcome`` and ``TimeLimit.truncated`` in its info.
    """

    def __init__(
        self,
        num_envs: int = 16,
        seed: int = 0,
        config: EnvConfig = EnvConfig(),
        mix: Mapping[str, float] | None = None,
        task_fn: Callable[[np.random.Generator], Task] | None = None,
    ) -> None:
        obs_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (OBS_SIZE,), np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, (ACT_SIZE,), np.float32)
        self.render_mode = None
        if _VecEnvBase is not object:
            super().__init__(num_envs, obs_space, act_space)
        self.num_envs = num_envs
        self.observation_space, self.action_space = obs_space, act_space
        self.config = config
        self.mix = mix
        self.task_fn = task_fn or (lambda rng: sample_task(rng, self.mix, config.time_limit))
        self.n_sub = max(1, int(round(1.0 / (config.rate_hz * config.sim_dt))))
        self.dt = self.n_sub * config.sim_dt
        self.k_max = int(round(config.time_limit / self.dt))
        self._rngs = [np.random.default_rng([int(seed), i]) for i in range(num_envs)]
        self._rules = SimConfig(
            rate_hz=config.rate_hz,
            sim_dt=config.sim_dt,
            drone_radius=config.drone_radius,
            reach_radius=config.reach_radius,
            time_limit=config.time_limit,
            floor_z=config.floor_z,
        )
        n, m = num_envs, N_OBJECTS
        self.drone = BatchDrone.hovering(np.zeros((n, 3)), np.zeros(n), DroneParams())
        self.tasks: list[Task | None] = [None] * n
        self.obj_p = np.zeros((n, m, 3))
        self.obj_v = np.zeros((n, m, 3))
        self.lo = np.zeros((n, m, 3))
        self.hi = np.zeros((n, m, 3))
        self.present = np.zeros((n, m), bool)
        self.size = np.ones((n, m))
        self.length = np.ones((n, m))
        self.gate_yaw = np.zeros(n)
        self.gate_R = np.tile(np.eye(3), (n, 1, 1, 1))  # (n, 1, 3, 3) R_W_G of the gate
        self.gate_bar = np.zeros((n, 1))
        self.gate_depth = np.zeros((n, 1))
        self.target = np.zeros((n, 3))
        self.walk = np.zeros((n, self.k_max + 2, m, 3))
        self.k = np.zeros(n, int)
        self.limit_k = np.full(n, self.k_max)
        self.passed = np.zeros(n, bool)  # the episode's judge (sim.Episode)
        self.heading = np.full(n, np.nan)
        self.seq_passed = np.zeros(n, bool)  # the observation's target sequencer
        self.seq_heading = np.full(n, np.nan)
        self.seq_p_prev = np.full((n, 3), np.nan)
        self.seq_g_prev = np.full((n, 3), np.nan)
        self.prev_obj_p = np.full((n, m, 3), np.nan)
        self.d_goal = np.zeros(n)
        self.ep_return = np.zeros(n)
        self._actions = np.zeros((n, ACT_SIZE))
        self._scales = ObsScales()

    # -- VecEnv API --

    def reset(self) -> np.ndarray:
        idx = np.arange(self.num_envs)
        self._reset_envs(idx)
        return self._observe(idx)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, float).reshape(self.num_envs, ACT_SIZE)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        n = self.num_envs
        cfg = self.config
        v_cmd, yaw_cmd = _commands(self._actions, self.drone.rpy()[:, 2])
        outcome = np.zeros(n, int)  # 0 running, 1 success, 2 collision, 3 missed gate
        gate_now = np.zeros(n, bool)
        active = np.ones(n, bool)
        u = self.walk[np.arange(n), np.minimum(self.k, self.walk.shape[1] - 1)]
        for _ in range(self.n_sub):
            p_prev = self.drone.p.copy()
            op, ov = move_objects(self.obj_p, self.obj_v, self.lo, self.hi, u, cfg.sim_dt)
            a = active[:, None, None]
            self.obj_p, self.obj_v = np.where(a, op, self.obj_p), np.where(a, ov, self.obj_v)
            self.drone.step(v_cmd, yaw_cmd, cfg.sim_dt, mask=active)
            res = self._judge(p_prev, self.drone.p, active)
            gate_now |= res == -1
            ended = res > 0
            outcome[ended] = res[ended]
            active &= ~ended
        self.k += 1
        obs = self._observe(np.arange(n))
        d_goal = self._d_goal()
        speed2 = np.einsum("ij,ij->i", self.drone.v, self.drone.v)
        d_obs = _obs_clearance(
            self.drone.p, self.obj_p[:, 1:], self.size[:, 1:], self.present[:, 1:], cfg.drone_radius
        )
        rew = reward(cfg.reward, self.d_goal, d_goal, d_obs, speed2, gate_now, outcome == 1, outcome >= 2)
        self.d_goal = d_goal
        self.ep_return += rew
        truncated = (outcome == 0) & (self.k >= self.limit_k)
        done = (outcome > 0) | truncated
        infos: list[dict] = [{} for _ in range(n)]
        done_idx = np.flatnonzero(done)
        names = {1: "success", 2: "collision", 3: "missed_gate"}
        for i in done_idx:
            infos[i] = {
                "terminal_observation": obs[i].copy(),
                "episode": {"r": float(self.ep_return[i]), "l": int(self.k[i]), "t": 0.0},
                "is_success": bool(outcome[i] == 1),
                "outcome": names.get(int(outcome[i]), "timeout"),
                "kind": task.kind if (task := self.tasks[i]) is not None else "",
                "TimeLimit.truncated": bool(truncated[i]),
            }
        if len(done_idx):
            self._reset_envs(done_idx)
            obs[done_idx] = self._observe(done_idx)
        return obs, rew.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def _get_indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)

    def seed(self, seed: int | None = None) -> list[None]:
        if seed is not None:
            self._rngs = [np.random.default_rng([int(seed), i]) for i in range(self.num_envs)]
        return [None] * self.num_envs

    # -- internals --

    def _reset_envs(self, idx: np.ndarray) -> None:
        for i in idx:
            t = self.task_fn(self._rngs[i])
            self.tasks[i] = t
            self.drone.set(i, t.start, t.yaw0)
            self.obj_p[i], self.obj_v[i] = t.p0, t.v
            self.lo[i], self.hi[i] = t.lo, t.hi
            self.present[i], self.size[i], self.length[i] = t.present, t.size, t.length
            self.gate_yaw[i] = t.yaw[0]
            self.gate_R[i, 0] = rot_z(float(t.yaw[0]))
            self.gate_bar[i, 0], self.gate_depth[i, 0] = t.gate_bar_width, t.gate_depth
            self.target[i] = t.target
            steps = self.walk.shape[1]
            self.walk[i] = t.walk_table(steps) if np.any(t.walk > 0) else 0.0
            self.limit_k[i] = min(int(round(t.time_limit / self.dt)), self.k_max)
        self.k[idx] = 0
        self.passed[idx] = False
        self.heading[idx] = np.nan
        self.seq_passed[idx] = False
        self.seq_heading[idx] = np.nan
        self.seq_p_prev[idx] = np.nan
        self.seq_g_prev[idx] = np.nan
        self.prev_obj_p[idx] = np.nan
        self.ep_return[idx] = 0.0
        self.d_goal[idx] = self._d_goal()[idx]

    def _d_goal(self) -> np.ndarray:
        p, g, T = self.drone.p, self.obj_p[:, 0], self.target
        to_t = np.linalg.norm(p - T, axis=1)
        via = np.linalg.norm(p - g, axis=1) + np.linalg.norm(g - T, axis=1)
        return np.where(self.passed, to_t, via)

    def _judge(self, p_prev: np.ndarray, p: np.ndarray, active: np.ndarray) -> np.ndarray:
        """:func:`~agilesight.policy_runtime.sim.judge_step` for every env after one dynamics step:
        0 nothing, −1 gate passed, 1 success, 2 collision, 3 gate missed (inactive envs: 0)."""
        gates = GateArrays(
            self.obj_p[:, :1],
            self.gate_R,
            self.size[:, :1],
            self.gate_bar,
            self.gate_depth,
            self.gate_yaw[:, None],
        )
        cyls = CylinderArrays(self.obj_p[:, 1:], self.size[:, 1:], self.length[:, 1:], self.present[:, 1:])
        j = judge_step(self._rules, p_prev, p, gates, cyls, 0, self.target, self.passed, self.heading, active)
        self.heading = j.heading
        self.passed |= j.code == -1
        return j.code

    def _observe(self, idx: np.ndarray) -> np.ndarray:
        """``ObservationBuilder.observe`` of truth estimates for envs ``idx`` (updates the sequencer):
        :func:`~agilesight.policy_runtime.observation.sequence_gate` and
        :func:`~agilesight.policy_runtime.observation.build_observations` over the envs."""
        p = self.drone.p[idx]
        objp = self.obj_p[idx]
        prev = self.prev_obj_p[idx]
        vel = np.where(np.isnan(prev), 0.0, (objp - np.nan_to_num(prev)) / self.dt)
        self.prev_obj_p[idx] = objp
        g = objp[:, 0]
        sp = self.seq_passed[idx]
        h, x = sequence_gate(
            self.seq_heading[idx],
            self.seq_p_prev[idx],
            self.seq_g_prev[idx],
            p,
            g,
            self.gate_yaw[idx],
            self.size[idx, 0],
        )
        sh = np.where(sp, self.seq_heading[idx], h)
        sp = sp | x.inside
        self.seq_passed[idx], self.seq_heading[idx], self.seq_p_prev[idx] = sp, sh, p
        self.seq_g_prev[idx] = g
        n = len(idx)
        cd = cylinder_distances(p, objp[:, 1:], self.size[idx, 1:], self.length[idx, 1:])
        cd = np.where(self.present[idx, 1:], cd, np.inf)
        has = np.isfinite(cd).any(axis=1)
        r, j = np.arange(n), np.argmin(cd, axis=1) + 1
        gate_t = ~sp
        w = np.zeros((n, 3))
        w[:, 2] = self.drone.yaw_rate[idx]
        return build_observations(
            p,
            self.drone.rpy()[idx],
            self.drone.v[idx],
            w,
            np.where(gate_t[:, None], g, self.target[idx]),
            gate_t,
            self.size[idx, 0],
            sh,
            np.where(gate_t[:, None], vel[:, 0], 0.0),
            objp[r, j],
            self.size[idx][r, j],
            self.length[idx][r, j],
            vel[r, j],
            has,
            self._scales,
        )


# -- the exact single environment ----------------------------------------------------------------------


class FlightEnv(gym.Env):
    """One episode at a time through the runtime's own code (``sim.Episode``, ``ObservationBuilder``,
    ``action_to_command``, ``DroneModel.step``): a ``gymnasium.Env`` (``reset(seed)`` / ``step``).

    Args:
        config: episode and reward settings.
        mix: task kind → probability; ``task_fn`` replaces the draw (``(rng) -> Task``).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        config: EnvConfig = EnvConfig(),
        mix: Mapping[str, float] | None = None,
        task_fn: Callable[[np.random.Generator], Task] | None = None,
    ) -> None:
        super().__init__()
        self.observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (OBS_SIZE,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACT_SIZE,), np.float32)
        self.config = config
        self.task_fn = task_fn or (lambda rng: sample_task(rng, mix, config.time_limit))
        self._rng = np.random.default_rng(0)
        self.episode: Any = None

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        cfg = self.config
        self.task = self.task_fn(self._rng)
        model = DroneModel()
        self.world = TaskWorld(self.task, cfg.sim_dt, cfg.rate_hz, model)
        sim_cfg = SimConfig(
            rate_hz=cfg.rate_hz,
            sim_dt=cfg.sim_dt,
            drone_radius=cfg.drone_radius,
            reach_radius=cfg.reach_radius,
            time_limit=self.task.time_limit,
            floor_z=cfg.floor_z,
        )

        def dyn(s: Any, v: np.ndarray, yaw: float, dt: float) -> Any:
            return model.step(s, np.asarray(v, float), dt=float(dt), yaw=float(yaw))

        self.episode = Episode(self.world, dyn, sim_cfg)
        self.builder = ObservationBuilder(TargetSequencer(self.world.gate_name, self.task.target))
        self._d_goal = self._goal_distance()
        return self._observe(), {}

    def _observe(self) -> np.ndarray:
        est, _ = self.episode.perceive()
        return self.builder.observe(self.episode.drone, est).obs

    def _goal_distance(self) -> float:
        p = self.episode.drone.position
        P = self.world.positions(self.episode.t)
        T = self.task.target
        if self.episode.passed is not None:
            return float(np.linalg.norm(p - T))
        return float(np.linalg.norm(p - P[0]) + np.linalg.norm(P[0] - T))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        ep = self.episode
        was_passed = ep.passed is not None
        result = ep.advance(action_to_command(np.asarray(action, float), ep.drone.yaw))
        obs = self._observe()
        d_goal = self._goal_distance()
        cfg = self.config
        P = self.world.positions(ep.t)
        p = ep.drone.position[None]
        cyl = np.arange(1, N_OBJECTS)
        d_obs = _obs_clearance(
            p, P[None, cyl], self.task.size[None, cyl], self.task.present[None, cyl], cfg.drone_radius
        )
        v = ep.drone.velocity
        outcome = "" if result is None else result.outcome
        r = reward(
            cfg.reward,
            np.array([self._d_goal]),
            np.array([d_goal]),
            d_obs,
            np.array([v @ v]),
            np.array([ep.passed is not None and not was_passed]),
            np.array([outcome == "success"]),
            np.array([outcome.startswith("collision") or outcome == "missed_gate"]),
        )[0]
        self._d_goal = d_goal
        terminated = outcome in ("success", "missed_gate") or outcome.startswith("collision")
        truncated = outcome.startswith("timeout")
        info = {"outcome": outcome} if outcome else {}
        return obs, float(r), terminated, truncated, info
