"""Ultralytics YOLO-pose dataset layout: read and write.

Layout (DESIGN.md)::

    data.yaml              train, val, names {0: gate, 1: cylinder}, kpt_shape [4, 3], flip_idx
    images/{train,val}/…   image files
    labels/{train,val}/….txt  one line per object: cls cx cy w h x1 y1 v1 … x4 y4 v4 (normalised)
    meta/{train,val}/….json   optional per-image metadata (ours; Ultralytics ignores it)

The dataset root is the yaml's own folder: data.yaml is written without ``path`` (Ultralytics then
takes the yaml's folder too), so a dataset can be copied and moved. A ``path`` in a yaml read here
is honoured: absolute as it is, relative against the yaml's folder.

``train``/``val`` in data.yaml may be folders of images (relative to the root), text files listing
images (one per line, ``./`` relative to the list file's folder, as Ultralytics reads them) or
lists of either. A label file is found as Ultralytics finds it: the last ``/images/`` of the
image path replaced by ``/labels/`` and the suffix by ``.txt``.

Convention: see :mod:`agilesight.datasets.labels` (files are corner-origin normalised,
memory is pixel-centre pixels). A cylinder's unused 4th keypoint is written ``0 0 0``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agilesight.datasets.labels import (
    IMAGE_SUFFIXES,
    KeypointDataset,
    LabelledImage,
    make_object,
    norm_to_px,
    padded_keypoints,
    px_to_norm,
)
from agilesight.detection import KeypointObject
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps
from agilesight.objects import CLASS_NAMES, FLIP_IDX, KPT_SHAPE, NUM_KEYPOINTS

__all__ = [
    "DataYaml",
    "YoloWriter",
    "clip_to_image",
    "find_data_yaml",
    "format_label_line",
    "image_size",
    "label_path_for",
    "list_split_images",
    "meta_path_for",
    "parse_label_line",
    "read_data_yaml",
    "read_label_file",
    "read_yolo",
    "write_yolo",
]


@dataclass
class DataYaml:
    """The fields of a data.yaml.

    Attributes:
        file: the yaml file.
        root: the dataset root (``path``, or the yaml's folder when ``path`` is absent/missing).
        splits: split name → list of entries (folders or list files, absolute).
        names: class id → name.
        kpt_shape: (nkpt, ndim).
        flip_idx: horizontal-flip permutation (length nkpt).
        path: the yaml's ``path`` field as written (None when absent).
    """

    file: Path
    root: Path
    splits: dict[str, list[Path]]
    names: dict[int, str]
    kpt_shape: tuple[int, int]
    flip_idx: tuple[int, ...]
    extra: dict = field(default_factory=dict)
    path: str | None = None


def find_data_yaml(path: str | Path) -> Path:
    """The data.yaml of a dataset folder (or the yaml itself); DatasetError if there is none."""
    p = Path(path)
    if p.is_file():
        return p
    if not p.exists():
        raise DatasetError(f"{p}: dataset not found")
    for name in ("data.yaml", "data.yml", "dataset.yaml"):
        if (p / name).is_file():
            return p / name
    raise DatasetError(f"{p / 'data.yaml'}: missing data.yaml (a YOLO-pose dataset needs one)")


def read_data_yaml(path: str | Path) -> DataYaml:
    """Read and validate a data.yaml (file or dataset folder); DatasetError naming the field."""
    import yaml

    f = find_data_yaml(path)
    try:
        d = yaml.safe_load(f.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        mark = getattr(e, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise DatasetError(f"{f}{where}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise DatasetError(f"{f}: expected a mapping with path, train, val, names, kpt_shape")
    root = f.parent
    if d.get("path"):
        rp = Path(str(d["path"])).expanduser()
        rp = rp if rp.is_absolute() else f.parent / rp
        if rp.is_dir():
            root = rp
    names = _parse_names(d.get("names"), f)
    kpt = d.get("kpt_shape")
    if kpt is None:
        raise DatasetError(f"{f}: field kpt_shape missing (a pose dataset needs e.g. [4, 3])")
    if not (isinstance(kpt, list) and len(kpt) == 2 and all(isinstance(v, int) for v in kpt)):
        raise DatasetError(f"{f}: field kpt_shape must be [nkpt, ndim], got {kpt!r}")
    if kpt[1] not in (2, 3) or kpt[0] < 1:
        raise DatasetError(f"{f}: field kpt_shape {kpt} has ndim {kpt[1]}, expected 2 or 3")
    need = max((NUM_KEYPOINTS[n] for n in names.values() if n in NUM_KEYPOINTS), default=0)
    if kpt[0] < need:
        raise DatasetError(f"{f}: field kpt_shape {kpt} has fewer keypoints than the classes need ({need})")
    flip = d.get("flip_idx", list(range(kpt[0])) if kpt[0] != 4 else list(FLIP_IDX))
    if not (isinstance(flip, list) and sorted(flip) == list(range(kpt[0]))):
        raise DatasetError(f"{f}: field flip_idx {flip!r} must be a permutation of 0..{kpt[0] - 1}")
    splits: dict[str, list[Path]] = {}
    for s in ("train", "val", "test"):
        v = d.get(s)
        if v is None:
            continue
        entries = v if isinstance(v, list) else [v]
        out = []
        for entry in entries:
            ep = Path(str(entry))
            out.append(ep if ep.is_absolute() else root / ep)
        splits[s] = out
    if "train" not in splits and "val" not in splits:
        raise DatasetError(f"{f}: fields train and val missing")
    extra = {
        k: v
        for k, v in d.items()
        if k not in ("path", "train", "val", "test", "names", "kpt_shape", "flip_idx")
    }
    path_field = str(d["path"]) if d.get("path") else None
    return DataYaml(
        f, root, splits, names, (int(kpt[0]), int(kpt[1])), tuple(int(i) for i in flip), extra, path_field
    )


def _parse_names(v: object, f: Path) -> dict[int, str]:
    if v is None:
        raise DatasetError(f"{f}: field names missing (e.g. {{0: gate, 1: cylinder}})")
    if isinstance(v, list):
        items = dict(enumerate(v))
    elif isinstance(v, dict):
        items = v
    else:
        raise DatasetError(f"{f}: field names must be a mapping or a list, got {type(v).__name__}")
    out: dict[int, str] = {}
    for k, n in items.items():
        try:
            out[int(k)] = str(n)
        except (TypeError, ValueError):
            raise DatasetError(f"{f}: field names has a non-integer class id {k!r}") from None
    for k, n in out.items():
        if n in NUM_KEYPOINTS and CLASS_NAMES.get(k) != n:
            raise DatasetError(f"{f}: field names maps {k} to {n!r}; agilesight expects {CLASS_NAMES}")
    return out


def label_path_for(image_path: str | Path) -> Path:
    """The label file of an image, as Ultralytics finds it (last /images/ → /labels/, .txt)."""
    return _beside(image_path, "labels", ".txt")


def meta_path_for(image_path: str | Path) -> Path:
    """Our per-image metadata JSON: last /images/ → /meta/, suffix .json."""
    return _beside(image_path, "meta", ".json")


def _beside(image_path: str | Path, folder: str, suffix: str) -> Path:
    """``image_path`` with its last ``images`` folder (not the file name) renamed ``folder`` and
    ``suffix`` for its own; with no such folder, only the suffix changes."""
    p = Path(image_path)
    parts = list(p.parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = folder
            return Path(*parts).with_suffix(suffix)
    return p.with_suffix(suffix)


def list_split_images(entries: Iterable[Path]) -> list[Path]:
    """Image files of a split's entries (folders searched recursively, or list files), sorted per entry."""
    out: list[Path] = []
    for e in entries:
        if e.is_dir():
            out += sorted(p for p in e.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        elif e.is_file() and e.suffix.lower() == ".txt":
            for line in e.read_text(encoding="utf-8").splitlines():
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                q = Path(line[2:]) if line.startswith("./") else Path(line)
                out.append(q if q.is_absolute() else e.parent / q)
        elif e.is_file() and e.suffix.lower() in IMAGE_SUFFIXES:
            out.append(e)
        else:
            raise DatasetError(f"{e}: split entry not found (a folder of images or a .txt list)")
    return out


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file read from its header; DatasetError if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.verify()
            return int(im.size[0]), int(im.size[1])
    except FileNotFoundError:
        raise DatasetError(f"{path}: image not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise DatasetError(f"{path}: unreadable image ({type(e).__name__})") from None


def parse_label_line(
    line: str,
    width: int,
    height: int,
    where: str,
    kpt_shape: tuple[int, int] = KPT_SHAPE,
    names: dict[int, str] | None = None,
) -> KeypointObject:
    """One label line → a :class:`KeypointObject` in pixels; DatasetError ``where: message``.

    Accepts what Ultralytics accepts (values ≥ −0.01, keypoint coordinates ≤ 1.01); keypoints
    with v = 0 become (0, 0, 0); the class must be one of ``names`` (default the agilesight
    classes).
    """
    names = CLASS_NAMES if names is None else names
    nk, nd = kpt_shape
    cols = line.split()
    if len(cols) != 5 + nk * nd:
        raise DatasetError(f"{where}: {len(cols)} columns, expected {5 + nk * nd} (5 + {nk}×{nd} keypoints)")
    try:
        vals = [float(c) for c in cols]
    except ValueError:
        bad = next(c for c in cols if not _is_float(c))
        raise DatasetError(f"{where}: not a number: {bad!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise DatasetError(f"{where}: non-finite value (NaN or inf)")
    if vals[0] != int(vals[0]) or int(vals[0]) not in names:
        raise DatasetError(f"{where}: unknown class id {cols[0]} (known: {sorted(names)})")
    cls = int(vals[0])
    if cls not in CLASS_NAMES:
        raise DatasetError(f"{where}: class id {cls} ({names[cls]}) is not an agilesight class {CLASS_NAMES}")
    arr = np.array(vals[5:]).reshape(nk, nd)
    if nd == 2:
        arr = np.column_stack([arr, np.where((arr > 0).any(1), 2.0, 0.0)])
    if min(vals[1:]) < -0.01:
        raise DatasetError(
            f"{where}: negative value {min(vals[1:])} (normalised values must be in [0, 1]; "
            "'agilesight data check --fix' marks such keypoints v = 0 and clips boxes)"
        )
    if max(vals[1:5]) > 1.01 or (arr[:, :2].max() > 1.01):
        raise DatasetError(
            f"{where}: coordinate above 1 (normalised values must be in [0, 1]; "
            "'agilesight data check --fix' marks such keypoints v = 0 and clips boxes)"
        )
    if not np.isin(arr[:, 2], (0.0, 1.0, 2.0)).all():
        raise DatasetError(f"{where}: visibility must be 0, 1 or 2, got {arr[:, 2].tolist()}")
    need = NUM_KEYPOINTS[CLASS_NAMES[cls]]
    if (arr[need:, 2] > 0).any():
        raise DatasetError(
            f"{where}: {CLASS_NAMES[cls]} has only {need} keypoints but keypoint {need + 1} is labelled"
        )
    kp = np.zeros((need, 3))
    kp[:, :2] = norm_to_px(arr[:need, :2], width, height)
    kp[:, 2] = arr[:need, 2]
    cx, cy, w, h = vals[1:5]
    c = norm_to_px(np.array([[cx, cy]]), width, height)[0]
    half = np.array([w * width, h * height]) / 2
    return make_object(cls, kp, np.concatenate([c - half, c + half]))


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_label_file(
    path: str | Path,
    width: int,
    height: int,
    kpt_shape: tuple[int, int] = KPT_SHAPE,
    names: dict[int, str] | None = None,
) -> list[KeypointObject]:
    """All objects of a label file (missing file: no objects); DatasetError ``file:line: message``."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{p}: unreadable label file ({type(e).__name__})") from None
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        if line.strip():
            out.append(parse_label_line(line, width, height, f"{p}:{i}", kpt_shape, names))
    return out


def label_number(v: float) -> str:
    s = f"{v + 0.0:.8f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def clip_to_image(obj: KeypointObject, width: int, height: int) -> KeypointObject:
    """Keypoints outside the image get v = 0 and (0, 0); the box is clipped to the image.

    Convention: "inside" is the continuous image area, x in [−0.5, W − 0.5] (pixel-centre coords).
    """
    kp = obj.keypoints.copy()
    out = (kp[:, 0] < -0.5) | (kp[:, 0] > width - 0.5) | (kp[:, 1] < -0.5) | (kp[:, 1] > height - 0.5)
    kp[out | (kp[:, 2] <= 0)] = 0.0
    b = obj.box_xyxy.copy()
    b[[0, 2]] = np.clip(b[[0, 2]], -0.5, width - 0.5)
    b[[1, 3]] = np.clip(b[[1, 3]], -0.5, height - 0.5)
    return make_object(obj.class_id, kp, b, name=obj.name, meta=obj.meta, score=obj.score)


def format_label_line(obj: KeypointObject, width: int, height: int, nkpt: int = KPT_SHAPE[0]) -> str:
    """One YOLO-pose label line (normalised, 8 decimals, unused keypoints ``0 0 0``).

    The object is first :func:`clip_to_image` d so that no value is negative or above 1.
    """
    o = clip_to_image(obj, width, height)
    b = o.box_xyxy
    c = px_to_norm(np.array([[(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]]), width, height)[0]
    wh = np.array([(b[2] - b[0]) / width, (b[3] - b[1]) / height])
    kp = padded_keypoints(o, nkpt)
    xy = np.where(kp[:, 2:3] > 0, np.clip(px_to_norm(kp[:, :2], width, height), 0.0, 1.0), 0.0)
    vals = [*np.clip(c, 0, 1), *np.clip(wh, 0, 1)]
    parts = [str(o.class_id)] + [label_number(v) for v in vals]
    for (x, y), v in zip(xy, kp[:, 2], strict=True):
        parts += [label_number(x), label_number(y), str(int(v))]
    return " ".join(parts)


def _read_meta(image_path: Path) -> dict:
    for cand in (meta_path_for(image_path), image_path.with_suffix(".json")):
        if cand.is_file():
            try:
                d = json.loads(cand.read_text(encoding="utf-8"))
            except json.JSONDecodeError as e:
                raise DatasetError(f"{cand}:{e.lineno}: corrupt JSON ({e.msg})") from None
            if not isinstance(d, dict):
                raise DatasetError(f"{cand}: metadata JSON must be an object")
            return d
    return {}


def read_yolo(
    path: str | Path, splits: Iterable[str] | None = None, read_meta: bool = True
) -> KeypointDataset:
    """Read a YOLO-pose dataset (folder or data.yaml) into memory; DatasetError naming file:line.

    Object names and per-object metadata come from the per-image metadata JSON when it has an
    ``labels`` list of the same length (what :class:`YoloWriter` writes) or the renderer's
    ``objects`` list.
    """
    dy = read_data_yaml(path)
    ds = KeypointDataset(names=dy.names, kpt_shape=dy.kpt_shape, flip_idx=dy.flip_idx, root=dy.root)
    want = list(dy.splits) if splits is None else list(splits)
    for s in want:
        for img in list_split_images(dy.splits.get(s, [])):
            w, h = image_size(img)
            objs = read_label_file(label_path_for(img), w, h, dy.kpt_shape, dy.names)
            meta = _read_meta(img) if read_meta else {}
            objs = _attach_names(objs, meta)
            meta["split"] = s
            ds.images.append(LabelledImage(img, w, h, objs, meta))
    return ds


def _attach_names(objs: list[KeypointObject], meta: dict) -> list[KeypointObject]:
    """Names/metadata per label line from the metadata JSON: our ``labels`` list, or the renderer's
    ``objects`` list (entries with ``labelled`` true), when its length matches the label lines."""
    per = meta.get("labels")
    if not isinstance(per, list) and isinstance(meta.get("objects"), list):
        per = [o for o in meta["objects"] if isinstance(o, dict) and o.get("labelled", True)]
        per = [{"name": o.get("name", "")} for o in per]
    if not isinstance(per, list) or len(per) != len(objs):
        return objs
    return [
        make_object(
            o.class_id, o.keypoints, o.box_xyxy, name=str(m.get("name", "")), meta=m.get("meta") or {}
        )
        if isinstance(m, dict)
        else o
        for o, m in zip(objs, per, strict=True)
    ]


class YoloWriter:
    """Write a YOLO-pose dataset image by image (every file atomic; data.yaml on :meth:`close`).

    Example::

        with YoloWriter(out) as w:
            w.add("train", "flight1_000001", image_array, objects, meta={"seq": "flight1"})
    """

    def __init__(
        self,
        out: str | Path,
        names: dict[int, str] | None = None,
        kpt_shape: tuple[int, int] = KPT_SHAPE,
        flip_idx: tuple[int, ...] = FLIP_IDX,
        image_ext: str = ".png",
        jpeg_quality: int = 95,
    ) -> None:
        self.out = Path(out)
        self.names = dict(CLASS_NAMES if names is None else names)
        self.kpt_shape = tuple(kpt_shape)
        self.flip_idx = tuple(flip_idx)
        self.image_ext = image_ext
        self.jpeg_quality = jpeg_quality
        self.counts: dict[str, int] = {}
        self.out.mkdir(parents=True, exist_ok=True)

    def add(
        self,
        split: str,
        stem: str,
        image: np.ndarray | str | Path,
        objects: list[KeypointObject],
        meta: dict | None = None,
        size: tuple[int, int] | None = None,
    ) -> Path:
        """Write one image (an array, or an existing file copied byte for byte) and its labels.

        Args:
            split: "train" or "val".
            stem: file name without suffix.
            image: H×W or H×W×3 uint8 (BGR) array, or the path of an image file to copy.
            objects: labels in pixels (clipped to the image on writing).
            meta: per-image metadata; written to ``meta/<split>/<stem>.json`` with an ``objects``
                list ``labels`` (names, meta) when it or any object carries something.
            size: (width, height) when ``image`` is a path (read from its header otherwise).
        Returns:
            the written image's path.
        """
        import cv2

        if isinstance(image, (str, Path)):
            src = Path(image)
            if not src.is_file():
                raise DatasetError(f"{src}: image not found (needed to copy it into {self.out})")
            dst = self.out / "images" / split / f"{stem}{src.suffix.lower()}"
            if src.resolve() != dst.resolve():
                atomic_write_bytes(dst, src.read_bytes())
            w, h = size if size is not None else image_size(src)
        else:
            h, w = image.shape[:2]
            dst = self.out / "images" / split / f"{stem}{self.image_ext}"
            params = (
                [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_ext in (".jpg", ".jpeg") else []
            )
            ok, buf = cv2.imencode(self.image_ext, image, params)
            if not ok:
                raise DatasetError(f"{dst}: could not encode image")
            atomic_write_bytes(dst, buf.tobytes())
        lines = [format_label_line(o, w, h, self.kpt_shape[0]) for o in objects]
        atomic_write_text(label_path_for(dst), "".join(line + "\n" for line in lines))
        meta = {k: v for k, v in (meta or {}).items() if k not in ("split", "labels")}
        if meta or any(o.name or o.meta for o in objects):
            meta["labels"] = [{"name": o.name, "meta": o.meta} for o in objects]
            atomic_write_text(meta_path_for(dst), json_dumps(meta, indent=1) + "\n")
        self.counts[split] = self.counts.get(split, 0) + 1
        return dst

    def close(self) -> Path:
        """Write data.yaml (splits that received images; train and val always named) and return it.

        data.yaml has no ``path``: Ultralytics then takes the yaml's own folder, so the dataset can
        be copied and moved."""
        import yaml

        for s in ("train", "val"):
            (self.out / "images" / s).mkdir(parents=True, exist_ok=True)
            (self.out / "labels" / s).mkdir(parents=True, exist_ok=True)
        # no ``path:``: Ultralytics then takes the yaml's own folder, so the dataset can be moved
        d: dict = {"train": "images/train", "val": "images/val"}
        for s in self.counts:
            if s not in ("train", "val"):
                d[s] = f"images/{s}"
        d["names"] = {int(k): v for k, v in sorted(self.names.items())}
        d["kpt_shape"] = [int(v) for v in self.kpt_shape]
        d["flip_idx"] = [int(v) for v in self.flip_idx]
        f = self.out / "data.yaml"
        atomic_write_text(f, yaml.safe_dump(d, sort_keys=False, default_flow_style=None))
        return f

    def __enter__(self) -> YoloWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


def write_yolo(
    ds: KeypointDataset, out: str | Path, fix: Callable[[KeypointObject], KeypointObject] | None = None
) -> Path:
    """Write a whole dataset in the YOLO-pose layout (images copied byte for byte); returns data.yaml.

    Image stems must be unique per split (a DatasetError names the clash otherwise); ``fix``, when
    given, is applied to every object on the way out.
    """
    out = Path(out)
    refuse_inside(ds.root, out)
    with YoloWriter(out, ds.names, ds.kpt_shape, ds.flip_idx) as w:
        seen: set[tuple[str, str]] = set()
        for im in ds.images:
            key = (im.split, im.stem)
            if key in seen:
                raise DatasetError(f"{im.image_path}: two images named {im.stem!r} in split {im.split}")
            seen.add(key)
            objects = [fix(o) for o in im.objects] if fix else im.objects
            w.add(im.split, im.stem, im.image_path, objects, im.meta, size=(im.width, im.height))
    return out / "data.yaml"


def refuse_inside(src: Path | None, out: Path) -> None:
    if src is not None and out.resolve() == Path(src).resolve():
        raise DatasetError(f"{out}: output is the source dataset; choose another --out")
