"""``agilesight calib …``: synth-board, calibrate, undistort (cheap parser; work happens in ``run``)."""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_group, add_json_arg, add_overwrite_arg, prepare_out_dir

__all__ = ["register"]

_RAW = argparse.RawDescriptionHelpFormatter


def register(sub: argparse._SubParsersAction) -> None:
    group = add_group(sub, "calib", "fisheye camera calibration: synthetic boards, calibrate, undistort")
    _add_synth_board(group)
    _add_calibrate(group)
    _add_undistort(group)


def _add_synth_board(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "synth-board",
        help="render synthetic checkerboard views through a camera model",
        description="Render checkerboard views through a camera by exact inverse mapping (per pixel: "
        "unproject, intersect the board plane, 4×4 supersampling), with random poses that cover the "
        "image up to its rim. Writes view_NNN.png, camera.yaml (the true camera) and truth.json "
        "(true board poses T_C_B and corner pixels).",
        epilog="examples:\n"
        "  agilesight calib synth-board --out runs/board --views 30 --seed 1 --noise 0.2\n"
        "  agilesight calib synth-board --camera cam.yaml --out runs/b2 --views 20 \\\n"
        "      --board checker:7x5:0.04 --seed 2 --blur --image-noise 2 --exposure\n\n"
        "--noise is the 2-D RMS error (px) given to the corners: the printed pattern is warped so\n"
        "each corner lands at its exact projection plus a random offset (per axis sigma/sqrt(2)).",
        formatter_class=_RAW,
    )
    p.add_argument(
        "--camera",
        default="t265",
        help="camera file (any format; FILE:cam1 picks a Kalibr camchain entry) or 't265' (default)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--views", type=int, default=30, metavar="N", help="number of views (default 30)")
    p.add_argument(
        "--board", default="checker:9x6:0.03", help="checker:COLSxROWS:SQUARE (default checker:9x6:0.03)"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--noise", type=float, default=0.0, metavar="PX", help="corner position noise, 2-D RMS px")
    p.add_argument("--image-noise", type=float, default=0.0, metavar="SIGMA", help="image noise, grey levels")
    p.add_argument("--blur", action="store_true", help="random Gaussian blur per view (sigma 0.3–1 px)")
    p.add_argument("--exposure", action="store_true", help="random gain and gamma per view")
    p.add_argument(
        "--supersample", type=int, default=4, metavar="S", help="S×S samples per pixel (default 4)"
    )
    add_overwrite_arg(p)
    p.set_defaults(func=_run_synth)


def _add_calibrate(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "calibrate",
        help="calibrate a fisheye (or pinhole) camera from checkerboard images",
        description="Detect checkerboard corners (findChessboardCornersSB + fisheye-adapted cornerSubPix), "
        "calibrate with cv2.fisheye.calibrate (RECOMPUTE_EXTRINSIC | CHECK_COND | FIX_SKEW, dropping "
        "ill-conditioned views) or cv2.calibrateCamera without distortion (--model pinhole), reject "
        "outlier corners and views as Kalibr does, and write the camera file and a report.",
        epilog="examples:\n"
        "  agilesight calib calibrate runs/board --board checker:9x6:0.03 --out runs/cam.yaml\n"
        "  agilesight calib calibrate imgs/ --board checker:9x6:0.025 --out cam.yaml \\\n"
        "      --report runs/calib_report --format kalibr --json\n\n"
        "COLSxROWS counts inner corners (OpenCV's pattern size); SQUARE in metres. rms is the 2-D\n"
        "RMS reprojection error in px, as cv2.fisheye.calibrate reports it.",
        formatter_class=_RAW,
    )
    p.add_argument("images", metavar="DIR", help="folder of calibration images")
    p.add_argument("--board", required=True, help="checker:COLSxROWS:SQUARE (inner corners, metres)")
    p.add_argument("--model", choices=("kb4", "pinhole"), default="kb4", help="camera model (default kb4)")
    p.add_argument("--out", required=True, metavar="CAM.yaml", help="camera file to write")
    p.add_argument(
        "--format",
        choices=("agilesight", "kalibr", "opencv", "ros"),
        default="agilesight",
        help="camera file format (default agilesight)",
    )
    p.add_argument("--report", metavar="DIR", help="write report.json, report.md and coverage.png here")
    p.add_argument(
        "--skip-unreadable", action="store_true", help="report unreadable images instead of failing"
    )
    add_overwrite_arg(p, "--report")
    add_json_arg(p)
    p.set_defaults(func=_run_calibrate)


def _add_undistort(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "undistort",
        help="undistort images or point lists to a pinhole view",
        description="Remap fisheye images to a pinhole view of the chosen field of view (maps from the "
        "camera's exact unproject/project), or map a point list (one 'u v' per line) to pinhole "
        "pixels or unit rays.",
        epilog="examples:\n"
        "  agilesight calib undistort --camera t265 runs/board/*.png --out runs/undist --fov 110\n"
        "  agilesight calib undistort --camera cam.yaml --points px.txt --out px_pinhole.txt --size 640x480\n"
        "  agilesight calib undistort --camera cam.yaml --points px.csv --out rays.txt --rays",
        formatter_class=_RAW,
    )
    p.add_argument(
        "--camera", default="t265", help="source camera file (FILE:cam1 for a camchain), or 't265'"
    )
    p.add_argument("images", nargs="*", metavar="IMAGE", help="images to undistort")
    p.add_argument("--points", metavar="FILE", help="point list to map instead of images")
    p.add_argument("--out", required=True, metavar="DIR|FILE", help="output folder (images) or file (points)")
    p.add_argument(
        "--fov", type=float, default=110.0, metavar="DEG", help="pinhole horizontal FOV (default 110)"
    )
    p.add_argument("--size", metavar="WxH", help="pinhole image size (default: the camera's)")
    p.add_argument("--rays", action="store_true", help="points: write unit rays 'x y z' instead of pixels")
    add_overwrite_arg(p, "--out (images)")
    add_json_arg(p)
    p.set_defaults(func=_run_undistort)


def _run_synth(args: argparse.Namespace) -> int:
    from agilesight.calib.board import parse_board
    from agilesight.calib.pipeline import load_camera_arg, synth_board_directory
    from agilesight.errors import UsageError
    from agilesight.progress import progress

    board = parse_board(args.board)
    if args.views < 1:
        raise UsageError(f"--views {args.views}: need at least 1 view")
    if args.noise < 0 or args.image_noise < 0:
        raise UsageError("--noise and --image-noise must be ≥ 0")
    if not 1 <= args.supersample <= 8:
        raise UsageError(f"--supersample {args.supersample}: expected 1…8")
    camera = load_camera_arg(args.camera)
    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.camera.split(":")[0]])
    synth_board_directory(
        camera,
        board,
        args.out,
        args.views,
        args.seed,
        corner_noise_px=args.noise,
        image_noise=args.image_noise,
        blur=args.blur,
        exposure=args.exposure,
        supersample=args.supersample,
        progress=lambda it, desc, total: progress(it, desc, total),
    )
    print(f"wrote {args.views} views of {board.spec}, camera.yaml and truth.json to {args.out}")
    return 0


