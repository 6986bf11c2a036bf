"""``agilesight fly`` (closed-loop simulated flights, success rate and timing per case) and
``agilesight policy train`` (the PPO planner).

Only argparse and :mod:`agilesight.app.cliutil` are imported here; the simulator loads inside ``run``.
"""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_group, add_json_arg, add_overwrite_arg

__all__ = ["register"]

_EPILOG = """\
examples:
  # the APF baseline on all five cases, 15 episodes each, true object poses
  agilesight fly --scenario all --planner apf --episodes 15 --seed 0
  # a trained PPO policy (Stable-Baselines3 .zip, torch .pt or .onnx) on case 3, as JSON
  agilesight fly --scenario case3 --planner policy:runs/ppo/best.zip --episodes 15 --json
  # keypoints + pixel noise through the pose solvers and the tracker
  agilesight fly --scenario case1,case2 --planner apf --perception oracle --episodes 5
  # rendered fisheye frames through a trained detector, pose solvers and tracker
  agilesight fly --scenario case2 --perception detector --model runs/det/best.pt --episodes 3
  # a one-stage network of one's own behind the shipped second stage
  agilesight fly --scenario case1 --perception detector --model runs/det/best.pt --refiner shipped
scenarios: case1 case2 case3 case4 case5 (the paper's), real1 real2 real3 random; a comma list,
case1..case5 or all
success = no collision, through the gate opening, final target reached within the time limit;
the table prints the paper's Table I/II figures beside ours.
"""


_TRAIN_EPILOG = """\
examples:
  # the paper's PPO (n_steps 2048, batch 256, entropy 0.01, gamma 0.99, clip 0.2, lr 1e-4), 8 envs
  agilesight policy train --out runs/ppo --steps 3000000 --envs 8 --seed 0
  # continue an interrupted or finished run up to 5 M steps in total
  agilesight policy train --out runs/ppo --steps 5000000 --resume
  # then fly it
  agilesight fly --scenario all --planner policy:runs/ppo/policy.zip --episodes 15 --seed 100
writes OUT/config.json, OUT/progress.csv + OUT/curves.png (mean reward and episode length),
OUT/last.zip (full model, for --resume), OUT/checkpoints/, OUT/policy.zip (actor-critic without
the optimizer: what --planner policy:PATH loads)
"""


