"""Zero-shot figures of model folders on real photographs never trained on, beside the synthetic
held-out set: the goal of issue 22.

Scores each ``--model`` folder (default: the shipped one) and the shipped one (the anchor, same run,
same images) with ``vision val`` on every TU Delft Cyberzoo frame in ``../shared/real-data``
(545 onboard photos, 297 hand-clicked gates, 248 frames without a gate) and on a synthetic held-out
set (``--heldout DATA.yaml``, e.g. ``data render --out runs/synth_heldout --images 320 --seed 2
--val-fraction 1 --mono``). Gates and poles by the corner-match rule: recall and precision at the
default operating point, recall at precision ≥ 0.8 over every threshold, corner error (also at
360 px image height).

    python benchmarks/bench_zeroshot.py --model runs/photo_model --heldout runs/synth_heldout/data.yaml

Goals (issue 22): real gate recall ≥ 0.6 at precision ≥ 0.8, corner error ≤ 4 px at 360 px;
synthetic pole recall ≥ 0.85 at precision ≥ 0.9 and gate figures no worse than the shipped model.
The real data cannot be copied into the repository; the script reads it in place.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_finetune_cyberzoo import CYBERZOO, cli_json  # noqa: E402


def _row(set_name: str, model: str, cls: str, f: dict) -> str:
    def num(v, fmt):
        return "–" if v is None or v != v else format(v, fmt)

    return (
        f"| {set_name} | {model} | {cls} | {f['n_gt']} | {num(f['recall'], '.3f')} | "
        f"{num(f['precision'], '.3f')} ({f['n_det']}) | {num(f['recall_at_p'], '.3f')} | "
        f"{num(f['corner_px'], '.2f')} ({num(f['corner_px_at_360'], '.2f')}) |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", nargs="*", default=[], help="model folders to score beside the shipped one")
    ap.add_argument("--heldout", help="synthetic held-out data.yaml")
    ap.add_argument("--json", help="write every figure to this JSON file")
    a = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        real = Path(tmp) / "cyberzoo"
        cli_json(
            "data",
            "convert",
            "--from",
            "alphapilot",
            str(CYBERZOO / "labels.json"),
            "--images",
            str(CYBERZOO / "images"),
            "--split",
            "val",
            "--out",
            str(real),
        )
        sets = {"Cyberzoo (real, 545 frames)": real / "data.yaml"}
        if a.heldout:
            sets["synthetic held-out"] = Path(a.heldout)
        results: dict = {}
        print(
            "| set | model | class | labelled | recall | precision (detections) | recall at P ≥ 0.8 "
            "| corner error px (at 360 px) |\n| --- | --- | --- | --- | --- | --- | --- | --- |"
        )
        for set_name, data in sets.items():
            for model in ["shipped", *a.model]:
                argv = ["vision", "val", "--data", str(data)]
                if model != "shipped":
                    argv += ["--model", model]
                cm = cli_json(*argv)["corner_match"]
                results.setdefault(set_name, {})[model] = cm
                for cls, f in cm.items():
                    if f["n_gt"]:
                        print(_row(set_name, model, cls, f), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