def _run_calibrate(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json
    from agilesight.calib.board import parse_board
    from agilesight.calib.pipeline import calibrate_directory
    from agilesight.progress import progress

    board = parse_board(args.board)
    if args.report:
        prepare_out_dir(args.report, "--report", overwrite=args.overwrite, inputs=[args.images])
    run = calibrate_directory(
        args.images,
        board,
        model=args.model,
        out=args.out,
        fmt=args.format,
        report_dir=args.report,
        skip_unreadable=args.skip_unreadable,
        progress=lambda it, desc, total: progress(it, desc, total),
    )
    s = run.summary
    s["camera_file"] = str(args.out)
    if emit_json(args, s):
        return 0
    print(
        f"{s['model']} camera {s['width']}×{s['height']} from {s['views_used']} views "
        f"({s['views_rejected']} rejected)"
    )
    print(
        f"rms {s['rms']:.4f} px over {s['corners_used']} corners "
        f"({s['corners_rejected']} outlier corners dropped)"
    )
    std = s["std"]
    for n in ("fx", "fy", "cx", "cy"):
        print(f"  {n:3s} {s[n]:12.5f}  ± {std[n]:.4f}")
    for i, k in enumerate(s["k"]):
        print(f"  k{i + 1}  {k:12.7f}  ± {std[f'k{i + 1}']:.6f}")
    for r in s["rejected"]:
        print(f"  rejected {r['image']}: {r['reason']}")
    print(f"wrote {args.out}" + (f" and a report in {args.report}" if args.report else ""))
    return 0


def _parse_size(text: str | None) -> tuple[int, int] | None:
    from agilesight.errors import UsageError

    if text is None:
        return None
    parts = text.lower().replace("×", "x").split("x")
    try:
        w, h = (int(v) for v in parts)
    except ValueError:
        raise UsageError(f"--size {text!r}: expected WxH, e.g. 640x480") from None
    if w <= 0 or h <= 0:
        raise UsageError(f"--size {text!r}: width and height must be positive")
    return w, h


def _run_undistort(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from agilesight.app.cliutil import emit_json
    from agilesight.calib.pipeline import load_camera_arg
    from agilesight.calib.undistort import pinhole_view, read_points, undistort_points, write_points
    from agilesight.errors import UsageError
    from agilesight.progress import progress

    if bool(args.images) == bool(args.points):
        raise UsageError("give either images or --points FILE (not both, not neither)")
    size = _parse_size(args.size)
    camera = load_camera_arg(args.camera)
    target = pinhole_view(camera, args.fov, size)
    if args.points:
        uv = read_points(args.points)
        if Path(args.out).resolve() == Path(args.points).resolve():
            raise UsageError(f"--out {args.out}: would overwrite the input point file")
        if args.rays:
            out = undistort_points(uv, camera, None)
            header = "x y z unit rays, camera frame (x right, y down, z forward)"
        else:
            out = undistort_points(uv, camera, target)
            header = (
                f"u v pinhole pixels: fx {target.fx:.6f} fy {target.fy:.6f} "
                f"cx {target.cx:.3f} cy {target.cy:.3f} "
                f"{target.width}x{target.height}"
            )
        write_points(args.out, out, header)
        n_bad = int((~np.isfinite(out).all(axis=1)).sum()) if out.size else 0
        res = {"points": len(uv), "unmapped": n_bad, "out": args.out, "pinhole": _pinhole_dict(target)}
        if not emit_json(args, res):
            print(
                f"mapped {len(uv) - n_bad} of {len(uv)} points to {args.out}"
                + (f" ({n_bad} NaN)" if n_bad else "")
            )
        return 0
    return _undistort_images(args, camera, target, progress, emit_json)


def _pinhole_dict(cam) -> dict:
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}


def _undistort_images(args, camera, target, progress, emit_json) -> int:
    from pathlib import Path

    import cv2
    import numpy as np

    from agilesight.calib.formats import write_camera
    from agilesight.calib.pipeline import IMAGE_SUFFIXES
    from agilesight.calib.undistort import undistort_image, undistort_maps
    from agilesight.errors import UsageError
    from agilesight.fileio import atomic_write_bytes

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    inputs = [Path(p) for p in args.images]
    images = []
    for p in inputs:
        if p.suffix.lower() not in IMAGE_SUFFIXES or not p.is_file():
            raise UsageError(f"{p}: not an image file")
        img = cv2.imdecode(np.fromfile(str(p), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise UsageError(f"{p}: cannot read image (not a valid image file)")
        if img.shape[:2] != (camera.height, camera.width):
            raise UsageError(
                f"{p}: image is {img.shape[1]}×{img.shape[0]}, camera is {camera.width}×{camera.height}"
            )
        dest = out / (p.stem + ".png")
        if dest.resolve() == p.resolve():
            raise UsageError(f"{p}: the output would overwrite the input (choose another --out)")
        images.append((p, dest, img))
    if len({d for _, d, _ in images}) != len(images):
        raise UsageError("two input images share a name; the outputs would collide")
    prepare_out_dir(out, overwrite=args.overwrite, inputs=[p for p, _, _ in images])
    maps = undistort_maps(camera, target)
    out.mkdir(parents=True, exist_ok=True)
    for _, dest, img in progress(images, "undistorting", len(images)):
        ok, png = cv2.imencode(".png", undistort_image(img, camera, target, maps))
        atomic_write_bytes(dest, png.tobytes())
    write_camera(target, out / "pinhole.yaml")
    res = {"images": len(images), "out": str(out), "pinhole": _pinhole_dict(target)}
    if not emit_json(args, res):
        print(f"wrote {len(images)} undistorted images and pinhole.yaml to {out}")
    return 0
