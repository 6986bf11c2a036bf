"""``agilesight data check / stats / split / augment / convert / annotate / show``.

Cheap at import (argparse and :mod:`agilesight.app.cliutil` only); each ``run`` imports its library.
"""

from __future__ import annotations

import argparse
import sys

from agilesight.app.cliutil import (
    add_json_arg,
    add_overwrite_arg,
    emit_json,
    prepare_out_dir,
    require_dir,
    require_file,
)
from agilesight.progress import progress

__all__ = ["register"]

_RAW = argparse.RawDescriptionHelpFormatter


def register(group: argparse._SubParsersAction) -> None:
    """Add the dataset tools to the ``data`` command group."""
    _add_check(group)
    _add_stats(group)
    _add_split(group)
    _add_augment(group)
    _add_convert(group)
    _add_annotate(group)
    _add_show(group)


def _add_check(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "check",
        help="QA a YOLO-pose dataset (Ultralytics' checks and more); --fix applies safe fixes",
        description="Check a YOLO-pose keypoint dataset: what Ultralytics' loader rejects (column count, "
        "range, kpt_shape, flip_idx) and more (keypoints outside their box, duplicates, corner order, "
        "images without labels, labels without images, unreadable images). Prints file:line: message; "
        "exit 2 on errors.",
        epilog="examples:\n  agilesight data check runs/ds\n  agilesight data check runs/ds --fix   "
        "# originals go to runs/ds/labels.bak/",
        formatter_class=_RAW,
    )
    p.add_argument("dir", help="dataset folder (with data.yaml) or the data.yaml")
    p.add_argument(
        "--fix", action="store_true", help="apply the safe fixes (clip, re-order, drop degenerate)"
    )
    p.add_argument("--strict", action="store_true", help="treat warnings as errors")
    p.add_argument("--quiet", action="store_true", help="print errors only, not warnings")
    add_json_arg(p)
    p.set_defaults(func=_run_check)


def _add_stats(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "stats",
        help="counts per class, visibility, object size and distance histograms (PNG + JSON)",
        description="Statistics of a keypoint dataset: objects per class, keypoint visibility, object size "
        "(px) and distance (m, from the per-image metadata JSON when present).",
        epilog="examples:\n  agilesight data stats runs/ds\n"
        "  agilesight data stats runs/ds --out runs/ds_stats --json",
        formatter_class=_RAW,
    )
    p.add_argument("dir", help="dataset (YOLO folder, COCO JSON or folder, Label Studio JSON)")
    p.add_argument("--out", help="folder for stats.json and stats.png")
    p.add_argument("--bins", type=int, default=20, help="histogram bins (default 20)")
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_stats)


def _add_split(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "split",
        help="deterministic train/val split grouped by sequence/flight",
        description="Split a YOLO-pose dataset into train and val, grouped so that frames of one sequence "
        "never straddle the two. The group of an image is its metadata's 'seq' field "
        "(meta/<split>/<stem>.json), "
        "else its file-name prefix: the stem without a trailing frame number ('flight3_000120' → 'flight3'); "
        "purely numeric stems are grouped in blocks of --block consecutive numbers. "
        "Default output: list files DIR/split_train.txt, DIR/split_val.txt and DIR/split.yaml (Ultralytics "
        "loads split.yaml); no image or label is moved or changed, and an earlier split's files are replaced "
        "only with --overwrite. With --copy OUT: a new full layout in OUT.",
        epilog="examples:\n  agilesight data split runs/ds --val 0.2 --seed 0\n"
        "  agilesight data split runs/ds --val 0.2 --seed 0 --copy runs/ds_split\n"
        "  agilesight data split runs/one_video --val 0.2 --cut-sequences --block 50   # blocks of 50 frames",
        formatter_class=_RAW,
    )
    p.add_argument("dir", help="dataset folder (with data.yaml)")
    p.add_argument("--val", type=float, default=0.2, help="fraction of images in val (default 0.2)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--block",
        type=int,
        default=100,
        help="group size for numeric file names, and with --cut-sequences for frame numbers (default 100)",
    )
    p.add_argument(
        "--cut-sequences",
        action="store_true",
        help="cut each sequence into blocks of --block consecutive frame numbers (e.g. a dataset of one "
        "video: its frames then meet across the split only at block edges)",
    )
    p.add_argument(
        "--copy", metavar="OUT", help="write a new dataset with the split into OUT instead of lists"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier split's files (DIR/split_*.txt, split.yaml); empty a non-empty --copy OUT",
    )
    add_json_arg(p)
    p.set_defaults(func=_run_split)


