"""``agilesight vision …``: train, val, export, detect, eval-keypoints (cheap parser, heavy work in run)."""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_group, add_json_arg, add_overwrite_arg, prepare_out_dir
from agilesight.app.detector_args import (
    add_candidate_args,
    add_refiner_args,
    apply_candidate_args,
    refiner_option,
)

__all__ = ["register"]

_RAW = argparse.RawDescriptionHelpFormatter


def _imgsz(s: str) -> tuple[int, int]:
    """ "448x416" (width x height) or "448" → (height, width)."""
    try:
        if "x" in s:
            w, h = (int(v) for v in s.lower().split("x"))
        else:
            w = h = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--imgsz {s!r}: expected WIDTHxHEIGHT, e.g. 448x416") from None
    if w % 32 or h % 32 or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"--imgsz {s!r}: width and height must be positive multiples of 32")
    return (h, w)


def _sigmas(s: str) -> list[float]:
    try:
        v = [float(x) for x in s.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--sigmas {s!r}: expected numbers, e.g. 0.05,0.05,0.05,0.05"
        ) from None
    if not v or any(x <= 0 for x in v):
        raise argparse.ArgumentTypeError(f"--sigmas {s!r}: every sigma must be > 0")
    return v


def _range(s: str) -> tuple[float, float]:
    try:
        v = [float(x) for x in s.replace(",", " ").split()]
    except ValueError:
        v = []
    if len(v) != 2 or not 0 < v[0] <= v[1]:
        raise argparse.ArgumentTypeError(f"{s!r}: expected LO,HI with 0 < LO <= HI, e.g. 0.5,4")
    return v[0], v[1]


def register(sub: argparse._SubParsersAction) -> None:
    g = add_group(sub, "vision", "keypoint detector: train, validate, export, detect, COCO keypoint AP")
    _add_train(g)
    _add_finetune(g)
    _add_train_refiner(g)
    _add_val(g)
    _add_export(g)
    _add_detect(g)
    _add_eval_keypoints(g)


