"""``agilesight policy train``: the paper's PPO agent trained with Stable-Baselines3 on the batched
flight environment (:class:`~agilesight.policy_runtime.env.BatchFlightEnv`).

Defaults are the paper's (PPO, n_steps 2048, batch 256, entropy 0.01, gamma 0.99, clip 0.2, Adam
lr 1e-4, ReLU actor-critic FC512 → FC512 → FC256 → FC128, 8 environments).

A run folder ``OUT`` holds:

- ``config.json``: the options, the environment and reward constants, the observation layout;
- ``last.zip``: the full SB3 model (optimizer included) after every rollout, for ``--resume``;
  ``checkpoints/ppo_<steps>.zip`` every ``checkpoint_every`` steps;
- ``progress.csv``: one row per rollout: steps, wall time, steps/s, mean episode reward and
  length, success rate and outcome counts of the episodes that ended in it, the losses of the
  latest update; ``curves.png``: mean reward and mean episode length against steps (the paper's
  two training figures);
- ``policy.zip``: the actor-critic without the optimizer state (what ``load_policy`` and
  ``agilesight fly --planner policy:OUT/policy.zip`` read), with the observation layout recorded.

Every file is written atomically; an interrupted run resumes from ``last.zip`` with ``--resume``.
"""

from __future__ import annotations

import csv
import io
import os
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.errors import PolicyError, UsageError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps
from agilesight.policy_runtime.env import BatchFlightEnv, EnvConfig
from agilesight.policy_runtime.policy import SB3_LAYOUT_ATTR, layout_metadata
from agilesight.policy_runtime.tasks import DEFAULT_MIX
from agilesight.policy_runtime.teacher import teacher_actions
from agilesight.progress import progress_bar

__all__ = ["TrainOptions", "TrainResult", "plot_curves", "slim_policy_zip", "train"]

CSV_FIELDS = (
    "timesteps",
    "wall_s",
    "steps_per_s",
    "episodes",
    "mean_reward",
    "mean_length",
    "success_rate",
    "collision",
    "missed_gate",
    "timeout",
    "value_loss",
    "policy_loss",
    "entropy_loss",
    "approx_kl",
    "std",
)


@dataclass(frozen=True)
class TrainOptions:
    """What ``agilesight policy train`` was asked for (paper defaults)."""

    out: str
    steps: int = 2_000_000
    envs: int = 8
    seed: int = 0
    resume: bool = False
    n_steps: int = 2048
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 1e-4
    ent_coef: float = 0.01
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    log_std_init: float = -0.5
    threads: int = 2
    checkpoint_every: int = 500_000
    bc_steps: int = 0
    bc_epochs: int = 8
    mix: dict[str, float] | None = None
    env: EnvConfig = field(default_factory=EnvConfig)
    progress_bar: bool | None = None


@dataclass
class TrainResult:
    """Where the run went and how fast."""

    out: Path
    timesteps: int
    wall_s: float
    steps_per_s: float
    policy_path: Path


def _check(opts: TrainOptions) -> None:
    if opts.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {opts.steps}")
    if opts.envs < 1:
        raise UsageError(f"--envs must be >= 1, got {opts.envs}")
    if opts.n_steps < 2:
        raise UsageError(f"--n-steps must be >= 2, got {opts.n_steps}")
    if opts.batch_size < 2 or opts.batch_size > opts.n_steps * opts.envs:
        raise UsageError(
            f"--batch {opts.batch_size}: must lie in [2, n_steps × envs = {opts.n_steps * opts.envs}]"
        )
    if not opts.learning_rate > 0:
        raise UsageError(f"--lr must be > 0, got {opts.learning_rate}")


def _config_json(opts: TrainOptions) -> dict[str, Any]:
    d = asdict(opts)
    d["mix"] = opts.mix or DEFAULT_MIX
    d["obs_layout"] = layout_metadata()
    d.pop("progress_bar", None)
    return d


def _save_model(model: Any, path: Path) -> None:
    """``model.save`` to a temporary file beside ``path``, then rename (never half-written)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    model.save(str(tmp))
    os.replace(tmp, path)


def slim_policy_zip(full_zip: Path, out: Path) -> int:
    """Copy an SB3 ``.zip`` without the optimizer state (``policy.optimizer.pth``), compressed.

    Returns the size in bytes. ``load_policy`` and ``PPO.load`` both read the result.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(full_zip) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if item.filename == "policy.optimizer.pth":
                continue
            zout.writestr(item.filename, zin.read(item.filename))
    data = buf.getvalue()
    atomic_write_bytes(out, data)
    return len(data)


def _read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    s = io.StringIO()
    w = csv.DictWriter(s, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, s.getvalue())


