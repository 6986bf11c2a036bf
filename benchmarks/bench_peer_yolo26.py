"""A peer at equal budget: Ultralytics' YOLO26n-pose trained from scratch on the renders our one-stage
network was trained on, for the CPU time it took (about 65 minutes of one core), against the shipped
two-stage detector (``Detector.load()``) on the real Cyberzoo frames and the synthetic held-out set.

Figures per model: gate (and, on renders, cylinder) recall, precision and corner error by the
project's corner-match rule (:func:`agilesight.vision.metrics.corner_match`, inside
:func:`agilesight.vision.val.evaluate_detections`: both models are scored by the same code), at each
model's default operating point (score ≥ 0.25), and the best recall over score thresholds with
precision ≥ 0.8; latency of batch-1 inference through ONNX Runtime, 2 threads.

Two virtual environments take part. Ultralytics needs torchvision, which does not import beside the
project's torch, so the peer is trained, exported (Ultralytics' own ONNX export) and run (Ultralytics'
own ``predict``) in the benchmark-only venv (``make bench-venv``: ``.venv-bench``), by this same file
run there with ``_train`` / ``_predict`` (those import no agilesight); its predictions go to a JSON
file. Everything else (reading labels, our detector, scoring, latency) runs in the project venv:

    .venv/bin/python benchmarks/bench_peer_yolo26.py --train-data runs/synth_train/data.yaml \\
        --heldout runs/synth_heldout/data.yaml --minutes 65 --work runs/peer_yolo26

The peer sees what our detector sees: our detector reads every image as 8-bit grey (the renders are
mono); the peer gets that grey image in 3 channels (Ultralytics' input), so colour Cyberzoo frames
reach both as grey. Training runs on 1 thread (``torch.set_num_threads(1)``, ``workers=0``) with
Ultralytics' ``time=`` budget (hours; it sets the epochs and the schedule after the first epoch),
defaults otherwise, except ``fliplr=0``: the dataset's one ``flip_idx`` ([1, 0, 3, 2], the gate's)
would be applied by Ultralytics to cylinders too (their flip permutation is the identity), swapping a
cylinder's middle with its top. Nothing downloads: the model is built from ``yolo26n-pose.yaml``,
plots (fonts) are off, settings live in ``WORK/ultralytics`` with sync off, ``YOLO_OFFLINE`` is set.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CYBERZOO = ROOT.parent / "shared" / "real-data" / "cyberzoo"
BENCH_PY = ROOT / ".venv-bench" / "bin" / "python"
#: default operating point of both models (``Detector.load()``'s and Ultralytics' ``predict`` default)
CONF = 0.25
#: the issue's zero-shot goal is stated at this precision
P_MIN = 0.8


# ---------------------------------------------------------------------------------------------
# Ultralytics side (benchmark venv): no agilesight import here.


def _ultralytics_env(work: Path) -> None:
    """Keep Ultralytics' settings and fonts in ``work`` and off the network; before its import."""
    cfg = work / "ultralytics"
    cfg.mkdir(parents=True, exist_ok=True)
    os.environ["YOLO_CONFIG_DIR"] = str(cfg)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _no_fetch() -> None:
    """Ultralytics' dataset check looks for a plot font and, missing, asks the network for it; plots
    are off, so the check is skipped."""
    import ultralytics.data.utils as data_utils

    data_utils.check_font = lambda *args, **kwargs: None


class _CpuClock:
    """``time`` as Ultralytics' trainer uses it, with ``time()`` reading this process's CPU seconds:
    its ``time=`` budget then counts CPU time, as our network's 65 minutes of one core do, on a
    shared machine whose other jobs would otherwise eat into a wall-clock budget."""

    def __getattr__(self, name: str):
        return getattr(time, name)

    @staticmethod
    def time() -> float:
        return time.process_time()


