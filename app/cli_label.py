"""``agilesight data prelabel / export / import``: model-assisted labelling with Label Studio or CVAT.

Cheap at import (argparse and :mod:`agilesight.app.cliutil` only); each ``run`` imports its library.
"""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_json_arg, add_overwrite_arg, emit_json, prepare_out_dir
from agilesight.progress import progress

__all__ = ["register"]

_RAW = argparse.RawDescriptionHelpFormatter


def register(group: argparse._SubParsersAction) -> None:
    """Add the labelling-tool exchange to the ``data`` command group."""
    _add_prelabel(group)
    _add_export(group)
    _add_import(group)


def _add_prelabel(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "prelabel",
        help="run the detector over a folder of images and write its detections as a YOLO-pose dataset",
        description="Pre-label unlabelled images: the detector (--model, default the shipped one) runs on "
        "every image under IMAGES_DIR; its detections become a YOLO-pose dataset in --out (split train, "
        "images copied). Each object's confidence is kept in meta/train/<stem>.json (labels[i].meta.score, "
        "kpt_conf) with the model_version; 'data export' hands them to Label Studio as prediction scores.",
        epilog="examples:\n  agilesight data prelabel frames/ --out runs/prelabel\n"
        "  agilesight data prelabel frames/ --out runs/prelabel --model my_model/detector.onnx --conf 0.4",
        formatter_class=_RAW,
    )
    p.add_argument("images", help="folder of images (searched recursively)")
    p.add_argument("--out", required=True, help="new dataset folder (must not exist or be empty)")
    p.add_argument("--model", default=None, help="detector (.onnx or .pt); default: the shipped model")
    p.add_argument("--conf", type=float, default=0.25, help="lowest detection score kept (default 0.25)")
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_prelabel)


def _add_export(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "export",
        help="export a dataset for labelling in Label Studio (tasks + config) or CVAT (XML + YOLO Pose)",
        description="Export a keypoint dataset (YOLO-pose, COCO, ...) to a labelling tool, its labels as "
        "pre-annotations. Label Studio: OUT/label_config.xml (the project's labelling config), "
        "OUT/tasks.json (tasks with 'predictions': model_version, score, regions in percent of the image) "
        "and OUT/images/ served as local files (LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=OUT). CVAT: "
        "OUT/annotations.xml (CVAT for images 1.1, skeletons), OUT/labels.json (the skeleton labels for "
        "the label constructor), OUT/images/ and OUT/ultralytics_pose.zip (Ultralytics YOLO Pose 1.0).",
        epilog="examples:\n  agilesight data export runs/prelabel --to labelstudio --out runs/ls\n"
        "  agilesight data export runs/ds --to cvat --out runs/cvat",
        formatter_class=_RAW,
    )
    p.add_argument("src", help="dataset (YOLO folder or data.yaml, COCO JSON or folder)")
    p.add_argument("--to", required=True, choices=("labelstudio", "cvat"), help="labelling tool")
    p.add_argument("--out", required=True, help="new output folder (must not exist or be empty)")
    p.add_argument(
        "--url-prefix",
        default="/data/local-files/?d=",
        help="Label Studio: image URL prefix (default local files: /data/local-files/?d=)",
    )
    p.add_argument(
        "--document-root",
        help="Label Studio: the folder image URLs are relative to (default OUT; Label Studio's "
        "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT)",
    )
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_export)


def _add_import(group: argparse._SubParsersAction) -> None:
    p = group.add_parser(
        "import",
        help="import labels from a Label Studio or CVAT export into a new YOLO-pose dataset",
        description="Import corrected labels into agilesight's YOLO-pose layout (data.yaml without an "
        "absolute path, names {0: gate, 1: cylinder}, kpt_shape [4, 3]). Label Studio: its JSON export "
        "(each task's latest submitted annotation; tasks without one are skipped). CVAT: "
        "annotations.xml, or a CVAT export zip (CVAT for images 1.1 or Ultralytics YOLO Pose). Bad input "
        "(malformed export, unknown label, point outside the image, missing image) is one line naming "
        "the file and the task or image; nothing is written.",
        epilog="examples:\n"
        "  agilesight data import export.json --from labelstudio --images runs/ls --out runs/labelled\n"
        "  agilesight data import task_export.zip --from cvat --images runs/cvat --out runs/labelled",
        formatter_class=_RAW,
    )
    p.add_argument("file", help="the tool's export (Label Studio JSON; CVAT XML, zip or YOLO Pose folder)")
    p.add_argument(
        "--from", dest="tool", required=True, choices=("labelstudio", "cvat"), help="labelling tool"
    )
    p.add_argument("--images", help="folder holding the images (needed for Label Studio)")
    p.add_argument("--out", required=True, help="new dataset folder (must not exist or be empty)")
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_import)


def _run_prelabel(args: argparse.Namespace) -> int:
    from agilesight.errors import UsageError
    from agilesight.vision.prelabel import prelabel  # the detector: the CLI is where the domains meet

    if not 0.0 <= args.conf <= 1.0:
        raise UsageError(f"--conf {args.conf}: must be in [0, 1]")
    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.images])
    res = prelabel(args.images, args.out, model=args.model, conf=args.conf, progress=progress)
    if not emit_json(args, res):
        print(f"pre-labelled {res['images']} images ({res['objects']} objects) → {res['data_yaml']}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.datasets.formats import read_dataset

    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.src])
    ds = read_dataset(args.src)
    if args.to == "labelstudio":
        from agilesight.datasets.labelstudio import export_label_studio

        root = Path(args.document_root) if args.document_root else None
        res = export_label_studio(ds, args.out, url_prefix=args.url_prefix, document_root=root)
        what = f"{res['tasks']} tasks"
    else:
        from agilesight.datasets.cvat import export_cvat

        res = export_cvat(ds, args.out)
        what = f"{res['images']} images"
    if not emit_json(args, res):
        print(f"{what}, {res['objects']} objects → {', '.join(res['files'])}")
    return 0


def _run_import(args: argparse.Namespace) -> int:
    import tempfile

    from agilesight.datasets.labelling import write_dataset
    from agilesight.errors import UsageError

    prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[p for p in (args.file, args.images) if p])
    skipped = 0
    with tempfile.TemporaryDirectory(prefix="agilesight-import-") as tmp:
        if args.tool == "labelstudio":
            from agilesight.datasets.labelstudio import read_label_studio_export

            if not args.images:
                raise UsageError(
                    "--images DIR: the folder holding the images (Label Studio exports name them)"
                )
            ds, skipped = read_label_studio_export(args.file, args.images)
        else:
            from agilesight.datasets.cvat import read_cvat

            ds = read_cvat(args.file, args.images, unpack_dir=tmp)
        data_yaml = write_dataset(ds, args.out)
    n_obj = sum(len(im.objects) for im in ds.images)
    res = {"images": len(ds.images), "objects": n_obj, "skipped": skipped, "data_yaml": str(data_yaml)}
    if not emit_json(args, res):
        extra = f" ({skipped} tasks without an annotation skipped)" if skipped else ""
        print(f"imported {len(ds.images)} images ({n_obj} objects) → {data_yaml}{extra}")
    return 0
