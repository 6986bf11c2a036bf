"""File-level calibration jobs: a folder of images in, a camera file and a report out.

These are the library functions behind ``agilesight calib synth-board`` and ``calib calibrate``;
they do the I/O (images, camera files, JSON) around the pure modules
(:mod:`~agilesight.calib.synth`, :mod:`~agilesight.calib.detect`,
:mod:`~agilesight.calib.calibrate`). Every file is written atomically.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agilesight.calib.board import CheckerBoard
from agilesight.calib.calibrate import CalibrationResult, ViewObservation, calibrate
from agilesight.calib.camera import Camera, FisheyeCamera, read_camera
from agilesight.calib.detect import detect_corners
from agilesight.calib.formats import dumps_camera
from agilesight.calib.report import coverage, write_report
from agilesight.calib.synth import RenderSettings, SubpixelRays, render_view, sample_board_poses
from agilesight.errors import CalibrationError, UsageError
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps
from agilesight.geometry import pose7_from_T

__all__ = [
    "IMAGE_SUFFIXES",
    "CalibrationRun",
    "DetectionSet",
    "calibrate_directory",
    "detect_directory",
    "list_images",
    "load_camera_arg",
    "read_mono",
    "synth_board_directory",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")

Progress = Callable[[Iterable, str, int], Iterable]


def _no_progress(it: Iterable, desc: str, total: int) -> Iterable:
    return it


def load_camera_arg(spec: str) -> Camera:
    """``--camera``: a camera file (``FILE:camN`` picks a camera of a Kalibr camchain), or ``t265``
    (T265 fisheye at 424×400) / ``t265-full`` (848×800)."""
    if spec.lower() == "t265":
        return FisheyeCamera.t265()
    if spec.lower() in ("t265-full", "t265full"):
        return FisheyeCamera.t265(1.0)
    m = re.fullmatch(r"(.+):(cam\d+)", spec)
    if m and not Path(spec).exists():
        return read_camera(m.group(1), camera=m.group(2))
    return read_camera(spec)


def list_images(folder: str | Path) -> list[Path]:
    """Image files of a folder (sorted by name); a folder without any raises CalibrationError."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(
            f"{folder}: image directory not found" if not folder.exists() else f"{folder}: not a directory"
        )
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: no images ({', '.join('*' + s for s in IMAGE_SUFFIXES[:4])} …)")
    return files