def _u_train(a: argparse.Namespace) -> None:
    work = Path(a.work).resolve()
    _ultralytics_env(work)
    import torch
    import ultralytics.engine.trainer as trainer
    from ultralytics import YOLO, settings

    settings.update({"sync": False})
    _no_fetch()
    if a.clock == "cpu":
        trainer.time = _CpuClock()
    torch.set_num_threads(1)
    model = YOLO("yolo26n-pose.yaml")
    threads: list[int] = []
    model.add_callback("on_train_epoch_start", lambda tr: threads.append(torch.get_num_threads()))
    last = work / "train" / "weights" / "last.pt"
    common = dict(
        data=str(Path(a.data).resolve()),
        imgsz=a.imgsz,
        epochs=a.epochs,
        time=a.minutes / 60.0,
        batch=a.batch,
        workers=0,
        device="cpu",
        amp=False,
        plots=False,
        fliplr=0.0,
        seed=a.seed,
        project=str(work),
        name="train",
        exist_ok=True,
        save_period=1,
        verbose=True,
    )
    t0 = time.process_time()
    w0 = time.perf_counter()
    if a.resume and last.exists():
        YOLO(str(last)).train(resume=True)
    else:
        model.train(**common)
    csv = work / "train" / "results.csv"
    info = {
        "epochs": len(csv.read_text().splitlines()) - 1 if csv.exists() else 0,
        "train_images": _count_images(Path(a.data)),
        "cpu_s": time.process_time() - t0,
        "wall_s": time.perf_counter() - w0,
        "torch_threads": sorted(set(threads)),
        "clock": a.clock,
        "args": {k: v for k, v in common.items() if k not in ("project",)},
    }
    (work / "train_info.json").write_text(json.dumps(info, indent=1))
    print(json.dumps(info))


def _count_images(data_yaml: Path) -> int:
    """Images in the train folder a data.yaml names (a string ``train`` relative to the yaml's folder)."""
    import yaml

    train = yaml.safe_load(data_yaml.read_text())["train"]
    return sum(1 for p in (data_yaml.parent / train).iterdir() if p.suffix.lower() in {".png", ".jpg"})


