"""``agilesight data render`` and ``agilesight data flight``: the synthetic renderer's commands.

Only argparse and :mod:`agilesight.app.cliutil` are imported here; the renderer loads inside ``run``.
"""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_json_arg, add_overwrite_arg

__all__ = ["register"]

_RENDER_EPILOG = """\
examples:
  # 20 000 colour training images (10 % of the sequences go to val), 2 worker processes
  agilesight data render --out runs/synth_train --images 20000 --seed 1 --workers 2
  # a held-out test set from another seed, all in images/val, monochrome as the T265
  agilesight data render --out runs/synth_test --images 2000 --seed 2 --val-fraction 1 --mono
  # spread a render over 4 machines (same --out on a shared disk: give every shard --resume)
  agilesight data render --out runs/big --images 100000 --seed 1 --shard 0/4 --resume
  # a killed render resumes: run the same command again with --resume
"""

_FLIGHT_EPILOG = """\
examples:
  agilesight data flight --out runs/case1.mcap --scenario case1 --seed 0
  agilesight data flight --out runs/real2.mcap --scenario real2 --seed 3 --seconds 12 --mono
  agilesight data flight --out runs/r.mcap --scenario random --seed 5 --mocap-noise 0.002 --mocap-latency 0.01
scenarios: case1 case2 case3 case4 case5 real1 real2 real3 random
"""


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard wants I/N (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard {text}: need 0 <= I < N")
    return i, n


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``render`` and ``flight`` to the ``data`` group's subparsers."""
    _add_render(sub)
    _add_flight(sub)


def _add_render(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="render a labelled synthetic fisheye keypoint dataset (Ultralytics YOLO-pose layout)",
        description="Render gates and cylinders in random PyBullet scenes through a fisheye camera and "
        "write an Ultralytics YOLO-pose dataset with per-image metadata (camera, poses, true keypoints).",
        epilog=_RENDER_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, help="output dataset folder (created; must be empty or new)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the render already in --out (same settings; images done are kept)",
    )
    add_overwrite_arg(p)
    p.add_argument("--images", type=int, required=True, help="number of images of the whole set")
    p.add_argument("--seed", type=int, default=0, help="random seed (image i depends only on seed and i)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument(
        "--shard", type=_shard, default=(0, 1), metavar="I/N", help="render every N-th image from I"
    )
    p.add_argument("--mono", action="store_true", help="8-bit grey images, as the T265 fisheye")
    p.add_argument("--camera", default=None, metavar="FILE", help="camera file (default: T265 at 424×400)")
    p.add_argument("--format", choices=("png", "jpg"), default="png", help="image format (default png)")
    p.add_argument(
        "--val-fraction", type=float, default=0.1, help="fraction of sequences in val (default 0.1)"
    )
    p.add_argument("--seq-len", type=int, default=8, help="images per sequence sharing a scene (default 8)")
    p.add_argument("--quality", type=float, default=1.0, help="cube-face resolution scale (default 1.0)")
    p.add_argument(
        "--gate-size",
        type=float,
        nargs="+",
        default=[1.5],
        metavar="M",
        help="gate opening side(s) in m (default 1.5)",
    )
    p.add_argument("--max-distance", type=float, default=12.0, help="farthest object in m (default 12)")
    p.add_argument(
        "--max-distractors", type=int, default=4, metavar="N", help="most distractors per scene (default 4)"
    )
    p.add_argument(
        "--frame-weight",
        type=float,
        default=0.15,
        metavar="W",
        help="weight of non-square frames (hard negatives) among distractors, against box 0.35, "
        "sphere 0.2, column 0.3 (default 0.15)",
    )
    p.add_argument(
        "--textures",
        default=None,
        metavar="DIR",
        help="a folder of photographs (png/jpg/…) to texture walls, floor, distractors and gates with "
        "(random crops); 'skimage': the photographs scikit-image ships (default: procedural textures only)",
    )
    p.add_argument(
        "--photo-fraction",
        type=float,
        default=0.5,
        metavar="P",
        help="with --textures: probability that a surface is photo-textured (default 0.5)",
    )
    add_json_arg(p)
    p.set_defaults(func=run_render)


def _add_flight(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser(
        "flight",
        help="render a synthetic flight log (MCAP): fisheye images, mocap truth, true keypoints",
        description="Fly the drone through a scenario on ground truth and write a flight log: 30 Hz JPEG "
        "fisheye images, camera info, /tf_static, 100 Hz mocap poses of the drone and every object, and "
        "the true keypoints of every frame.",
        epilog=_FLIGHT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    f.add_argument("--out", required=True, help="output .mcap file")
    f.add_argument("--scenario", required=True, help="case1 … case5, real1, real2, real3 or random")
    f.add_argument("--seed", type=int, default=0, help="random seed (initial positions, appearance)")
    f.add_argument("--seconds", type=float, default=None, help="flight length (default: the scenario's)")
    f.add_argument("--mono", action="store_true", help="8-bit grey images, as the T265 fisheye")
    f.add_argument("--camera", default=None, metavar="FILE", help="camera file (default: T265 at 424×400)")
    f.add_argument("--fps", type=float, default=30.0, help="camera frame rate (default 30)")
    f.add_argument("--mocap-rate", type=float, default=100.0, help="mocap rate in Hz (default 100)")
    f.add_argument("--mocap-noise", type=float, default=0.0, help="mocap position noise σ in metres")
    f.add_argument("--mocap-latency", type=float, default=0.0, help="mocap latency in seconds")
    f.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality (default 90)")
    f.add_argument(
        "--gate-size", type=float, default=1.5, metavar="M", help="gate opening side in m (default 1.5)"
    )
    f.add_argument(
        "--lab",
        action="store_true",
        help="write the log the way a lab records it: raw images on /camera/fisheye1/image_raw "
        "(realsense-ros), each body as a TransformStamped on /vicon/<body>/<body> (vicon_bridge) with its "
        "marker frame off the object frame, no camera info, /tf_static, metadata or true keypoints; the "
        "log profile and camera file (Kalibr) that read it are written beside it as OUT_profile.yaml and "
        "OUT_camera.yaml",
    )
    add_json_arg(f)
    f.set_defaults(func=run_flight)


def _camera(path: str | None):
    from agilesight.app.cliutil import require_file
    from agilesight.calib import Camera, FisheyeCamera

    if path is None:
        return FisheyeCamera.t265()
    require_file(path, "camera file")
    return Camera.load(path)


def run_render(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from agilesight.app.cliutil import emit_json, prepare_out_dir
    from agilesight.datasets.synth.dataset_writer import RenderJob, render_dataset
    from agilesight.datasets.synth.sampler import SamplerConfig, check_splittable
    from agilesight.errors import UsageError
    from agilesight.progress import progress

    _check_render_args(args)
    from agilesight.datasets.synth.randomize import RandomizationConfig, texture_photos

    camera = _camera(args.camera)
    rand = RandomizationConfig(
        gate_sizes=tuple(float(g) for g in args.gate_size),
        max_distance=args.max_distance,
        max_distractors=args.max_distractors,
        frame_weight=args.frame_weight,
        textures=texture_photos(args.textures) if args.textures else (),
        p_photo=args.photo_fraction,
    )
    cfg = SamplerConfig(
        seed=args.seed,
        mono=args.mono,
        seq_len=args.seq_len,
        val_fraction=args.val_fraction,
        quality=args.quality,
        randomization=rand,
    )
    check_splittable(cfg, args.images)
    out = prepare_out_dir(
        args.out, overwrite=args.overwrite, resume=args.resume, inputs=[args.camera] if args.camera else ()
    )
    if args.resume and out.is_dir() and any(out.iterdir()) and not (out / "render.json").is_file():
        raise UsageError(f"{out}: --resume: no render.json here, so no render to continue")
    job = RenderJob(
        out=Path(args.out),
        n_images=args.images,
        config=cfg,
        camera=camera,
        image_format=args.format,
        shard=args.shard,
        workers=args.workers,
    )
    summary = render_dataset(job, progress=lambda it, total: progress(it, "render", total))
    result = {
        "out": str(summary.out),
        "rendered": summary.rendered,
        "skipped": summary.skipped,
        "objects": summary.objects,
    }
    if not emit_json(args, result):
        print(
            f"{summary.out}: rendered {summary.rendered} images ({summary.objects} objects), "
            f"{summary.skipped} already done",
            file=sys.stdout,
        )
    return 0


def _check_render_args(args: argparse.Namespace) -> None:
    """A UsageError naming the first option of ``data render`` out of its range."""
    from agilesight.errors import UsageError

    if args.images < 0:
        raise UsageError(f"--images must be >= 0, got {args.images}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if not 0.0 <= args.val_fraction <= 1.0:
        raise UsageError(f"--val-fraction must be in [0, 1], got {args.val_fraction}")
    if args.seq_len < 1:
        raise UsageError(f"--seq-len must be >= 1, got {args.seq_len}")
    if args.quality <= 0:
        raise UsageError(f"--quality must be > 0, got {args.quality}")
    if any(g <= 0 for g in args.gate_size):
        raise UsageError(f"--gate-size must be > 0, got {args.gate_size}")
    if args.max_distance <= 0.5:
        raise UsageError(f"--max-distance must be > 0.5, got {args.max_distance}")
    if args.max_distractors < 0:
        raise UsageError(f"--max-distractors must be >= 0, got {args.max_distractors}")
    if not 0.0 <= args.frame_weight <= 100.0:
        raise UsageError(f"--frame-weight must be in [0, 100], got {args.frame_weight}")
    if not 0.0 <= args.photo_fraction <= 1.0:
        raise UsageError(f"--photo-fraction must be in [0, 1], got {args.photo_fraction}")


def run_flight(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.app.cliutil import emit_json
    from agilesight.datasets.synth.flight import FlightConfig, render_flight
    from agilesight.errors import UsageError
    from agilesight.progress import progress

    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.seconds is not None and args.seconds <= 0:
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    if args.fps <= 0 or args.mocap_rate <= 0:
        raise UsageError("--fps and --mocap-rate must be > 0")
    if args.mocap_noise < 0 or args.mocap_latency < 0:
        raise UsageError("--mocap-noise and --mocap-latency must be >= 0")
    camera = _camera(args.camera)
    cfg = FlightConfig(
        scenario=args.scenario,
        seed=args.seed,
        seconds=args.seconds,
        mono=args.mono,
        fps=args.fps,
        mocap_rate=args.mocap_rate,
        mocap_noise=args.mocap_noise,
        mocap_latency=args.mocap_latency,
        jpeg_quality=args.jpeg_quality,
        gate_size=args.gate_size,
        lab=args.lab,
    )
    out = Path(args.out)
    summary = render_flight(out, cfg, camera, progress=lambda it, total: progress(it, "flight", total))
    if args.lab:
        summary.update(_write_lab_profile(out, cfg, camera))
    if not emit_json(args, summary):
        print(
            f"{args.out}: {summary['images']} images, {summary['seconds']:.1f} s, "
            f"reached target: {summary['reached_target']}, passed gate: {summary['passed_gate']}"
        )
        if args.lab:
            print(f"read it with --profile {summary['profile']} (camera: {summary['camera']})")
    return 0


def _write_lab_profile(out, cfg, camera) -> dict:
    """Write OUT_profile.yaml and OUT_camera.yaml beside a lab-style log; their paths."""
    import numpy as np
    import yaml

    from agilesight.datasets.synth.dynamics import DroneModel
    from agilesight.datasets.synth.flight import lab_profile
    from agilesight.datasets.synth.scenarios import make_scenario
    from agilesight.fileio import atomic_write_text

    stem = out.with_suffix("")
    cam_path = stem.parent / f"{stem.name}_camera.yaml"
    prof_path = stem.parent / f"{stem.name}_profile.yaml"
    camera.save(cam_path, fmt="kalibr")
    scenario = make_scenario(cfg.scenario, np.random.default_rng([cfg.seed, 0]), cfg.gate_size)
    prof = lab_profile(scenario, DroneModel().T_B_C, cam_path.name)
    atomic_write_text(prof_path, yaml.safe_dump(prof, sort_keys=False, default_flow_style=None))
    return {"profile": str(prof_path), "camera": str(cam_path)}
