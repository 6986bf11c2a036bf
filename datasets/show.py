"""``data show``: labels drawn over their images, in a rerun recording and/or as PNG overlays.

Rerun entities (one frame per image on the ``frame`` timeline; flight logs also on ``time``):
``image`` (JPEG-compressed), ``image/keypoints`` (``Points2D``, labelled ``TL``/``TR``/… or
``top``/``mid``/``bottom``; occluded keypoints, v = 1, in grey), ``image/boxes`` (``Boxes2D``),
``image/skeleton`` (``LineStrips2D``: the gate outline TL→TR→BR→BL→TL, the cylinder axis),
``info`` (``TextLog``: file name or stamp). Every frame logs every entity (possibly empty) so
nothing of an earlier image lingers.

Convention: rerun puts the top-left pixel's centre at (0.5, 0.5); our pixel-centre coordinates
(centre at (0, 0)) are shifted by +0.5 when logged. PNG overlays are drawn with OpenCV in our
convention (sub-pixel, 4 fractional bits).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agilesight.datasets.annotate import TRUTH_TOPIC, truth_keypoints_of_log
from agilesight.datasets.augment_dataset import load_image
from agilesight.datasets.formats import read_dataset
from agilesight.detection import KeypointObject
from agilesight.fileio import atomic_write_bytes
from agilesight.flightlog import FlightLog, LogProfile

if TYPE_CHECKING:
    from rerun import RecordingStream

__all__ = ["draw_overlay", "iter_source", "show"]

GATE_RGB = (255, 140, 0)
CYLINDER_RGB = (30, 144, 255)
OCCLUDED_RGB = (160, 160, 160)
KP_LABELS = {0: ["TL", "TR", "BR", "BL"], 1: ["top", "mid", "bottom"]}
RERUN_OFFSET = 0.5


def _rgb(cls: int) -> tuple[int, int, int]:
    return GATE_RGB if cls == 0 else CYLINDER_RGB


def _skeleton(o: KeypointObject) -> list[np.ndarray]:
    kp = o.keypoints
    vis = kp[:, 2] > 0
    if o.class_id == 0:
        idx = [0, 1, 2, 3, 0]
        segs, cur = [], []
        for i in idx:
            if vis[i]:
                cur.append(kp[i, :2])
            else:
                if len(cur) >= 2:
                    segs.append(np.array(cur))
                cur = []
        if len(cur) >= 2:
            segs.append(np.array(cur))
        return segs
    sel = kp[vis, :2]
    return [sel] if len(sel) >= 2 else []


def draw_overlay(image: np.ndarray, objects: list[KeypointObject]) -> np.ndarray:
    """A BGR copy of ``image`` with boxes, skeletons and keypoints drawn (v = 1 hollow grey)."""
    import cv2

    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    s = 16  # 4 fractional bits

    def p(xy: tuple[float, float]) -> tuple[int, int]:
        return int(round(xy[0] * s)), int(round(xy[1] * s))

    for o in objects:
        r, g, b = _rgb(o.class_id)
        col = (b, g, r)
        x1, y1, x2, y2 = o.box_xyxy
        cv2.rectangle(img, p((x1, y1)), p((x2, y2)), col, 1, cv2.LINE_AA, 4)
        for seg in _skeleton(o):
            cv2.polylines(img, [np.round(seg * s).astype(np.int32)], False, col, 1, cv2.LINE_AA, 4)
        for k, (x, y, v) in enumerate(o.keypoints):
            if v <= 0:
                continue
            if v == 2:
                cv2.circle(img, p((x, y)), 3 * s, col, -1, cv2.LINE_AA, 4)
            else:
                cv2.circle(img, p((x, y)), 3 * s, OCCLUDED_RGB[::-1], 1, cv2.LINE_AA, 4)
            cv2.putText(
                img, KP_LABELS[o.class_id][k], (int(x) + 4, int(y) - 4), cv2.FONT_HERSHEY_PLAIN, 0.8, col, 1
            )
        if o.name:
            cv2.putText(img, o.name, (int(x1), max(10, int(y1) - 3)), cv2.FONT_HERSHEY_PLAIN, 0.8, col, 1)
    return img


def iter_source(
    src: str | Path, topic: str = TRUTH_TOPIC, profile: str | Path | None = None
) -> tuple[int, Iterator[tuple[str, int | None, np.ndarray, list[KeypointObject]]]]:
    """(count, iterator of (name, stamp_ns or None, image, objects)) of a dataset or a flight log.

    A flight log's objects are those of its keypoint ``topic``; for ``/truth/keypoints`` in a
    log without that topic, the mocap objects projected through the camera (see
    :func:`agilesight.datasets.annotate.truth_keypoints_of_log`), or none when the log cannot give them.
    """
    p = Path(src)
    if p.suffix.lower() == ".mcap":
        log = FlightLog.read(p, profile=LogProfile.load(profile) if profile else None)
        if topic == TRUTH_TOPIC:
            objects_at = truth_keypoints_of_log(log)[0]
        else:
            kps = log.keypoints(topic)

            def objects_at(stamp: int) -> list[KeypointObject]:
                return kps.get(int(stamp), [])

        def gen_log():
            for stamp, img in log.iter_images():
                yield f"{stamp}", int(stamp), img, list(objects_at(stamp))

        return len(log.image_stamps_ns), gen_log()
    ds = read_dataset(p)

    def gen_ds():
        for im in ds.images:
            yield f"{im.split}/{im.image_path.name}", None, load_image(im.image_path), im.objects

    return len(ds.images), gen_ds()


def _log_frame(rr, img: np.ndarray, objects: list[KeypointObject], name: str, jpeg_quality: int) -> None:
    rr.log(
        "image",
        rr.Image(img, color_model="L" if img.ndim == 2 else "BGR").compress(jpeg_quality=jpeg_quality),
    )
    pts, cols, labels, boxes, bcols, strips, scols = [], [], [], [], [], [], []
    for o in objects:
        rgb = _rgb(o.class_id)
        for k, (x, y, v) in enumerate(o.keypoints):
            if v > 0:
                pts.append((x + RERUN_OFFSET, y + RERUN_OFFSET))
                cols.append(rgb if v == 2 else OCCLUDED_RGB)
                labels.append(KP_LABELS[o.class_id][k])
        boxes.append(o.box_xyxy + RERUN_OFFSET)
        bcols.append(rgb)
        for seg in _skeleton(o):
            strips.append(seg + RERUN_OFFSET)
            scols.append(rgb)
    rr.log(
        "image/keypoints",
        rr.Points2D(np.asarray(pts, float).reshape(-1, 2), colors=cols, labels=labels, radii=2.5),
    )
    rr.log(
        "image/boxes",
        rr.Boxes2D(
            array=np.asarray(boxes, float).reshape(-1, 4),
            array_format=rr.Box2DFormat.XYXY,
            colors=bcols,
            labels=[o.name or o.class_name for o in objects],
        ),
    )
    rr.log("image/skeleton", rr.LineStrips2D(strips, colors=scols, radii=0.8))
    rr.log("info", rr.TextLog(f"{name}: {len(objects)} objects"))


def show(
    src: str | Path,
    rrd: str | Path | None = None,
    png_dir: str | Path | None = None,
    max_images: int = 0,
    topic: str = TRUTH_TOPIC,
    profile: str | Path | None = None,
    jpeg_quality: int = 80,
    progress: Callable | None = None,
) -> dict:
    """Draw the labels of a dataset or flight log into a rerun recording and/or PNG overlays.

    Returns:
        ``{"images", "objects", "files"}`` (the .rrd and the PNG folder when written).
    """
    import cv2

    total, it = iter_source(src, topic, profile)
    if max_images > 0:
        total = min(total, max_images)
    if progress is not None:
        it = progress(it, "show", total=total)
    rec: RecordingStream | None = None
    tmp: str | None = None
    files: list[str] = []
    if rrd is not None:
        import rerun as rr

        out = Path(rrd)
        out.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream("agilesight_data_show")
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.close(fd)
    n_img = n_obj = 0
    t0 = None
    try:
        # One context for the whole recording: leaving it finalises the file sink.
        with rec if rec is not None else contextlib.nullcontext():
            if rec is not None and tmp is not None:
                rec.save(tmp)
            for k, (name, stamp, img, objs) in enumerate(it):
                if max_images > 0 and k >= max_images:
                    break
                if rec is not None:
                    rr.set_time("frame", sequence=k)
                    if stamp is not None:
                        t0 = stamp if t0 is None else t0
                        rr.set_time("time", duration=(stamp - t0) / 1e9)
                    _log_frame(rr, img, objs, name, jpeg_quality)
                if png_dir is not None:
                    ok, buf = cv2.imencode(".png", draw_overlay(img, objs))
                    stem = name.replace("/", "_").rsplit(".", 1)[0]
                    atomic_write_bytes(Path(png_dir) / f"{k:06d}_{stem}.png", buf.tobytes())
                n_img += 1
                n_obj += len(objs)
            if rec is not None:
                rec.flush()
        if rec is not None and tmp is not None:
            rec.disconnect()
            os.replace(tmp, out)
            files.append(str(out))
    except BaseException:
        if rec is not None:
            rec.disconnect()
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if png_dir is not None:
        files.append(str(png_dir))
    return {"images": n_img, "objects": n_obj, "files": files}
