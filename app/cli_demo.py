"""``agilesight demo``: the end-to-end main job on built-in defaults."""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_json_arg, add_overwrite_arg

__all__ = ["register"]

EPILOG = """examples:
  agilesight demo                               # runs/demo: flight, tracks, report, recording
  agilesight demo --overwrite                   # again, replacing what runs/demo holds
  agilesight demo --out /tmp/d --scenario real1 --seconds 6
  agilesight demo --oracle-noise 1.0            # true keypoints + 1 px noise instead of the detector
  rerun runs/demo/demo.rrd                      # look at it
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: render a flight, detect → pose → track → plan, evaluate, record",
        description="Render a synthetic flight, run the shipped detector → IPPE pose → EKF tracker → "
        "PPO planner over it, evaluate against the mocap truth, and write flight.mcap, "
        "tracks.mcap, report.md (+ plots) and demo.rrd into --out; print the error table.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--scenario", default="real2", help="flight scenario (default real2; see 'data flight')")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--seconds", type=float, default=10.0, help="flight length in seconds (default 10)")
    p.add_argument("--model", help="detector model folder or file (default: the one shipped in the package)")
    p.add_argument(
        "--oracle-noise",
        type=float,
        default=None,
        metavar="PX",
        help="use the true keypoints plus PX pixels of noise instead of the detector",
    )
    p.add_argument(
        "--planner",
        default="policy",
        help="policy (default: the shipped PPO policy), policy:PATH or apf (the potential-field baseline)",
    )
    p.add_argument("--image-stride", type=int, default=1, help="log every N-th image into demo.rrd")
    p.add_argument(
        "--track-hints",
        action="store_true",
        help="also hand the detector's second stage where each confirmed track projects (see 'track')",
    )
    p.add_argument(
        "--colour",
        action="store_true",
        help="render colour frames (default: 8-bit grey, as the T265 and the detector's training renders)",
    )
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json, prepare_out_dir
    from agilesight.app.demo import DemoConfig, run_demo
    from agilesight.errors import UsageError
    from agilesight.progress import progress

    if args.seconds is not None and not args.seconds > 0:
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    if args.image_stride < 1:
        raise UsageError(f"--image-stride must be >= 1, got {args.image_stride}")
    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.model] if args.model else ())
    cfg = DemoConfig(
        scenario=args.scenario,
        seed=args.seed,
        seconds=args.seconds,
        model=args.model,
        oracle_noise=args.oracle_noise,
        planner=args.planner,
        image_stride=args.image_stride,
        track_hints=args.track_hints,
        mono=not args.colour,
    )
    quiet = args.json == "-"
    res = run_demo(args.out, cfg, progress=progress, log=(lambda s: None) if quiet else print)
    if not emit_json(args, {"evaluation": res.evaluation, "commands": res.commands, "timings": res.timings}):
        print()
        print(res.table.strip())
        print()
        print(f"wrote {res.flight}, {res.tracks}, {res.report}, {res.recording}")
    return 0
