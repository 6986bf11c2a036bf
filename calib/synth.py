"""Synthetic calibration views: checkerboards rendered through a camera model by exact inverse mapping.

Every output pixel is split into ``supersample × supersample`` sub-pixel samples; each sample's
ray comes from the camera's exact :meth:`unproject`, is intersected with the board plane, and
takes the reflectance of the board there; the samples are averaged (box-filter anti-aliasing).
The corner positions in the image are then known exactly: they are the camera's
:meth:`project` of the board's corners.

Corner noise (``corner_noise_px``): the printed pattern is warped so that each inner corner lands
at its exact projection plus a random offset ``δ`` with ``E|δ|² = σ²`` (per axis σ/√2), i.e. a
*2-D RMS* error of σ pixels — the same measure as the RMS reprojection error OpenCV and this
package report, so a perfect calibration of such views reports an RMS ≈ σ. The warp is a
bilinear displacement field over the corner grid (offsets mapped into board units through the
local Jacobian of the projection), so squares stay straight-edged patches and a corner detector
sees a clean X-junction at the offset position. The offset corners are the truth written beside
the images. Image noise (``image_noise``, grey levels), blur and exposure are separate options.

Convention: poses ``T_C_B`` map board points into the camera frame (OpenCV camera frame); pixel
coordinates follow the pixel-centre convention of :mod:`agilesight.calib.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agilesight.calib.board import CheckerBoard
from agilesight.calib.camera import Camera
from agilesight.errors import RenderError

__all__ = ["BoardView", "RenderSettings", "SubpixelRays", "render_view", "sample_board_poses", "synth_views"]


@dataclass(frozen=True)
class RenderSettings:
    """How views are rendered.

    Attributes:
        supersample: sub-pixel samples per axis (anti-aliasing), 4 → 16 samples per pixel.
        corner_noise_px: 2-D RMS offset of each corner in pixels (see module docstring).
        image_noise: standard deviation of additive Gaussian image noise, 8-bit grey levels.
        blur: random Gaussian blur per view (σ uniform in [0.3, 1.0] px) when True.
        exposure: random gain (0.55–1.3) and gamma (0.8–1.25) per view when True.
    """

    supersample: int = 4
    corner_noise_px: float = 0.0
    image_noise: float = 0.0
    blur: bool = False
    exposure: bool = False


@dataclass
class BoardView:
    """One rendered view.

    Attributes:
        image: (H, W) uint8 mono image.
        T_C_B: (4, 4) board pose in the camera frame.
        corners_px: (cols·rows, 2) true corner pixels as rendered (with the corner noise).
        corners_px_ideal: (cols·rows, 2) exact projections of the board's corners.
        blur_sigma, gain, gamma: the per-view image effects used.
    """

    image: np.ndarray
    T_C_B: np.ndarray
    corners_px: np.ndarray
    corners_px_ideal: np.ndarray
    blur_sigma: float = 0.0
    gain: float = 1.0
    gamma: float = 1.0
    meta: dict = field(default_factory=dict)


class SubpixelRays:
    """The unit rays of every sub-pixel sample of a camera, computed once and reused per view.

    ``rays``: (3, H, W, S²) float32 (x, y, z components first, for fast matrix products; NaN
    outside the image circle).
    """

    def __init__(self, camera: Camera, supersample: int = 4) -> None:
        if supersample < 1:
            raise RenderError(f"supersample must be ≥ 1, got {supersample}")
        S = int(supersample)
        off = (np.arange(S) + 0.5) / S - 0.5
        v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
        du, dv = np.meshgrid(off, off)
        uu = (u[:, :, None] + du.ravel()[None, None, :]).ravel()
        vv = (v[:, :, None] + dv.ravel()[None, None, :]).ravel()
        rays = np.empty((3, uu.size), dtype=np.float32)
        chunk = 1 << 20
        for a in range(0, uu.size, chunk):
            uv = np.stack([uu[a : a + chunk], vv[a : a + chunk]], 1)
            rays[:, a : a + chunk] = camera.unproject(uv).T
        self.camera = camera
        self.supersample = S
        self.rays = rays.reshape(3, camera.height, camera.width, S * S)
        #: (H, W) float32 fraction of each pixel's samples inside the image circle.
        self.coverage = np.isfinite(self.rays[0]).mean(axis=2).astype(np.float32)


def _rot_from_normal(n: np.ndarray, spin: float) -> np.ndarray:
    """Rotation whose third column is unit vector ``n``, spun by ``spin`` about it."""
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    c, s = np.cos(spin), np.sin(spin)
    return np.stack([c * x + s * y, -s * x + c * y, n], axis=1)


def _outline(board: CheckerBoard, per_side: int = 12, grow: float | None = None) -> np.ndarray:
    """Points along the squared area's outline grown by ``grow`` metres (default half the margin), N×3."""
    x0, x1, y0, y1 = board.extent()
    m = board.margin * board.square * 0.5 if grow is None else grow
    x0, x1, y0, y1 = x0 - m, x1 + m, y0 - m, y1 + m
    t = np.linspace(0, 1, per_side)
    xs = np.concatenate([x0 + (x1 - x0) * t, np.full_like(t, x1), x1 - (x1 - x0) * t, np.full_like(t, x0)])
    ys = np.concatenate([np.full_like(t, y0), y0 + (y1 - y0) * t, np.full_like(t, y1), y1 - (y1 - y0) * t])
    return np.stack([xs, ys, np.zeros_like(xs)], axis=1)


