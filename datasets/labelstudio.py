"""Label Studio: tasks with pre-annotations and the labelling config out, annotations in.

Export (:func:`export_label_studio`) writes into a new folder::

    label_config.xml    the project's labelling config: a RectangleLabels per object (gate,
                        cylinder) and KeyPointLabels gate_top_left … gate_bottom_left (TL TR BR BL
                        as seen from the camera), cylinder_top, cylinder_middle, cylinder_bottom
    tasks.json          one task per image: ``data.image`` (a URL), ``data.split``,
                        and the labels as ``predictions`` (``model_version``, ``score``, ``result``)
    images/<split>/…    the images, which Label Studio serves as local files
                        (``/data/local-files/?d=images/<split>/<name>`` with the document root
                        ``LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT`` at the export folder)

Each object is a rectangle region and one keypoint region per labelled keypoint whose
``parentID`` is the rectangle's id. Keypoints with v = 0 are left out; Label Studio has no
visibility, so a point that comes back is v = 2 (occluded points, v = 1, come back as 2).

Import (:func:`read_label_studio_export`) reads Label Studio's JSON export (a list of tasks): each
task's most recently updated annotation that was not cancelled; tasks without one are skipped
(counted). Checks every field, label name, point position and image, and raises one
DatasetError ``FILE: task ID: message``.

Convention: Label Studio's ``value.x``/``value.y`` are percent of ``original_width``/``height``
with the origin at the image's top-left corner: ``x_pct = 100 · (x_px + 0.5) / W``.
"""

from __future__ import annotations

import json
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np

from agilesight.datasets.labelling import check_inside, find_image, object_score, staged_output
from agilesight.datasets.labels import (
    DEFAULT_KEYPOINT_NAMES,
    FILE_OFFSET,
    KeypointDataset,
    LabelledImage,
    make_object,
)
from agilesight.datasets.yolo import image_size
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, read_json
from agilesight.objects import CLASS_IDS, CLASS_NAMES

__all__ = [
    "KEYPOINT_LABELS",
    "export_label_studio",
    "label_config",
    "read_label_studio_export",
    "tasks_for",
]

#: Label Studio point label → (class id, keypoint index).
KEYPOINT_LABELS: dict[str, tuple[int, int]] = {
    f"{CLASS_NAMES[c]}_{n}": (c, k)
    for c, names in DEFAULT_KEYPOINT_NAMES.items()
    for k, n in enumerate(names)
}

_COLOURS = {
    "gate": "#ff8c00",
    "cylinder": "#1e90ff",
    "gate_top_left": "#e6194b",
    "gate_top_right": "#3cb44b",
    "gate_bottom_right": "#ffe119",
    "gate_bottom_left": "#911eb4",
    "cylinder_top": "#46f0f0",
    "cylinder_middle": "#f032e6",
    "cylinder_bottom": "#bcf60c",
}

LOCAL_FILES_PREFIX = "/data/local-files/?d="


def label_config() -> str:
    """The labelling config XML (one ``<View>``): image, object rectangles, keypoint labels."""
    rects = "\n".join(
        f'    <Label value="{n}" background="{_COLOURS[n]}"/>' for _, n in sorted(CLASS_NAMES.items())
    )
    points = "\n".join(f'    <Label value="{n}" background="{_COLOURS[n]}"/>' for n in KEYPOINT_LABELS)
    return (
        "<View>\n"
        '  <Header value="Draw a box per gate / cylinder, select it, then place its points '
        "(gate corners top-left, top-right, bottom-right, bottom-left as seen in the image; "
        'cylinder axis top, middle, bottom)"/>\n'
        '  <Image name="image" value="$image" zoom="true" zoomControl="true"/>\n'
        '  <RectangleLabels name="box" toName="image" strokeWidth="1">\n'
        f"{rects}\n"
        "  </RectangleLabels>\n"
        '  <KeyPointLabels name="keypoints" toName="image" strokeWidth="1">\n'
        f"{points}\n"
        "  </KeyPointLabels>\n"
        "</View>\n"
    )


def _result_of(im: LabelledImage) -> list[dict]:
    """The Label Studio regions of one image's objects (ids ``o<i>`` and ``o<i>k<k>``)."""
    W, H = im.width, im.height
    pct = np.array([100.0 / W, 100.0 / H])
    out: list[dict] = []
    for i, o in enumerate(im.objects):
        rid = f"o{i}"
        b = (o.box_xyxy + FILE_OFFSET).reshape(2, 2).clip(0, [W, H]) * pct
        common = {"to_name": "image", "original_width": W, "original_height": H, "image_rotation": 0}
        score = object_score(o)
        out.append(
            {
                "id": rid,
                "type": "rectanglelabels",
                "from_name": "box",
                **common,
                "value": {
                    "x": float(b[0, 0]),
                    "y": float(b[0, 1]),
                    "width": float(b[1, 0] - b[0, 0]),
                    "height": float(b[1, 1] - b[0, 1]),
                    "rotation": 0,
                    "rectanglelabels": [o.class_name],
                },
                "score": score,
            }
        )
        for k, (x, y, v) in enumerate(o.keypoints):
            if v <= 0:
                continue
            xy = (np.array([x, y]) + FILE_OFFSET) * pct
            out.append(
                {
                    "id": f"{rid}k{k}",
                    "type": "keypointlabels",
                    "from_name": "keypoints",
                    **common,
                    "parentID": rid,
                    "value": {
                        "x": float(xy[0]),
                        "y": float(xy[1]),
                        "width": 0.5,
                        "keypointlabels": [f"{o.class_name}_{DEFAULT_KEYPOINT_NAMES[o.class_id][k]}"],
                    },
                    "score": score,
                }
            )
    return out


