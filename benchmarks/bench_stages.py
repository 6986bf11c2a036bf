"""Which stage loses each object: the one-stage network's candidates, the refiner, or its score.

For every labelled object of a set (``--data``, a data.yaml; ``cyberzoo``: every TU Delft Cyberzoo
frame in ``../shared/real-data``, read in place), with one model folder (default: the shipped one):

- *candidate*: one of the one-stage network's candidates handed to the refiner (its best
  ``max_candidates`` per class, score ≥ ``candidate_conf``) has the object's class and box IoU ≥ 0.15;
- *refined*: a refiner output of its class at any score matches it by the corner-match rule (its
  keypoints on average within 10 % of the object's diagonal);
- *found*: such an output scores ≥ ``--conf`` (the default operating point).

Misses at the operating point are split into: no candidate, candidate but the refiner's keypoints
off (or its output dropped), matched but scored below ``--conf``; and the found objects' recall by
box height. Matching here is per object (not one-to-one), so "found" can differ from ``vision
val``'s recall by the few objects two labels share a detection for.

    python benchmarks/bench_stages.py --data runs/synth_heldout/data.yaml
    python benchmarks/bench_stages.py --data cyberzoo --model runs/photo_model
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_finetune_cyberzoo import CYBERZOO, cli_json  # noqa: E402

CANDIDATE_IOU = 0.15
BANDS = (0, 16, 24, 48, 96)


def _matches(det_kp: np.ndarray, gt_kp: np.ndarray) -> bool:
    from agilesight.vision.metrics import CORNER_MATCH_FRACTION, object_diagonal

    k = min(len(det_kp), len(gt_kp))
    vis = gt_kp[:k, 2] > 0
    if not vis.any():
        return False
    d = np.linalg.norm(det_kp[:k][vis, :2] - gt_kp[:k][vis, :2], axis=1).mean()
    return bool(d <= CORNER_MATCH_FRACTION * object_diagonal(gt_kp))


def stages(model: str | None, data: Path, conf: float) -> dict:
    from agilesight.progress import progress
    from agilesight.vision.data import load_split, read_image
    from agilesight.vision.detect import Detector
    from agilesight.vision.nms import box_iou_matrix

    det = Detector.load(model)
    _, ims = load_split(str(data), "val")
    names = det.config.names
    rows: dict[str, list[tuple[bool, bool, bool, float]]] = {n: [] for n in names.values()}
    for im in progress(ims, "stages", total=len(ims)):
        img = read_image(im.image_path, det.config.in_channels)
        cands = det._candidates(img)
        outs = det.refiner.apply(img, cands, replace(det.operating_point, conf=0.001))
        for g in im.objects:
            if not (g.keypoints[:, 2] > 0).any():
                continue
            same = [c.box_xyxy for c in cands if c.class_id == g.class_id]
            cand = bool(same) and float(box_iou_matrix(g.box_xyxy, np.array(same)).max()) >= CANDIDATE_IOU
            hit = [o.score for o in outs if o.class_id == g.class_id and _matches(o.keypoints, g.keypoints)]
            height = float(g.box_xyxy[3] - g.box_xyxy[1])
            rows[names[g.class_id]].append((cand, bool(hit), bool(hit) and max(hit) >= conf, height))
    out = {}
    for name, r in rows.items():
        if not r:
            continue
        a = np.array(r, dtype=float)
        cand, refined, found, h = a[:, 0] > 0, a[:, 1] > 0, a[:, 2] > 0, a[:, 3]
        n = len(a)
        bands = {}
        for lo, hi in zip(BANDS, (*BANDS[1:], None), strict=True):
            m = (h >= lo) & (h < hi) if hi else h >= lo
            if m.any():
                bands[f"{lo}-{hi}" if hi else f">={lo}"] = {
                    "n": int(m.sum()),
                    "candidate": float(cand[m].mean()),
                    "found": float(found[m].mean()),
                }
        out[name] = {
            "n": n,
            "candidate": float(cand.mean()),
            "refined": float(refined.mean()),
            "found": float(found.mean()),
            "miss_no_candidate": float((~found & ~cand).mean()),
            "miss_refiner_off": float((~found & cand & ~refined).mean()),
            "miss_low_score": float((~found & refined).mean()),
            "by_height": bands,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="cyberzoo", help="data.yaml (its val split), or cyberzoo (default)")
    ap.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    ap.add_argument("--conf", type=float, default=0.25, help="operating point (default 0.25)")
    ap.add_argument("--json", help="write the figures to this JSON file")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(a.data)
        if a.data == "cyberzoo":
            data = Path(tmp) / "cyberzoo"
            cli_json(
                "data", "convert", "--from", "alphapilot", str(CYBERZOO / "labels.json"),
                "--images", str(CYBERZOO / "images"), "--split", "val", "--out", str(data),
            )  # fmt: skip
            data = data / "data.yaml"
        res = stages(a.model, data, a.conf)
    print(f"{a.data}, model {a.model or 'shipped'}, operating point {a.conf}")
    print(
        "| class | objects | candidate | refined (any score) | found | miss: no candidate "
        "| miss: refiner off | miss: score low |\n| --- | --- | --- | --- | --- | --- | --- | --- |"
    )
    for name, f in res.items():
        print(
            f"| {name} | {f['n']} | {f['candidate']:.3f} | {f['refined']:.3f} | {f['found']:.3f} "
            f"| {f['miss_no_candidate']:.3f} | {f['miss_refiner_off']:.3f} | {f['miss_low_score']:.3f} |"
        )
    for name, f in res.items():
        cells = ", ".join(
            f"{k} px: {b['candidate']:.2f} / {b['found']:.2f} ({b['n']})" for k, b in f["by_height"].items()
        )
        print(f"{name} by box height, candidate / found (objects): {cells}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
