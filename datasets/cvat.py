"""CVAT: "CVAT for images 1.1" XML with skeletons, and CVAT's "Ultralytics YOLO Pose" layout.

Export (:func:`export_cvat`) writes into a new folder::

    annotations.xml       CVAT for images 1.1: per image a ``<skeleton label="gate|cylinder">`` whose
                          ``<points label="top_left" …>`` are its keypoints (``outside="1"`` for
                          v = 0, ``occluded="1"`` for v = 1); upload as "CVAT for images 1.1"
    labels.json           the two skeleton labels for CVAT's label constructor ("Raw" view)
    images/<split>/…      the images (for creating the CVAT task)
    ultralytics_pose.zip  the same labels as CVAT's "Ultralytics YOLO Pose 1.0" archive: data.yaml
                          (``path: ./``, ``train: train.txt`` …, ``kpt_shape: [4, 3]``), the list
                          files, ``images/<split>/``, ``labels/<split>/`` (normalised lines)

The split of an image is the ``subset`` of its ``<image>`` (CVAT project exports), else the
folder of its name when that is train, val or test.

Import (:func:`read_cvat`) takes CVAT's export: an ``annotations.xml`` (or a zip holding one), or an
Ultralytics YOLO Pose zip / folder / data.yaml (classes matched by name, so CVAT's class order
does not matter). Images are looked up in the export, then in ``images_dir``. Every bad field,
label, point or missing image raises one DatasetError naming the file and the image.

Convention: CVAT's coordinates are pixels with the origin at the image's top-left corner
(``x_file = x_px + 0.5``, see :mod:`agilesight.datasets.labels`).
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import yaml

from agilesight.datasets.labelling import check_inside, find_image, staged_output
from agilesight.datasets.labels import (
    DEFAULT_KEYPOINT_NAMES,
    FILE_OFFSET,
    IMAGE_SUFFIXES,
    KeypointDataset,
    LabelledImage,
    make_object,
)
from agilesight.datasets.yolo import (
    find_data_yaml,
    format_label_line,
    image_size,
    label_path_for,
    parse_label_line,
)
from agilesight.errors import DatasetError
from agilesight.fileio import atomic_write_bytes, atomic_write_text
from agilesight.objects import CLASS_IDS, CLASS_NAMES, FLIP_IDX, KPT_SHAPE

__all__ = ["cvat_labels", "cvat_xml", "export_cvat", "read_cvat", "read_cvat_xml", "ultralytics_pose_files"]

_COLOURS = {"gate": "#ff8c00", "cylinder": "#1e90ff"}
#: Node positions of the skeleton templates in CVAT's label constructor (its 0–100 canvas).
_TEMPLATE = {0: [(25, 25), (75, 25), (75, 75), (25, 75)], 1: [(50, 10), (50, 50), (50, 90)]}
_EDGES = {0: [(1, 2), (2, 3), (3, 4), (4, 1)], 1: [(1, 2), (2, 3)]}


def _fmt(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _svg(cls: int) -> str:
    """The skeleton template as CVAT's label constructor stores it (edges, then nodes)."""
    pts = _TEMPLATE[cls]
    lines = [
        f'<line x1="{pts[a - 1][0]}" y1="{pts[a - 1][1]}" x2="{pts[b - 1][0]}" y2="{pts[b - 1][1]}" '
        f'stroke="black" data-type="edge" data-node-from="{a}" stroke-width="0.5" data-node-to="{b}"></line>'
        for a, b in _EDGES[cls]
    ]
    nodes = [
        f'<circle r="1.5" stroke="black" fill="#b3b3b3" cx="{x}" cy="{y}" stroke-width="0.1" '
        f'data-type="element node" data-element-id="{i}" data-node-id="{i}" data-label-name="{n}"></circle>'
        for i, ((x, y), n) in enumerate(zip(pts, DEFAULT_KEYPOINT_NAMES[cls], strict=True), 1)
    ]
    return "".join(lines + nodes)


def cvat_labels() -> list[dict]:
    """The gate and cylinder skeleton labels in the JSON of CVAT's label constructor ("Raw")."""
    return [
        {
            "name": name,
            "color": _COLOURS[name],
            "type": "skeleton",
            "attributes": [],
            "sublabels": [
                {"name": n, "type": "points", "color": _COLOURS[name], "attributes": []}
                for n in DEFAULT_KEYPOINT_NAMES[cls]
            ],
            "svg": _svg(cls),
        }
        for cls, name in sorted(CLASS_NAMES.items())
    ]


