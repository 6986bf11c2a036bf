"""Detector speed: batch-1 latency at a 424×400 frame through ONNX Runtime (2 threads) of the
shipped model and of an anchor, in one run; plus training images/s.

The anchor is Ultralytics' own YOLO26n-pose (its current recommended pose model), built from
``yolo26n-pose.yaml`` with our dataset's head (2 classes, 4 keypoints) and exported to ONNX by
Ultralytics itself at 448×416 (the rectangular letterbox of a 424×400 frame; random weights: only
timing matters). Ultralytics lives in the benchmark-only venv (it needs torchvision, which does not
import beside the project's torch), which writes the file once:

    make bench-anchor   # = make bench-venv, then
    .venv-bench/bin/python benchmarks/bench_peer_yolo26.py _anchor --out runs/bench/yolo26n-pose.onnx

When that file is absent (``--anchor`` names another), the anchor is the YOLOv8n-pose equivalent
rebuilt from its model yaml with agilesight's own blocks (:class:`agilesight.vision.model.PoseModel`
at scale ``n`` = depth 0.33 / width 0.25, reg_max 16, Ultralytics' head widths, 3-channel input,
2 classes, 4 keypoints) at 448×416; it is timed in either case and the output says which anchor the
speed-ups are against.

Timed on rendered frames (seed 2): one stage, and with the second-stage refiner (its cost grows
with the number of candidates per frame).

    .venv/bin/python benchmarks/bench_detector.py [--model M] [--refiner R|none] [--iters 30] [--threads 2]
        [--anchor runs/bench/yolo26n-pose.onnx]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: Ultralytics' own YOLO26n-pose export, written by the benchmark venv (module docstring)
YOLO26_ANCHOR = ROOT / "runs" / "bench" / "yolo26n-pose.onnx"


def _ort_latency(onnx_bytes_or_path, x: np.ndarray, threads: int, iters: int) -> float:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # shared CPUs: no busy-wait
    sess = ort.InferenceSession(onnx_bytes_or_path, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    for _ in range(3):
        sess.run(None, {name: x})
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _pipeline_latency(det, frames: list[np.ndarray], iters: int) -> float:
    for f in frames[:3]:
        det.detect(f)
    ts = []
    for i in range(iters):
        f = frames[i % len(frames)]
        t0 = time.perf_counter()
        det.detect(f)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _frames(n: int) -> list[np.ndarray]:
    """``n`` rendered mono 424×400 frames of gates and cylinders (the refiner's cost depends on the
    number of candidates, so timing on noise would flatter it)."""
    from agilesight.datasets.synth.sampler import SamplerConfig, SampleRenderer

    with SampleRenderer(SamplerConfig(seed=2, mono=True)) as sr:
        return [sr.render(i).image for i in range(n)]


def _train_images_per_s(cfg, batch: int, steps: int) -> float:
    import torch

    from agilesight.vision.loss import PoseLoss
    from agilesight.vision.model import build_model

    model = build_model(cfg).train()
    crit = PoseLoss(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    h, w = cfg.imgsz
    x = torch.rand(batch, cfg.in_channels, h, w)
    t = {
        "batch_idx": torch.arange(batch),
        "cls": torch.zeros(batch),
        "bboxes": torch.tensor([[40.0, 40.0, 120.0, 120.0]]).repeat(batch, 1),
        "keypoints": torch.tensor([[[50.0, 50, 2], [110, 50, 2], [110, 110, 2], [50, 110, 2]]]).repeat(
            batch, 1, 1
        ),
    }
    loss, _ = crit(model(x), t)
    loss.backward()
    t0 = time.perf_counter()
    for _ in range(steps):
        loss, _ = crit(model(x), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return batch * steps / (time.perf_counter() - t0)


def main() -> None:
    import torch

    from agilesight.vision.detect import Detector, shipped_model_path, shipped_refiner_path
    from agilesight.vision.export import export_onnx_bytes
    from agilesight.vision.model import ModelConfig, build_model, yolov8n_pose_anchor_config

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="ONNX or .pt (default: the shipped model)")
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--frames", type=int, default=10, help="rendered frames to cycle through")
    ap.add_argument("--refiner", default="auto", help="refiner file, 'none', or auto (the shipped one)")
    ap.add_argument("--corners", default="auto", help="corner model file, 'none', or auto (the shipped one)")
    ap.add_argument(
        "--anchor",
        default=str(YOLO26_ANCHOR),
        help="Ultralytics' YOLO26n-pose ONNX export (default %(default)s; absent: the rebuilt YOLOv8n-pose)",
    )
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    torch.set_num_threads(1)

    path = args.model or shipped_model_path()
    det = Detector.load(path, backend="onnx", threads=args.threads, refiner=None)
    cfg = det.config
    frames = _frames(args.frames)
    x, _ = det.preprocess(frames[0])
    ours_net = _ort_latency(
        str(path) if str(path).endswith(".onnx") else export_onnx_bytes(_load(path)),
        x,
        args.threads,
        args.iters,
    )
    ours_pipe = _pipeline_latency(det, frames, args.iters)
    two = None
    ref_path = args.refiner if args.refiner != "auto" else shipped_refiner_path()
    corners = args.corners if args.corners != "auto" else shipped_refiner_path("corners")
    corners = None if args.corners == "none" else corners
    if ref_path is not None and args.refiner != "none":
        det2 = Detector.load(path, backend="onnx", threads=args.threads, refiner=ref_path, corners=corners)
        two = _pipeline_latency(det2, frames, args.iters)
        point = det2.operating_point
        det2.operating_point = replace(point, flip_min_height=None)  # without mirrored crops of large boxes
        two_noflip = _pipeline_latency(det2, frames, args.iters)
        det2.operating_point = point
        # the candidates the refiner is given (a private method, read on purpose)
        n_cand = statistics.mean(len(det2._candidates(f)) for f in frames)

    v8_cfg = yolov8n_pose_anchor_config(in_channels=3)
    v8 = build_model(v8_cfg).eval()
    xa = np.random.default_rng(1).random((1, 3, *v8_cfg.imgsz), dtype=np.float32)
    v8_net = _ort_latency(export_onnx_bytes(v8), xa, args.threads, args.iters)
    n_v8 = sum(p.numel() for p in v8.parameters())
    vh, vw = v8_cfg.imgsz
    v8_name = (
        f"YOLOv8n-pose equivalent rebuilt from our blocks ({n_v8 / 1e6:.2f} M params, input {vw}x{vh}, 3 ch)"
    )
    if Path(args.anchor).is_file():
        import onnxruntime as ort

        shape = ort.InferenceSession(args.anchor, providers=["CPUExecutionProvider"]).get_inputs()[0].shape
        xy = np.random.default_rng(1).random(shape, dtype=np.float32)
        anchor_net = _ort_latency(args.anchor, xy, args.threads, args.iters)
        anchor_name = (
            f"Ultralytics YOLO26n-pose, its own ONNX export {args.anchor} (input {shape[3]}x{shape[2]}, 3 ch)"
        )
    else:
        anchor_net, anchor_name = v8_net, v8_name + f" ({args.anchor} absent)"

    n_ours = sum(p.numel() for p in build_model(cfg).parameters())
    h, w = cfg.imgsz
    print(f"threads {args.threads}, batch 1, 424x400 frame, median of {args.iters}")
    print(f"shipped model ({cfg.scale}, {n_ours / 1e6:.2f} M params, input {w}x{h}, {cfg.in_channels} ch):")
    print(f"  network (ONNX Runtime)      {ours_net * 1e3:8.2f} ms")
    print(f"  detect() incl. letterbox+NMS {ours_pipe * 1e3:7.2f} ms")
    print(f"{v8_name}:")
    print(f"  network (ONNX Runtime)      {v8_net * 1e3:8.2f} ms")
    print(f"anchor: {anchor_name}")
    print(f"  network (ONNX Runtime)      {anchor_net * 1e3:8.2f} ms")
    print(f"speed-up vs anchor, network:  {anchor_net / ours_net:8.2f}x  (goal >= 3x)")
    print(f"speed-up vs anchor, detect()  {anchor_net / ours_pipe:8.2f}x")
    if two is not None:
        print(f"two-stage detect() (+ refiner {ref_path}, corners {corners}; {n_cand:.1f} candidates/frame):")
        print(f"  detect()                    {two * 1e3:8.2f} ms")
        print(f"  without mirrored crops      {two_noflip * 1e3:8.2f} ms  (flip_min_height None)")
        print(f"speed-up vs anchor, two-stage detect() {anchor_net / two:6.2f}x  (goal >= 3x)")
    ips = _train_images_per_s(ModelConfig.from_dict(cfg.to_dict()), batch=8, steps=args.train_steps)
    print(f"training (torch CPU, 1 thread, batch 8, {w}x{h}): {ips:.2f} images/s")


def _load(path):
    from agilesight.vision.checkpoint import load_model

    return load_model(path)[0]


if __name__ == "__main__":
    main()
