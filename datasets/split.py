"""``data split``: deterministic train/val split grouped by sequence or flight.

Group of an image (:func:`group_of`): its metadata's ``seq`` field (the renderer's
``meta/<split>/<stem>.json``, or ``data annotate``'s), else the file-name prefix rule: the stem
without a trailing frame number and separator (``flight3_000120`` → ``flight3``,
``lab-run2-17`` → ``lab-run2``); a purely numeric stem ``000120`` falls in the block
``#1`` of ``block`` consecutive numbers (default 100). Groups are shuffled with
``numpy.random.default_rng(seed)`` and taken into val until val holds the requested fraction
of the images (whichever of stopping before or after the last group comes closer), so frames of
one group never straddle train and val. With ``0 < val < 1`` both splits get at least one group;
a dataset of a single group cannot be split (DatasetError, nothing written) unless ``cut`` says
to cut sequences into blocks of ``block`` consecutive frame numbers (``flight3_000120`` →
``flight3`` block 1): frames of one video then meet across a split only at block edges.

Outputs never move or change the user's files: by default list files ``DIR/split_train.txt``,
``DIR/split_val.txt`` (``./images/...`` lines, as Ultralytics reads list files) and
``DIR/split.yaml`` (train/val = the lists); with ``copy_to`` a new full YOLO-pose dataset.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from agilesight.datasets.labels import KeypointDataset, LabelledImage
from agilesight.datasets.yolo import YoloWriter, read_yolo
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_text

__all__ = ["assign_groups", "group_of", "split_dataset"]

_TRAILING = re.compile(r"^(.*?)[_\-. ]?(\d+)$")


def group_of(im: LabelledImage, block: int = 100, cut: bool = False) -> str:
    """The sequence group of an image (see the module docstring for the rule)."""
    m = _TRAILING.match(im.stem)
    cut_at = f":{int(m.group(2)) // max(1, block)}" if cut and m is not None else ""
    seq = im.meta.get("seq")
    if seq is not None and str(seq) != "":
        return f"seq:{seq}{cut_at}"
    if m is None:
        return f"name:{im.stem}"
    prefix, num = m.group(1), m.group(2)
    if prefix:
        return f"prefix:{prefix}{cut_at}"
    return f"block:{int(num) // max(1, block)}"


def assign_groups(sizes: dict[str, int], val: float, seed: int) -> set[str]:
    """The groups that go to val: shuffled deterministically, taken until val ≈ ``val`` × total."""
    keys = sorted(sizes)
    rng = np.random.default_rng(seed)
    order = [keys[i] for i in rng.permutation(len(keys))]
    total = sum(sizes.values())
    target = val * total
    chosen: set[str] = set()
    n = 0
    for k in order:
        if n >= target:
            break
        if abs(n + sizes[k] - target) <= abs(n - target) or not chosen and val > 0:
            chosen.add(k)
            n += sizes[k]
        else:
            break
    if val < 1 and len(chosen) == len(keys) and len(keys) > 1:
        chosen.discard(next(k for k in reversed(order) if k in chosen))
    return chosen


def split_dataset(
    path: str | Path,
    val: float,
    seed: int,
    block: int = 100,
    copy_to: str | Path | None = None,
    overwrite: bool = False,
    cut: bool = False,
) -> dict:
    """Split the dataset at ``path`` (all its images, whatever split they are in now); ``cut``
    cuts sequences into blocks of ``block`` frames (:func:`group_of`).

    Without ``copy_to``, the list files and split.yaml of an earlier split are replaced only with
    ``overwrite`` (DatasetError naming the file otherwise, before anything is written).

    Returns:
        ``{"train", "val", "val_fraction", "groups", "val_groups", "data_yaml", "group_sizes"}``.
    """
    ds = read_yolo(path)
    if not ds.images:
        raise DatasetError(f"{path}: no images to split")
    assert ds.root is not None  # read_yolo records the folder it read
    assert ds.root is not None  # read_yolo records the folder it read
    root = Path(ds.root)
    groups = _groups(ds.images, path, val, block, cut)
    chosen = assign_groups({k: len(v) for k, v in groups.items()}, val, seed)
    split_of = {id(im): ("val" if g in chosen else "train") for g, ims in groups.items() for im in ims}
    n_val = sum(len(groups[g]) for g in chosen)
    if copy_to is None and not overwrite:
        _refuse_earlier_split(root)
    if copy_to is not None:
        data_yaml = _copy_split(ds, Path(copy_to), split_of, block, cut)
    else:
        data_yaml = _write_split_lists(
            ds, split_of, {"val": val, "seed": seed, "block": block, "cut_sequences": cut}
        )
    return {
        "train": len(ds.images) - n_val,
        "val": n_val,
        "val_fraction": n_val / len(ds.images),
        "groups": len(groups),
        "val_groups": len(chosen),
        "data_yaml": str(data_yaml),
        "group_sizes": {k: len(v) for k, v in sorted(groups.items())},
    }


def _groups(
    images: list[LabelledImage], path: str | Path, val: float, block: int, cut: bool
) -> dict[str, list[LabelledImage]]:
    """The images by group; DatasetError when a split into train and val needs two groups and
    there is one."""
    groups: dict[str, list[LabelledImage]] = {}
    for im in images:
        groups.setdefault(group_of(im, block, cut), []).append(im)
    if 0 < val < 1 and len(groups) < 2:
        raise DatasetError(
            f"{path}: all {len(images)} images are one group ({next(iter(groups))}), which cannot be "
            "split without frames of one sequence in both train and val (see 'data split --help' for "
            "how groups are found; --cut-sequences cuts a sequence into blocks of --block frames, "
            "a smaller --block cuts finer)"
        )
    return groups


def _refuse_earlier_split(root: Path) -> None:
    """DatasetError naming the first list file or split.yaml of an earlier split in ``root``."""
    for name in ("split.yaml", "split_train.txt", "split_val.txt"):
        if (root / name).exists():
            raise DatasetError(
                f"{root / name}: an earlier split is there; pass --overwrite to replace it "
                "(or --copy OUT for a new dataset)"
            )


def _copy_split(ds: KeypointDataset, out: Path, split_of: dict[int, str], block: int, cut: bool) -> Path:
    """Write the split as a new YOLO-pose dataset at ``out``; its data.yaml."""
    assert ds.root is not None  # read_yolo records the folder it read
    root = Path(ds.root)
    if out.resolve() == root.resolve():
        raise DatasetError(f"{out}: --copy must be a new folder, not the dataset itself")
    seen: set[tuple[str, str]] = set()
    with YoloWriter(out, ds.names, ds.kpt_shape, ds.flip_idx) as w:
        for im in ds.images:
            s = split_of[id(im)]
            stem = im.stem if (s, im.stem) not in seen else f"{im.split}-{im.stem}"
            if (s, stem) in seen:
                raise DatasetError(f"{im.image_path}: two images named {im.stem!r} would land in {s}")
            seen.add((s, stem))
            meta = {k: v for k, v in im.meta.items() if k != "split"}
            meta.setdefault("seq", group_of(im, block, cut))  # keeps the grouping if it is split again
            w.add(s, stem, im.image_path, im.objects, meta, size=(im.width, im.height))
    return out / "data.yaml"


def _write_split_lists(ds: KeypointDataset, split_of: dict[int, str], settings: dict) -> Path:
    """Write ``split_train.txt``, ``split_val.txt`` and ``split.yaml`` (with ``settings`` as its
    ``split`` field) into the dataset's folder; the yaml's path."""
    import yaml

    assert ds.root is not None  # read_yolo records the folder it read
    root = Path(ds.root)
    lists: dict[str, list[str]] = {"train": [], "val": []}
    for im in ds.images:
        try:
            rel = im.image_path.resolve().relative_to(root.resolve())
            line = f"./{rel.as_posix()}"
        except ValueError:
            line = str(im.image_path.resolve())
        lists[split_of[id(im)]].append(line)
    for s, lines in lists.items():
        atomic_write_text(root / f"split_{s}.txt", "".join(x + "\n" for x in lines))
    d = {
        "train": "split_train.txt",
        "val": "split_val.txt",
        "names": {int(k): v for k, v in sorted(ds.names.items())},
        "kpt_shape": list(ds.kpt_shape),
        "flip_idx": list(ds.flip_idx),
        "split": settings,
    }
    data_yaml = root / "split.yaml"
    atomic_write_text(data_yaml, yaml.safe_dump(d, sort_keys=False, default_flow_style=None))
    return data_yaml
