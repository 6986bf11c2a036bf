"""``data stats``: objects per class, keypoint visibility, object size and distance histograms.

Distance of an object (metres, camera to object origin) comes from, in order: the object's
metadata ``distance``; the per-image metadata's ``objects`` list (the renderer's: ``T_W_O``
with the image's ``T_W_C``), matched by name, else by order among labelled objects; or
``data annotate``'s ``labels[i].meta.distance``. Size is ``sqrt(box area)`` in pixels.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from agilesight.datasets.labels import KeypointDataset, LabelledImage
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps

__all__ = ["compute_stats", "format_stats", "object_distances", "write_stats"]


def object_distances(im: LabelledImage) -> list[float | None]:
    """Distance (m) per object of ``im`` when the metadata allows it, else None."""
    out: list[float | None] = [None] * len(im.objects)
    for i, o in enumerate(im.objects):
        d = o.meta.get("distance")
        if isinstance(d, (int, float)):
            out[i] = float(d)
    metas = im.meta.get("objects")
    T_W_C = im.meta.get("T_W_C")
    if isinstance(metas, list) and T_W_C is not None:
        try:
            p_cam = np.asarray(T_W_C, dtype=float).reshape(4, 4)[:3, 3]
        except ValueError:
            return out
        lab = [m for m in metas if isinstance(m, dict) and m.get("labelled", True) and "T_W_O" in m]
        by_name = {m.get("name"): m for m in lab}
        for i, o in enumerate(im.objects):
            if out[i] is not None:
                continue
            m = by_name.get(o.name) if o.name else (lab[i] if len(lab) == len(im.objects) else None)
            if m is not None:
                p = np.asarray(m["T_W_O"], dtype=float).reshape(4, 4)[:3, 3]
                out[i] = float(np.linalg.norm(p - p_cam))
    return out


def _hist(values: list[float], bins: int) -> dict:
    if not values:
        return {"count": 0, "edges": [], "counts": []}
    v = np.asarray(values, dtype=float)
    counts, edges = np.histogram(v, bins=bins)
    return {
        "count": int(len(v)),
        "min": float(v.min()),
        "max": float(v.max()),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "edges": edges.tolist(),
        "counts": counts.tolist(),
    }


def compute_stats(ds: KeypointDataset, bins: int = 20) -> dict:
    """Statistics of a dataset (a JSON-serialisable dict; keys as in ``stats.json``)."""
    per_class: dict[str, dict] = {}
    sizes: dict[str, list[float]] = {}
    dists: dict[str, list[float]] = {}
    per_split = {s: len(ds.split(s)) for s in ds.splits}
    empty = 0
    for im in ds.images:
        if not im.objects:
            empty += 1
        for o, d in zip(im.objects, object_distances(im), strict=True):
            name = ds.names.get(o.class_id, str(o.class_id))
            c = per_class.setdefault(
                name, {"objects": 0, "images": 0, "visibility": {"0": 0, "1": 0, "2": 0}, "per_keypoint": []}
            )
            c["objects"] += 1
            if len(c["per_keypoint"]) < len(o.keypoints):
                c["per_keypoint"] += [
                    {"0": 0, "1": 0, "2": 0} for _ in range(len(o.keypoints) - len(c["per_keypoint"]))
                ]
            for k, v in enumerate(o.keypoints[:, 2].astype(int)):
                c["visibility"][str(v)] += 1
                c["per_keypoint"][k][str(v)] += 1
            b = o.box_xyxy
            sizes.setdefault(name, []).append(float(np.sqrt(max(b[2] - b[0], 0) * max(b[3] - b[1], 0))))
            if d is not None:
                dists.setdefault(name, []).append(d)
        for name in {ds.names.get(o.class_id, str(o.class_id)) for o in im.objects}:
            per_class[name]["images"] += 1
    return {
        "images": len(ds.images),
        "images_per_split": per_split,
        "images_without_objects": empty,
        "objects": sum(c["objects"] for c in per_class.values()),
        "per_class": per_class,
        "size_px": {k: _hist(v, bins) for k, v in sizes.items()},
        "distance_m": {k: _hist(v, bins) for k, v in dists.items()},
    }


def format_stats(st: dict) -> str:
    """A short text table of :func:`compute_stats`' result."""
    lines = [
        f"{st['images']} images ({', '.join(f'{k} {v}' for k, v in st['images_per_split'].items())}), "
        f"{st['objects']} objects, {st['images_without_objects']} images without objects",
        f"{'class':10s} {'objects':>8s} {'images':>7s} {'v=0':>6s} {'v=1':>6s} {'v=2':>6s} "
        f"{'size px (median)':>17s} {'distance m (median)':>20s}",
    ]
    for name, c in st["per_class"].items():
        sz = st["size_px"].get(name, {})
        ds = st["distance_m"].get(name, {})
        lines.append(
            f"{name:10s} {c['objects']:8d} {c['images']:7d} {c['visibility']['0']:6d} "
            f"{c['visibility']['1']:6d} {c['visibility']['2']:6d} "
            f"{sz.get('median', float('nan')):17.1f} {ds.get('median', float('nan')):20.2f}"
        )
    return "\n".join(lines)


def write_stats(st: dict, out: str | Path) -> list[Path]:
    """Write ``out/stats.json`` and ``out/stats.png`` (class counts, visibility, size, distance)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    atomic_write_text(out / "stats.json", json_dumps(st, indent=1) + "\n")
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    names = list(st["per_class"])
    ax[0, 0].bar(
        names, [st["per_class"][n]["objects"] for n in names], color=["tab:orange", "tab:blue"][: len(names)]
    )
    ax[0, 0].set_title("objects per class")
    x = np.arange(len(names))
    for j, v in enumerate(("0", "1", "2")):
        ax[0, 1].bar(
            x + (j - 1) * 0.25, [st["per_class"][n]["visibility"][v] for n in names], 0.25, label=f"v={v}"
        )
    ax[0, 1].set_xticks(x, names)
    ax[0, 1].legend()
    ax[0, 1].set_title("keypoint visibility")
    for a, key, title in (
        (ax[1, 0], "size_px", "object size sqrt(box area) [px]"),
        (ax[1, 1], "distance_m", "distance [m]"),
    ):
        for n, h in st[key].items():
            if h["count"]:
                a.stairs(h["counts"], h["edges"], label=n)
        a.set_title(title if any(h["count"] for h in st[key].values()) else title + " (no data)")
        a.legend() if st[key] else None
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out / "stats.png", buf.getvalue())
    return [out / "stats.json", out / "stats.png"]
