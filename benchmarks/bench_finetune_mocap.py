"""The mocap path of the README, measured: label one lab-style flight from mocap (`data annotate`),
`vision finetune` on it, then `track` + `eval` a second flight of the same room with the shipped
(the anchor, same run, same flight) and the fine-tuned model.

    python benchmarks/bench_finetune_mocap.py --minutes 15 --threads 2 --work runs/ft_mocap

Both flights are `data flight --lab` (realsense/vicon topics, marker frames off the object frames,
no true keypoints), different seeds of one scenario. The room is agilesight's own look, so this shows
the workflow and that fine-tuning does not hurt; the goal of issue 21 (gate RMSE ≤ 0.10 m, pole ≤ 0.05 m
in a room never seen) is for a lab's own room.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bench_finetune_cyberzoo import cli_json  # the script folder is on sys.path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="runs/ft_mocap", help="working folder (made new)")
    ap.add_argument("--scenario", default="real2")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--seeds", default="3,4", help="the flight labelled, the flight tracked")
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    s1, s2 = a.seeds.split(",")
    w = Path(a.work)
    w.mkdir(parents=True, exist_ok=False)
    flights = {}
    for name, seed in (("labelled", s1), ("tracked", s2)):
        log = w / f"{name}.mcap"
        cli_json(
            "data",
            "flight",
            "--out",
            str(log),
            "--scenario",
            a.scenario,
            "--seed",
            seed,
            "--seconds",
            str(a.seconds),
            "--mono",
            "--lab",
        )
        flights[name] = (log, w / f"{name}_profile.yaml")
    log, prof = flights["labelled"]
    ann = cli_json(
        "data", "annotate", str(log), "--profile", str(prof), "--out", str(w / "labels"), "--val", "0.3"
    )
    print(f"labelled flight: {ann.get('images')} frames, {ann.get('objects')} objects")
    t0 = time.perf_counter()
    ft = cli_json(
        "vision",
        "finetune",
        "--data",
        str(w / "labels" / "data.yaml"),
        "--out",
        str(w / "model"),
        "--minutes",
        str(a.minutes),
        "--threads",
        str(a.threads),
    )
    wall = time.perf_counter() - t0
    log, prof = flights["tracked"]
    rows = []
    for name, model in (("shipped (anchor)", None), ("fine-tuned", str(w / "model"))):
        tag = "shipped" if model is None else "ft"
        argv = ["track", str(log), "--profile", str(prof), "--out", str(w / f"tracks_{tag}.mcap")]
        if model:
            argv += ["--model", model]
        tr = cli_json(*argv)
        ev = cli_json("eval", str(log), "--profile", str(prof), "--tracks", str(w / f"tracks_{tag}.mcap"))
        cls = ev["classes"]
        rows.append((name, cls, tr))
    print(
        f"\nfine-tune {wall / 60:.1f} min wall (budget {a.minutes:g} min, {a.threads} threads); "
        f"second flight {a.scenario} seed {s2}, {a.seconds:g} s"
    )
    print(
        "| model | gate position RMSE | pole position RMSE (x, y) | gate yaw RMSE |\n"
        "| --- | --- | --- | --- |"
    )
    for name, cls, _ in rows:
        g, c = cls.get("gate", {}), cls.get("cylinder", {})
        gr = g.get("position", {}).get("rmse")
        cr = c.get("position", {}).get("rmse")
        yr = g.get("yaw", {}).get("rmse")
        fmt = lambda v, u: "–" if v is None else f"{v:.3f} {u}"  # noqa: E731
        print(f"| {name} | {fmt(gr, 'm')} | {fmt(cr, 'm')} | {fmt(yr, 'rad')} |")
    for name, _, tr in rows:
        t = tr["truth"]
        print(
            f"track, {name}: gate MOTA {t['gate']['mota']:.3f}, pole MOTA {t['cylinder']['mota']:.3f}, "
            f"GOSPA {t['gospa']:.3f} m (objects in view: {t['visibility']})"
        )
    (w / "result.json").write_text(json.dumps({"finetune": ft, "rows": rows, "wall_s": wall}, indent=1))


if __name__ == "__main__":
    main()
