"""Benchmark: agilesight's augment pipeline vs Albumentations, same images, same transforms, one run.

Images per second at 424×400 (BGR, the T265 half-resolution size), each image with a gate and a
cylinder (7 keypoints, 2 boxes) transformed along. Both pipelines do: horizontal flip p=0.5,
rotation ±10°, scale 1 ± 0.1, translation ± 5 %, HSV jitter (p=1), Gaussian blur p=0.1, Gaussian
noise p=0.1, cutout p=0.1. Albumentations runs them as its separate transforms (HorizontalFlip,
Affine, HueSaturationValue with additive shifts of similar size to our gains, GaussianBlur,
GaussNoise, CoarseDropout) with KeypointParams/BboxParams; ours is one combined warpAffine, LUT
HSV, and exact keypoint maths. OpenCV runs single-threaded for both (cv2.setNumThreads(1)).

Albumentations is not a dependency of the package, only of the benchmarks (pyproject's ``bench``
extra, pinned in requirements-bench.txt; ``make bench`` installs it)::

    .venv/bin/pip install -r requirements-bench.txt -c requirements.txt -c requirements-dev.txt

Run::

    .venv/bin/python benchmarks/bench_augment.py [--images 200] [--repeats 3] [--json]

Goal: ratio ≥ 1.5 (ours / Albumentations images per second).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _data(n: int, seed: int = 0):
    import cv2

    from agilesight.datasets.labels import make_object

    rng = np.random.default_rng(seed)
    out = []
    base = cv2.GaussianBlur(rng.integers(0, 256, (400, 424, 3), dtype=np.uint8), (0, 0), 2)
    for i in range(n):
        img = np.roll(base, 7 * i, axis=1)
        c = rng.uniform(120, 280, 2)
        g = c + np.array([[-50, -50], [50, -50], [50, 50], [-50, 50]]) * rng.uniform(0.7, 1.3)
        gate = make_object(0, np.column_stack([g, np.full(4, 2.0)]))
        t = rng.uniform([60, 40], [360, 150])
        cyl = make_object(
            1,
            [[t[0], t[1], 2], [t[0], t[1] + 60, 2], [t[0], t[1] + 120, 2]],
            [t[0] - 5, t[1], t[0] + 5, t[1] + 120],
        )
        out.append((img, [gate, cyl]))
    return out


def make_ours(paper: bool = False):
    """A callable (img, objs) → augmented, with agilesight's pipeline (``paper``: flip, ±10°, HSV)."""
    from agilesight.datasets.augment import PAPER_CONFIG, AugmentConfig, augment

    cfg = (
        PAPER_CONFIG
        if paper
        else AugmentConfig(
            fliplr=0.5,
            degrees=10,
            scale=0.1,
            translate=0.05,
            hsv_h=0.015,
            hsv_s=0.2,
            hsv_v=0.2,
            blur=0.1,
            noise=0.1,
            cutout=0.1,
        )
    )
    rng = np.random.default_rng(0)

    def run(img, objs):
        return augment(img, objs, rng, cfg)

    return run


def make_albumentations(paper: bool = False):
    """The same transforms with Albumentations (keypoints and boxes carried along)."""
    import albumentations as A
    import cv2

    geometric = [
        A.HorizontalFlip(p=0.5),
        A.Affine(
            rotate=(-10, 10),
            scale=(1.0, 1.0) if paper else (0.9, 1.1),
            translate_percent=(0.0, 0.0) if paper else (-0.05, 0.05),
            border_mode=cv2.BORDER_CONSTANT,
            fill=0,
            p=1.0,
        ),
        A.HueSaturationValue(hue_shift_limit=3, sat_shift_limit=25, val_shift_limit=25, p=1.0),
    ]
    tf = A.Compose(
        geometric
        + (
            []
            if paper
            else [
                A.GaussianBlur(sigma_limit=(0.3, 1.5), blur_limit=0, p=0.1),
                A.GaussNoise(std_range=(0.0, 8.0 / 255), p=0.1),
                A.CoarseDropout(
                    num_holes_range=(1, 3),
                    hole_height_range=(0.02, 0.15),
                    hole_width_range=(0.02, 0.15),
                    fill=114,
                    p=0.1,
                ),
            ]
        ),
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        bbox_params=A.BboxParams(format="pascal_voc", label_fields=["cls"], clip=True),
        seed=0,
    )

    def run(img, objs):
        kps = np.concatenate([o.keypoints[:, :2] for o in objs])
        boxes = np.array([np.clip(o.box_xyxy, 0, [423, 399, 423, 399]) for o in objs])
        return tf(image=img, keypoints=kps, bboxes=boxes, cls=[o.class_id for o in objs])

    return run


def bench(data, repeats: int, chunk: int = 10, paper: bool = False) -> dict:
    """Time both pipelines on the same chunks of images, interleaved (so machine load hits both
    alike); per chunk the best of ``repeats``; ratio = median over chunks of t_alb / t_ours."""
    ours, alb = make_ours(paper), make_albumentations(paper)
    for f in (ours, alb):  # warm-up
        for img, objs in data[:5]:
            f(img, objs)
    t_ours, t_alb = [], []
    for c0 in range(0, len(data), chunk):
        part = data[c0 : c0 + chunk]
        best = {"ours": np.inf, "alb": np.inf}
        for r in range(repeats):
            order = (("ours", ours), ("alb", alb)) if r % 2 == 0 else (("alb", alb), ("ours", ours))
            for key, f in order:
                t0 = time.perf_counter()
                for img, objs in part:
                    f(img, objs)
                best[key] = min(best[key], time.perf_counter() - t0)
        t_ours.append(best["ours"])
        t_alb.append(best["alb"])
    t_ours, t_alb = np.array(t_ours), np.array(t_alb)
    n = len(data)
    return {
        "ours_img_per_s": n / t_ours.sum(),
        "albumentations_img_per_s": n / t_alb.sum(),
        "ratio": float(np.median(t_alb / t_ours)),
        "ratio_of_totals": float(t_alb.sum() / t_ours.sum()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--paper", action="store_true", help="the paper's pipeline only (flip, ±10°, HSV)")
    args = ap.parse_args(argv)
    try:
        import albumentations
    except ImportError:
        print(
            "albumentations is not installed; for this benchmark only: "
            ".venv/bin/pip install albumentations==2.0.8",
            file=sys.stderr,
        )
        return 2
    import cv2

    cv2.setNumThreads(1)
    data = _data(args.images)
    res = bench(data, args.repeats, paper=args.paper)
    res["pipeline"] = "paper" if args.paper else "full"
    res.update(goal=1.5, images=args.images, size=[424, 400], albumentations=albumentations.__version__)
    ours, alb = res["ours_img_per_s"], res["albumentations_img_per_s"]
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"pipeline           : {res['pipeline']} ({args.images} images 424×400 BGR, OpenCV 1 thread)")
        print(f"agilesight augment : {ours:8.1f} images/s")
        print(f"albumentations {res['albumentations']}: {alb:8.1f} images/s")
        print(
            f"ratio              : {res['ratio']:8.2f}×  median over chunks (totals: "
            f"{res['ratio_of_totals']:.2f}×; goal ≥ 1.5×)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