def _add_augment(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "augment",
        help="write K augmented copies of every image (flip, rotate, HSV, scale, blur, noise, cutout, "
        "mosaic)",
        description="Augment a dataset into a new YOLO-pose dataset: the paper's pipeline (horizontal flip "
        "p=0.5 with per-class flip permutation, rotation ±10°, HSV gains 0.015/0.2/0.2) plus "
        "scale/translate, "
        "blur, noise, cutout and optional mosaic. Keypoints move exactly with the pixels. Reproducible from "
        "--seed.",
        epilog="examples:\n  agilesight data augment runs/ds --out runs/ds_aug --copies 3 --seed 0\n"
        "  agilesight data augment runs/ds --out runs/ds_aug --copies 2 --paper --keep-originals",
        formatter_class=_RAW,
    )
    p.add_argument("src", help="source dataset")
    p.add_argument("--out", required=True, help="output folder (a new YOLO-pose dataset)")
    add_overwrite_arg(p)
    p.add_argument("--copies", type=int, default=1, help="augmented copies per image (default 1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--paper", action="store_true", help="the paper's pipeline only (flip, ±10°, HSV)")
    p.add_argument("--mosaic", type=float, default=0.0, help="probability of a 4-image mosaic (default 0)")
    p.add_argument("--degrees", type=float, help="rotation range ±deg (default 10)")
    p.add_argument("--fliplr", type=float, help="horizontal flip probability (default 0.5)")
    p.add_argument("--keep-originals", action="store_true", help="also copy the source images unchanged")
    p.add_argument(
        "--splits",
        default="train",
        help="splits to augment, comma-separated (default train; others are copied unchanged)",
    )
    add_json_arg(p)
    p.set_defaults(func=_run_augment)


def _add_convert(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "convert",
        help="convert between YOLO-pose, COCO keypoints and AlphaPilot corner JSON (reads CVAT and Label "
        "Studio exports too)",
        description="Convert a keypoint dataset. Reads a YOLO-pose folder or data.yaml, COCO keypoints JSON "
        "(ours or CVAT's), a folder of COCO JSON files, a Label Studio JSON export, or an AlphaPilot corner "
        "JSON (gates' 4 inner corners TL TR BR BL in pixels; an empty list: a frame without a gate); writes "
        "YOLO-pose, COCO (one JSON per split, images copied) or AlphaPilot JSON (images not copied).",
        epilog="examples:\n  agilesight data convert runs/ds --to coco --out runs/ds_coco\n"
        "  agilesight data convert cvat/annotations/person_keypoints_default.json --to yolo --out runs/ds\n"
        "  agilesight data convert project.json --images ls_images/ --to yolo --out runs/ds\n"
        "  agilesight data convert --from alphapilot labels.json --images imgs/ --out runs/ds --bar-width 3\n"
        "  agilesight data convert runs/ds --to alphapilot --out runs/labels.json",
        formatter_class=_RAW,
    )
    p.add_argument("src", help="source dataset (folder or JSON)")
    p.add_argument(
        "--from",
        dest="src_format",
        default="auto",
        choices=("auto", "alphapilot"),
        help="source format (default: found by looking at it; alphapilot: {image: [[x1, y1, …, x4, y4]]})",
    )
    p.add_argument(
        "--to",
        choices=("yolo", "coco", "alphapilot"),
        help="output format (default yolo with --from alphapilot)",
    )
    p.add_argument("--out", required=True, help="output folder (--to alphapilot: a .json file or a folder)")
    add_overwrite_arg(p)
    p.add_argument("--images", help="folder of the images a JSON refers to (default: beside the JSON)")
    p.add_argument("--split", default=None, help="split name for a single JSON source (default train)")
    p.add_argument(
        "--val",
        type=float,
        default=None,
        metavar="FRACTION",
        help="put the last FRACTION of the images in file-name order (the end of a sequence) into val, "
        "the rest into train",
    )
    p.add_argument(
        "--bar-width",
        type=float,
        help="AlphaPilot source: grow each box by the frame's bar width beyond the corners (pixels, or a "
        "fraction < 1 of the gate side)",
    )
    add_json_arg(p)
    p.set_defaults(func=_run_convert)