def tasks_for(ds: KeypointDataset, image_urls: list[str], model_version: str = "labels") -> list[dict]:
    """Label Studio tasks for every image of ``ds`` (``image_urls`` in the same order), each with its
    labels as one prediction (``score``: the mean of its objects' scores, 1 for hand labels)."""
    tasks = []
    for im, url in zip(ds.images, image_urls, strict=True):
        result = _result_of(im)
        scores = [object_score(o) for o in im.objects]
        version = str(im.meta.get("model_version", model_version))
        tasks.append(
            {
                "data": {"image": url, "split": im.split},
                "predictions": [
                    {
                        "model_version": version,
                        "score": float(np.mean(scores)) if scores else 1.0,
                        "result": result,
                    }
                ],
            }
        )
    return tasks


def export_label_studio(
    ds: KeypointDataset,
    out: str | Path,
    url_prefix: str = LOCAL_FILES_PREFIX,
    document_root: Path | None = None,
) -> dict:
    """Write ``label_config.xml``, ``tasks.json`` and ``images/<split>/`` into the new folder ``out``.

    Image URLs are ``url_prefix`` + the image's path relative to ``document_root`` (default: ``out``,
    which is then Label Studio's ``LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT``).
    Returns ``{"tasks", "objects", "out", "files"}``.
    """
    out = Path(out)
    root = (Path(document_root) if document_root is not None else out).resolve()
    seen: set[tuple[str, str]] = set()
    rel: list[str] = []
    for im in ds.images:
        if (im.split, im.image_path.name) in seen:
            raise DatasetError(
                f"{im.image_path}: two images named {im.image_path.name!r} in split {im.split}"
            )
        seen.add((im.split, im.image_path.name))
        if not im.image_path.is_file():
            raise DatasetError(f"{im.image_path}: image not found (needed to copy it into {out})")
        dst = (out / "images" / im.split / im.image_path.name).resolve()
        try:
            rel.append(dst.relative_to(root).as_posix())
        except ValueError:
            raise DatasetError(f"{out}: not inside the document root {root}") from None
    urls = [url_prefix + r for r in rel]
    tasks = tasks_for(ds, urls)
    with staged_output(out) as tmp:
        for im in ds.images:
            atomic_write_bytes(tmp / "images" / im.split / im.image_path.name, im.image_path.read_bytes())
        atomic_write_text(tmp / "label_config.xml", label_config())
        atomic_write_text(tmp / "tasks.json", json.dumps(tasks, indent=1) + "\n")
    return {
        "tasks": len(tasks),
        "objects": sum(len(im.objects) for im in ds.images),
        "out": str(out),
        "files": [str(out / "label_config.xml"), str(out / "tasks.json")],
    }


