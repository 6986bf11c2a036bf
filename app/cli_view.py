"""``agilesight view``: a rerun recording of a flight log and its tracks."""

from __future__ import annotations

import argparse
from pathlib import Path

from agilesight.app.cliutil import require_file

__all__ = ["register"]

EPILOG = """examples:
  agilesight view runs/demo/flight.mcap --tracks runs/demo/tracks.mcap --out runs/demo/view.rrd
  # a lab's own log (realsense-ros images, vicon_bridge bodies) and its tracks
  agilesight track my_flight.mcap --profile my_lab.yaml --out tracks.mcap
  agilesight view my_flight.mcap --profile my_lab.yaml --tracks tracks.mcap --out flight.rrd --spawn
  # a closed-loop flight (mocap truth and commands)
  agilesight fly --scenario case1 --episodes 1 --log fly.mcap && agilesight view fly.mcap --out fly.rrd
  rerun runs/demo/view.rrd          # open it

True keypoints come from the log's /truth/keypoints, else from the mocap objects projected through
the camera (profile 'camera' and 'T_B_C', or CameraInfo and /tf_static), else are left out.
Without --tracks, the log's own /estimates/* and /detections are drawn.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="rerun recording of a flight log (images, keypoints, truth, tracks, commands)",
        description="Write a rerun recording (.rrd) of a flight log: the fisheye image with true "
        "and detected keypoints, the 3D world with the mocap truth, tracks with covariance "
        "ellipsoids, velocity commands and per-object errors.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("flight", help="flight log (MCAP)")
    p.add_argument(
        "--tracks", help="tracks log written by 'agilesight track' (MCAP; default: the flight log's own)"
    )
    p.add_argument("--out", required=True, help="output recording (.rrd)")
    p.add_argument("--profile", help="log profile YAML mapping your topics onto the contract")
    p.add_argument("--max-images", type=int, default=None, help="log at most N images")
    p.add_argument("--image-stride", type=int, default=1, help="log every N-th image (default 1)")
    p.add_argument(
        "--until",
        type=float,
        default=None,
        metavar="S",
        help="leave out everything after S seconds (the viewer opens at that moment)",
    )
    p.add_argument("--spawn", action="store_true", help="also open the rerun viewer")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import warnings

    from agilesight.flightlog import FlightLogWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FlightLogWarning)
        try:
            return _run(args)
        finally:
            for w in caught:
                if issubclass(w.category, FlightLogWarning):
                    print(f"agilesight: warning: {w.message}", file=sys.stderr)
                else:
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def _run(args: argparse.Namespace) -> int:
    from agilesight.app.viewer import write_recording
    from agilesight.errors import UsageError
    from agilesight.flightlog import FlightLog, LogProfile

    if not args.out.endswith(".rrd"):
        raise UsageError(f"--out {args.out}: a rerun recording must end in .rrd")
    if args.image_stride < 1:
        raise UsageError("--image-stride must be >= 1")
    if args.max_images is not None and args.max_images < 0:
        raise UsageError("--max-images must be >= 0")
    flight_path = require_file(args.flight, "flight log")
    if Path(args.out).is_dir():
        raise UsageError(f"--out {args.out}: is a directory")
    profile = LogProfile.load(require_file(args.profile, "log profile")) if args.profile else None
    flight = FlightLog.read(flight_path, profile=profile)
    tracks = FlightLog.read(require_file(args.tracks, "tracks log")) if args.tracks else None
    has_estimates = (tracks if tracks is not None else flight).estimates
    errors = _errors(flight, tracks if tracks is not None else flight) if has_estimates else None
    res = write_recording(
        flight,
        args.out,
        tracks=tracks,
        errors=errors,
        max_images=args.max_images,
        image_stride=args.image_stride,
        spawn=args.spawn,
        until_s=args.until,
    )
    print(f"wrote {res.path}: {res.images} images, {res.tracks} tracks")
    if res.truth == "none":
        print(f"  true keypoints: none ({res.truth_note})")
    else:
        how = "projected from the mocap objects" if res.truth == "mocap" else f"from {res.truth}"
        print(f"  true keypoints: {how}, on {res.truth_images} images")
    print(f"  detections: on {res.detection_images} images")
    return 0


def _errors(flight, tracks):
    from agilesight.app.viewer import error_series

    return error_series(flight, tracks)