def _add_annotate(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "annotate",
        help="auto-label a mocap flight log: project every known object into every image",
        description="Auto-labelling from a mocap log: each body's mocap pose is interpolated to the image's "
        "exposure time (+ --time-offset), the camera extrinsics T_B_C applied, every object's 3-D keypoints "
        "projected through the camera model; keypoints hidden behind other known objects get v = 1, those "
        "outside the image v = 0. Writes a YOLO-pose dataset (with meta/ JSON: stamp, poses, distances).",
        epilog="examples:\n  agilesight data annotate flight.mcap --out runs/labels\n"
        "  agilesight data annotate lab.mcap --profile vicon.yaml --time-offset -0.012 --out runs/labels",
        formatter_class=_RAW,
    )
    p.add_argument("log", help="flight log (MCAP)")
    p.add_argument("--out", required=True, help="output dataset folder")
    add_overwrite_arg(p)
    p.add_argument("--time-offset", type=float, default=0.0, help="seconds added to image stamps (default 0)")
    p.add_argument("--profile", help="log profile YAML mapping other topics onto the contract")
    p.add_argument("--val", type=float, default=0.0, help="fraction of frames (in contiguous blocks) to val")
    p.add_argument("--every", type=int, default=1, help="use every N-th image (default 1)")
    p.add_argument("--min-keypoints", type=int, default=1, help="drop objects with fewer labelled keypoints")
    p.add_argument("--jpeg", action="store_true", help="write JPEG images instead of PNG")
    p.add_argument("--keep-occluded", action="store_true", help="keep objects whose keypoints are all hidden")
    add_json_arg(p)
    p.set_defaults(func=_run_annotate)


def _add_show(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "show",
        help="draw labels over images into a rerun recording (.rrd) or PNG overlays",
        description="Show a dataset or a flight log's labels: images with keypoints, boxes and skeleton "
        "lines in a rerun recording (open it with 'rerun X.rrd'), and/or PNG overlays.",
        epilog="examples:\n  agilesight data show runs/ds --out runs/ds.rrd\n"
        "  agilesight data show flight.mcap --out runs/flight.rrd --png runs/overlays --max 50",
        formatter_class=_RAW,
    )
    p.add_argument("src", help="dataset (folder/JSON) or flight log (.mcap)")
    p.add_argument("--out", help="rerun recording to write (.rrd)")
    p.add_argument("--png", help="folder for PNG overlays")
    add_overwrite_arg(p, "--png")
    p.add_argument("--max", type=int, default=0, help="at most this many images (default all)")
    p.add_argument("--topic", default="/truth/keypoints", help="keypoints topic of a flight log")
    p.add_argument("--profile", help="log profile YAML (flight logs)")
    p.add_argument("--jpeg-quality", type=int, default=80, help="JPEG quality in the recording (default 80)")
    p.set_defaults(func=_run_show)


def _run_check(args: argparse.Namespace) -> int:
    from agilesight.datasets.check import check_dataset

    rep = check_dataset(args.dir, fix=args.fix, progress=progress)
    if emit_json(args, rep.to_dict()):
        return 2 if rep.errors or (args.strict and rep.warnings) else 0
    for issue in rep.issues:
        if args.quiet and issue.severity != "error":
            continue
        print(issue)
    fixed = sum(i.fixed for i in rep.issues)
    summary = (
        f"{rep.images} images, {rep.labels} label files, {rep.objects} objects: "
        f"{len(rep.errors)} errors, {len(rep.warnings)} warnings"
    )
    if args.fix:
        summary += f", {fixed} fixed in {len(rep.fixed_files)} files"
        if rep.backup_dir:
            summary += f" (originals in {rep.backup_dir})"
    elif any(i.fixable for i in rep.issues):
        summary += " (--fix applies the safe fixes)"
    print(summary, file=sys.stderr)
    return 2 if rep.errors or (args.strict and rep.warnings) else 0


def _run_stats(args: argparse.Namespace) -> int:
    from agilesight.datasets.formats import read_dataset
    from agilesight.datasets.stats import compute_stats, format_stats, write_stats

    if args.out:
        prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.dir])
    st = compute_stats(read_dataset(args.dir), bins=args.bins)
    if args.out:
        write_stats(st, args.out)
    if not emit_json(args, st):
        print(format_stats(st))
    return 0


def _run_split(args: argparse.Namespace) -> int:
    from agilesight.datasets.split import split_dataset
    from agilesight.errors import UsageError

    if not 0 <= args.val <= 1:
        raise UsageError(f"--val {args.val}: must be between 0 and 1")
    if args.copy:
        prepare_out_dir(args.copy, "--copy", overwrite=args.overwrite, inputs=[args.dir])
    res = split_dataset(
        require_dir(args.dir),
        args.val,
        args.seed,
        block=args.block,
        copy_to=args.copy,
        overwrite=args.overwrite,
        cut=args.cut_sequences,
    )
    if not emit_json(args, res):
        print(
            f"train {res['train']} images, val {res['val']} images ({res['val_fraction']:.3f}); "
            f"{res['groups']} groups ({res['val_groups']} in val); wrote {res['data_yaml']}"
        )
    return 0