def _add_train(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "train",
        help="train the keypoint detector on a YOLO-pose dataset",
        formatter_class=_RAW,
        epilog="example:\n"
        "  agilesight vision train --data runs/ds/data.yaml --out runs/det --epochs 30 --scale p",
    )
    p.add_argument("--data", required=True, help="data.yaml (or its folder) of a YOLO-pose dataset")
    p.add_argument("--out", required=True, help="run folder (last.pt, best.pt, results.csv/png)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument(
        "--imgsz",
        type=_imgsz,
        default=None,
        help="WIDTHxHEIGHT, multiples of 32 (default 448x416, or with --init the checkpoint's)",
    )
    p.add_argument("--scale", default="p", help="width/depth: n (YOLOv8n), t, p, f (smallest); default p")
    p.add_argument("--channels", type=int, choices=(1, 3), default=1, help="1 = mono (T265), 3 = BGR")
    p.add_argument("--optimizer", choices=("adamw", "sgd"), default="adamw")
    p.add_argument("--lr", type=float, default=0.0, help="initial learning rate (0: adamw 0.002, sgd 0.01)")
    p.add_argument("--warmup-epochs", type=float, default=1.0)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init", default="", help="start from the weights of this checkpoint")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (torchrun for several GPUs)")
    p.add_argument("--workers", type=int, default=0, help="data-loader worker processes")
    p.add_argument("--val-every", type=int, default=1, help="validate every N epochs")
    p.add_argument(
        "--save-period",
        type=int,
        default=0,
        metavar="N",
        help="also keep every N-th epoch's weights as OUT/epochN.pt (default 0: last.pt and best.pt only)",
    )
    p.add_argument("--val-max-images", type=int, default=0, help="validate on at most N images (0 = all)")
    p.add_argument("--sigmas", type=_sigmas, default=None, help="training OKS sigmas per keypoint")
    p.add_argument("--reg-max", type=int, default=16, help="DFL bins per box side")
    p.add_argument(
        "--head-width", type=int, default=0, help="hidden width of the box/class heads (0: Ultralytics')"
    )
    p.add_argument("--max-train-images", type=int, default=0, help="use at most N training images (0 = all)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_train)


def _add_finetune(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "finetune",
        help="adapt every stage of a model folder to your own labelled frames, with a before/after table",
        description="Fine-tune the detector (one-stage network, refiner, corner model) of a model folder "
        "(default: the shipped one) on your labelled frames (YOLO-pose dataset with train and val splits; "
        "e.g. from 'data convert'), with renders mixed in so that nothing is forgotten, within a time "
        "budget. Writes a model folder into --out (checkpoints under --out/checkpoints; --resume goes on "
        "where a run stopped) and a model card with the before/after table on the val split: recall, "
        "precision and corner error (a gate is found when a detection's corners lie on average within "
        "10 % of its diagonal).",
        formatter_class=_RAW,
        epilog="examples:\n"
        "  agilesight vision finetune --data runs/mine/data.yaml --out runs/mine_model --minutes 20\n"
        "  agilesight vision finetune --data runs/mine/data.yaml --out runs/mine_model --resume\n"
        "  agilesight vision val --model runs/mine_model --data runs/mine/data.yaml",
    )
    p.add_argument("--data", required=True, help="data.yaml (or its folder) with train and val splits")
    p.add_argument("--out", required=True, help="output model folder (new, or the run to --resume)")
    p.add_argument("--init", default=None, help="model folder to start from (default: the shipped one)")
    p.add_argument("--minutes", type=float, default=30.0, help="time budget in minutes (default 30)")
    p.add_argument(
        "--renders",
        default=None,
        help="rendered dataset (data.yaml) to mix in (default: render a small set into --out/checkpoints)",
    )
    p.add_argument(
        "--n-renders",
        type=int,
        default=0,
        help="frames to render when --renders is not given (default: as many as your train images, 16-200)",
    )
    p.add_argument("--resume", action="store_true", help="go on with the run in --out")
    add_overwrite_arg(p)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--batch", type=int, default=16, help="one-stage batch size (default 16)")
    add_json_arg(p)
    p.set_defaults(func=_run_finetune)


def _add_train_refiner(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "train-refiner",
        help="train the second-stage refiner (re-scores, re-boxes and re-locates keypoints per object)",
        formatter_class=_RAW,
        epilog="example:\n"
        "  agilesight vision train-refiner --data runs/ds/data.yaml --out runs/ref --epochs 16",
    )
    p.add_argument("--data", required=True, help="data.yaml (or its folder) of a YOLO-pose dataset")
    p.add_argument("--out", required=True, help="run folder (last.pt, refiner.pt, results.csv)")
    p.add_argument(
        "--detector", default=None, help="one-stage model giving the candidates (default: shipped)"
    )
    p.add_argument("--epochs", type=int, default=16)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--width", type=int, default=16, help="channels of the first stage (×2, ×4, ×6 after)")
    p.add_argument(
        "--role",
        choices=("object", "corners"),
        default="object",
        help="object: the refiner (64 px crops of each candidate); corners: its keypoint-crop model "
        "(32 px crops around each gate corner and cylinder end)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    add_overwrite_arg(p)
    p.add_argument("--init", default=None, help="start from the weights of this refiner checkpoint")
    p.add_argument(
        "--zoom-range",
        type=_range,
        default=None,
        help="LO,HI: sides of the keypoint zoom crops in crop units (default 0.5,4 for object models)",
    )
    p.add_argument(
        "--corner-offset",
        type=_range,
        default=(0.5, 4.0),
        help="LO,HI: corner models: the crop centre is off its keypoint by N(0, σ) px, σ uniform in "
        "LO–HI (default 0.5,4; larger teaches it to recover from a worse first estimate)",
    )
    p.add_argument(
        "--final-box",
        action="store_true",
        help="a second box head, offsets relative to the window's central square, gives the refined box "
        "(the first head then only frames the next pass's crop)",
    )
    p.add_argument(
        "--head-only",
        action="store_true",
        help="train only the final box head, from --init's weights (the rest frozen; needs --final-box)",
    )
    p.add_argument("--max-train-images", type=int, default=0, help="use at most N training images (0 = all)")
    add_json_arg(p)
    p.set_defaults(func=_run_train_refiner)


def _add_val(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "val",
        help="box/keypoint mAP, pixel errors, PCK and per-class precision/recall on a split",
        formatter_class=_RAW,
        epilog="example:\n"
        "  agilesight vision val --model runs/det/best.pt --data runs/heldout/data.yaml --json",
    )
    p.add_argument(
        "--model",
        default=None,
        help="model folder, or one stage (.pt/.onnx); default: the shipped model folder",
    )
    p.add_argument("--data", required=True, help="data.yaml (or its folder)")
    p.add_argument("--split", default="val")
    p.add_argument("--conf", type=float, default=0.25, help="threshold for precision/recall/pixel errors")
    p.add_argument("--backend", choices=("onnx", "torch"), default=None)
    add_refiner_args(p)
    add_candidate_args(p)
    add_json_arg(p)
    p.set_defaults(func=_run_val)


def _add_export(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "export",
        help="export a checkpoint to ONNX or TorchScript",
        formatter_class=_RAW,
        epilog="examples:\n  agilesight vision export --model runs/det/best.pt --format onnx --out det.onnx\n"
        "  agilesight vision export --model runs/corn/refiner.pt --int8 runs/ds/data.yaml --out corners.onnx",
    )
    p.add_argument("--model", required=True, help="checkpoint (.pt)")
    p.add_argument("--format", choices=("onnx", "torchscript"), default="onnx")
    p.add_argument("--out", required=True)
    p.add_argument(
        "--int8",
        metavar="DATA",
        default=None,
        help="quantize the convolution trunk to int8 (ONNX), calibrated on this dataset's training images",
    )
    p.add_argument("--calib-images", type=int, default=60, help="calibration images for --int8 (default 60)")
    p.add_argument(
        "--detector",
        default=None,
        help="one-stage model whose candidates calibrate an int8 refiner (default: shipped)",
    )
    p.set_defaults(func=_run_export)


def _add_detect(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "detect",
        help="detect gates and cylinders in an image, a folder of images or a flight log (MCAP)",
        formatter_class=_RAW,
        epilog="examples:\n  agilesight vision detect frame.png --out runs/det_out\n"
        "  agilesight vision detect flight.mcap --model det.onnx --conf 0.4 --json dets.json\n"
        "  agilesight vision detect runs/ds_coco/images/val --coco-gt runs/ds_coco/val.json --conf 0.01 "
        "--out runs/dets",
    )
    p.add_argument("source", help="image, folder of images, or .mcap flight log")
    p.add_argument(
        "--model",
        default=None,
        help="model folder, or one stage (.pt/.onnx); default: the shipped model folder",
    )
    p.add_argument("--conf", type=float, default=0.25)
    p.add_argument("--iou", type=float, default=0.6)
    p.add_argument("--backend", choices=("onnx", "torch"), default=None)
    p.add_argument("--out", default=None, help="folder for annotated images and detections.json")
    p.add_argument(
        "--subpixel-corners",
        action="store_true",
        help="move gate corners onto the image's intensity corners (cv2.cornerSubPix) after the networks",
    )
    p.add_argument("--profile", default=None, help="log profile YAML for other people's MCAP logs")
    p.add_argument(
        "--coco-gt",
        default=None,
        metavar="GT.json",
        help="COCO keypoints ground truth of these images (e.g. from data convert --to coco): also write "
        "OUT/coco_results.json with its image and category ids, for vision eval-keypoints",
    )
    add_refiner_args(p)
    add_candidate_args(p)
    add_overwrite_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run_detect)


def _add_eval_keypoints(g: argparse._SubParsersAction) -> None:
    p = g.add_parser(
        "eval-keypoints",
        help="COCO keypoint AP (OKS) of a result file against COCO ground truth (= pycocotools)",
        formatter_class=_RAW,
        epilog="examples:\n"
        "  agilesight vision eval-keypoints gt.json pred.json --sigmas 0.025,0.025,0.025,0.025\n"
        "  agilesight vision eval-keypoints coco/val.json pred.json --sigmas 0.025,0.025,0.025,0.025 "
        "--sigmas 0.05,0.05,0.05   # gate and cylinder",
    )
    p.add_argument("gt", help="COCO keypoints ground truth JSON")
    p.add_argument("pred", help="COCO results JSON (list of {image_id, category_id, keypoints, score})")
    p.add_argument(
        "--sigmas",
        type=_sigmas,
        action="append",
        default=None,
        help="per-keypoint sigmas of the categories with that many keypoints; give it once per keypoint "
        "count (e.g. gate 4, cylinder 3); default 1/K each",
    )
    add_json_arg(p)
    p.set_defaults(func=_run_eval_kpts)


def _run_train_refiner(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.app.cliutil import emit_json, require_file
    from agilesight.datasets.yolo import find_data_yaml
    from agilesight.errors import UsageError
    from agilesight.vision.refiner_train import RefinerTrainArgs, train_refiner

    if args.epochs < 1 or args.batch < 1 or args.width < 4:
        raise UsageError("--epochs and --batch must be at least 1, --width at least 4")
    if args.lr <= 0:
        raise UsageError(f"--lr {args.lr}: must be positive")
    require_file(find_data_yaml(args.data), "data.yaml")
    if args.detector is not None:
        require_file(args.detector, "detector")
    if args.init is not None:
        require_file(args.init, "init")
    zr = args.zoom_range or (0.5, 4.0)
    prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume, inputs=[args.data])
    last = Path(args.out) / "last.pt"
    if args.resume and not last.is_file():
        raise UsageError(f"{last}: nothing to resume (no last.pt)")
    ra = RefinerTrainArgs(
        data=str(args.data),
        out=str(args.out),
        detector=args.detector,
        epochs=args.epochs,
        batch=args.batch,
        lr=args.lr,
        width=args.width,
        seed=args.seed,
        threads=args.threads,
        resume=args.resume,
        max_images=args.max_train_images,
        role=args.role,
        init=args.init,
        zoom_range=zr,
        corner_offset=args.corner_offset,
        final_box=args.final_box,
        head_only=args.head_only,
        crop=64 if args.role == "object" else 32,
        hm_stride=4 if args.role == "object" else 2,
    )
    res = train_refiner(ra)
    if not emit_json(args, res):
        print(
            f"{args.role} model: {Path(args.out) / 'refiner.pt'}  epoch {res['epoch']}  train keypoint error "
            f"{res['kpt_px']:.3f} crop px  {res['crops_per_s']:.0f} crops/s"
        )
    return 0


def _run_train(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json, require_file
    from agilesight.datasets.yolo import find_data_yaml
    from agilesight.errors import UsageError
    from agilesight.vision.model import SCALES
    from agilesight.vision.train import TrainArgs, train

    if args.scale not in SCALES:
        raise UsageError(f"--scale {args.scale!r}: choose from {', '.join(SCALES)}")
    if args.epochs < 1 or args.batch < 1:
        raise UsageError("--epochs and --batch must be at least 1")
    if args.save_period < 0:
        raise UsageError(f"--save-period {args.save_period}: must be >= 0 (0: no epochN.pt)")
    require_file(find_data_yaml(args.data), "data.yaml")
    prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume, inputs=[args.data])
    ta = TrainArgs(
        data=str(args.data),
        out=str(args.out),
        epochs=args.epochs,
        batch=args.batch,
        imgsz=args.imgsz,
        scale=args.scale,
        channels=args.channels,
        optimizer=args.optimizer,
        lr=args.lr,
        warmup_epochs=args.warmup_epochs,
        resume=args.resume,
        seed=args.seed,
        device=args.device,
        workers=args.workers,
        val_every=args.val_every,
        save_period=args.save_period,
        val_max_images=args.val_max_images,
        sigmas=tuple(args.sigmas) if args.sigmas else None,
        reg_max=args.reg_max,
        init=args.init,
        threads=args.threads,
        head_width=args.head_width,
        max_train_images=args.max_train_images,
    )
    res = train(ta)
    if res.pop("rank", 0) != 0:  # torchrun: rank 0 reports
        return 0
    if not emit_json(args, res):
        m = res["metrics"]
        print(f"best: {res['best']}")
        if m:
            print(_summary(m))
        print(f"training throughput: {res['train_images_per_s']:.2f} images/s")
    return 0


def _summary(m: dict) -> str:
    lines = [
        f"box mAP50-95 {m['box_map50_95']:.4f}   kpt mAP50-95 {m['kpt_map50_95']:.4f}   "
        f"kpt mAP50-95 (strict sigmas) {m['kpt_map50_95_strict']:.4f}",
        f"keypoint error: mean {m['kpt_px_error_mean']:.3f} px, median {m['kpt_px_error_median']:.3f} px; "
        f"objects >= 24 px tall: mean {m['kpt_px_error_mean_24px']:.3f} px   "
        f"PCK@1/2/5 px {m['pck']['1px']:.3f} / {m['pck']['2px']:.3f} / {m['pck']['5px']:.3f}",
        f"{'class':10s} {'n_gt':>6s} {'P':>7s} {'R':>7s} {'R@P.97':>7s} {'at conf':>7s} {'err px':>7s} "
        f"{'kptAP':>7s}",
    ]
    for name, c in m["per_class"].items():
        lines.append(
            f"{name:10s} {c['n_gt']:6d} {c['precision']:7.4f} {c['recall']:7.4f} {c['recall_at_p97']:7.4f} "
            f"{c['conf_at_p97']:7.3f} {c['kpt_px_error_mean']:7.3f} {c['kpt_map50_95']:7.4f}"
        )
    cm = {k: v for k, v in m.get("corner_match", {}).items() if v["n_gt"] or v["n_det"]}
    if cm:
        lines.append("corner match (found: keypoints on average within 10 % of the object's diagonal)")
        lines.append(
            f"{'class':10s} {'n_gt':>6s} {'n_det':>6s} {'R':>7s} {'P':>7s} {'err px':>7s} {'@360':>7s} "
            f"{'R@P.8':>7s} {'at conf':>7s}"
        )
        for name, c in cm.items():
            lines.append(
                f"{name:10s} {c['n_gt']:6d} {c['n_det']:6d} {c['recall']:7.3f} {c['precision']:7.3f} "
                f"{c['corner_px']:7.2f} {c['corner_px_at_360']:7.2f} {c['recall_at_p']:7.3f} "
                f"{c['conf_at_p']:7.3f}"
            )
    bands = [(name, c["by_height"]) for name, c in m["per_class"].items() if "by_height" in c]
    if bands:
        heads = [f"{b['min_px']}-{b['max_px']}" if b["max_px"] else f">={b['min_px']}" for b in bands[0][1]]
        lines.append("keypoint error by object height (px): mean / median (keypoints)")
        lines.append(f"{'class':10s} " + " ".join(f"{h:>20s}" for h in heads))
        for name, bs in bands:
            cells = [
                f"{b['mean']:.2f} / {b['median']:.2f} ({b['n_keypoints']})" if b["n_keypoints"] else "-"
                for b in bs
            ]
            lines.append(f"{name:10s} " + " ".join(f"{x:>20s}" for x in cells))
        lines.append("recall by object height (px): recall (labelled objects)")
        for name, bs in bands:
            cells = [f"{b['recall']:.3f} ({b['n_objects']})" if b.get("n_objects") else "-" for b in bs]
            lines.append(f"{name:10s} " + " ".join(f"{x:>20s}" for x in cells))
    return "\n".join(lines)


def _run_val(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json
    from agilesight.vision.data import PoseDataset, check_kpt_shape, load_split
    from agilesight.vision.detect import Detector
    from agilesight.vision.val import validate

    det = Detector.load(
        args.model,
        backend=args.backend,
        refiner=refiner_option(args.refiner),
        corners=refiner_option(args.corners, "corners"),
    )
    apply_candidate_args(det, args)
    ds, ims = load_split(args.data, args.split)
    check_kpt_shape(ds, det.config.kpt_shape, str(args.data))
    PoseDataset(ims, det.config.imgsz, det.config.in_channels, det.config.kpt_shape[0])  # size checks
    m = validate(det, ims, conf=args.conf)
    m["model"] = str(args.model or "shipped")
    m["refiner"] = str(args.refiner) if det.refiner is not None else None
    m["corners"] = str(args.corners) if det.refiner is not None and det.refiner.corners is not None else None
    m["n_images"] = len(ims)
    if not emit_json(args, m):
        print(_summary(m))
    return 0


def _finetune_command(args: argparse.Namespace) -> str:
    """The command line of a fine-tune, for its model card."""
    import shlex

    parts = ["agilesight", "vision", "finetune", "--data", str(args.data), "--out", str(args.out)]
    for opt, v, default in (
        ("--init", args.init, None),
        ("--minutes", args.minutes, 30.0),
        ("--renders", args.renders, None),
        ("--n-renders", args.n_renders, 0),
        ("--threads", args.threads, 1),
        ("--seed", args.seed, 0),
        ("--batch", args.batch, 16),
    ):
        if v != default:
            parts += [opt, f"{v:g}" if isinstance(v, float) else str(v)]
    return " ".join(shlex.quote(p) for p in parts)


def _run_finetune(args: argparse.Namespace) -> int:
    import sys

    from agilesight.app.cliutil import emit_json
    from agilesight.errors import UsageError
    from agilesight.vision.finetune import FinetuneArgs, finetune

    if args.threads < 1 or args.batch < 1:
        raise UsageError("--threads and --batch must be at least 1")
    from agilesight.vision.detect import shipped_model_dir

    # the model it starts from is an input too: never emptied by --overwrite
    inputs = [args.data, args.init or shipped_model_dir()] + ([args.renders] if args.renders else [])
    prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume, inputs=inputs)
    fa = FinetuneArgs(
        data=str(args.data),
        out=str(args.out),
        init=args.init,
        minutes=args.minutes,
        renders=args.renders,
        n_renders=args.n_renders,
        resume=args.resume,
        threads=args.threads,
        seed=args.seed,
        batch=args.batch,
        command=_finetune_command(args),
    )
    res = finetune(fa, log=lambda msg: print(f"finetune: {msg}", file=sys.stderr, flush=True))
    if not emit_json(args, res):
        print(res["table"])
        print(f"model folder: {res['out']} ({res['minutes']:.1f} min)")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agilesight.app.cliutil import require_file
    from agilesight.errors import UsageError
    from agilesight.vision.export import export_model

    require_file(args.model, "model")
    if args.int8 is not None:
        if not Path(args.int8).exists():
            raise UsageError(f"{args.int8}: dataset not found")
    if args.detector is not None:
        require_file(args.detector, "detector")
    out = export_model(args.model, args.format, args.out, args.int8, args.calib_images, args.detector)
    print(f"wrote {out}")
    return 0


def _run_detect(args: argparse.Namespace) -> int:
    from agilesight.app.cli_detect import run_detect

    if args.out:
        prepare_out_dir(args.out, overwrite=args.overwrite, inputs=[args.source])
    return run_detect(args)


def _run_eval_kpts(args: argparse.Namespace) -> int:
    from agilesight.app.cliutil import emit_json
    from agilesight.vision.metrics import eval_keypoints_json

    r = eval_keypoints_json(args.gt, args.pred, args.sigmas)
    if not emit_json(args, r):
        print(f"AP (OKS 0.50:0.95) {r['AP']:.4f}   AP50 {r['AP50']:.4f}   AP75 {r['AP75']:.4f}")
        for c, v in r["per_class"].items():
            sig = ",".join(f"{x:g}" for x in v["sigmas"])
            print(
                f"  category {c} ({v['name']}, {v['keypoints']} keypoints, sigmas {sig}): "
                f"AP {v['AP']:.4f}  AP50 {v['AP50']:.4f}"
            )
    return 0