def _corner_jacobians(
    camera: Camera, board: CheckerBoard, T_C_B: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Corner pixels (N×2) and d(u, v)/d(x_B, y_B) (N×2×2) at the corners."""
    R, t = T_C_B[:3, :3], T_C_B[:3, 3]
    P = board.object_points() @ R.T + t
    uv, J = camera.project_jacobian(P)
    return uv, J @ R[:, :2]


def _pose_ok(camera: Camera, board: CheckerBoard, T_C_B: np.ndarray, min_square_px: float) -> bool:
    R, t = T_C_B[:3, :3], T_C_B[:3, 3]
    outline = _outline(board) @ R.T + t
    if not camera.visible(outline, margin=2.0).all():
        return False
    P = board.object_points() @ R.T + t
    if not camera.visible(P, margin=4.0).all():
        return False
    # The printed side faces the camera and is not seen too obliquely.
    n = R[:, 2]
    cosang = (P / np.linalg.norm(P, axis=1, keepdims=True)) @ n
    if cosang.min() < np.cos(np.deg2rad(70.0)):
        return False
    _, Jb = _corner_jacobians(camera, board, T_C_B)
    sv = np.linalg.svd(Jb, compute_uv=False)  # (N, 2) stretch of the board in px per metre
    return bool(sv[:, 1].min() * board.square >= min_square_px)


def sample_board_poses(
    camera: Camera,
    board: CheckerBoard,
    n: int,
    rng: np.random.Generator,
    distance: tuple[float, float] | None = None,
    max_tilt_deg: float = 50.0,
    min_square_px: float = 6.0,
) -> list[np.ndarray]:
    """``n`` random board poses ``T_C_B`` (4×4) that keep the whole board in view.

    Coverage: view ``i`` aims the board centre at an off-axis angle drawn from the ``i``-th of ``n``
    equal-area rings of the usable image disc (so the views reach the rim), at a random azimuth;
    the board is tilted up to ``max_tilt_deg`` from facing the camera and spun at random.
    ``distance`` (metres) defaults to a range that makes the board fill 1/8…1/2 of the image.
    """
    if n < 1:
        raise RenderError(f"--views must be ≥ 1, got {n}")
    pinhole_fov: float = np.arctan2(camera.width / 2, camera.fx)
    fov = float(getattr(camera, "theta_max", pinhole_fov))
    theta_lim = min(fov * 0.97, np.deg2rad(88.0))
    size = np.hypot(board.cols + 1, board.rows + 1) * board.square
    f = 0.5 * (camera.fx + camera.fy)
    if distance is None:
        # Board diagonal spanning 35 … 85 % of the smaller image side at the centre.
        side = min(camera.width, camera.height)
        distance = (size * f / (0.85 * side), size * f / (0.35 * side))
    centre_B = board.centre()
    poses: list[np.ndarray] = []
    order = rng.permutation(n)
    for i in range(n):
        ring = order[i]
        for attempt in range(4000):
            shrink = 1.0 - min(attempt / 3000, 0.9)  # fall back towards the centre if the rim is hard
            u = (ring + rng.uniform()) / n
            theta = theta_lim * shrink * np.sqrt(u)
            phi = rng.uniform(-np.pi, np.pi)
            ray = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
            d = rng.uniform(*distance) * (1.0 if theta < 0.8 else rng.uniform(0.6, 1.0))
            tilt = np.deg2rad(rng.uniform(0, max_tilt_deg))
            tdir = rng.uniform(-np.pi, np.pi)
            a = np.array([1.0, 0.0, 0.0]) if abs(ray[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            e1 = np.cross(ray, a)
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(ray, e1)
            normal = np.cos(tilt) * ray + np.sin(tilt) * (np.cos(tdir) * e1 + np.sin(tdir) * e2)
            R = _rot_from_normal(normal, rng.uniform(-np.pi, np.pi))
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = d * ray - R @ centre_B
            if _pose_ok(camera, board, T, min_square_px):
                poses.append(T)
                break
        else:
            raise RenderError(
                f"no board pose keeps {board.spec} fully in view of a {camera.width}×{camera.height} "
                "camera with squares ≥ {min_square_px:g} px: use a smaller board or larger squares"
            )
    return poses


def _board_box(camera: Camera, board: CheckerBoard, T_C_B: np.ndarray) -> tuple[int, int, int, int]:
    """Pixel box (u0, u1, v0, v1), end-exclusive, holding the printed board; the whole image if unsure."""
    R, t = T_C_B[:3, :3], T_C_B[:3, 3]
    pts = _outline(board, 40, grow=board.margin * board.square)
    P = pts @ R.T + t
    if not camera.valid(P).all():
        return 0, camera.width, 0, camera.height
    uv = camera.project(P)
    u0 = int(np.clip(np.floor(uv[:, 0].min()) - 3, 0, camera.width))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + 4, 0, camera.width))
    v0 = int(np.clip(np.floor(uv[:, 1].min()) - 3, 0, camera.height))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + 4, 0, camera.height))
    return u0, u1, v0, v1


def _displacement_grid(
    camera: Camera, board: CheckerBoard, T_C_B: np.ndarray, sigma_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Per-corner offsets in board units (rows, cols, 2) giving a 2-D RMS of ``sigma_px`` in the image."""
    delta = rng.normal(0.0, sigma_px / np.sqrt(2.0), (board.n_corners, 2))
    _, Jb = _corner_jacobians(camera, board, T_C_B)
    d_board = np.linalg.solve(Jb, delta[:, :, None])[:, :, 0]
    return d_board.reshape(board.rows, board.cols, 2)


def _bilinear(grid: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear interpolation of grid (rows, cols, 2) at fractional indices, clamped at the edges."""
    rows, cols = grid.shape[:2]
    gx = np.clip(gx, 0.0, cols - 1.0)
    gy = np.clip(gy, 0.0, rows - 1.0)
    i0 = np.minimum(gx.astype(np.intp), cols - 2)
    j0 = np.minimum(gy.astype(np.intp), rows - 2)
    fx = (gx - i0).astype(grid.dtype)[:, None]
    fy = (gy - j0).astype(grid.dtype)[:, None]
    g = grid.reshape(-1, 2)
    k = j0 * cols + i0
    top = g[k] * (1 - fx) + g[k + 1] * fx
    bot = g[k + cols] * (1 - fx) + g[k + cols + 1] * fx
    out = top * (1 - fy) + bot * fy
    return out[:, 0], out[:, 1]


def render_view(
    rays: SubpixelRays,
    board: CheckerBoard,
    T_C_B: np.ndarray,
    rng: np.random.Generator,
    settings: RenderSettings = RenderSettings(),
) -> BoardView:
    """Render one checkerboard view (see the module docstring for the method and conventions)."""
    import cv2

    cam = rays.camera
    S2 = rays.supersample**2
    R, t = T_C_B[:3, :3], T_C_B[:3, 3]
    n, r1, r2 = R[:, 2], R[:, 0], R[:, 1]

    # Scene radiance: dark squares, white paper, a grey background with a gentle gradient.
    dark, white = 0.07, 0.88
    bg_level = rng.uniform(0.3, 0.6)
    bg_grad = rng.uniform(-0.15, 0.15, 2)
    vv, uu = np.mgrid[0 : cam.height, 0 : cam.width]
    bg = (bg_level + bg_grad[0] * (uu / cam.width - 0.5) + bg_grad[1] * (vv / cam.height - 0.5)).astype(
        np.float32
    )
    img = bg * rays.coverage  # beyond the image circle no light arrives

    # Only the pixels whose box can hold the board are traced sample by sample.
    u0, u1, v0, v1 = _board_box(cam, board, T_C_B)
    sub = rays.rays[:, v0:v1, u0:u1].reshape(3, -1)
    dots = np.stack([n, r1, r2]).astype(np.float32) @ sub  # (3, M)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.float32(n @ t) / dots[0]
        xb = lam * dots[1] - np.float32(r1 @ t)
        yb = lam * dots[2] - np.float32(r2 @ t)
    # Samples that land on the printed board (with room for the corner-noise warp).
    x0, x1, y0, y1 = board.extent()
    pad = (board.margin + 0.5) * board.square
    on = np.isfinite(lam) & (lam > 0)
    on &= (xb >= x0 - pad) & (xb < x1 + pad) & (yb >= y0 - pad) & (yb < y1 + pad)
    xo, yo = xb[on], yb[on]

    ideal_uv = cam.project(board.object_points() @ R.T + t)
    corners = ideal_uv
    if settings.corner_noise_px > 0:
        grid = _displacement_grid(cam, board, T_C_B, settings.corner_noise_px, rng)
        s = board.square
        dx, dy = _bilinear(grid.astype(np.float32), xo / np.float32(s), yo / np.float32(s))
        xo = xo - dx
        yo = yo - dy
        # True offset corners: p with p - d(p) = c (fixed point; d is tiny and smooth).
        c = board.object_points()[:, :2]
        p = c.copy()
        for _ in range(5):
            ddx, ddy = _bilinear(grid, p[:, 0] / s, p[:, 1] / s)
            p = c + np.stack([ddx, ddy], axis=1)
        P = np.concatenate([p, np.zeros((len(p), 1))], axis=1) @ R.T + t
        corners = cam.project(P)

    refl = board.colour(xo, yo)
    h, w = v1 - v0, u1 - u0
    val = np.broadcast_to(bg[v0:v1, u0:u1, None], (h, w, S2)).reshape(-1).copy()
    val[on] = np.where(np.isnan(refl), val[on], dark + (white - dark) * np.nan_to_num(refl))
    val[np.isnan(sub[0])] = 0.0
    img[v0:v1, u0:u1] = val.reshape(h, w, S2).mean(axis=2)

    gain, gamma, blur_sigma = 1.0, 1.0, 0.0
    if settings.exposure:
        gain, gamma = rng.uniform(0.55, 1.3), rng.uniform(0.8, 1.25)
        img = np.clip(img * gain, 0, 1) ** gamma
    if settings.blur:
        blur_sigma = float(rng.uniform(0.3, 1.0))
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img = img * 255.0
    if settings.image_noise > 0:
        img = img + rng.normal(0.0, settings.image_noise, img.shape)
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return BoardView(image, T_C_B.copy(), corners, ideal_uv, blur_sigma, float(gain), float(gamma))


def synth_views(
    camera: Camera,
    board: CheckerBoard,
    n: int,
    rng: np.random.Generator,
    settings: RenderSettings = RenderSettings(),
    progress=None,
) -> list[BoardView]:
    """Sample ``n`` covering poses and render them (``progress``: optional iterable wrapper)."""
    poses = sample_board_poses(camera, board, n, rng)
    rays = SubpixelRays(camera, settings.supersample)
    it = poses if progress is None else progress(poses)
    return [render_view(rays, board, T, rng, settings) for T in it]
