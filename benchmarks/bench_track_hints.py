"""Per-frame recall of tracked objects with and without track hints (``agilesight track``).

Renders synthetic flights (``data flight``, mono T265 frames with true keypoints), runs the
shipped two-stage detector → pose → tracker over each twice: with the second stage also handed
where every confirmed track projects (``TrackRunConfig.track_hints``, ``--track-hints``; a track the
first stage has not seen for 15 frames gets none, :class:`~agilesight.tracking.pipeline.HintGate`) and
without. ``--drop-candidates P`` drops each first-stage candidate with probability P (seeded), the
regime of real photographs where the first stage misses objects the refiner would find.
An object counts as *tracked* in a frame when a confirmed track of its class lies within 0.5 m of
its true position; it is *found* when a detection of its class matches it by corners (the mean
distance of its visible true keypoints to the detection's is within 10 % of their bounding box's
diagonal). Prints per class the recall over tracked object-frames, the recall over all visible
object-frames, false positives per frame, and the time per frame, with and without hints.

Usage: ``python benchmarks/bench_track_hints.py [--flights real1:0,real2:3,real3:1] [--seconds 8]
[--drop-candidates 0.3]``
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from agilesight.datasets.synth.flight import FlightConfig, render_flight
from agilesight.flightlog import FlightLog
from agilesight.tracking.pipeline import TrackRunConfig, replay
from agilesight.vision.detect import Detector

CLASSES = ("gate", "cylinder")


def corner_match(det_kp: np.ndarray, truth_kp: np.ndarray, frac: float = 0.1) -> bool:
    vis = truth_kp[:, 2] > 0
    if vis.sum() < 2:
        return False
    p = truth_kp[vis, :2]
    diag = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    n = min(len(det_kp), len(truth_kp))
    d = np.linalg.norm(det_kp[:n][vis[:n], :2] - truth_kp[:n][vis[:n], :2], axis=1)
    return bool(d.mean() <= frac * max(diag, 1.0))


def score(log: FlightLog, hints: bool) -> dict:
    truth = log.keypoints("/truth/keypoints")
    counts = {c: {"tracked": 0, "tracked_found": 0, "visible": 0, "found": 0} for c in CLASSES}
    fp = frames = 0
    t0 = time.perf_counter()
    for fr in replay(log, TrackRunConfig(track_hints=hints)):
        frames += 1
        tracks = [t for t in (fr.tracks or []) if t.is_confirmed]
        used = set()
        for o in truth.get(fr.stamp_ns, []):
            cls = CLASSES[o.class_id]
            if (o.keypoints[:, 2] > 0).sum() < 2:
                continue
            T, _ = log.poses[o.name].interpolate(np.array([fr.stamp_ns]))
            tracked = any(
                t.class_name == cls and np.linalg.norm(t.position - T[0, :3, 3]) < 0.5 for t in tracks
            )
            hit = next(
                (
                    i
                    for i, d in enumerate(fr.keypoints)
                    if d.class_id == o.class_id and i not in used and corner_match(d.keypoints, o.keypoints)
                ),
                None,
            )
            if hit is not None:
                used.add(hit)
            c = counts[cls]
            c["visible"] += 1
            c["found"] += hit is not None
            c["tracked"] += tracked
            c["tracked_found"] += tracked and hit is not None
        fp += len(fr.keypoints) - len(used)
    ms = 1e3 * (time.perf_counter() - t0) / max(frames, 1)
    return {"counts": counts, "fp_per_frame": fp / max(frames, 1), "ms_per_frame": ms, "frames": frames}


class CandidateDrop:
    """Makes the first stage lose each of its candidates with probability ``p``; :meth:`restart`
    draws the same losses again, so that runs with and without hints meet the same misses."""

    def __init__(self, p: float, seed: int = 0) -> None:
        self.p, self.seed = p, seed
        self.restart()
        first_stage = Detector._candidates

        def candidates(det, image):
            return [c for c in first_stage(det, image) if self.rng.random() >= self.p]

        Detector._candidates = candidates

    def restart(self) -> None:
        self.rng = np.random.default_rng(self.seed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", default="real1:0,real2:3,real3:1", help="scenario:seed,…")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--drop-candidates", type=float, default=0.0, metavar="P")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args()
    drop = CandidateDrop(args.drop_candidates) if args.drop_candidates > 0 else None
    total = {
        h: {c: {"tracked": 0, "tracked_found": 0, "visible": 0, "found": 0} for c in CLASSES}
        for h in (True, False)
    }
    extra = {h: {"fp": 0.0, "ms": 0.0, "frames": 0} for h in (True, False)}
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.flights.split(","):
            name, seed = spec.split(":")
            path = Path(tmp) / f"{name}_{seed}.mcap"
            render_flight(path, FlightConfig(scenario=name, seed=int(seed), seconds=args.seconds, mono=True))
            log = FlightLog.read(path)
            for h in (False, True):
                if drop is not None:
                    drop.restart()
                r = score(log, h)
                for c in CLASSES:
                    for k, v in r["counts"][c].items():
                        total[h][c][k] += v
                extra[h]["fp"] += r["fp_per_frame"] * r["frames"]
                extra[h]["ms"] += r["ms_per_frame"] * r["frames"]
                extra[h]["frames"] += r["frames"]
                g = r["counts"]["gate"]
                print(
                    f"{spec:10s} hints={h!s:5s} gate tracked recall {g['tracked_found']}/{g['tracked']}  "
                    f"{r['ms_per_frame']:.1f} ms/frame"
                )
    res = {}
    print(f"\n{'':19s} {'tracked recall':>16s} {'recall (visible)':>18s} {'FP/frame':>9s} {'ms/frame':>9s}")
    for h in (False, True):
        n = extra[h]["frames"]
        res["with_hints" if h else "without_hints"] = row = {
            "fp_per_frame": extra[h]["fp"] / n,
            "ms_per_frame": extra[h]["ms"] / n,
        }
        for c in CLASSES:
            k = total[h][c]
            tr = k["tracked_found"] / k["tracked"] if k["tracked"] else float("nan")
            rc = k["found"] / k["visible"] if k["visible"] else float("nan")
            row[c] = {"tracked_recall": tr, "recall": rc, **k}
            print(
                f"{'hints' if h else 'no hints':10s} {c:8s} {tr:10.3f} ({k['tracked']:4d}) {rc:12.3f} "
                f"({k['visible']:4d}) {row['fp_per_frame']:9.2f} {row['ms_per_frame']:9.1f}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