def cvat_xml(ds: KeypointDataset, names: list[str]) -> str:
    """The "CVAT for images 1.1" XML (a task's) of ``ds``, image ``i`` named ``names[i]``
    (``<split>/<file>``, the file at ``images/<split>/<file>`` beside the XML as CVAT exports
    images; the split is read back from the name's folder)."""
    labels = []
    for cls, name in sorted(CLASS_NAMES.items()):
        labels.append(
            f"      <label>\n        <name>{name}</name>\n        <color>{_COLOURS[name]}</color>\n"
            f"        <type>skeleton</type>\n        <attributes>\n        </attributes>\n"
            f"        <svg>{_escape(_svg(cls))}</svg>\n      </label>"
        )
        for n in DEFAULT_KEYPOINT_NAMES[cls]:
            labels.append(
                f"      <label>\n        <name>{n}</name>\n        <color>{_COLOURS[name]}</color>\n"
                f"        <type>points</type>\n        <attributes>\n        </attributes>\n"
                f"        <parent>{name}</parent>\n      </label>"
            )
    out = [
        '<?xml version="1.0" encoding="utf-8"?>',
        "<annotations>",
        "  <version>1.1</version>",
        "  <meta>",
        "    <task>",
        f"      <size>{len(ds.images)}</size>",
        "      <mode>annotation</mode>",
        "      <labels>",
        *labels,
        "      </labels>",
        "    </task>",
        "  </meta>",
    ]
    for i, (im, name) in enumerate(zip(ds.images, names, strict=True)):
        out.append(f'  <image id="{i}" name={quoteattr(name)} width="{im.width}" height="{im.height}">')
        for o in im.objects:
            out.append(f'    <skeleton label="{o.class_name}" source="manual" z_order="0">')
            for (x, y, v), n in zip(o.keypoints, DEFAULT_KEYPOINT_NAMES[o.class_id], strict=True):
                xy = (
                    np.clip(np.array([x, y]) + FILE_OFFSET, 0, [im.width, im.height]) if v > 0 else (0.0, 0.0)
                )
                out.append(
                    f'      <points label="{n}" source="manual" outside="{int(v <= 0)}" '
                    f'occluded="{int(v == 1)}" points="{_fmt(xy[0])},{_fmt(xy[1])}">\n      </points>'
                )
            out.append("    </skeleton>")
        out.append("  </image>")
    out.append("</annotations>")
    return "\n".join(out) + "\n"


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def ultralytics_pose_files(ds: KeypointDataset, names: list[str]) -> dict[str, str]:
    """CVAT's "Ultralytics YOLO Pose" text files of ``ds`` (archive path → text; images not
    included), image ``i`` at ``names[i]`` (``images/<split>/<file>``)."""
    files: dict[str, str] = {}
    lists: dict[str, list[str]] = {}
    for im, name in zip(ds.images, names, strict=True):
        lists.setdefault(im.split, []).append(name)
        lines = [format_label_line(o, im.width, im.height, KPT_SHAPE[0]) for o in im.objects]
        files[label_path_for(name).as_posix()] = "".join(line + "\n" for line in lines)
    d: dict = {"path": "./"}
    for split, items in lists.items():
        files[f"{split}.txt"] = "".join(f"{n}\n" for n in items)
        d[split] = f"{split}.txt"
    d["names"] = dict(sorted(CLASS_NAMES.items()))
    d["kpt_shape"] = list(KPT_SHAPE)
    d["flip_idx"] = list(FLIP_IDX)
    files["data.yaml"] = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
    return files


def export_cvat(ds: KeypointDataset, out: str | Path) -> dict:
    """Write ``annotations.xml``, ``labels.json``, ``images/<split>/`` and ``ultralytics_pose.zip``
    into the new folder ``out``. Returns ``{"images", "objects", "out", "files"}``."""
    out = Path(out)
    names: list[str] = []
    seen: set[str] = set()
    for im in ds.images:
        name = f"images/{im.split}/{im.image_path.name}"
        if name in seen:
            raise DatasetError(
                f"{im.image_path}: two images named {im.image_path.name!r} in split {im.split}"
            )
        if not im.image_path.is_file():
            raise DatasetError(f"{im.image_path}: image not found (needed to copy it into {out})")
        seen.add(name)
        names.append(name)
    xml = cvat_xml(ds, [n.split("/", 1)[1] for n in names])
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for arc, text in ultralytics_pose_files(ds, names).items():
            z.writestr(arc, text)
        for im, name in zip(ds.images, names, strict=True):
            z.write(im.image_path, name)
    with staged_output(out) as tmp:
        for im, name in zip(ds.images, names, strict=True):
            atomic_write_bytes(tmp / name, im.image_path.read_bytes())
        atomic_write_text(tmp / "annotations.xml", xml)
        atomic_write_text(tmp / "labels.json", json.dumps(cvat_labels(), indent=1) + "\n")
        atomic_write_bytes(tmp / "ultralytics_pose.zip", buf.getvalue())
    files = ["annotations.xml", "labels.json", "ultralytics_pose.zip"]
    return {
        "images": len(ds.images),
        "objects": sum(len(im.objects) for im in ds.images),
        "out": str(out),
        "files": [str(out / f) for f in files],
    }


