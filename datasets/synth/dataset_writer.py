"""Write rendered samples as an Ultralytics YOLO-pose dataset, resumably and atomically.

Layout (DESIGN.md)::

    DIR/data.yaml                       train, val, names, kpt_shape [4, 3], flip_idx (no path)
    DIR/images/{train,val}/NAME.png     (or .jpg)
    DIR/labels/{train,val}/NAME.txt     cls cx cy w h x1 y1 v1 … x4 y4 v4 (normalised)
    DIR/meta/{train,val}/NAME.json      camera, T_W_C, object poses, true keypoints (pixels), seq
    DIR/render.json                     the settings (seed, camera, mono, …) of the whole set

Every file is written atomically (:mod:`agilesight.fileio`); an image counts as done when its
image, label and metadata all exist (the label is written last), so a killed run resumes where
it stopped. Image ``i`` is named ``s{seed}_{i:07d}``.

Convention: normalised coordinates are Ultralytics' (pixel-edge): ``x_n = (u + 0.5) / W`` for a
pixel-centre coordinate ``u``; values are clipped to [0, 1]; keypoints with v = 0 and a
cylinder's 4th keypoint are written ``0 0 0``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.calib import Camera, FisheyeCamera
from agilesight.calib.formats import camera_to_dict
from agilesight.datasets.synth.randomize import RandomizationConfig
from agilesight.datasets.synth.sampler import Sample, SamplerConfig, SampleRenderer, check_splittable
from agilesight.detection import KeypointObject
from agilesight.errors import RenderError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps
from agilesight.objects import CLASS_NAMES, FLIP_IDX, KPT_SHAPE

__all__ = [
    "RenderJob",
    "RenderSummary",
    "data_yaml_text",
    "label_line",
    "render_dataset",
    "sample_name",
    "shard_indices",
]


@dataclass(frozen=True)
class RenderJob:
    """A dataset render: ``n_images`` images of ``config`` through ``camera`` into ``out``."""

    out: Path
    n_images: int
    config: SamplerConfig
    camera: Camera
    image_format: str = "png"
    jpeg_quality: int = 95
    shard: tuple[int, int] = (0, 1)
    workers: int = 1


@dataclass(frozen=True)
class RenderSummary:
    """What a render did: images rendered now, skipped as already done, and labelled objects."""

    rendered: int
    skipped: int
    objects: int
    out: Path


def sample_name(seed: int, index: int) -> str:
    """File stem of image ``index`` of a set rendered with ``seed``."""
    return f"s{int(seed)}_{int(index):07d}"


def shard_indices(n_images: int, shard: tuple[int, int]) -> range:
    """Indices of shard ``I/N`` (0-based I): every N-th image starting at I."""
    i, n = shard
    if n < 1 or not 0 <= i < n:
        raise RenderError(f"--shard {i}/{n}: need 0 <= I < N")
    return range(i, n_images, n)


def _fmt(v: float) -> str:
    return f"{min(max(float(v), 0.0), 1.0):.6f}"


def label_line(obj: KeypointObject, width: int, height: int) -> str:
    """One YOLO-pose label line (normalised, clipped to [0, 1], padded to 4 keypoints)."""
    x1, y1, x2, y2 = obj.box_xyxy
    # Pixel-centre box edges → Ultralytics' pixel-edge normalised coordinates.
    bx1, bx2 = np.clip([x1 + 0.5, x2 + 0.5], 0, width) / width
    by1, by2 = np.clip([y1 + 0.5, y2 + 0.5], 0, height) / height
    parts = [
        str(obj.class_id),
        _fmt((bx1 + bx2) / 2),
        _fmt((by1 + by2) / 2),
        _fmt(bx2 - bx1),
        _fmt(by2 - by1),
    ]
    kp = obj.keypoints
    for j in range(KPT_SHAPE[0]):
        if j < len(kp) and kp[j, 2] > 0:
            parts += [_fmt((kp[j, 0] + 0.5) / width), _fmt((kp[j, 1] + 0.5) / height), str(int(kp[j, 2]))]
        else:
            parts += ["0", "0", "0"]
    return " ".join(parts)


def data_yaml_text(out: Path) -> str:
    """``data.yaml`` of the dataset at ``out``: no ``path``, so Ultralytics (and agilesight) take the
    yaml's own folder and the set can be moved."""
    import yaml

    d = {
        "train": "images/train",
        "val": "images/val",
        "names": dict(CLASS_NAMES),
        "kpt_shape": list(KPT_SHAPE),
        "flip_idx": list(FLIP_IDX),
    }
    return yaml.safe_dump(d, sort_keys=False)


def _settings(job: RenderJob) -> dict[str, Any]:
    return {
        "generator": "agilesight.datasets.synth",
        "n_images": job.n_images,
        "image_format": job.image_format,
        "jpeg_quality": job.jpeg_quality if job.image_format == "jpg" else None,
        "camera": camera_to_dict(job.camera),
        "config": asdict(job.config),
    }


def _paths(out: Path, split: str, name: str, ext: str) -> tuple[Path, Path, Path]:
    return (
        out / "images" / split / f"{name}.{ext}",
        out / "labels" / split / f"{name}.txt",
        out / "meta" / split / f"{name}.json",
    )


def _done(out: Path, name: str, ext: str) -> bool:
    return any(all(p.is_file() for p in _paths(out, s, name, ext)) for s in ("train", "val"))


