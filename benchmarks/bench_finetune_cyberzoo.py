"""`vision finetune` on real photographs: the TU Delft Cyberzoo frames in ``../shared/real-data``.

Fine-tunes the shipped model folder on the first ``--train`` arena frames (hand-clicked corners,
AlphaPilot layout, about half without a gate), leaves a gap of ``--gap`` frames so that no test frame
neighbours a training one, and tests on the rest of the arena sequence. Prints the before (the
shipped model: the anchor, same run, same images) and after figures by the corner-match rule, the
corner error also scaled to a 360 px tall image, and the wall time; with ``--heldout DATA.yaml``
also both models on a synthetic held-out set (the goal: within 10 % of the shipped one).

    python benchmarks/bench_finetune_cyberzoo.py --minutes 30 --threads 2 --work runs/ft_cyberzoo

Goals (issue 21): recall ≥ 0.95, precision ≥ 0.95, corner error ≤ 2 px at 360 px height, ≤ 30 min
on 2 CPU cores. The data cannot be copied into the repository; the script reads it in place.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CYBERZOO = ROOT.parent / "shared" / "real-data" / "cyberzoo"


def cli_json(*argv: str) -> dict:
    """Run ``agilesight ARGV --json`` in a subprocess; its JSON, or exit with its stderr."""
    cmd = [sys.executable, "-m", "agilesight", *argv, "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return json.loads(res.stdout)


def _val(model: str | None, data: Path) -> dict:
    argv = ["vision", "val", "--data", str(data)]
    if model:
        argv += ["--model", model]
    return cli_json(*argv)


def _row(name: str, f: dict) -> str:
    return (
        f"| {name} | {f['recall']:.3f} ({f['found']}/{f['n_gt']}) "
        f"| {f['precision']:.3f} ({f['n_det']} detections) "
        f"| {f['corner_px']:.2f} px ({f['corner_px_at_360']:.2f} px at 360 px height) |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="runs/ft_cyberzoo", help="working folder (made new)")
    ap.add_argument("--train", type=int, default=100, help="first N arena frames to fine-tune on")
    ap.add_argument("--gap", type=int, default=50, help="frames left out between train and test")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--heldout", help="synthetic held-out data.yaml (e.g. data render --seed 2 --val-fraction 1)"
    )
    a = ap.parse_args()

    labels = json.loads((CYBERZOO / "labels.json").read_text())
    arena = sorted(k for k in labels if k.startswith("arena"))
    train, test = arena[: a.train], arena[a.train + a.gap :]
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=False)
    sub = {k: labels[k] for k in train + test}
    (work / "labels.json").write_text(json.dumps(sub))
    conv = cli_json(
        "data",
        "convert",
        "--from",
        "alphapilot",
        str(work / "labels.json"),
        "--images",
        str(CYBERZOO / "images"),
        "--out",
        str(work / "data"),
        "--val",
        repr(len(test) / len(sub)),
    )
    n_split = {s: len(list((work / "data" / "images" / s).iterdir())) for s in ("train", "val")}
    assert n_split == {"train": len(train), "val": len(test)} and conv["images"] == len(sub), (n_split, conv)
    print(
        f"train: {len(train)} frames ({sum(bool(labels[k]) for k in train)} with a gate), "
        f"gap {a.gap}, test: {len(test)} frames ({sum(bool(labels[k]) for k in test)} with a gate)"
    )

    t0 = time.perf_counter()
    ft = cli_json(
        "vision",
        "finetune",
        "--data",
        str(work / "data" / "data.yaml"),
        "--out",
        str(work / "model"),
        "--minutes",
        str(a.minutes),
        "--threads",
        str(a.threads),
    )
    wall = time.perf_counter() - t0
    before, after = ft["before"]["val"]["corner_match"], ft["after"]["val"]["corner_match"]
    print(
        "\nCyberzoo test frames (315×160), gates by the corner-match rule; "
        f"fine-tune {wall / 60:.1f} min wall "
        f"(budget {a.minutes:g} min, {a.threads} threads; stages {ft['stage_seconds']})"
    )
    print("| model | recall | precision | corner error |\n| --- | --- | --- | --- |")
    print(_row("shipped (anchor)", before["gate"]))
    print(_row("fine-tuned", after["gate"]))
    if "renders_val" in ft["before"]:
        for cls in ("gate", "cylinder"):
            print(
                _row(f"shipped, mixed renders' val, {cls}", ft["before"]["renders_val"]["corner_match"][cls])
            )
            print(
                _row(
                    f"fine-tuned, mixed renders' val, {cls}", ft["after"]["renders_val"]["corner_match"][cls]
                )
            )
    if a.heldout:
        for name, model in (("shipped", None), ("fine-tuned", str(work / "model"))):
            cm = _val(model, Path(a.heldout))["corner_match"]
            for cls in ("gate", "cylinder"):
                print(_row(f"synthetic held-out, {name}, {cls}", cm[cls]))
    (work / "result.json").write_text(json.dumps({"finetune": ft, "wall_s": wall}, indent=1))


if __name__ == "__main__":
    main()
