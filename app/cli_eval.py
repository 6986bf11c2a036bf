"""``agilesight eval``: pose error against mocap truth (flights) and evo-style APE (trajectories).

Two spellings share the command name (DESIGN.md):

* ``agilesight eval F.mcap [--tracks T.mcap] [--out DIR] [--profile P] [--json]``
* ``agilesight eval traj --gt FILE --est FILE [--align] [--t-max-diff S] [--t-offset S]
  [--estimate-offset] [--gt-format tum|euroc|mcap] [--est-format ...] [--json]``

so ``eval`` takes one positional argument and dispatches ``traj`` itself.
"""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_json_arg, add_overwrite_arg, prepare_out_dir
from agilesight.fileio import json_dumps

__all__ = ["register", "run"]

EPILOG = """\
examples:
  agilesight eval runs/demo/flight.mcap --tracks runs/demo/tracks.mcap --out runs/demo/eval
  agilesight eval flight.mcap                       # a log that carries /estimates/* itself
  agilesight eval theirs.mcap --tracks T.mcap --profile vicon.yaml --json
  agilesight eval traj --gt V102_groundtruth.csv --est V102.txt --align
  agilesight eval traj --gt fr2_desk_groundtruth.txt --est fr2_desk_ORB.txt --align --estimate-offset --json
  agilesight eval traj --gt log.mcap:/vicon/drone/drone --est log.mcap:/odom --t-max-diff 0.02

flight: per truth object, position error mean / SD / RMSE / max (gates 3-D, cylinders x-y),
gate yaw error modulo pi and latency, beside the AgilePilot paper's figures; with --out, also
report.md, eval.json and per-frame error plots (PNG).
traj: APE (translation) as evo_ape computes it: nearest-timestamp association within
--t-max-diff after --t-offset, optional Umeyama SE(3) alignment; poses that share a timestamp
are kept and counted one by one, as evo keeps them (--drop-duplicate-stamps drops them);
--estimate-offset first finds the time offset that best aligns the two (sub-frame).
"""

_TRAJ_ONLY = (
    "gt",
    "est",
    "gt_format",
    "est_format",
    "align",
    "correct_scale",
    "estimate_offset",
    "drop_duplicate_stamps",
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="pose error against mocap truth (flight logs) or APE between trajectories (eval traj)",
        description="Pose error against mocap truth: 'eval FLIGHT.mcap' per object, "
        "'eval traj' evo-style APE.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("target", metavar="FLIGHT.mcap|traj", help="a flight log, or the word 'traj'")
    f = p.add_argument_group("flight evaluation")
    f.add_argument(
        "--tracks", metavar="T.mcap", help="log with /estimates/* (default: the flight log itself)"
    )
    f.add_argument("--out", metavar="DIR", help="write report.md, eval.json and error plots here")
    f.add_argument("--profile", metavar="P.yaml", help="log profile mapping other topics onto the contract")
    f.add_argument("--no-plots", action="store_true", help="with --out, skip the PNG plots")
    add_overwrite_arg(f)
    f.add_argument(
        "--max-match-distance",
        type=float,
        default=2.0,
        metavar="M",
        help="largest mean track-object distance (m)",
    )
    f.add_argument(
        "--max-latency", type=float, default=0.3, metavar="S", help="latency search half-width (s)"
    )
    t = p.add_argument_group("trajectory APE (eval traj)")
    t.add_argument("--gt", metavar="FILE", help="reference: TUM, EuRoC CSV or LOG.mcap:TOPIC")
    t.add_argument("--est", metavar="FILE", help="estimate: TUM, EuRoC CSV or LOG.mcap:TOPIC")
    t.add_argument("--gt-format", choices=("tum", "euroc", "mcap"), help="override format detection")
    t.add_argument("--est-format", choices=("tum", "euroc", "mcap"), help="override format detection")
    t.add_argument("--align", action="store_true", help="Umeyama SE(3) alignment of the estimate")
    t.add_argument("--correct-scale", action="store_true", help="also correct the scale (Sim(3))")
    t.add_argument("--t-max-diff", type=float, default=0.01, metavar="S", help="association window (s, 0.01)")
    t.add_argument(
        "--t-offset", type=float, default=0.0, metavar="S", help="added to the estimate's stamps (s)"
    )
    t.add_argument(
        "--estimate-offset", action="store_true", help="find the time offset that best aligns the two first"
    )
    t.add_argument("--max-offset", type=float, default=0.5, metavar="S", help="offset search half-width (s)")
    t.add_argument(
        "--drop-duplicate-stamps",
        action="store_true",
        help="drop poses that share a timestamp (the first of each kept); by default they are kept "
        "and counted one by one, as evo_ape does",
    )
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import warnings

    from agilesight.flightlog import FlightLogWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FlightLogWarning)
        try:
            code = _run_traj(args) if args.target == "traj" else _run_flight(args)
        finally:
            for w in caught:
                if issubclass(w.category, FlightLogWarning):
                    print(f"agilesight: warning: {w.message}", file=sys.stderr)
    return code