def read_mono(path: str | Path) -> np.ndarray:
    """An image file as mono uint8 (H, W); unreadable files raise CalibrationError naming the file."""
    import cv2

    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else np.zeros(0, np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if img is None:
        raise CalibrationError(f"{path}: cannot read image (not a valid image file)")
    return img


@dataclass
class DetectionSet:
    """Corners found in a folder of images.

    Attributes:
        folder: the image folder.
        images: every image file considered.
        observations: views with the full board found.
        failed: (image name, reason) of the views without a board or unreadable.
        image_size: (width, height) shared by the images.
        seconds: time spent reading and detecting.
    """

    folder: Path
    images: list[Path]
    observations: list[ViewObservation] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    image_size: tuple[int, int] = (0, 0)
    seconds: float = 0.0


def detect_directory(
    folder: str | Path,
    board: CheckerBoard,
    skip_unreadable: bool = False,
    progress: Progress = _no_progress,
    workers: int = 2,
) -> DetectionSet:
    """Detect ``board`` in every image of ``folder`` (see :mod:`agilesight.calib.detect`).

    Unreadable images raise CalibrationError naming the file unless ``skip_unreadable``; images of
    another size than the first raise too. Raises CalibrationError when no image shows the board.
    ``workers`` threads detect in parallel (results keep the file order).
    """
    t0 = time.perf_counter()
    files = list_images(folder)
    det = DetectionSet(Path(folder), files)

    def work(path: Path) -> tuple[tuple[int, int] | None, np.ndarray | None, CalibrationError | None]:
        try:
            img = read_mono(path)
        except CalibrationError as e:
            return None, None, e
        return (img.shape[1], img.shape[0]), detect_corners(img, board), None

    # OpenCV releases the GIL while detecting: two threads use the two cores of a small machine.
    with ThreadPoolExecutor(max_workers=max(1, min(workers, len(files)))) as pool:
        results = pool.map(work, files)
        for path, (size, corners, err) in progress(
            zip(files, results, strict=True), "detecting corners", len(files)
        ):
            if err is not None:
                if not skip_unreadable:
                    raise err
                det.failed.append((path.name, f"unreadable: {err}"))
                continue
            if det.image_size == (0, 0):
                det.image_size = size
            elif size != det.image_size:
                raise CalibrationError(
                    f"{path}: image is {size[0]}×{size[1]}, "
                    f"the others are {det.image_size[0]}×{det.image_size[1]}"
                )
            if corners is None:
                det.failed.append((path.name, f"no complete {board.cols}×{board.rows} board found"))
            else:
                det.observations.append(ViewObservation(path.name, corners))
    det.seconds = time.perf_counter() - t0
    if not det.observations:
        raise CalibrationError(
            f"{folder}: no view shows a {board.spec} board ({len(files)} images checked; COLSxROWS counts "
            "inner corners, e.g. a board of 10×7 squares is checker:9x6:SQUARE)"
        )
    return det


@dataclass
class CalibrationRun:
    """A finished ``calib calibrate``: the result, the detections and the summary written out."""

    result: CalibrationResult
    detections: DetectionSet
    summary: dict
    seconds: float


def calibrate_directory(
    folder: str | Path,
    board: CheckerBoard,
    model: str = "kb4",
    out: str | Path | None = None,
    fmt: str = "agilesight",
    report_dir: str | Path | None = None,
    skip_unreadable: bool = False,
    progress: Progress = _no_progress,
) -> CalibrationRun:
    """Detect, calibrate, then write the camera file ``out`` and the report (only on success)."""
    t0 = time.perf_counter()
    det = detect_directory(folder, board, skip_unreadable, progress)
    if len(det.observations) < 3:
        raise CalibrationError(
            f"{folder}: only {len(det.observations)} usable views of {len(det.images)} images "
            f"show the {board.spec} board (need at least 3)"
        )
    result = calibrate(det.observations, board, det.image_size, model=model)
    seconds = time.perf_counter() - t0
    summary = result.summary()
    summary["views_rejected"] = len(det.failed) + len(result.rejected)
    summary["rejected"] = [{"image": n, "reason": r} for n, r in det.failed] + summary["rejected"]
    summary.update(
        board=board.spec,
        images_dir=str(det.folder),
        images=len(det.images),
        coverage=coverage(result, board),
        seconds=seconds,
        detect_seconds=det.seconds,
    )
    text = dumps_camera(result.camera, fmt)  # format errors surface before anything is written
    if report_dir is not None:
        write_report(report_dir, summary, result, board)
    if out is not None:
        atomic_write_text(out, text)
    return CalibrationRun(result, det, summary, seconds)


def synth_board_directory(
    camera: Camera,
    board: CheckerBoard,
    out: str | Path,
    views: int,
    seed: int,
    corner_noise_px: float = 0.0,
    image_noise: float = 0.0,
    blur: bool = False,
    exposure: bool = False,
    supersample: int = 4,
    progress: Progress = _no_progress,
) -> dict:
    """Render ``views`` views into ``out``: ``view_NNN.png``, ``camera.yaml`` (truth), ``truth.json``."""
    import cv2

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: exists and is not a directory")
    rng = np.random.default_rng(seed)
    settings = RenderSettings(supersample, corner_noise_px, image_noise, blur, exposure)
    poses = sample_board_poses(camera, board, views, rng)
    rays = SubpixelRays(camera, supersample)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for i, T in enumerate(progress(poses, "rendering views", len(poses))):
        v = render_view(rays, board, T, rng, settings)
        name = f"view_{i:03d}.png"
        ok, png = cv2.imencode(".png", v.image)
        if not ok:  # pragma: no cover
            raise RuntimeError("PNG encoding failed")
        atomic_write_bytes(out / name, png.tobytes())
        records.append(
            {
                "image": name,
                "T_C_B": v.T_C_B.tolist(),
                "pose7_C_B": pose7_from_T(v.T_C_B).tolist(),
                "corners_px": v.corners_px.tolist(),
                "corners_px_ideal": v.corners_px_ideal.tolist(),
                "blur_sigma": v.blur_sigma,
                "gain": v.gain,
                "gamma": v.gamma,
            }
        )
    atomic_write_text(out / "camera.yaml", dumps_camera(camera, "agilesight"))
    truth = {
        "board": board.spec,
        "camera": "camera.yaml",
        "seed": seed,
        "views": views,
        "corner_noise_px": corner_noise_px,
        "corner_noise_convention": "2-D RMS corner offset in px (per axis sigma/sqrt(2))",
        "image_noise": image_noise,
        "blur": blur,
        "exposure": exposure,
        "supersample": supersample,
        "convention": "T_C_B maps board points into the camera frame; pixel-centre convention",
        "frames": records,
    }
    atomic_write_text(out / "truth.json", json_dumps(truth, indent=1) + "\n")
    return truth