def plot_curves(
    rows: list[dict[str, Any]],
    out: Path,
    title: str = "",
    label: str = "",
    others: dict[str, list[dict[str, Any]]] | None = None,
) -> None:
    """Mean episode reward and mean episode length against steps (two panels) → PNG ``out``;
    ``others`` adds more runs (label → rows) to the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def col(rs: list[dict[str, Any]], k: str) -> np.ndarray:
        return np.array([float(r[k]) if r.get(k) not in (None, "", "nan") else np.nan for r in rs])

    runs = {label: rows, **(others or {})}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    panels = (
        (axes[0], "mean_reward", "mean episode reward"),
        (axes[1], "mean_length", "mean episode length (steps)"),
    )
    for ax, k, lab in panels:
        for name, rs in runs.items():
            ax.plot(col(rs, "timesteps") / 1e6, col(rs, k), lw=1.2, label=name or None)
        ax.set_xlabel("environment steps (millions)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    if len(runs) > 1:
        axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())


def behaviour_clone(model: Any, opts: TrainOptions) -> dict[str, Any]:
    """Warm start: fit the actor's mean action to :func:`~agilesight.policy_runtime.teacher.
    teacher_actions` and the critic to the discounted returns, on ``opts.bc_steps`` transitions of
    the teacher flying with the policy's initial action noise (``exp(log_std_init)``) in the batched
    environment. Returns the final losses and the teacher's outcome counts."""
    import torch

    n_env = 32
    env = BatchFlightEnv(n_env, seed=opts.seed + 10_000, config=opts.env, mix=opts.mix)
    rng = np.random.default_rng(opts.seed + 10_000)
    sigma = float(np.exp(opts.log_std_init))
    steps = max(1, opts.bc_steps // n_env)
    O = np.empty((steps, n_env, env.observation_space.shape[0]), np.float32)  # type: ignore[index]  # a Box
    A = np.empty((steps, n_env, 4), np.float32)
    R = np.empty((steps, n_env), np.float32)
    D = np.empty((steps, n_env), bool)
    obs = env.reset()
    outcomes: dict[str, int] = {}
    for k in range(steps):
        a = teacher_actions(obs)
        O[k], A[k] = obs, a
        obs, r, d, infos = env.step(np.clip(a + rng.normal(0.0, sigma, a.shape), -1, 1))  # type: ignore[assignment]  # Box obs
        R[k], D[k] = r, d
        for i in np.flatnonzero(d):
            key = infos[i]["outcome"]
            outcomes[key] = outcomes.get(key, 0) + 1
    G = np.zeros((steps, n_env), np.float32)
    g = np.zeros(n_env, np.float32)
    for k in range(steps - 1, -1, -1):  # returns; the unfinished tails are cut (bootstrap 0)
        g = R[k] + opts.gamma * g * (~D[k])
        G[k] = g
    keep = slice(0, max(1, steps - 200))  # drop the last 5 s, whose returns are cut short
    X = torch.from_numpy(O[keep].reshape(-1, O.shape[-1]))
    Y = torch.from_numpy(A[keep].reshape(-1, 4))
    Z = torch.from_numpy(G[keep].reshape(-1, 1))
    pol = model.policy
    params = (
        list(pol.mlp_extractor.parameters())
        + list(pol.action_net.parameters())
        + list(pol.value_net.parameters())
    )
    opt = torch.optim.Adam(params, lr=1e-3)
    z_scale = float(Z.std()) + 1e-6
    gen = torch.Generator().manual_seed(opts.seed)
    la = lv = float("nan")
    for _ in range(opts.bc_epochs):
        perm = torch.randperm(len(X), generator=gen)
        for j in range(0, len(X), 1024):
            b = perm[j : j + 1024]
            f = pol.extract_features(X[b], pol.pi_features_extractor)
            mean = pol.action_net(pol.mlp_extractor.forward_actor(f))
            val = pol.value_net(pol.mlp_extractor.forward_critic(f))
            loss_a = torch.mean((mean - Y[b]) ** 2)
            loss_v = torch.mean(((val - Z[b]) / z_scale) ** 2)
            opt.zero_grad()
            (loss_a + 0.5 * loss_v).backward()
            opt.step()
            la, lv = float(loss_a.detach()), float(loss_v.detach())
    return {
        "bc_samples": int(len(X)),
        "bc_action_mse": la,
        "bc_value_mse_normalised": lv,
        "teacher_outcomes": outcomes,
        "teacher_noise": sigma,
    }


def _make_callback(out: Path, opts: TrainOptions, rows: list[dict[str, Any]], t_offset: float) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class _Cb(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.eps: list[tuple[float, int, str]] = []
            self.t0 = time.perf_counter()
            self.steps0 = 0
            self.next_ckpt = 0
            self.bar: Any = None

        def _on_training_start(self) -> None:
            self.steps0 = self.num_timesteps
            self.next_ckpt = (self.num_timesteps // opts.checkpoint_every + 1) * opts.checkpoint_every
            self.bar = progress_bar(
                opts.steps, "train", initial=self.num_timesteps, disable=opts.progress_bar
            )

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    self.eps.append((float(ep["r"]), int(ep["l"]), str(info.get("outcome", ""))))
            if self.bar is not None:
                self.bar.update(self.training_env.num_envs)
            return True

        def _on_rollout_end(self) -> None:
            wall = time.perf_counter() - self.t0
            lv = self.model.logger.name_to_value
            n = len(self.eps)
            row: dict[str, Any] = {
                "timesteps": self.num_timesteps,
                "wall_s": round(t_offset + wall, 2),
                "steps_per_s": round((self.num_timesteps - self.steps0) / max(wall, 1e-9), 1),
                "episodes": n,
                "mean_reward": np.mean([e[0] for e in self.eps]) if n else "",
                "mean_length": np.mean([e[1] for e in self.eps]) if n else "",
                "success_rate": np.mean([e[2] == "success" for e in self.eps]) if n else "",
                "collision": sum(e[2] == "collision" for e in self.eps),
                "missed_gate": sum(e[2] == "missed_gate" for e in self.eps),
                "timeout": sum(e[2] == "timeout" for e in self.eps),
                "value_loss": lv.get("train/value_loss", ""),
                "policy_loss": lv.get("train/policy_gradient_loss", ""),
                "entropy_loss": lv.get("train/entropy_loss", ""),
                "approx_kl": lv.get("train/approx_kl", ""),
                "std": lv.get("train/std", ""),
            }
            rows.append(row)
            self.eps = []
            _write_rows(out / "progress.csv", rows)
            _save_model(self.model, out / "last.zip")
            if self.num_timesteps >= self.next_ckpt:
                (out / "checkpoints").mkdir(exist_ok=True)
                _save_model(self.model, out / "checkpoints" / f"ppo_{self.num_timesteps}.zip")
                self.next_ckpt += opts.checkpoint_every
            if self.bar is not None and n:
                self.bar.set_postfix(reward=f"{row['mean_reward']:.1f}", success=f"{row['success_rate']:.2f}")

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return _Cb()


def train(opts: TrainOptions) -> TrainResult:
    """Train (or resume) a PPO policy into ``opts.out`` (see the module docstring).

    Raises:
        UsageError: bad options, ``--resume`` without ``last.zip``, or a fresh run into a folder
            that already holds one (pass ``--resume`` or another ``--out``).
        PolicyError: a resumed model whose observation or action space is not this environment's.
    """
    _check(opts)
    import torch
    from stable_baselines3 import PPO

    out = Path(opts.out)
    last = out / "last.zip"
    if opts.resume and not last.is_file():
        raise UsageError(f"--resume: {last} not found (nothing to resume)")
    if not opts.resume and last.is_file():
        raise UsageError(
            f"{out}: already holds a run (last.zip); pass --resume to continue it or choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, int(opts.threads)))
    rows: list[dict[str, Any]] = _read_rows(out / "progress.csv") if opts.resume else []
    t_offset = float(rows[-1]["wall_s"]) if rows else 0.0
    seed = opts.seed + (len(rows) * 7919 if opts.resume else 0)  # a resumed run draws new tasks
    env = BatchFlightEnv(opts.envs, seed=seed, config=opts.env, mix=opts.mix)
    if opts.resume:
        try:
            model = PPO.load(str(last), env=env, device="cpu")
        except ValueError as e:  # SB3: spaces differ
            raise PolicyError(f"{last}: cannot resume on this environment ({e})") from None
    else:
        atomic_write_text(out / "config.json", json_dumps(_config_json(opts)) + "\n")
        model = PPO(
            "MlpPolicy",
            env,
            n_steps=opts.n_steps,
            batch_size=opts.batch_size,
            n_epochs=opts.n_epochs,
            learning_rate=opts.learning_rate,
            ent_coef=opts.ent_coef,
            gamma=opts.gamma,
            gae_lambda=opts.gae_lambda,
            clip_range=opts.clip_range,
            policy_kwargs=dict(
                net_arch=dict(pi=[512, 512, 256, 128], vf=[512, 512, 256, 128]),
                activation_fn=torch.nn.ReLU,
                log_std_init=opts.log_std_init,
            ),
            seed=opts.seed,
            device="cpu",
            verbose=0,
        )
    setattr(model, SB3_LAYOUT_ATTR, layout_metadata())
    t0 = time.perf_counter()
    if not opts.resume and opts.bc_steps > 0:
        bc = behaviour_clone(model, opts)
        bc["wall_s"] = round(time.perf_counter() - t0, 1)
        atomic_write_text(out / "bc.json", json_dumps(bc) + "\n")
    start_steps = int(model.num_timesteps)
    remaining = opts.steps - start_steps
    if remaining > 0:
        cb = _make_callback(out, opts, rows, t_offset)
        # SB3 reads log_interval=None as no logging; its annotation says int
        model.learn(remaining, callback=cb, reset_num_timesteps=False, log_interval=None)  # type: ignore[arg-type]
    wall = time.perf_counter() - t0
    _save_model(model, last)
    size = slim_policy_zip(last, out / "policy.zip")
    if rows:
        plot_curves(rows, out / "curves.png", title=f"PPO, {model.num_timesteps:,} steps, {opts.envs} envs")
    done = int(model.num_timesteps) - start_steps
    sps = done / wall if wall > 0 and done > 0 else 0.0
    meta = {"timesteps": int(model.num_timesteps), "wall_s": t_offset + wall, "policy_bytes": size}
    atomic_write_text(out / "summary.json", json_dumps(meta) + "\n")
    return TrainResult(out, int(model.num_timesteps), t_offset + wall, sps, out / "policy.zip")