def _run_augment(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from agilesight.datasets.augment import PAPER_CONFIG, AugmentConfig
    from agilesight.datasets.augment_dataset import augment_dataset
    from agilesight.errors import UsageError

    if args.copies < 0:
        raise UsageError(f"--copies {args.copies}: must be ≥ 0")
    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.src])
    cfg = PAPER_CONFIG if args.paper else AugmentConfig()
    kw = {"mosaic": args.mosaic}
    if args.degrees is not None:
        kw["degrees"] = args.degrees
    if args.fliplr is not None:
        kw["fliplr"] = args.fliplr
    cfg = replace(cfg, **kw)
    res = augment_dataset(
        args.src,
        args.out,
        args.copies,
        args.seed,
        cfg,
        keep_originals=args.keep_originals,
        splits=[s for s in args.splits.split(",") if s],
        progress=progress,
    )
    if not emit_json(args, res):
        print(f"wrote {res['images']} images ({res['objects']} objects) to {res['out']}")
    return 0


def _run_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.datasets.alphapilot import read_alphapilot, write_alphapilot
    from agilesight.datasets.coco import write_coco
    from agilesight.datasets.formats import detect_format, read_dataset
    from agilesight.datasets.yolo import write_yolo
    from agilesight.errors import UsageError

    alpha = args.src_format == "alphapilot" or (
        args.src_format == "auto" and detect_format(args.src) == "alphapilot"
    )
    to = args.to or ("yolo" if alpha else None)
    if to is None:
        raise UsageError("--to: give the output format (yolo, coco or alphapilot)")
    if args.bar_width is not None and not alpha:
        raise UsageError("--bar-width: only with an AlphaPilot source (--from alphapilot)")
    if to != "alphapilot":  # an AlphaPilot JSON is one file: write_alphapilot checks it
        prepare_out_dir(
            args.out, overwrite=args.overwrite, inputs=[args.src] + ([args.images] if args.images else [])
        )
    if alpha:
        ds = read_alphapilot(args.src, args.images, args.bar_width, args.split or "train")
    else:
        ds = read_dataset(args.src, images_dir=args.images)
    if args.val is not None:
        if not 0.0 < args.val < 1.0:
            raise UsageError(f"--val {args.val}: must be in (0, 1)")
        if args.split:
            raise UsageError("--val and --split exclude each other")
        order = sorted(ds.images, key=lambda im: im.image_path.name)
        n_val = max(1, round(args.val * len(order)))
        for i, im in enumerate(order):
            im.meta["split"] = "val" if i >= len(order) - n_val else "train"
        ds.images = [im for im in order if im.split == "train"] + [im for im in order if im.split == "val"]
    if args.split:
        for im in ds.images:
            im.meta["split"] = args.split
    skipped = 0
    if to == "yolo":
        written = [write_yolo(ds, args.out)]
    elif to == "coco":
        written = write_coco(ds, args.out)
    else:
        f, skipped = write_alphapilot(ds, args.out, overwrite=args.overwrite)
        written = [f]
    n_obj = sum(len(im.objects) for im in ds.images)
    res = {
        "images": len(ds.images),
        "objects": n_obj,
        "out": str(Path(args.out)),
        "files": [str(w) for w in written],
    }
    if to == "alphapilot":
        res["skipped"] = skipped
    if not emit_json(args, res):
        note = f" ({skipped} objects without all 4 gate corners left out)" if skipped else ""
        print(f"{len(ds.images)} images, {n_obj} objects → {', '.join(map(str, written))}{note}")
    return 0


def _run_annotate(args: argparse.Namespace) -> int:
    from agilesight.datasets.annotate import annotate_log

    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.log])
    res = annotate_log(
        require_file(args.log, "flight log"),
        args.out,
        time_offset=args.time_offset,
        profile=args.profile,
        val=args.val,
        every=args.every,
        min_keypoints=args.min_keypoints,
        image_ext=".jpg" if args.jpeg else ".png",
        progress=progress,
        keep_occluded=args.keep_occluded,
    )
    if not emit_json(args, res):
        print(f"labelled {res['images']} images ({res['objects']} objects) → {res['data_yaml']}")
    return 0


def _run_show(args: argparse.Namespace) -> int:
    from agilesight.datasets.show import show
    from agilesight.errors import UsageError

    if not args.out and not args.png:
        raise UsageError("give --out X.rrd and/or --png DIR")
    if args.png:
        prepare_out_dir(args.png, "--png", overwrite=args.overwrite, inputs=[args.src])
    res = show(
        args.src,
        rrd=args.out,
        png_dir=args.png,
        max_images=args.max,
        topic=args.topic,
        profile=args.profile,
        jpeg_quality=args.jpeg_quality,
        progress=progress,
    )
    print(
        f"showed {res['images']} images ({res['objects']} objects)" + "".join(f" → {f}" for f in res["files"])
    )
    return 0