def _run_traj(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json
    from agilesight.errors import UsageError
    from agilesight.tracking.eval_report import ape_table
    from agilesight.tracking.evaluation import ape, estimate_offset
    from agilesight.tracking.trajio import Trajectory, read_trajectory

    if not args.gt or not args.est:
        raise UsageError("eval traj: --gt FILE and --est FILE are both required")
    for name in ("tracks", "out", "profile"):
        if getattr(args, name):
            raise UsageError(f"eval traj: --{name} is for flight logs ('eval FLIGHT.mcap'), not trajectories")
    if args.t_max_diff <= 0:
        raise UsageError(f"--t-max-diff must be positive, got {args.t_max_diff}")
    keep = not args.drop_duplicate_stamps
    ref = read_trajectory(args.gt, args.gt_format, keep_duplicates=keep)
    est = read_trajectory(args.est, args.est_format, keep_duplicates=keep)
    t_offset = args.t_offset
    extra: dict = {}
    if args.estimate_offset:
        # the offset search interpolates the truth: one pose per stamp (keep_duplicates read Trajectories)
        ref_s, est_s = (t.series() if isinstance(t, Trajectory) else t for t in (ref, est))
        r = estimate_offset(ref_s, est_s, max_offset=args.max_offset, align=args.align or args.correct_scale)
        t_offset = r.t_offset
        extra = {
            "offset_estimated": True,
            "latency": r.latency,
            "offset_rmse": r.rmse,
            "offset_rmse_at_zero": r.rmse_at_zero,
            "offset_observable": r.observable,
        }
    res = ape(
        ref,
        est,
        align=args.align,
        correct_scale=args.correct_scale,
        t_max_diff=args.t_max_diff,
        t_offset=t_offset,
    )
    out = {**res.stats, "align": bool(args.align), "t_max_diff": args.t_max_diff, **extra}
    if res.scale != 1.0:
        out["scale"] = res.scale
    if not emit_json(args, out):
        title = f"APE (translation, m) of {est.name} against {ref.name}" + (
            " after SE(3) alignment" if args.align else ""
        )
        print(ape_table(res.stats, title), end="")
        if args.estimate_offset:
            print(f"estimated t_offset: {t_offset * 1e3:.2f} ms (estimate lags by {-t_offset * 1e3:.2f} ms)")
    return 0


def _run_flight(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.app.cliutil import emit_json, require_file
    from agilesight.errors import TrackingError, UsageError
    from agilesight.fileio import atomic_write_text
    from agilesight.flightlog import FlightLog, LogProfile
    from agilesight.tracking.eval_report import flight_tables, write_flight_report
    from agilesight.tracking.evaluation import evaluate_flight

    for name in _TRAJ_ONLY:
        if getattr(args, name):
            raise UsageError(
                f"--{name.replace('_', '-')} is for 'agilesight eval traj', not for a flight log"
            )
    flight = require_file(args.target, "flight log")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise UsageError(f"{args.out}: --out must be a directory, but a file of that name exists")
    if args.out:
        prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[flight, args.tracks or flight])
    profile = LogProfile.load(require_file(args.profile, "log profile")) if args.profile else None
    truth = FlightLog.read(flight, profile)
    if args.tracks:
        tracks_path = require_file(args.tracks, "tracks log")
        tracks = FlightLog.read(tracks_path).estimates
        if not tracks:
            raise TrackingError(
                f"{tracks_path}: no /estimates/* topics (is it the output of 'agilesight track'?)"
            )
    else:
        tracks = truth.estimates
        if not tracks:
            raise TrackingError(
                f"{flight}: no /estimates/* tracks in the log; run 'agilesight track {flight} --out T.mcap' "
                "and pass --tracks T.mcap"
            )
    ev = evaluate_flight(
        truth, tracks, max_match_distance=args.max_match_distance, max_latency=args.max_latency
    )
    result = ev.to_dict()
    if args.out:
        out = Path(args.out)
        write_flight_report(ev, out, str(flight), str(args.tracks or ""), plots=not args.no_plots)
        atomic_write_text(out / "eval.json", json_dumps(result) + "\n")
    if not emit_json(args, result):
        print(flight_tables(ev), end="")
        if args.out:
            print(f"report: {Path(args.out) / 'report.md'}")
    return 0
