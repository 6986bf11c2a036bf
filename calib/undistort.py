"""Undistortion: fisheye images and pixel lists to a pinhole view (or to rays), by exact mapping.

The remap tables come from the models themselves: for every pixel of the target pinhole camera,
its ray (:meth:`PinholeCamera.unproject`) is projected by the source camera
(:meth:`FisheyeCamera.project`). Points go the other way: source pixel → exact ray (Newton
inversion, :meth:`FisheyeCamera.unproject`; ``cv2.fisheye.undistortPoints`` loses accuracy at
wide angles) → target pinhole pixel.

Convention: pixel-centre convention for both cameras (top-left pixel centre = (0, 0)); rays are
unit vectors in the OpenCV camera frame (x right, y down, z forward); the pinhole view shares the
source camera's frame (no rotation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilesight.calib.camera import Camera, PinholeCamera
from agilesight.errors import UsageError
from agilesight.fileio import atomic_write_text

__all__ = [
    "pinhole_view",
    "read_points",
    "undistort_image",
    "undistort_maps",
    "undistort_points",
    "write_points",
]


def pinhole_view(
    source: Camera, fov_deg: float = 110.0, size: tuple[int, int] | None = None
) -> PinholeCamera:
    """A centred pinhole camera of horizontal field of view ``fov_deg`` (default size: the source's)."""
    if not (0 < fov_deg < 179):
        raise UsageError(f"--fov {fov_deg:g}: the pinhole field of view must be between 0 and 179 degrees")
    w, h = size if size is not None else (source.width, source.height)
    return PinholeCamera.from_fov(int(w), int(h), np.deg2rad(fov_deg))


def undistort_maps(source: Camera, target: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` tables (map_x, map_y), each (target.height, target.width) float32.

    Target pixels whose ray the source cannot see get −1 (filled with the border value).
    """
    v, u = np.mgrid[0 : target.height, 0 : target.width].astype(np.float64)
    rays = target.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
    uv = source.project(rays)
    ok = source.valid(rays) & np.isfinite(uv).all(axis=1)
    uv[~ok] = -1.0
    mx = uv[:, 0].reshape(target.height, target.width).astype(np.float32)
    my = uv[:, 1].reshape(target.height, target.width).astype(np.float32)
    return mx, my


def undistort_image(image: np.ndarray, source: Camera, target: Camera, maps=None) -> np.ndarray:
    """Remap ``image`` (H×W or H×W×C, the source camera's size) into the target camera (bilinear)."""
    import cv2

    if image.shape[0] != source.height or image.shape[1] != source.width:
        raise UsageError(
            f"image is {image.shape[1]}×{image.shape[0]} but the camera is {source.width}×{source.height}"
        )
    mx, my = maps if maps is not None else undistort_maps(source, target)
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def undistort_points(uv: np.ndarray, source: Camera, target: Camera | None = None) -> np.ndarray:
    """Source pixels (N×2) → target pinhole pixels (N×2), or unit rays (N×3) when ``target`` is None.

    Pixels outside the source's image circle, and rays the pinhole cannot see (z ≤ 0), give NaN.
    """
    rays = source.unproject(np.asarray(uv, dtype=float).reshape(-1, 2))
    if target is None:
        return rays
    return target.project(rays)


def read_points(path: str | Path) -> np.ndarray:
    """Pixel list: one ``u v`` (space, tab or comma separated) per line; ``#`` comments and a header.

    Returns (N, 2) float64. Bad lines raise UsageError naming file and line.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"{path}: cannot read point file ({getattr(e, 'strerror', None) or e})") from None
    pts: list[tuple[float, float]] = []
    for no, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [p for p in text.replace(",", " ").replace(";", " ").split() if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            if not pts and no == next(i for i, ln in enumerate(lines, 1) if ln.split("#", 1)[0].strip()):
                continue  # a CSV header line
            raise UsageError(f"{path}:{no}: expected two numbers 'u v', got {line.strip()!r}") from None
        if len(vals) != 2:
            raise UsageError(f"{path}:{no}: expected two numbers 'u v', got {len(vals)} values")
        pts.append((vals[0], vals[1]))
    if not pts:
        raise UsageError(f"{path}: no points (expected lines 'u v')")
    return np.asarray(pts, dtype=np.float64)


def write_points(path: str | Path, values: np.ndarray, header: str) -> None:
    """Write rows of numbers (N×2 or N×3) space-separated, NaN for unmapped points, atomically."""
    rows = [" ".join("nan" if not np.isfinite(x) else repr(float(x)) for x in row) for row in values]
    atomic_write_text(path, f"# {header}\n" + "\n".join(rows) + "\n")