def _register_policy(sub: argparse._SubParsersAction) -> None:
    g = add_group(sub, "policy", "the DRL planner: train the PPO policy")
    p = g.add_parser(
        "train",
        help="train the PPO planner on the batched flight environment (Stable-Baselines3)",
        description="Train the AgilePilot PPO planner (actor-critic ReLU FC512-512-256-128, action "
        "[vx, vy, vz, vmax]) on the batched flight environment: the paper's task randomisation mixed "
        "with the case1..case5 scenes, the paper's reward (plus documented shaping), the drone model "
        "agilesight fly uses. Paper parameters are the defaults.",
        epilog=_TRAIN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="run folder (created)")
    p.add_argument("--steps", type=int, default=2_000_000, help="total environment steps (default 2e6)")
    p.add_argument("--envs", type=int, default=8, help="parallel environments (default 8, as the paper)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.zip")
    p.add_argument("--n-steps", type=int, default=2048, help="rollout steps per env per update (2048)")
    p.add_argument("--batch", type=int, default=256, help="minibatch size (256)")
    p.add_argument("--epochs", type=int, default=10, help="optimisation epochs per update (10)")
    p.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (1e-4)")
    p.add_argument("--ent", type=float, default=0.01, help="entropy coefficient (0.01)")
    p.add_argument("--gamma", type=float, default=0.99, help="discount (0.99)")
    p.add_argument("--clip", type=float, default=0.2, help="PPO clip range (0.2)")
    p.add_argument(
        "--mix",
        default=None,
        help="task mix 'KIND:W,...' of paper, case1..case5, real1..real3 "
        "(default paper:0.4,case1:0.15,case2:0.1,case3:0.1,case4:0.1,case5:0.15)",
    )
    p.add_argument("--time-limit", type=float, default=12.0, help="training episode length in s (12)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument(
        "--checkpoint-every", type=int, default=500_000, help="steps between checkpoints (default 5e5)"
    )
    p.add_argument(
        "--bc-steps",
        type=int,
        default=0,
        metavar="N",
        help="warm start: clone the observation-space teacher pilot into actor and critic from N "
        "transitions before PPO (default 0: PPO from scratch, as the paper)",
    )
    p.add_argument(
        "--log-std-init", type=float, default=-0.5, help="initial log std of the action noise (default -0.5)"
    )
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json, prepare_out_dir
    from agilesight.errors import UsageError
    from agilesight.policy_runtime.env import EnvConfig
    from agilesight.policy_runtime.tasks import parse_mix
    from agilesight.policy_runtime.train import TrainOptions, train

    if not args.time_limit > 0:
        raise UsageError(f"--time-limit must be > 0, got {args.time_limit}")
    if args.bc_steps < 0:
        raise UsageError(f"--bc-steps must be >= 0, got {args.bc_steps}")
    if args.checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume)
    opts = TrainOptions(
        out=args.out,
        steps=args.steps,
        envs=args.envs,
        seed=args.seed,
        resume=args.resume,
        n_steps=args.n_steps,
        batch_size=args.batch,
        n_epochs=args.epochs,
        learning_rate=args.lr,
        ent_coef=args.ent,
        gamma=args.gamma,
        clip_range=args.clip,
        threads=args.threads,
        checkpoint_every=args.checkpoint_every,
        bc_steps=args.bc_steps,
        log_std_init=args.log_std_init,
        mix=parse_mix(args.mix) if args.mix else None,
        env=EnvConfig(time_limit=args.time_limit),
    )
    r = train(opts)
    res = {
        "out": str(r.out),
        "timesteps": r.timesteps,
        "wall_s": round(r.wall_s, 1),
        "steps_per_s": round(r.steps_per_s, 1),
        "policy": str(r.policy_path),
    }
    if not emit_json(args, res):
        print(
            f"trained {r.timesteps:,} steps in {r.wall_s:.0f} s ({r.steps_per_s:.0f} steps/s); "
            f"policy: {r.policy_path}"
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    _register_policy(sub)
    p = sub.add_parser(
        "fly",
        help="closed-loop simulated flights (APF or a trained policy): success rate, time, gate error",
        description="Fly the drone closed loop through the synthetic scenarios with the APF baseline or "
        "a trained policy behind the safety watchdog, and report per case the success rate, the time "
        "to complete and the gate tracking error beside the AgilePilot paper's Tables I and II.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        required=True,
        help="case1..case5 (also real1..real3, random), a comma list, 'case1..case5' or 'all'",
    )
    p.add_argument(
        "--planner",
        default="apf",
        help="'apf', 'policy' (the shipped policy) or 'policy:PATH' (.zip, .pt/.pth, .onnx); default apf",
    )
    p.add_argument(
        "--perception",
        default="truth",
        choices=("truth", "oracle", "detector"),
        help="object estimates: true poses, noisy true keypoints through pose + tracker, or the detector",
    )
    p.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help="detector for --perception detector (model folder or .pt/.onnx; default: the shipped one)",
    )
    from agilesight.app.detector_args import add_refiner_args

    add_refiner_args(p)
    p.add_argument(
        "--track-hints",
        action="store_true",
        help="--perception detector: also hand the second stage where each confirmed track projects",
    )
    p.add_argument("--episodes", type=int, default=15, help="episodes per case (default 15)")
    p.add_argument("--seed", type=int, default=0, help="random seed (episode k of a case depends on it)")
    p.add_argument("--rate", type=float, default=40.0, help="control rate in Hz, 30-50 (default 40)")
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        help="seconds per episode (default: twice the scenario's duration, 30 s)",
    )
    p.add_argument(
        "--log",
        default=None,
        metavar="FILE.mcap",
        help="write the first episode of the first case as a flight log (mocap truth + /cmd_vel)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log every watchdog intervention on stderr")
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging

    from agilesight.app.cliutil import emit_json
    from agilesight.app.detector_args import refiner_option
    from agilesight.policy_runtime.fly import FlyOptions, fly, format_table, parse_scenarios, result_json

    log = logging.getLogger("agilesight.policy_runtime")
    log.setLevel(logging.INFO if args.verbose else logging.ERROR)
    opts = FlyOptions(
        scenarios=parse_scenarios(args.scenario),
        planner=args.planner,
        perception=args.perception,
        episodes=args.episodes,
        seed=args.seed,
        rate_hz=args.rate,
        time_limit=args.time_limit,
        log_path=args.log,
        model=args.model,
        refiner=refiner_option(args.refiner),
        corners=refiner_option(args.corners, "corners"),
        track_hints=args.track_hints,
    )
    result = fly(opts)
    if not emit_json(args, result_json(result)):
        print(format_table(result))
    return 0
