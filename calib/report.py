"""Calibration report: a coverage image of the detected corners, JSON and Markdown.

Convention: the coverage image is the calibrated camera's size, BGR; used corners are dots
coloured per view, corners dropped as outliers red crosses, the image circle (fisheye) a grey
ring. ``coverage`` is the fraction of the camera's valid pixels (image circle ∩ image) inside the
union of the used views' board outlines.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilesight.calib.board import CheckerBoard
from agilesight.calib.calibrate import CalibrationResult, ViewResult
from agilesight.calib.camera import Camera, FisheyeCamera
from agilesight.fileio import atomic_write_bytes, atomic_write_text, json_dumps

__all__ = ["coverage", "coverage_image", "report_markdown", "write_report"]


def _outline_px(view: ViewResult, board: CheckerBoard, cam: Camera) -> np.ndarray:
    """Outline of the corner grid of a view in pixels (projected, so curved), (M, 2) int32."""
    c, r = board.cols - 1, board.rows - 1
    t = np.linspace(0, 1, 20)
    edge = np.concatenate(
        [
            np.stack([t * c, np.zeros_like(t)], 1),
            np.stack([np.full_like(t, c), t * r], 1),
            np.stack([(1 - t) * c, np.full_like(t, r)], 1),
            np.stack([np.zeros_like(t), (1 - t) * r], 1),
        ]
    )
    P = np.concatenate([edge * board.square, np.zeros((len(edge), 1))], 1)
    uv = cam.project(P @ view.T_C_B[:3, :3].T + view.T_C_B[:3, 3])
    return np.round(uv).astype(np.int32)


def coverage(result: CalibrationResult, board: CheckerBoard) -> float:
    """Fraction of the valid image area covered by the used views' boards (0…1)."""
    import cv2

    cam = result.camera
    mask = np.zeros((cam.height, cam.width), np.uint8)
    for v in result.views:
        poly = _outline_px(v, board, cam)
        if np.isfinite(poly).all():
            cv2.fillPoly(mask, [poly.reshape(-1, 1, 2)], 1)
    valid = cam.image_circle_mask() if isinstance(cam, FisheyeCamera) else np.ones_like(mask, bool)
    return float((mask.astype(bool) & valid).sum() / max(valid.sum(), 1))


def coverage_image(result: CalibrationResult, board: CheckerBoard) -> np.ndarray:
    """(H, W, 3) uint8 BGR picture of every detected corner (see the module docstring)."""
    import cv2

    cam = result.camera
    img = np.full((cam.height, cam.width, 3), 24, np.uint8)
    if isinstance(cam, FisheyeCamera):
        edge = cv2.morphologyEx(cam.image_circle_mask().astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3)))
        img[edge.astype(bool)] = (110, 110, 110)
    n = max(len(result.views), 1)
    for i, v in enumerate(result.views):
        hue = int(180 * i / n)
        colour = cv2.cvtColor(np.array([[[hue, 220, 255]]], dtype=np.uint8), cv2.COLOR_HSV2BGR)[0, 0].tolist()
        poly = _outline_px(v, board, cam)
        cv2.polylines(img, [poly.reshape(-1, 1, 2)], True, [c // 3 for c in colour], 1, cv2.LINE_AA)
        uv = board.object_points()[v.ids] @ v.T_C_B[:3, :3].T + v.T_C_B[:3, 3]
        pts = cam.project(uv) + v.residuals  # the detected corners
        for u, w in pts:
            cv2.circle(img, (int(round(u)), int(round(w))), 1, colour, -1, cv2.LINE_AA)
    for v in result.views:
        for u, w in v.dropped.reshape(-1, 2):
            cv2.drawMarker(img, (int(round(u)), int(round(w))), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 5, 1)
    return img


def report_markdown(d: dict) -> str:
    """Markdown report from the report dictionary (:func:`write_report`'s JSON)."""
    lines = [
        "# Camera calibration report",
        "",
        f"- images: `{d.get('images_dir', '')}` ({d.get('images', 0)} images), board `{d.get('board', '')}`",
        f"- model: **{d['model']}**, {d['width']}×{d['height']}",
        f"- RMS reprojection error: **{d['rms']:.4f} px** (2-D RMS over {d['corners_used']} corners)",
        f"- views used: {d['views_used']}, rejected: {d['views_rejected']}, "
        f"outlier corners dropped: {d['corners_rejected']}, rounds: {d['rounds']}",
        f"- coverage of the valid image area: {100 * d.get('coverage', float('nan')):.1f} %",
        "",
        "| parameter | value | std |",
        "| --- | --- | --- |",
    ]
    names = ["fx", "fy", "cx", "cy"]
    values = [d["fx"], d["fy"], d["cx"], d["cy"]]
    for i, k in enumerate(d.get("k", [])):
        names.append(f"k{i + 1}")
        values.append(k)
    for n, v in zip(names, values, strict=True):
        lines.append(f"| {n} | {v:.6g} | {d['std'].get(n, float('nan')):.3g} |")
    lines += [
        "",
        "![coverage](coverage.png)",
        "",
        "## Views used",
        "",
        "| image | RMS px | corners | outliers |",
    ]
    lines.append("| --- | --- | --- | --- |")
    for v in d["views"]:
        lines.append(f"| {v['image']} | {v['rms']:.4f} | {v['corners']} | {v['outliers']} |")
    if d["rejected"]:
        lines += ["", "## Views rejected", "", "| image | reason |", "| --- | --- |"]
        lines += [f"| {r['image']} | {r['reason']} |" for r in d["rejected"]]
    return "\n".join(lines) + "\n"


def write_report(
    out_dir: str | Path,
    summary: dict,
    result: CalibrationResult,
    board: CheckerBoard,
) -> list[Path]:
    """Write ``report.json``, ``report.md`` and ``coverage.png`` into ``out_dir`` (atomically)."""
    import cv2

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", coverage_image(result, board))
    if not ok:  # pragma: no cover - encoding a valid uint8 image does not fail
        raise RuntimeError("PNG encoding failed")
    atomic_write_bytes(out / "coverage.png", png.tobytes())
    atomic_write_text(out / "report.json", json_dumps(summary) + "\n")
    atomic_write_text(out / "report.md", report_markdown(summary))
    return [out / "coverage.png", out / "report.json", out / "report.md"]
