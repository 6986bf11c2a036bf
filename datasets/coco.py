"""COCO keypoints JSON (ours, CVAT's) and Label Studio JSON: read; COCO: write.

COCO: one category per class with its own keypoint names (gate: top_left, top_right,
bottom_right, bottom_left; cylinder: top, middle, bottom) and 1-based ``skeleton``; categories
are matched to agilesight classes **by name**, so CVAT's own category ids work. Annotations keep
``bbox`` ``[x, y, w, h]``, flat ``keypoints`` ``[x, y, v]*n`` and ``num_keypoints`` (v > 0).
CVAT may write coordinates outside the image: they are read as they are (``data check`` and the
YOLO writer then mark them v = 0). Object names go in ``attributes.name`` (CVAT's place for
attributes), extra metadata in ``agilesight_meta``.

Label Studio (JSON export of ``KeyPointLabels`` + optional ``RectangleLabels``): coordinates in
percent of ``original_width``/``original_height``, no visibility (present → 2, absent → 0);
the points of one instance share a ``parentID`` (the rectangle's id, or another point's).
Point labels are ``<keypoint>`` (class from the parent rectangle) or ``<class>_<keypoint>``
(also ``<class>:<keypoint>``, ``<class>-<keypoint>``).

Convention: file coordinates have their origin at the image's top-left corner; in memory at the
top-left pixel's centre (see :mod:`agilesight.datasets.labels`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilesight.datasets.labels import (
    DEFAULT_KEYPOINT_NAMES,
    FILE_OFFSET,
    KeypointDataset,
    LabelledImage,
    make_object,
)
from agilesight.datasets.yolo import image_size, refuse_inside
from agilesight.detection import KeypointObject
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps, read_json
from agilesight.objects import CLASS_IDS, CLASS_NAMES, NUM_KEYPOINTS

__all__ = [
    "coco_dict",
    "detect_json_kind",
    "read_coco",
    "read_coco_dir",
    "read_label_studio",
    "write_coco",
]

#: Skeleton edges per class (1-based, COCO style).
SKELETON: dict[int, list[list[int]]] = {0: [[1, 2], [2, 3], [3, 4], [4, 1]], 1: [[1, 2], [2, 3]]}

_SHORT = {"tl": "top_left", "tr": "top_right", "br": "bottom_right", "bl": "bottom_left"}


def detect_json_kind(path: str | Path) -> str:
    """ "coco" or "label-studio" for a JSON file (DatasetError if it is neither)."""
    p = Path(path)
    d = read_json(p, DatasetError)
    if isinstance(d, dict) and "annotations" in d and "images" in d:
        return "coco"
    if isinstance(d, list) and (not d or (isinstance(d[0], dict) and "data" in d[0])):
        return "label-studio"
    raise DatasetError(
        f"{p}: neither COCO (images, annotations, categories) nor Label Studio (a list of tasks)"
    )


def find_image_file(name: str, dirs: list[Path]) -> Path | None:
    cand = Path(name)
    if cand.is_absolute() and cand.is_file():
        return cand
    base = cand.name
    for d in dirs:
        for c in (d / name, d / base):
            if c.is_file():
                return c
        if "-" in base:  # Label Studio prefixes uploads with "<hash>-"
            c = d / base.split("-", 1)[1]
            if c.is_file():
                return c
    return None


def _num(v: object, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DatasetError(f"{where}: expected a number, got {v!r}")
    f = float(v)
    if not np.isfinite(f):
        raise DatasetError(f"{where}: non-finite value {v!r}")
    return f


def read_coco(
    path: str | Path, images_dir: str | Path | None = None, split: str = "train", require_images: bool = False
) -> KeypointDataset:
    """Read a COCO keypoints JSON (ours or CVAT's); DatasetError naming file and field.

    Args:
        path: the JSON file.
        images_dir: where ``file_name`` is resolved (default: the JSON's folder, its ``images``
            subfolder and its parent).
        split: the split the images get (``meta["split"]``).
        require_images: raise if an image file cannot be found (needed to copy images).
    """
    p = Path(path)
    d = read_json(p, DatasetError)
    if not isinstance(d, dict):
        raise DatasetError(f"{p}: COCO JSON must be an object with images, annotations, categories")
    for key in ("images", "annotations", "categories"):
        if not isinstance(d.get(key), list):
            raise DatasetError(f"{p}: field {key} missing or not a list")
    cat_cls, kp_names = _coco_categories(p, d["categories"])
    dirs = [Path(images_dir)] if images_dir is not None else [p.parent, p.parent / "images", p.parent.parent]
    ims: dict[int, LabelledImage] = {}
    order: list[int] = []
    for i, im in enumerate(d["images"]):
        image_id, image = _coco_image(im, f"{p}: images[{i}]", dirs, split, require_images)
        ims[image_id] = image
        order.append(image_id)
    for i, a in enumerate(d["annotations"]):
        image_id, obj = _coco_annotation(a, f"{p}: annotations[{i}]", cat_cls, ims)
        ims[image_id].objects.append(obj)
    ds = KeypointDataset(images=[ims[i] for i in order], root=p.parent)
    ds.keypoint_names.update(kp_names)
    return ds


def _coco_categories(p: Path, categories: list) -> tuple[dict[int, int], dict[int, list[str]]]:
    """``(category id → class id, class id → keypoint names)`` of a COCO ``categories`` list."""
    cat_cls: dict[int, int] = {}
    kp_names: dict[int, list[str]] = {}
    for i, c in enumerate(categories):
        where = f"{p}: categories[{i}]"
        if not isinstance(c, dict) or "id" not in c or "name" not in c:
            raise DatasetError(f"{where}: needs id and name")
        name = str(c["name"]).strip().lower()
        if name not in CLASS_IDS:
            raise DatasetError(f"{where}.name: unknown class {c['name']!r} (known: {sorted(CLASS_IDS)})")
        cls = CLASS_IDS[name]
        names = c.get("keypoints")
        if names is not None and (not isinstance(names, list) or len(names) < NUM_KEYPOINTS[name]):
            raise DatasetError(
                f"{where}.keypoints: {name} needs {NUM_KEYPOINTS[name]} keypoint names, got {names!r}"
            )
        cat_cls[int(c["id"])] = cls
        kp_names[cls] = [str(n) for n in (names or DEFAULT_KEYPOINT_NAMES[cls])][: NUM_KEYPOINTS[name]]
    return cat_cls, kp_names


def _coco_image(
    im: object, where: str, dirs: list[Path], split: str, require_images: bool
) -> tuple[int, LabelledImage]:
    """``(id, image without objects)`` of one entry of a COCO ``images`` list."""
    if not isinstance(im, dict):
        raise DatasetError(f"{where}: not an object")
    for key in ("id", "file_name", "width", "height"):
        if key not in im:
            raise DatasetError(f"{where}.{key}: missing")
    w, h = _num(im["width"], f"{where}.width"), _num(im["height"], f"{where}.height")
    found = find_image_file(str(im["file_name"]), dirs)
    if found is None and require_images:
        raise DatasetError(
            f"{where}.file_name: image {im['file_name']!r} not found in {', '.join(map(str, dirs))}"
        )
    meta = dict(im.get("agilesight_meta") or {})
    meta["split"] = split
    meta["coco_file_name"] = str(im["file_name"])
    return int(im["id"]), LabelledImage(found or dirs[0] / str(im["file_name"]), int(w), int(h), [], meta)


def _coco_annotation(
    a: object, where: str, cat_cls: dict[int, int], ims: dict[int, LabelledImage]
) -> tuple[int, KeypointObject]:
    """``(image id, object)`` of one entry of a COCO ``annotations`` list."""
    if not isinstance(a, dict):
        raise DatasetError(f"{where}: not an object")
    for key in ("image_id", "category_id", "keypoints"):
        if key not in a:
            raise DatasetError(f"{where}.{key}: missing")
    if int(a["image_id"]) not in ims:
        raise DatasetError(f"{where}.image_id: no image with id {a['image_id']}")
    if int(a["category_id"]) not in cat_cls:
        raise DatasetError(f"{where}.category_id: unknown category {a['category_id']}")
    cls = cat_cls[int(a["category_id"])]
    nk = NUM_KEYPOINTS[CLASS_NAMES[cls]]
    flat = a["keypoints"]
    if not isinstance(flat, list) or len(flat) % 3 or len(flat) // 3 < nk:
        raise DatasetError(
            f"{where}.keypoints: expected {nk}×3 numbers, got "
            f"{len(flat) if isinstance(flat, list) else repr(flat)}"
        )
    kp = np.array([_num(v, f"{where}.keypoints[{j}]") for j, v in enumerate(flat)]).reshape(-1, 3)[:nk]
    if not np.isin(kp[:, 2], (0, 1, 2)).all():
        raise DatasetError(f"{where}.keypoints: visibility must be 0, 1 or 2, got {kp[:, 2].tolist()}")
    kp[:, :2] -= FILE_OFFSET
    box = None
    if a.get("bbox") is not None:
        b = a["bbox"]
        if not isinstance(b, list) or len(b) != 4:
            raise DatasetError(f"{where}.bbox: expected [x, y, w, h], got {b!r}")
        x, y, bw, bh = (_num(v, f"{where}.bbox[{j}]") for j, v in enumerate(b))
        box = np.array([x, y, x + bw, y + bh]) - FILE_OFFSET
    attrs = a["attributes"] if isinstance(a.get("attributes"), dict) else {}
    obj = make_object(
        cls,
        kp,
        box,
        name=str(attrs.get("name", "")),
        meta=dict(a.get("agilesight_meta") or {}),
        score=float(a.get("score", 1.0)),
    )
    return int(a["image_id"]), obj


def read_coco_dir(path: str | Path) -> KeypointDataset:
    """A folder of COCO JSON files (``*.json`` or ``annotations/*.json``): the split is taken from
    the file stem when it contains "train" or "val" (else "train")."""
    p = Path(path)
    files = sorted(p.glob("*.json")) or sorted((p / "annotations").glob("*.json"))
    if not files:
        raise DatasetError(f"{p}: no COCO JSON files (*.json or annotations/*.json) and no data.yaml")
    out = KeypointDataset(root=p)
    for f in files:
        split = "val" if "val" in f.stem.lower() else "train"
        ds = read_coco(f, split=split, images_dir=None)
        out.images += ds.images
        out.keypoint_names.update(ds.keypoint_names)
    return out


def coco_dict(images: list[LabelledImage], keypoint_names: dict[int, list[str]] | None = None) -> dict:
    """The COCO keypoints dict of some labelled images (file names as given by ``meta["coco_file_name"]``
    or the image's name)."""
    kn = dict(DEFAULT_KEYPOINT_NAMES)
    kn.update(keypoint_names or {})
    cats = [
        {"id": c + 1, "name": n, "supercategory": "object", "keypoints": kn[c], "skeleton": SKELETON[c]}
        for c, n in sorted(CLASS_NAMES.items())
    ]
    out_images: list[dict] = []
    anns: list[dict] = []
    for i, im in enumerate(images, 1):
        entry = {
            "id": i,
            "file_name": str(im.meta.get("coco_file_name", im.image_path.name)),
            "width": im.width,
            "height": im.height,
        }
        meta = {k: v for k, v in im.meta.items() if k not in ("split", "coco_file_name", "labels")}
        if meta:
            entry["agilesight_meta"] = meta
        out_images.append(entry)
        for o in im.objects:
            kp = o.keypoints.copy()
            kp[:, :2] += FILE_OFFSET
            kp[kp[:, 2] <= 0] = 0.0
            x1, y1, x2, y2 = (o.box_xyxy + FILE_OFFSET).tolist()
            a = {
                "id": len(anns) + 1,
                "image_id": i,
                "category_id": o.class_id + 1,
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "area": (x2 - x1) * (y2 - y1),
                "iscrowd": 0,
                "segmentation": [],
                "keypoints": [float(v) if j % 3 != 2 else int(v) for j, v in enumerate(kp.reshape(-1))],
                "num_keypoints": int((kp[:, 2] > 0).sum()),
            }
            if o.name:
                a["attributes"] = {"name": o.name}
            if o.meta:
                a["agilesight_meta"] = o.meta
            if o.score != 1.0:
                a["score"] = o.score
            anns.append(a)
    return {
        "info": {"description": "agilesight keypoint dataset"},
        "images": out_images,
        "annotations": anns,
        "categories": cats,
    }


def write_coco(ds: KeypointDataset, out: str | Path, copy_images: bool = True) -> list[Path]:
    """Write ``out/<split>.json`` per split and (by default) copy the images to ``out/images/<split>/``.

    Returns the JSON files written. Image names must be unique per split.
    """
    out = Path(out)
    refuse_inside(ds.root, out)
    written = []
    for split in ds.splits:
        items = []
        seen: set[str] = set()
        for im in ds.split(split):
            name = im.image_path.name
            if name in seen:
                raise DatasetError(f"{im.image_path}: two images named {name!r} in split {split}")
            seen.add(name)
            meta = dict(im.meta)
            if copy_images:
                if not im.image_path.is_file():
                    raise DatasetError(f"{im.image_path}: image not found (needed to copy it)")
                atomic_write_bytes(out / "images" / split / name, im.image_path.read_bytes())
                meta["coco_file_name"] = f"images/{split}/{name}"
            items.append(LabelledImage(im.image_path, im.width, im.height, im.objects, meta))
        f = out / f"{split}.json"
        atomic_write_text(f, json_dumps(coco_dict(items, ds.keypoint_names), indent=1) + "\n")
        written.append(f)
    return written


def _ls_label(value: dict, key: str) -> str | None:
    labels = value.get(key)
    if isinstance(labels, list) and labels:
        return str(labels[0])
    return None


def _ls_keypoint(label: str, parent_cls: int | None, where: str) -> tuple[int, int]:
    """(class id, keypoint index) of a Label Studio point label."""
    text = label.strip().lower().replace(" ", "_")
    for cls, name in CLASS_NAMES.items():
        for sep in ("_", ":", "-", "/"):
            if text.startswith(name + sep):
                kp = text[len(name) + 1 :].replace("-", "_")
                kp = _SHORT.get(kp, kp)
                names = DEFAULT_KEYPOINT_NAMES[cls]
                if kp in names:
                    return cls, names.index(kp)
    kp = _SHORT.get(text.replace("-", "_"), text.replace("-", "_"))
    owners = [c for c, names in DEFAULT_KEYPOINT_NAMES.items() if kp in names]
    if parent_cls is not None and parent_cls in owners:
        return parent_cls, DEFAULT_KEYPOINT_NAMES[parent_cls].index(kp)
    if len(owners) == 1:
        return owners[0], DEFAULT_KEYPOINT_NAMES[owners[0]].index(kp)
    raise DatasetError(
        f"{where}: unknown keypoint label {label!r} (e.g. gate_top_left, cylinder_top, or top_left)"
    )


def read_label_studio(
    path: str | Path, images_dir: str | Path | None = None, split: str = "train"
) -> KeypointDataset:
    """Read a Label Studio JSON export (list of tasks); DatasetError naming file and field.

    Each task's first non-cancelled annotation is used; coordinates are percent of the original
    image size; points without visibility become v = 2, missing points v = 0.
    """
    p = Path(path)
    d = read_json(p, DatasetError)
    if not isinstance(d, list):
        raise DatasetError(f"{p}: Label Studio JSON must be a list of tasks")
    dirs = [Path(images_dir)] if images_dir is not None else [p.parent, p.parent / "images"]
    out = KeypointDataset(root=p.parent)
    for ti, task in enumerate(d):
        out.images.append(_ls_task(task, ti, f"{p}: [{ti}]", dirs, split))
    return out


def _ls_task(task: object, ti: int, where: str, dirs: list[Path], split: str) -> LabelledImage:
    """The labelled image of one Label Studio task (its first non-cancelled annotation)."""
    if not isinstance(task, dict) or not isinstance(task.get("data"), dict):
        raise DatasetError(f"{where}.data: missing")
    img_ref = next((v for v in task["data"].values() if isinstance(v, str)), None)
    if img_ref is None:
        raise DatasetError(f"{where}.data: no image reference")
    img_name = img_ref.split("?d=")[-1]
    anns = [
        a for a in (task.get("annotations") or task.get("completions") or []) if not a.get("was_cancelled")
    ]
    results = anns[0].get("result", []) if anns else []
    if not isinstance(results, list):
        raise DatasetError(f"{where}.annotations[0].result: not a list")
    size, rects, points = _ls_results(results, where)
    found = find_image_file(img_name, dirs)
    if size is None:
        if found is None:
            raise DatasetError(f"{where}: no original_width/height and image {img_name!r} not found")
        size = image_size(found)
    w, h = size
    objects = _ls_objects(points, rects, np.array([w, h]) / 100.0, where)
    meta = {"split": split, "label_studio_task": task.get("id", ti)}
    return LabelledImage(found or dirs[0] / Path(img_name).name, int(w), int(h), objects, meta)


def _ls_results(
    results: list, where: str
) -> tuple[tuple | None, dict[str, tuple[int | None, np.ndarray]], list]:
    """``(original (width, height) or None, rectangles by id, points)`` of an annotation's results;
    a point is ``(id, parent id, label, xy in percent, where)``."""
    size = None
    rects: dict[str, tuple[int | None, np.ndarray]] = {}
    points = []
    for ri, r in enumerate(results):
        rw = f"{where}.annotations[0].result[{ri}]"
        if not isinstance(r, dict) or not isinstance(r.get("value"), dict):
            raise DatasetError(f"{rw}.value: missing")
        if "original_width" in r:
            size = (
                _num(r["original_width"], f"{rw}.original_width"),
                _num(r.get("original_height"), f"{rw}.original_height"),
            )
        v = r["value"]
        if r.get("type") == "rectanglelabels":
            lab = _ls_label(v, "rectanglelabels")
            cls = CLASS_IDS.get(lab.strip().lower()) if lab else None
            if lab and cls is None:
                raise DatasetError(f"{rw}.value.rectanglelabels: unknown class {lab!r}")
            xywh = np.array([_num(v.get(k), f"{rw}.value.{k}") for k in ("x", "y", "width", "height")])
            rects[str(r.get("id"))] = (cls, xywh)
        elif r.get("type") == "keypointlabels":
            lab = _ls_label(v, "keypointlabels")
            if lab is None:
                raise DatasetError(f"{rw}.value.keypointlabels: missing")
            xy = np.array([_num(v.get("x"), f"{rw}.value.x"), _num(v.get("y"), f"{rw}.value.y")])
            points.append((str(r.get("id")), r.get("parentID"), lab, xy, rw))
    return size, rects, points


def _ls_root(i: str, parent_of: dict) -> str:
    """The instance a point belongs to: the end of its chain of parents (a loop ends it too)."""
    seen = set()
    while i in parent_of and parent_of[i] != i and i not in seen:
        seen.add(i)
        i = parent_of[i]
    return i


def _ls_objects(
    points: list, rects: dict[str, tuple[int | None, np.ndarray]], scale: np.ndarray, where: str
) -> list[KeypointObject]:
    """The objects of a task: its points grouped by instance, each with its parent rectangle's box
    (``rects`` loses the rectangles used); ``scale``: pixels per percent in x and y."""
    parent_of = {pid: (par if par is not None else pid) for pid, par, *_ in points}
    groups: dict[str, list] = {}
    for pt in points:
        groups.setdefault(_ls_root(pt[0], parent_of), []).append(pt)
    objects = []
    for gid, pts in groups.items():
        rect = rects.pop(gid, None)
        pcls = rect[0] if rect else None
        assigned = [(_ls_keypoint(lab, pcls, f"{rw}.value.keypointlabels"), xy) for _, _, lab, xy, rw in pts]
        classes = {c for (c, _), _ in assigned}
        if len(classes) != 1:
            raise DatasetError(f"{where}: instance {gid} mixes keypoints of classes {sorted(classes)}")
        cls = classes.pop()
        kp = np.zeros((NUM_KEYPOINTS[CLASS_NAMES[cls]], 3))
        for (_, k), xy in assigned:
            kp[k] = [*(xy * scale - FILE_OFFSET), 2.0]
        box = None
        if rect is not None:
            x, y, bw, bh = rect[1]
            box = np.array([x, y, x + bw, y + bh]) * np.tile(scale, 2) - FILE_OFFSET
        objects.append(make_object(cls, kp, box))
    return objects