def _attr_float(el: ET.Element, key: str, where: str) -> float:
    try:
        v = float(el.attrib[key])
    except KeyError:
        raise DatasetError(f"{where}: attribute {key} missing") from None
    except ValueError:
        raise DatasetError(f"{where}: attribute {key}={el.attrib[key]!r} is not a number") from None
    if not np.isfinite(v):
        raise DatasetError(f"{where}: attribute {key} is not finite")
    return v


def read_cvat_xml(
    data: bytes, where_file: str, dirs: list[Path], default_split: str = "train"
) -> KeypointDataset:
    """The dataset of a "CVAT for images 1.1" XML (``data``: its bytes; ``where_file``: its name in
    messages); images looked up by their ``name`` under ``dirs``."""
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise DatasetError(f"{where_file}:{e.position[0]}: not valid XML ({e})") from None
    if root.tag != "annotations":
        raise DatasetError(
            f"{where_file}: root element <{root.tag}>, expected <annotations> (CVAT for images)"
        )
    if root.find("track") is not None:
        raise DatasetError(
            f"{where_file}: has <track> elements (CVAT for video); export the task as CVAT for images 1.1"
        )
    ds = KeypointDataset()
    for ii, el in enumerate(root.iter("image")):
        name = el.attrib.get("name")
        where = f"{where_file}: image {name!r}" if name else f"{where_file}: image [{ii}]"
        if not name:
            raise DatasetError(f"{where}: attribute name missing")
        W, H = int(_attr_float(el, "width", where)), int(_attr_float(el, "height", where))
        img = find_image(name, dirs)
        if img is None:
            raise DatasetError(f"{where}: image not found in {', '.join(map(str, dirs))}")
        if image_size(img) != (W, H):
            fw, fh = image_size(img)
            raise DatasetError(f"{where}: the XML says {W}×{H} but {img} is {fw}×{fh}")
        objects = []
        for si, sk in enumerate(el):
            sw = f"{where} <{sk.tag}> [{si}]"
            if sk.tag == "tag":
                continue
            if sk.tag != "skeleton":
                raise DatasetError(f"{sw}: unsupported shape (agilesight reads gate/cylinder skeletons)")
            label = sk.attrib.get("label", "")
            if label not in CLASS_IDS:
                raise DatasetError(f"{sw}: unknown label {label!r} (known: {', '.join(CLASS_IDS)})")
            cls = CLASS_IDS[label]
            kp_names = DEFAULT_KEYPOINT_NAMES[cls]
            kp = np.zeros((len(kp_names), 3))
            seen: set[str] = set()
            for pe in sk.iter("points"):
                pl = pe.attrib.get("label", "")
                pw = f"{sw} points {pl!r}"
                if pl not in kp_names:
                    raise DatasetError(f"{pw}: unknown label for a {label} (known: {', '.join(kp_names)})")
                if pl in seen:
                    raise DatasetError(f"{pw}: appears twice in one {label}")
                seen.add(pl)
                if pe.attrib.get("outside") == "1":
                    continue
                try:
                    xy = np.array([float(c) for c in pe.attrib["points"].split(";")[0].split(",")])
                except (KeyError, ValueError):
                    raise DatasetError(f"{pw}: attribute points must be 'x,y'") from None
                if xy.shape != (2,) or not np.isfinite(xy).all():
                    raise DatasetError(f"{pw}: attribute points must be 'x,y'")
                check_inside(xy, W, H, pw)
                kp[kp_names.index(pl)] = [
                    *(xy - FILE_OFFSET),
                    1.0 if pe.attrib.get("occluded") == "1" else 2.0,
                ]
            objects.append(make_object(cls, kp))
        parent = Path(name).parent.name
        split = el.attrib.get("subset") or (parent if parent in ("train", "val", "test") else default_split)
        ds.images.append(LabelledImage(img, W, H, objects, {"split": split, "cvat_name": name}))
    return ds