def _number(v: object, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise DatasetError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _label(value: dict, key: str, where: str) -> str:
    labels = value.get(key)
    if not isinstance(labels, list) or len(labels) != 1 or not isinstance(labels[0], str):
        raise DatasetError(f"{where}.value.{key}: expected one label, got {labels!r}")
    return labels[0]


def _image_name(ref: str) -> str:
    """The file path inside an image URL: local files (``?d=``), uploads, or any URL's path."""
    if "?d=" in ref:
        return unquote(ref.split("?d=", 1)[1])
    return unquote(urlparse(ref).path)


def _pick_annotation(task: dict, where: str) -> dict | None:
    anns = task.get("annotations", [])
    if not isinstance(anns, list) or not all(isinstance(a, dict) for a in anns):
        raise DatasetError(f"{where}.annotations: expected a list of objects")
    live = [a for a in anns if not a.get("was_cancelled")]
    if not live:
        return None
    return max(enumerate(live), key=lambda ia: (str(ia[1].get("updated_at", "")), ia[0]))[1]


def _objects(results: list, W: int, H: int, where: str) -> list:
    """The objects of one annotation's regions (file-coordinate checks against the W×H image)."""
    rects: dict[str, tuple[int, np.ndarray]] = {}
    points: list[tuple[str, str | None, int, int, np.ndarray, str]] = []
    for ri, r in enumerate(results):
        rw = f"{where} result[{ri}]"
        if not isinstance(r, dict) or not isinstance(r.get("value"), dict):
            raise DatasetError(f"{rw}: region without a value object")
        for key, size in (("original_width", W), ("original_height", H)):
            if key in r and _number(r[key], f"{rw}.{key}") != size:
                raise DatasetError(f"{rw}.{key}: {r[key]} but the image is {W}×{H}")
        v, kind, rid = r["value"], r.get("type"), str(r.get("id", ri))
        if kind == "rectanglelabels":
            lab = _label(v, "rectanglelabels", rw)
            if lab not in CLASS_IDS:
                raise DatasetError(f"{rw}: unknown label {lab!r} (known: {', '.join(CLASS_IDS)})")
            if _number(v.get("rotation", 0), f"{rw}.value.rotation") != 0:
                raise DatasetError(f"{rw}.value.rotation: rotated boxes are not supported")
            xywh = np.array([_number(v.get(k), f"{rw}.value.{k}") for k in ("x", "y", "width", "height")])
            xyxy = np.r_[xywh[:2], xywh[:2] + xywh[2:]] * np.array([W, H, W, H]) / 100.0
            check_inside(xyxy, W, H, rw)
            rects[rid] = (CLASS_IDS[lab], xyxy - FILE_OFFSET)
        elif kind == "keypointlabels":
            lab = _label(v, "keypointlabels", rw)
            if lab not in KEYPOINT_LABELS:
                raise DatasetError(f"{rw}: unknown label {lab!r} (known: {', '.join(KEYPOINT_LABELS)})")
            xy = np.array([_number(v.get("x"), f"{rw}.value.x"), _number(v.get("y"), f"{rw}.value.y")])
            xy = xy * np.array([W, H]) / 100.0
            check_inside(xy, W, H, rw)
            parent = r.get("parentID")
            points.append((rid, None if parent in (None, "") else str(parent), *KEYPOINT_LABELS[lab], xy, rw))
        else:
            raise DatasetError(f"{rw}: unsupported region type {kind!r} (rectanglelabels, keypointlabels)")
    groups: dict[str, list] = {rid: [] for rid in rects}
    loose: dict[int, list] = {}
    for p in points:
        rid, parent, cls, *_ = p
        if parent is None:
            loose.setdefault(cls, []).append(p)
        elif parent in groups:
            groups[parent].append(p)
        else:
            raise DatasetError(f"{p[5]}: parentID {parent!r} is not a rectangle of this annotation")
    for cls, pts in loose.items():  # points placed with no box selected: one instance per class
        if len({p[3] for p in pts}) != len(pts):
            raise DatasetError(
                f"{pts[0][5]}: several {CLASS_NAMES[cls]}s' points without a parent box "
                "(select an object's box before placing its points)"
            )
        groups[f"loose-{cls}"] = pts
    objects = []
    for gid, pts in groups.items():
        cls = rects[gid][0] if gid in rects else pts[0][2]
        kp = np.zeros((len(DEFAULT_KEYPOINT_NAMES[cls]), 3))
        for _, _, pcls, k, xy, rw in pts:
            if pcls != cls:
                raise DatasetError(f"{rw}: a {CLASS_NAMES[pcls]} point inside a {CLASS_NAMES[cls]} box")
            if kp[k, 2] > 0:
                raise DatasetError(f"{rw}: a second {DEFAULT_KEYPOINT_NAMES[cls][k]} point in one object")
            kp[k] = [*(xy - FILE_OFFSET), 2.0]
        objects.append(make_object(cls, kp, rects[gid][1] if gid in rects else None))
    return objects


def read_label_studio_export(path: str | Path, images_dir: str | Path) -> tuple[KeypointDataset, int]:
    """(dataset, tasks skipped for having no annotation) of a Label Studio JSON export.

    Images are looked up in ``images_dir`` by the path in each task's image URL (and its last
    components); the split is the task's ``data.split`` when it names one (else ``train``).
    """
    p = Path(path)
    d = read_json(p, DatasetError)
    if not isinstance(d, list):
        raise DatasetError(f"{p}: a Label Studio JSON export is a list of tasks, got {type(d).__name__}")
    dirs = [Path(images_dir)]
    ds = KeypointDataset(root=p.parent)
    skipped = 0
    for ti, task in enumerate(d):
        if not isinstance(task, dict):
            raise DatasetError(f"{p}: task [{ti}]: not an object")
        where = f"{p}: task {task.get('id', f'[{ti}]')}"
        data = task.get("data")
        if not isinstance(data, dict) or not isinstance(data.get("image"), str):
            raise DatasetError(f"{where}: data.image missing (the image URL)")
        ann = _pick_annotation(task, where)
        if ann is None:
            skipped += 1
            continue
        name = _image_name(data["image"])
        img = find_image(name, dirs)
        if img is None:
            raise DatasetError(f"{where}: image {name!r} not found in {images_dir}")
        W, H = image_size(img)
        results = ann.get("result", [])
        if not isinstance(results, list):
            raise DatasetError(f"{where}: annotation result is not a list")
        objects = _objects(results, W, H, f"{where} annotation {ann.get('id', '?')}")
        split = data.get("split") if isinstance(data.get("split"), str) and data.get("split") else "train"
        meta = {"split": split, "label_studio_task": task.get("id", ti)}
        ds.images.append(LabelledImage(img, W, H, objects, meta))
    return ds, skipped