def _u_export(weights: Path, imgsz: list[int], out: Path) -> Path:
    """Ultralytics' own ONNX export of ``weights`` at ``imgsz`` (h, w), moved to ``out``."""
    from ultralytics import YOLO

    f = YOLO(str(weights)).export(format="onnx", imgsz=imgsz, batch=1, dynamic=False, simplify=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    Path(f).replace(out)
    return out


def _u_predict(a: argparse.Namespace) -> None:
    work = Path(a.work).resolve()
    _ultralytics_env(work)
    import cv2
    import numpy as np
    import torch
    from ultralytics import YOLO, settings

    settings.update({"sync": False})
    _no_fetch()
    torch.set_num_threads(1)
    if a.export:
        print("exported", _u_export(Path(a.weights), [a.imgsz, a.imgsz], Path(a.export)))
    model = YOLO(a.weights)
    images = json.loads(Path(a.images).read_text())
    preds: dict[str, list[dict]] = {}
    for p in images:
        grey = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        r = model.predict(img, imgsz=a.imgsz, conf=0.001, device="cpu", verbose=False)[0]
        b = r.boxes.xyxy.numpy()
        out = []
        for i in range(len(b)):
            kp = np.concatenate([r.keypoints.xy[i].numpy(), r.keypoints.conf[i].numpy()[:, None]], 1)
            out.append(
                {
                    "cls": int(r.boxes.cls[i]),
                    "score": float(r.boxes.conf[i]),
                    "box_xyxy": b[i].tolist(),
                    "keypoints": kp.tolist(),
                }
            )
        preds[p] = out
    Path(a.out).write_text(json.dumps(preds))
    print(f"predicted {len(preds)} images -> {a.out}")


def _u_anchor(a: argparse.Namespace) -> None:
    """Export an untrained YOLO26n-pose (built from its yaml: 2 classes, 4 keypoints) for timing."""
    work = Path(a.out).resolve().parent
    _ultralytics_env(work)
    import torch
    from ultralytics import YOLO, settings

    settings.update({"sync": False})
    torch.set_num_threads(1)
    m = YOLO("yolo26n-pose.yaml")
    # the dataset's head (nc 2, kpt_shape [4, 3]) as training on our data.yaml would build it
    from ultralytics.nn.tasks import PoseModel

    m.model = PoseModel("yolo26n-pose.yaml", nc=2, data_kpt_shape=(4, 3), verbose=False)
    ck = work / "yolo26n-pose-untrained.pt"
    torch.save({"model": m.model, "train_args": {"task": "pose"}}, ck)
    h, w = a.imgsz
    print("exported", _u_export(ck, [h, w], Path(a.out)))
    ck.unlink()


# ---------------------------------------------------------------------------------------------
# Project side (project venv).


def _bench(*argv: str, log: Path | None = None) -> None:
    """Run this file in the benchmark venv; exit with its message on failure."""
    if not BENCH_PY.exists():
        sys.exit(f"{BENCH_PY}: missing; run `make bench-venv` first")
    cmd = [str(BENCH_PY), str(Path(__file__).resolve()), *argv]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if log is None:
        res = subprocess.run(cmd, env=env)
    else:
        with open(log, "a") as f:
            res = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if res.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({res.returncode}){f'; see {log}' if log else ''}")


def _cyberzoo_arena(folder: Path) -> list:
    """The Cyberzoo arena frames (246 with a gate, 248 without), read in place."""
    from agilesight.datasets.alphapilot import read_alphapilot

    images = read_alphapilot(folder / "labels.json", folder / "images").images
    return [im for im in images if Path(im.image_path).name.startswith("arena")]


def _peer_objects(preds: list[dict]):
    """Ultralytics' predictions of one image as KeypointObjects (pixel-centre origin).

    Convention: Ultralytics' pixel coordinates have their origin at the image's top-left corner
    (as its label files), ours at the top-left pixel's centre: ``x_px = x_ultralytics - 0.5``
    (:data:`agilesight.datasets.labels.FILE_OFFSET`). A cylinder keeps its first 3 keypoints.
    """
    import numpy as np

    from agilesight.datasets.labels import FILE_OFFSET
    from agilesight.detection import KeypointObject

    out = []
    for d in preds:
        kp = np.asarray(d["keypoints"], float)
        kp = kp if d["cls"] == 0 else kp[:3]
        kp[:, :2] -= FILE_OFFSET
        box = np.asarray(d["box_xyxy"], float) - FILE_OFFSET
        out.append(KeypointObject(d["cls"], box, kp, d["score"]))
    return out


def _recall_at_precision(preds, gts, names, heights, p_min: float) -> dict:
    """Per class: the best corner-match recall over score thresholds with precision ≥ ``p_min``."""
    import numpy as np

    from agilesight.vision.metrics import corner_match

    scores = sorted({o.score for pl in preds for o in pl}, reverse=True)
    grid = sorted(set(np.quantile(scores, np.linspace(0, 1, 60)).tolist())) if scores else []
    best: dict = {}
    for t in grid:
        cm = corner_match(preds, gts, names, heights, t)
        for c, f in cm.items():
            if f["n_gt"] and f["n_det"] and f["precision"] >= p_min:
                if c not in best or f["recall"] > best[c]["recall"]:
                    best[c] = {"recall": f["recall"], "conf": t, "precision": f["precision"]}
    return best


def _score(preds, gts, heights) -> dict:
    from agilesight.vision.val import evaluate_detections

    names = {0: "gate", 1: "cylinder"}
    ev = evaluate_detections(preds, gts, names, CONF, 4, heights)
    return {
        "corner_match": ev["corner_match"],
        "at_precision": _recall_at_precision(preds, gts, names, heights, P_MIN),
        "kpt_px_error_mean_24px": ev["kpt_px_error_mean_24px"],
        "recall_at_p97": {c: ev["per_class"][c]["recall_at_p97"] for c in names.values()},
    }


def _ours(images) -> list:
    from agilesight.vision.data import read_image
    from agilesight.vision.detect import Detector

    det = Detector.load(threads=2)
    det.set_operating_point(conf=0.001)
    return [det.detect(read_image(im.image_path, det.config.in_channels)) for im in images]


def _latency(peer_onnx: Path, frames: list, iters: int, threads: int) -> dict:
    import numpy as np

    from agilesight.vision.detect import Detector, shipped_model_path

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_detector import _ort_latency

    det = Detector.load(threads=threads)
    x, _ = det.preprocess(frames[0])
    ours_net = _ort_latency(str(shipped_model_path()), x, threads, iters)
    for f in frames[:3]:
        det.detect(f)
    ts = []
    for i in range(iters):
        t0 = time.perf_counter()
        det.detect(frames[i % len(frames)])
        ts.append(time.perf_counter() - t0)
    import onnxruntime as ort

    shape = ort.InferenceSession(str(peer_onnx), providers=["CPUExecutionProvider"]).get_inputs()[0].shape
    xp = np.random.default_rng(1).random(shape, dtype=np.float32)
    return {
        "threads": threads,
        "ours_network_ms": ours_net * 1e3,
        "ours_input": list(x.shape),
        "ours_detect_ms": statistics.median(ts) * 1e3,
        "peer_network_ms": _ort_latency(str(peer_onnx), xp, threads, iters) * 1e3,
        "peer_input": list(shape),
    }


def _fmt(f: dict) -> str:
    return (
        f"{f['recall']:.3f} ({f['found']}/{f['n_gt']}) | {f['precision']:.3f} ({f['n_det']}) | "
        f"{f['corner_px']:.2f} px"
    )


def table(result: dict) -> str:
    """The comparison as a Markdown table."""
    rows = [
        "| set | class | model | recall (found/labelled) | precision (detections) | corner error "
        f"| best recall at precision ≥ {P_MIN} |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for set_name, res in result["sets"].items():
        for cls in res["classes"]:
            for model in ("ours", "peer"):
                s = res[model]
                f = s["corner_match"][cls]
                ap = s["at_precision"].get(cls)
                apt = f"{ap['recall']:.3f} (score ≥ {ap['conf']:.3f})" if ap else "–"
                rows.append(f"| {set_name} | {cls} | {result['names'][model]} | {_fmt(f)} | {apt} |")
    lat = result["latency"]
    rows += [
        "",
        f"Latency, batch 1, ONNX Runtime {lat['threads']} threads, median: ours two-stage `detect()` "
        f"{lat['ours_detect_ms']:.2f} ms (its one-stage network {lat['ours_network_ms']:.2f} ms at "
        f"{lat['ours_input'][3]}×{lat['ours_input'][2]}, {lat['ours_input'][1]} ch); YOLO26n-pose network "
        f"{lat['peer_network_ms']:.2f} ms at {lat['peer_input'][3]}×{lat['peer_input'][2]}, "
        f"{lat['peer_input'][1]} ch (Ultralytics' default export, nms=None: the raw head, NMS not included).",
    ]
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-data", default="runs/synth_train/data.yaml", help="training renders' data.yaml")
    ap.add_argument("--heldout", default="runs/synth_heldout/data.yaml", help="synthetic held-out data.yaml")
    ap.add_argument("--cyberzoo", default=str(CYBERZOO), help="the Cyberzoo folder (labels.json, images/)")
    ap.add_argument("--work", default="runs/peer_yolo26", help="working folder")
    ap.add_argument(
        "--minutes", type=float, default=65.0, help="training budget, minutes of one core (see --clock)"
    )
    ap.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="what --minutes counts: this process's CPU time (default) or wall time",
    )
    ap.add_argument("--imgsz", type=int, default=256, help="peer's square input (ours: 256)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument(
        "--weights",
        default=None,
        help="a trained peer (.pt), not trained again",
    )
    ap.add_argument("--resume", action="store_true", help="resume the peer's training in --work")
    ap.add_argument("--max-images", type=int, default=None, help="first N images of each set (a quick check)")
    ap.add_argument("--iters", type=int, default=30, help="latency repetitions")
    ap.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads for latency")
    ap.add_argument("--json", dest="json_out", default=None, help="result JSON (default WORK/result.json)")
    a = ap.parse_args()
    renders = {
        a.train_data: "agilesight data render --out runs/synth_train --images 3000 --seed 1 --mono "
        "--val-fraction 0.05",
        a.heldout: "agilesight data render --out runs/synth_heldout --images 320 --seed 2 --mono "
        "--val-fraction 1",
    }
    for path, cmd in renders.items():
        if not Path(path).is_file() and (a.weights is None or path == a.heldout):
            sys.exit(f"{path}: missing; render it first: {cmd}")
    if not (Path(a.cyberzoo) / "labels.json").is_file():
        sys.exit(f"{a.cyberzoo}/labels.json: missing (the Cyberzoo set, ../shared/real-data/cyberzoo)")
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "ultralytics.log"

    if a.weights is None:
        argv = ["_train", "--data", a.train_data, "--work", str(work), "--minutes", str(a.minutes)]
        argv += ["--imgsz", str(a.imgsz), "--batch", str(a.batch), "--clock", a.clock]
        argv += ["--resume"] if a.resume else []
        print(f"training YOLO26n-pose for {a.minutes:g} min (log {log}) ...", flush=True)
        _bench(*argv, log=log)
    weights = Path(a.weights or work / "train" / "weights" / "best.pt")

    from agilesight.vision.data import load_split

    _, heldout = load_split(a.heldout, "val")
    cz = _cyberzoo_arena(Path(a.cyberzoo))
    n = a.max_images
    sets = {
        "Cyberzoo arena (real, 315×160)": (cz[:n], ["gate"]),
        "synthetic held-out (mono 424×400)": (heldout[:n], ["gate", "cylinder"]),
    }
    paths = sorted({str(Path(im.image_path).resolve()) for ims, _ in sets.values() for im in ims})
    (work / "images.json").write_text(json.dumps(paths))
    onnx = work / "yolo26n-pose.onnx"
    print(f"peer: export and predict {len(paths)} images ...", flush=True)
    _bench(
        "_predict",
        "--weights",
        str(weights),
        "--work",
        str(work),
        "--images",
        str(work / "images.json"),
        "--out",
        str(work / "peer_predictions.json"),
        "--imgsz",
        str(a.imgsz),
        "--export",
        str(onnx),
        log=log,
    )
    peer = json.loads((work / "peer_predictions.json").read_text())

    peer_name = f"YOLO26n-pose ({weights})"
    info = work / "train_info.json"
    if weights.resolve() == (work / "train" / "weights" / "best.pt").resolve() and info.exists():
        tr = json.loads(info.read_text())
        csv = work / "train" / "results.csv"
        tr.setdefault("epochs", len(csv.read_text().splitlines()) - 1 if csv.exists() else 0)
        tr.setdefault("train_images", _count_images(Path(a.train_data).resolve()))
        info.write_text(json.dumps(tr, indent=1))
        peer_name = (
            f"YOLO26n-pose ({tr['args']['time'] * 60:g} min {tr['clock']} budget: {tr['cpu_s'] / 60:.1f} "
            f"CPU-min, {tr['epochs']} epochs of {tr['train_images']} images)"
        )
    result: dict = {
        "names": {"ours": "ours (shipped, two stages)", "peer": peer_name},
        "weights": str(weights),
        "sets": {},
    }
    if info.exists():
        result["peer_training"] = json.loads(info.read_text())
    for name, (ims, classes) in sets.items():
        print(f"{name}: {len(ims)} images, ours ...", flush=True)
        gts = [list(im.objects) for im in ims]
        heights = [im.height for im in ims]
        ours = _ours(ims)
        theirs = [_peer_objects(peer[str(Path(im.image_path).resolve())]) for im in ims]
        result["sets"][name] = {
            "n_images": len(ims),
            "classes": classes,
            "ours": _score(ours, gts, heights),
            "peer": _score(theirs, gts, heights),
        }
    from agilesight.vision.data import read_image

    frames = [read_image(im.image_path, 1) for im in heldout[:10]]
    result["latency"] = _latency(onnx, frames, a.iters, a.threads)
    text = table(result)
    print(text)
    out = Path(a.json_out or work / "result.json")
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")


def _internal() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("_train")
    t.add_argument("--data", required=True)
    t.add_argument("--work", required=True)
    t.add_argument("--minutes", type=float, default=65.0)
    t.add_argument("--epochs", type=int, default=1000, help="upper bound; time= sets the epochs")
    t.add_argument("--imgsz", type=int, default=256)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--clock", choices=("cpu", "wall"), default="cpu", help="what --minutes counts")
    t.set_defaults(func=_u_train)
    p = sub.add_parser("_predict")
    p.add_argument("--weights", required=True)
    p.add_argument("--work", required=True)
    p.add_argument("--images", required=True, help="JSON list of image paths")
    p.add_argument("--out", required=True)
    p.add_argument("--imgsz", type=int, default=256)
    p.add_argument("--export", default=None, help="also write Ultralytics' ONNX export here")
    p.set_defaults(func=_u_predict)
    x = sub.add_parser("_anchor")
    x.add_argument("--out", required=True)
    x.add_argument("--imgsz", type=int, nargs=2, default=[416, 448], metavar=("H", "W"))
    x.set_defaults(func=_u_anchor)
    a = ap.parse_args()
    a.func(a)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1].startswith("_"):
        _internal()
    else:
        main()