def _read_pose_layout(root: Path, where_file: str, dirs: list[Path]) -> KeypointDataset:
    """An Ultralytics YOLO Pose export (CVAT's) unpacked under ``root``; classes matched by name."""
    yf = find_data_yaml(root)
    wy = f"{where_file}: {yf.name}" if yf.parent != Path(where_file) else str(yf)
    try:
        d = yaml.safe_load(yf.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise DatasetError(f"{wy}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict) or not isinstance(d.get("names"), (dict, list)):
        raise DatasetError(f"{wy}: field names missing")
    names = d["names"] if isinstance(d["names"], dict) else dict(enumerate(d["names"]))
    remap: dict[str, int] = {}
    for k, n in names.items():
        if str(n) not in CLASS_IDS:
            raise DatasetError(f"{wy}: unknown label {n!r} in names (known: {', '.join(CLASS_IDS)})")
        remap[str(k)] = CLASS_IDS[str(n)]
    kpt = d.get("kpt_shape")
    if not (isinstance(kpt, list) and len(kpt) == 2 and all(isinstance(v, int) for v in kpt)):
        raise DatasetError(f"{wy}: field kpt_shape must be [nkpt, ndim], got {kpt!r}")
    kpt_shape = (int(kpt[0]), int(kpt[1]))
    base = yf.parent
    ds = KeypointDataset()
    labels = sorted((base / "labels").rglob("*.txt")) if (base / "labels").is_dir() else []
    if not labels:
        raise DatasetError(f"{where_file}: no labels/<split>/*.txt files")
    for lf in labels:
        rel = lf.relative_to(base / "labels")
        split = rel.parts[0] if len(rel.parts) > 1 else "train"
        wl = f"{where_file}: labels/{rel.as_posix()}"
        stem_rel = rel.with_suffix("")
        img = None
        for d_ in [base / "images", *dirs]:
            for suf in IMAGE_SUFFIXES + tuple(s.upper() for s in IMAGE_SUFFIXES):
                img = find_image(stem_rel.as_posix() + suf, [d_])
                if img is not None:
                    break
            if img is not None:
                break
        if img is None:
            raise DatasetError(f"{wl}: image {stem_rel.name}.* not found in the export nor in {dirs[0]}")
        W, H = image_size(img)
        objects = []
        for li, line in enumerate(lf.read_text(encoding="utf-8").splitlines(), 1):
            cols = line.split()
            if not cols:
                continue
            if cols[0] not in remap:
                raise DatasetError(f"{wl}:{li}: unknown class id {cols[0]} (names: {names})")
            cols[0] = str(remap[cols[0]])
            o = parse_label_line(" ".join(cols), W, H, f"{wl}:{li}", kpt_shape)
            check_inside(o.keypoints[o.visible, :2] + FILE_OFFSET, W, H, f"{wl}:{li}")
            objects.append(o)
        ds.images.append(LabelledImage(img, W, H, objects, {"split": split}))
    return ds


def read_cvat(
    path: str | Path, images_dir: str | Path | None = None, unpack_dir: str | Path | None = None
) -> KeypointDataset:
    """Read a CVAT export: ``annotations.xml``, a zip (CVAT for images 1.1 or Ultralytics YOLO Pose),
    an unpacked Ultralytics YOLO Pose folder or its data.yaml.

    A zip is unpacked into ``unpack_dir`` (required for zips), where the images it holds stay for as
    long as the returned dataset is used.
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: file not found")
    extra = [Path(images_dir)] if images_dir is not None else []
    if p.is_dir() or p.suffix.lower() in (".yaml", ".yml"):
        base = p if p.is_dir() else p.parent
        if (base / "annotations.xml").is_file() and not (base / "data.yaml").is_file():
            xf = base / "annotations.xml"
            return read_cvat_xml(xf.read_bytes(), str(xf), [base / "images", base, *extra])
        return _read_pose_layout(base, str(p), extra)
    if p.suffix.lower() == ".xml":
        return read_cvat_xml(p.read_bytes(), str(p), [p.parent / "images", p.parent, *extra])
    if p.suffix.lower() != ".zip":
        raise DatasetError(f"{p}: not a CVAT export (annotations.xml, a .zip, or a YOLO Pose folder)")
    if unpack_dir is None:
        raise ValueError("read_cvat: a zip needs unpack_dir")
    try:
        z = zipfile.ZipFile(p)
    except zipfile.BadZipFile:
        raise DatasetError(f"{p}: not a valid zip archive") from None
    t = Path(unpack_dir)
    with z:
        names = z.namelist()
        for n in names:
            if n.startswith("/") or ".." in Path(n).parts:
                raise DatasetError(f"{p}: entry {n!r} points outside the archive")
        z.extractall(t)
        if "annotations.xml" in names:
            return read_cvat_xml(
                z.read("annotations.xml"), f"{p}: annotations.xml", [t / "images", t, *extra]
            )
    if "data.yaml" in names:
        return _read_pose_layout(t, str(p), extra)
    raise DatasetError(f"{p}: neither annotations.xml (CVAT for images) nor data.yaml (YOLO Pose)")