def _encode(image: np.ndarray, fmt: str, quality: int) -> bytes:
    import cv2

    img = image if image.ndim == 2 else image[..., ::-1]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(f".{fmt}", img, params)
    if not ok:
        raise RenderError(f"could not encode an image as {fmt}")
    return buf.tobytes()


def write_sample(job: RenderJob, sample: Sample) -> None:
    """Write one sample's image, metadata and (last) label, each atomically."""
    name = sample_name(job.config.seed, sample.index)
    img_p, lab_p, meta_p = _paths(job.out, sample.split, name, job.image_format)
    atomic_write_bytes(img_p, _encode(sample.image, job.image_format, job.jpeg_quality))
    meta = dict(sample.meta, name=name, image=str(img_p.relative_to(job.out)))
    atomic_write_text(meta_p, json_dumps(meta, indent=1) + "\n")
    W, H = job.camera.width, job.camera.height
    atomic_write_text(lab_p, "".join(label_line(o, W, H) + "\n" for o in sample.objects))


def _prepare(job: RenderJob) -> None:
    out = job.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        for sub in ("images", "labels", "meta"):
            for split in ("train", "val"):
                (out / sub / split).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RenderError(f"{out}: cannot create the output folder ({e.strerror})") from None
    _remove_stale_temporaries(out)
    settings = _settings(job)
    sp = out / "render.json"
    if sp.is_file():
        try:
            old = json.loads(sp.read_text())
        except (OSError, ValueError):
            raise RenderError(f"{sp}: unreadable; remove it or use another --out") from None
        old["config"] = _with_defaults(old.get("config"))
        for key in ("camera", "config", "image_format"):
            if old.get(key) != json.loads(json_dumps(settings[key])):
                raise RenderError(
                    f"{sp}: field '{key}' differs from this run's (a set rendered with other settings); "
                    "use another --out"
                )
        settings["n_images"] = max(int(old.get("n_images", 0)), job.n_images)
    try:
        atomic_write_text(sp, json_dumps(settings, indent=1) + "\n")
        atomic_write_text(out / "data.yaml", data_yaml_text(out))
    except OSError as e:
        raise RenderError(f"{out}: cannot write ({e.strerror})") from None


def _with_defaults(config):
    """A set's recorded sampler config with the randomisation fields added since it was rendered
    at their defaults (those defaults reproduce the old sets exactly), so that it resumes."""
    if not isinstance(config, dict) or not isinstance(config.get("randomization"), dict):
        return config
    defaults = json.loads(json.dumps(asdict(RandomizationConfig())))
    return {**config, "randomization": {**defaults, **config["randomization"]}}


def _remove_stale_temporaries(out: Path, age_s: float = 600.0) -> None:
    """Remove temporary files left by a killed run (``.NAME.*.tmp`` older than ``age_s``; younger
    ones may belong to a shard running beside this one)."""
    now = time.time()
    for sub in ("images", "labels", "meta"):
        for split in ("train", "val"):
            for tmp in (out / sub / split).glob(".*.tmp"):
                try:
                    if now - tmp.stat().st_mtime > age_s:
                        tmp.unlink()
                except OSError:
                    pass


_WORKER: SampleRenderer | None = None
_WORKER_JOB: RenderJob | None = None


def _worker_init(job: RenderJob) -> None:
    global _WORKER, _WORKER_JOB
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER = SampleRenderer(job.config, job.camera, job.n_images)
    _WORKER_JOB = job


def _worker_render(index: int) -> int:
    assert _WORKER is not None and _WORKER_JOB is not None
    s = _WORKER.render(index)
    write_sample(_WORKER_JOB, s)
    return len(s.objects)


def render_dataset(
    job: RenderJob, progress: Callable[[Iterable[int], int], Iterable[int]] | None = None
) -> RenderSummary:
    """Render the images of ``job``'s shard that are not done yet and write them.

    ``progress(iterable, total)`` wraps the loop (e.g. a tqdm bar).
    """
    if job.n_images < 0:
        raise RenderError(f"--images must be >= 0, got {job.n_images}")
    if job.image_format not in ("png", "jpg"):
        raise RenderError(f"image format must be png or jpg, got {job.image_format!r}")
    check_splittable(job.config, job.n_images)
    _prepare(job)
    todo = [
        i
        for i in shard_indices(job.n_images, job.shard)
        if not _done(job.out, sample_name(job.config.seed, i), job.image_format)
    ]
    skipped = len(shard_indices(job.n_images, job.shard)) - len(todo)
    wrap = progress or (lambda it, total: it)
    n_obj = 0
    if job.workers <= 1 or len(todo) <= 1:
        with SampleRenderer(job.config, job.camera, job.n_images) as sr:
            for i in wrap(todo, len(todo)):
                s = sr.render(i)
                write_sample(job, s)
                n_obj += len(s.objects)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(job.workers, initializer=_worker_init, initargs=(job,)) as pool:
            for n in wrap(
                pool.imap_unordered(_worker_render, todo, chunksize=max(job.config.seq_len, 1)), len(todo)
            ):
                n_obj += n
    return RenderSummary(rendered=len(todo), skipped=skipped, objects=n_obj, out=job.out)


def default_camera() -> Camera:
    """The default camera of a render (T265 at 424×400)."""
    return FisheyeCamera.t265()
