"""``agilesight track F.mcap --out T.mcap``: keypoints → pose → tracker over a flight log.

A top-level command (not a group). Cheap imports only; the work is in
:func:`agilesight.tracking.pipeline.run_tracking`.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from agilesight.app.cliutil import add_json_arg

if TYPE_CHECKING:  # pragma: no cover
    from agilesight.tracking.tracker import TrackerConfig

__all__ = ["register", "run"]

EPILOG = """\
examples:
  # tracking alone: the log's true keypoints plus 1 px Gaussian noise (seeded)
  agilesight track runs/real1.mcap --out runs/real1_tracks.mcap --oracle-noise 1.0 --seed 0
  # the shipped detector (or --model M.onnx) on the images
  agilesight track flight.mcap --out tracks.mcap
  # the one-stage detector alone (faster, coarser), or a refiner of one's own
  agilesight track flight.mcap --out tracks.mcap --refiner none
  # the two-stage operating point for recall over speed (see vision val)
  agilesight track flight.mcap --out tracks.mcap --candidates 8,4 --candidate-conf 0.001 --second-pass-min 0.2
  # other tracker settings (process noise, M-of-N, timeouts)
  agilesight track flight.mcap --out tracks.mcap --oracle-noise 1 --tracker-config tracker.yaml
  # someone else's log (realsense-ros + vicon_bridge topics)
  agilesight track their.mcap --out tracks.mcap --profile their_profile.yaml
  # then measure the error against the mocap truth
  agilesight eval runs/real1.mcap --tracks runs/real1_tracks.mcap
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="detector → pose → EKF tracker over a flight log; writes /estimates/<track>",
        description="Run keypoints (detector, or the log's true keypoints plus noise) → gate/cylinder "
        "pose → multi-object EKF tracker over every image of a flight log, and write a track log "
        "(MCAP) with /estimates/<track> (PoseWithCovarianceStamped) and /detections.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", metavar="F.mcap", help="input flight log")
    p.add_argument("--out", required=True, metavar="T.mcap", help="output track log (written atomically)")
    p.add_argument(
        "--model", metavar="M", help="detector model folder or one-stage file (default: the shipped detector)"
    )
    from agilesight.app.detector_args import add_candidate_args, add_refiner_args

    add_refiner_args(p)
    add_candidate_args(p)
    p.add_argument(
        "--oracle-noise",
        type=float,
        metavar="PX",
        help="use the log's /truth/keypoints plus Gaussian noise of PX pixels instead of the detector",
    )
    p.add_argument("--profile", metavar="P", help="log profile YAML mapping other topic names onto ours")
    p.add_argument("--seed", type=int, default=0, help="seed of the oracle keypoint noise (default 0)")
    p.add_argument(
        "--sigma-px", type=float, metavar="PX", help="keypoint noise the pose covariance assumes (px)"
    )
    p.add_argument(
        "--tracker-config",
        metavar="FILE",
        help="YAML of tracker settings (TrackerConfig fields; nested 'gate:' / 'cylinder:' for the "
        "motion models, e.g. 'gate: {q_xy: 0.5}')",
    )
    p.add_argument(
        "--track-hints",
        action="store_true",
        help="also hand the detector's second stage where each confirmed track projects, so that it can find "
        "a tracked object the first stage misses (off by default: see benchmarks/bench_track_hints.py)",
    )
    add_json_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.app.cliutil import emit_json, require_file
    from agilesight.app.detector_args import candidate_options_given, candidate_settings, refiner_option
    from agilesight.errors import UsageError
    from agilesight.progress import progress
    from agilesight.tracking.pipeline import TrackRunConfig, run_tracking

    operating_point = candidate_settings(args)
    given = candidate_options_given(args)
    if args.oracle_noise is not None:
        for opt, v in (("--model", args.model), ("--refiner", args.refiner), ("--corners", args.corners)):
            if v not in (None, "auto"):
                raise UsageError(f"{opt} and --oracle-noise exclude each other (detector or true keypoints)")
        if given:
            raise UsageError(f"{given[0]} and --oracle-noise exclude each other (detector or true keypoints)")
    elif given and refiner_option(args.refiner) is None:
        raise UsageError(f"{given[0]}: only with a refiner (--refiner none runs one stage)")
    log = require_file(args.log, "flight log")
    out = Path(args.out)
    if out.resolve() == log.resolve():
        raise UsageError(f"{out}: --out must not overwrite the input log")
    if out.exists() and out.is_dir():
        raise UsageError(f"{out}: --out is a directory")
    if args.oracle_noise is not None and not args.oracle_noise >= 0:
        raise UsageError(f"--oracle-noise must be >= 0 px, got {args.oracle_noise}")
    if args.sigma_px is not None and not args.sigma_px > 0:
        raise UsageError(f"--sigma-px must be > 0 px, got {args.sigma_px}")
    if args.model is not None and not Path(args.model).is_dir():  # a model folder, or one file
        require_file(args.model, "detector model")
    refiner, corners = refiner_option(args.refiner), refiner_option(args.corners, "corners")
    for f, what in ((refiner, "refiner"), (corners, "corner model")):
        if f not in (None, "auto"):
            require_file(f, what)
    profile = None
    if args.profile is not None:
        from agilesight.profile import LogProfile

        profile = LogProfile.load(require_file(args.profile, "log profile"))
    tracker = _tracker_config(args.tracker_config)
    config = TrackRunConfig(
        oracle_noise_px=args.oracle_noise,
        model=args.model,
        refiner=refiner,
        corners=corners,
        seed=args.seed,
        sigma_px=args.sigma_px,
        tracker=tracker,
        operating_point=operating_point,
        track_hints=args.track_hints,
    )
    res = run_tracking(log, out, config, profile=profile, progress=progress)
    if not emit_json(args, res.to_dict()):
        _print_summary(res)
    return 0


