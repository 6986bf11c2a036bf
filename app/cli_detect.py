"""``agilesight vision detect``: run a detector over an image, a folder or a flight log (MCAP).

Writes, with ``--out DIR``, one annotated PNG per image and ``DIR/detections.json``
(``{"model", "images": [{"source", "stamp_ns"?, "detections": [{class, name, score, box_xyxy,
keypoints}]}]}``, pixels of the source image, pixel-centre convention).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.errors import UsageError, VisionError

__all__ = ["draw_detections", "iter_source", "objects_to_json", "run_detect"]

_COLORS = {0: (0, 200, 255), 1: (255, 120, 0)}


def iter_source(
    source: str | Path, profile: str | None = None
) -> Iterator[tuple[str, int | None, np.ndarray]]:
    """(name, stamp_ns or None, uint8 image) for an image file, a folder of images or an MCAP log."""
    import cv2

    from agilesight.datasets.labels import IMAGE_SUFFIXES

    p = Path(source)
    if not p.exists():
        raise UsageError(f"{p}: source not found")
    if p.is_dir():
        files = sorted(f for f in p.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not files:
            raise UsageError(f"{p}: no images in folder")
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise VisionError(f"{f}: unreadable image")
            yield str(f.relative_to(p)), None, _to_uint8(img, f)
    elif p.suffix.lower() == ".mcap":
        from agilesight.flightlog import FlightLog, LogProfile

        prof = LogProfile.load(profile) if profile else None
        log = FlightLog.read(p, profile=prof)
        if log.image_topic is None:
            shown = ", ".join(sorted(log.topics)[:8]) + (", …" if len(log.topics) > 8 else "")
            raise UsageError(
                f"{p}: no image topic (topics: {shown or 'none'}; a --profile names the image topic)"
            )
        for stamp, img in log.iter_images():
            yield f"{stamp}", int(stamp), img
    elif p.suffix.lower() in IMAGE_SUFFIXES:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise VisionError(f"{p}: unreadable image")
        yield p.name, None, _to_uint8(img, p)
    else:
        raise UsageError(f"{p}: not an image, a folder or an .mcap flight log")


def _to_uint8(img: np.ndarray, where: Path) -> np.ndarray:
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise VisionError(f"{where}: unsupported image dtype {img.dtype}")
    return img


def objects_to_json(objs: list[KeypointObject]) -> list[dict]:
    return [
        {
            "class": o.class_name,
            "class_id": o.class_id,
            "score": round(o.score, 5),
            "box_xyxy": [round(float(v), 3) for v in o.box_xyxy],
            "keypoints": [[round(float(v), 3) for v in k] for k in o.keypoints],
        }
        for o in objs
    ]


def draw_detections(image: np.ndarray, objs: list[KeypointObject]) -> np.ndarray:
    """A BGR copy of ``image`` with boxes, keypoints (numbered) and scores drawn."""
    import cv2

    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    for o in objs:
        c = _COLORS.get(o.class_id, (0, 255, 0))
        b = np.round(o.box_xyxy).astype(int)
        cv2.rectangle(img, (b[0], b[1]), (b[2], b[3]), c, 1)
        cv2.putText(img, f"{o.class_name} {o.score:.2f}", (b[0], max(10, b[1] - 3)), 0, 0.35, c, 1)
        for i, (x, y, v) in enumerate(o.keypoints):
            pt = (int(round(x)), int(round(y)))
            cv2.circle(img, pt, 2, (0, 255, 0) if v >= 2 else (0, 0, 255), -1)
            cv2.putText(img, str(i), (pt[0] + 3, pt[1] - 3), 0, 0.3, (0, 255, 0), 1)
    return img


class _CocoIds:
    """Image and category ids of a COCO ground-truth file, to write detections as COCO results."""

    def __init__(self, path: Path) -> None:
        try:
            gt = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise UsageError(f"{path}: --coco-gt file not found") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise UsageError(f"{path}: corrupt JSON ({e})") from None
        if not isinstance(gt, dict) or not isinstance(gt.get("images"), list):
            raise UsageError(f"{path}: not a COCO file (no 'images' list)")
        self.path = path
        self.ids: dict[str, int] = {}
        for im in gt["images"]:
            name = Path(str(im.get("file_name", ""))).name
            if name in self.ids:
                raise UsageError(f"{path}: two images named {name!r}; detect one split at a time")
            self.ids[name] = int(im["id"])
        cats = gt.get("categories", [])
        self.cats = {str(c.get("name")): int(c["id"]) for c in cats}
        self.n_kpts = {str(c.get("name")): len(c.get("keypoints", [])) for c in cats}

    def check_source(self, source: Path) -> None:
        """Refuse a source with an image the ground truth does not name (before anything is written)."""
        from agilesight.datasets.labels import IMAGE_SUFFIXES

        if source.is_dir():
            names = [f.name for f in source.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file()]
        elif source.suffix.lower() in IMAGE_SUFFIXES:
            names = [source.name]
        else:
            raise UsageError(f"{source}: --coco-gt takes an image or a folder of images")
        missing = sorted(n for n in names if n not in self.ids)
        if missing:
            raise UsageError(
                f"{self.path}: no image named {missing[0]!r} ({len(missing)} of the source's missing)"
            )

    def results(self, images: list[dict]) -> list[dict]:
        """COCO results (``image_id``, ``category_id``, ``keypoints`` [x, y, v]*K with the origin at
        the image's top-left corner, ``bbox``, ``score``) of ``run_detect``'s per-image entries."""
        from agilesight.datasets.labels import FILE_OFFSET

        out = []
        for r in images:
            name = Path(r["source"]).name
            for d in r["detections"]:
                if d["class"] not in self.cats:
                    continue
                kp = np.asarray(d["keypoints"], float).reshape(-1, 3)[: self.n_kpts[d["class"]] or None]
                kp[:, :2] += FILE_OFFSET
                x1, y1, x2, y2 = (np.asarray(d["box_xyxy"], float) + FILE_OFFSET).tolist()
                out.append(
                    {
                        "image_id": self.ids[name],
                        "category_id": self.cats[d["class"]],
                        "keypoints": [round(float(v), 3) for v in kp.ravel()],
                        "bbox": [x1, y1, x2 - x1, y2 - y1],
                        "score": d["score"],
                    }
                )
        return out


def run_detect(args: argparse.Namespace) -> int:
    import cv2

    from agilesight.app.cliutil import emit_json
    from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps
    from agilesight.progress import progress
    from agilesight.vision.detect import Detector

    if not 0.0 <= args.conf <= 1.0:
        raise UsageError(f"--conf {args.conf}: must be in [0, 1]")
    from agilesight.app.detector_args import apply_candidate_args, refiner_option

    det = Detector.load(
        args.model,
        backend=args.backend,
        conf=args.conf,
        iou=args.iou,
        subpixel_corners=args.subpixel_corners,
        refiner=refiner_option(getattr(args, "refiner", "auto")),
        corners=refiner_option(getattr(args, "corners", "auto"), "corners"),
    )
    apply_candidate_args(det, args)
    out = Path(args.out) if args.out else None
    coco_gt = getattr(args, "coco_gt", None)
    if coco_gt is not None and out is None:
        raise UsageError("--coco-gt writes OUT/coco_results.json: give --out")
    coco = _CocoIds(Path(coco_gt)) if coco_gt is not None else None
    if coco is not None:
        coco.check_source(Path(args.source))
    results = []
    n = 0
    for name, stamp, img in progress(iter_source(args.source, args.profile), "detect"):
        objs = det.detect(img)
        n += len(objs)
        entry: dict = {"source": name, "detections": objects_to_json(objs)}
        if stamp is not None:
            entry["stamp_ns"] = stamp
        results.append(entry)
        if out is not None:
            ok, buf = cv2.imencode(".png", draw_detections(img, objs))
            if ok:
                atomic_write_bytes(
                    out / (Path(name).with_suffix("").as_posix().replace("/", "_") + ".png"), buf.tobytes()
                )
    res = {"model": str(args.model or "shipped"), "images": results}
    if out is not None:
        atomic_write_text(out / "detections.json", json_dumps(res, indent=1) + "\n")
    if coco is not None:
        assert out is not None  # --coco-gt needs --out (checked above)
        atomic_write_text(out / "coco_results.json", json_dumps(coco.results(results)) + "\n")
    if not emit_json(args, res):
        for r in results:
            desc = ", ".join(f"{d['class']} {d['score']:.2f}" for d in r["detections"]) or "-"
            print(f"{r['source']}: {desc}")
        print(f"{len(results)} images, {n} detections")
    return 0