def _print_summary(res) -> None:
    """The table ``track`` prints: tracks, the figures against the truth, what failed."""
    import math

    print(
        f"{res.frames} images, {res.keypoint_objects} keypoint objects, {res.measurements} poses "
        f"→ {len(res.estimates)} confirmed tracks; wrote {res.out}"
    )
    for name, n in sorted(res.estimates.items()):
        print(f"  {name:<14} {n:6d} estimates")
    for cls in ("gate", "cylinder"):
        m = res.truth.get(cls)
        if m:
            mota = f"{m['mota']:.3f}" if math.isfinite(m["mota"]) else "– (never in view)"
            motp = f"{m['motp']:.3f} m" if math.isfinite(m["motp"]) else "– (no match)"
            print(
                f"  vs truth, {cls}s: {m['id_switches']} ID switches, {m['fragmentations']} fragmentations, "
                f"MOTA {mota}, MOTP {motp}"
            )
    if "gospa" in res.truth:
        print(f"  mean GOSPA (c = 1 m, p = 1): {res.truth['gospa']:.3f} m")
    if "visibility_note" in res.truth:
        print(f"  ({res.truth['visibility_note']})")
    if res.skipped:
        print(f"  skipped {res.skipped} images without a drone pose")
    for why, n in sorted(res.pose_failures.items(), key=lambda kv: -kv[1])[:5]:
        print(f"  pose failed {n}×: {why}")


def _tracker_config(path: str | None) -> TrackerConfig:
    from agilesight.app.cliutil import require_file
    from agilesight.errors import UsageError
    from agilesight.tracking.tracker import TrackerConfig

    if path is None:
        return TrackerConfig()
    import yaml

    p = require_file(path, "tracker config")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        mark = getattr(e, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{p}:{line} not a YAML mapping of tracker settings") from None
    return TrackerConfig.from_dict(data, str(p))
