"""Domain randomisation: scenes, camera poses, lighting and image effects sampled from a Generator.

Every function takes a ``numpy.random.Generator`` and nothing else random, so a seed replays the
same scene bit for bit. :func:`sample_layout` draws what stays fixed over a short sequence
(objects, colours, textures, room, lighting); :func:`sample_camera_pose` draws one frame's camera.

Convention: world z up; camera poses ``T_W_C`` with the OpenCV camera frame; the camera is
mounted forward-looking on a body whose attitude is yaw·pitch·roll (roll and pitch up to ±35°).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.datasets.synth.render import Lighting
from agilesight.datasets.synth.scene import (
    Appearance,
    CylinderObject,
    Distractor,
    Environment,
    GateObject,
    SceneSpec,
    TextureSpec,
)
from agilesight.errors import UsageError
from agilesight.geometry import R_B_C_FORWARD, make_T, rot_z
from agilesight.objects import CylinderSpec, GateSpec

__all__ = [
    "ImageEffects",
    "Layout",
    "RandomizationConfig",
    "apply_effects",
    "sample_camera_pose",
    "sample_effects",
    "sample_layout",
    "texture_photos",
]

_TEXTURE_KINDS = ("plain", "checker", "stripes", "grid", "gradient", "noise")


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the randomisation (metres, radians)."""

    max_gates: int = 3
    max_cylinders: int = 3
    min_distance: float = 0.5
    max_distance: float = 12.0
    max_roll: float = np.deg2rad(35.0)
    max_pitch: float = np.deg2rad(35.0)
    gate_sizes: tuple[float, ...] = (1.5,)
    bar_width: tuple[float, float] = (0.06, 0.2)
    bar_depth: tuple[float, float] = (0.02, 0.05)
    max_distractors: int = 4
    #: relative weight of non-square frames (hard negatives) among the distractors (box 0.35,
    #: sphere 0.2, column 0.3)
    frame_weight: float = 0.15
    p_walls: float = 0.5
    p_blur: float = 0.25
    p_noise: float = 0.5
    p_defocus: float = 0.5
    p_vignette: float = 0.5
    #: photographs (image files) to texture walls, floor, distractors and gates with; none: only
    #: procedural textures (and the random stream of the sets rendered without photos)
    textures: tuple[str, ...] = ()
    #: probability that a surface is photo-textured when ``textures`` is given
    p_photo: float = 0.5


@dataclass(frozen=True)
class Layout:
    """What stays fixed over a sequence: the scene, the lighting, the camera's start."""

    scene: SceneSpec
    lighting: Lighting
    cam_xy: np.ndarray
    cam_z: float
    cam_yaw: float
    cam_velocity: np.ndarray


@dataclass(frozen=True)
class ImageEffects:
    """Per-frame image effects: exposure gain and gamma, motion blur (length px, angle rad),
    Gaussian sensor noise (σ grey levels), lens defocus (Gaussian σ px) and vignetting (relative
    fall-off at the image circle's rim, ``1 − vignette·(r/R)²``)."""

    gain: float = 1.0
    gamma: float = 1.0
    blur_px: float = 0.0
    blur_angle: float = 0.0
    noise_sigma: float = 0.0
    defocus_sigma: float = 0.0
    vignette: float = 0.0


_PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: the photographs among scikit-image's bundled images (``skimage/data``), not its charts and masks
SKIMAGE_PHOTOS = (
    "astronaut.png", "brick.png", "camera.png", "cell.png", "chelsea.png", "clock_motion.png",
    "coffee.png", "coins.png", "grass.png", "gravel.png", "hubble_deep_field.jpg", "ihc.png",
    "microaneurysms.png", "moon.png", "motorcycle_left.png", "motorcycle_right.png", "page.png",
    "retina.jpg", "rocket.jpg", "text.png",
)  # fmt: skip


def texture_photos(source: str) -> tuple[str, ...]:
    """The photo files of ``--textures SOURCE``: a folder's images (sorted, each checked to read)
    or, for ``skimage``, the photographs scikit-image ships. UsageError naming the folder or file."""
    import cv2

    if source == "skimage":
        spec = importlib.util.find_spec("skimage")
        if spec is None or not spec.submodule_search_locations:
            raise UsageError("--textures skimage: scikit-image is not installed (pip install scikit-image)")
        folder = Path(next(iter(spec.submodule_search_locations))) / "data"
        files = [folder / n for n in SKIMAGE_PHOTOS if (folder / n).is_file()]
        if not files:
            raise UsageError(f"--textures skimage: no photographs in {folder}")
    else:
        folder = Path(source)
        if not folder.is_dir():
            raise UsageError(f"{folder}: --textures: not a folder")
        files = sorted(f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in _PHOTO_SUFFIXES)
        if not files:
            raise UsageError(f"{folder}: --textures: no images ({', '.join(_PHOTO_SUFFIXES)}) in this folder")
    for f in files:  # by the file's header: each photo is decoded once, when a scene first uses it
        if not cv2.haveImageReader(str(f)):
            raise UsageError(f"{f}: --textures: not an image OpenCV can read")
    return tuple(str(f.resolve()) for f in files)


def random_color(rng: np.random.Generator) -> tuple[int, int, int]:
    return tuple(int(v) for v in rng.integers(0, 256, 3))  # type: ignore[return-value]


def random_appearance(
    rng: np.random.Generator, p_texture: float = 0.5, cfg: RandomizationConfig | None = None
) -> Appearance:
    tex: TextureSpec | None
    if cfg is not None and cfg.textures and rng.random() < cfg.p_photo:
        tex = TextureSpec(
            kind="photo",
            path=cfg.textures[int(rng.integers(0, len(cfg.textures)))],
            seed=int(rng.integers(0, 2**31)),
            size=256,
        )
        g = float(rng.uniform(0.6, 1.0))
        return Appearance(rgba=(g, g, g, 1.0), texture=tex)
    if rng.random() < p_texture:
        tex = TextureSpec(
            kind=str(rng.choice(_TEXTURE_KINDS)),
            color_a=random_color(rng),
            color_b=random_color(rng),
            scale=int(rng.integers(2, 17)),
            seed=int(rng.integers(0, 2**31)),
        )
        rgba = (1.0, 1.0, 1.0, 1.0)
    else:
        tex = None
        c = rng.random(3)
        rgba = (float(c[0]), float(c[1]), float(c[2]), 1.0)
    return Appearance(rgba=rgba, texture=tex)


def _distance(rng: np.random.Generator, cfg: RandomizationConfig) -> float:
    # Biased towards nearer objects: most training signal is in the 1–6 m range.
    u = rng.random() ** 1.6
    return float(cfg.min_distance + (cfg.max_distance - cfg.min_distance) * u)


def sample_layout(rng: np.random.Generator, cfg: RandomizationConfig | None = None) -> Layout:
    """A random scene around a camera start (0–3 gates, 0–3 cylinders, distractors, room)."""
    cfg = cfg or RandomizationConfig()
    cam_xy = rng.uniform(-3.0, 3.0, 2)
    cam_z = float(rng.uniform(0.4, 2.5))
    cam_yaw = float(rng.uniform(-np.pi, np.pi))
    n_g = int(rng.integers(0, cfg.max_gates + 1))
    n_c = int(rng.integers(0, cfg.max_cylinders + 1))
    placed: list[np.ndarray] = []
    gates = [_sample_gate(rng, cfg, i, cam_xy, cam_yaw, placed) for i in range(n_g)]
    cylinders = [_sample_cylinder(rng, cfg, i, cam_xy, cam_yaw, placed) for i in range(n_c)]
    distractors = _sample_distractors(rng, cfg, cam_xy, placed)
    env = _sample_environment(rng, cfg)
    lighting = _sample_lighting(rng)
    vel = rng.normal(0, 0.8, 3) * [1.0, 1.0, 0.3]
    scene = SceneSpec(tuple(gates), tuple(cylinders), tuple(distractors), env)
    return Layout(scene, lighting, cam_xy, cam_z, cam_yaw, vel)


def _place(
    rng: np.random.Generator,
    cfg: RandomizationConfig,
    cam_xy: np.ndarray,
    cam_yaw: float,
    placed: list[np.ndarray],
    min_sep: float,
) -> np.ndarray:
    """A ground position in front of the camera (mostly), ``min_sep`` from those ``placed`` when
    30 tries find one; appended to ``placed``."""
    for _ in range(30):
        d = _distance(rng, cfg)
        az = rng.uniform(-1.4, 1.4) if rng.random() < 0.85 else rng.uniform(-np.pi, np.pi)
        xy = cam_xy + d * np.array([np.cos(cam_yaw + az), np.sin(cam_yaw + az)])
        if all(np.linalg.norm(xy - q) >= min_sep for q in placed):
            break
    placed.append(xy)
    return xy


def _sample_gate(
    rng: np.random.Generator,
    cfg: RandomizationConfig,
    i: int,
    cam_xy: np.ndarray,
    cam_yaw: float,
    placed: list[np.ndarray],
) -> GateObject:
    """Gate ``i``: size and bars, a place, a height, a yaw mostly facing the camera."""
    size = float(rng.choice(cfg.gate_sizes))
    spec = GateSpec(
        size=size, bar_width=float(rng.uniform(*cfg.bar_width)), depth=float(rng.uniform(*cfg.bar_depth))
    )
    xy = _place(rng, cfg, cam_xy, cam_yaw, placed, 1.2)
    zmin = size / 2 + spec.bar_width + 0.02
    z = float(rng.uniform(zmin, zmin + 1.6))
    to_cam = cam_xy - xy
    yaw = float(np.arctan2(to_cam[1], to_cam[0]))
    yaw += rng.uniform(-1.2, 1.2) if rng.random() < 0.85 else rng.uniform(-np.pi, np.pi)
    return GateObject(
        name=f"gate_{i + 1}",
        T_W_O=make_T(rot_z(yaw), [xy[0], xy[1], z]),
        spec=spec,
        appearance=random_appearance(rng, 0.4, cfg),
        stand=bool(rng.random() < 0.5),
    )


def _sample_cylinder(
    rng: np.random.Generator,
    cfg: RandomizationConfig,
    i: int,
    cam_xy: np.ndarray,
    cam_yaw: float,
    placed: list[np.ndarray],
) -> CylinderObject:
    """Cylinder ``i``: a place, on the floor or raised."""
    xy = _place(rng, cfg, cam_xy, cam_yaw, placed, 0.5)
    z = 0.0 if rng.random() < 0.6 else float(rng.uniform(0.0, 1.8))
    return CylinderObject(
        name=f"cylinder_{i + 1}",
        T_W_O=make_T(np.eye(3), [xy[0], xy[1], z]),
        spec=CylinderSpec(),
        appearance=random_appearance(rng, 0.4),
    )


def _sample_distractors(
    rng: np.random.Generator, cfg: RandomizationConfig, cam_xy: np.ndarray, placed: list[np.ndarray]
) -> list[Distractor]:
    """Boxes, spheres, columns and non-square frames, some between the camera and an object."""
    distractors = []
    w = np.array([0.35, 0.2, 0.3, cfg.frame_weight])
    kind_p = w / w.sum()  # the default weights sum to exactly 1: sets rendered before are unchanged
    for _ in range(int(rng.integers(0, cfg.max_distractors + 1))):
        kind = str(rng.choice(["box", "sphere", "column", "frame"], p=kind_p))
        if rng.random() < 0.3 and placed:
            # An occluder between the camera and one of the objects.
            q = placed[int(rng.integers(0, len(placed)))]
            xy = cam_xy + (q - cam_xy) * rng.uniform(0.3, 0.8) + rng.normal(0, 0.3, 2)
        else:
            d = float(rng.uniform(1.0, 15.0))
            az = rng.uniform(-np.pi, np.pi)
            xy = cam_xy + d * np.array([np.cos(az), np.sin(az)])
        he = tuple(float(v) for v in rng.uniform(0.1, 0.6, 3))
        if kind == "column":
            he = (float(rng.uniform(0.15, 0.4)), 0.0, float(rng.uniform(0.5, 2.0)))
        if kind == "frame":  # a hard negative: a clearly non-square frame
            a = float(rng.uniform(0.3, 0.9))
            ratio = float(rng.uniform(1.8, 3.0))
            he = (0.02, a * ratio, a) if rng.random() < 0.5 else (0.02, a, a * ratio)
        zc = he[2] if kind != "sphere" else float(rng.uniform(he[0], 2.5))
        if kind == "frame":
            zc = he[2] + 0.1 + float(rng.uniform(0.0, 0.8))
        R = rot_z(float(rng.uniform(-np.pi, np.pi)))
        T = make_T(R, [xy[0], xy[1], zc])
        distractors.append(Distractor(kind, T, he, random_appearance(rng, 0.6, cfg)))  # type: ignore[arg-type]
    return distractors


def _sample_environment(rng: np.random.Generator, cfg: RandomizationConfig) -> Environment:
    """Floor, walls (or none), room size and sky colour."""
    walls = bool(rng.random() < cfg.p_walls)
    return Environment(
        floor=random_appearance(rng, 0.85, cfg),
        floor_tile_m=float(rng.uniform(0.5, 4.0)),
        walls=walls,
        wall=random_appearance(rng, 0.7, cfg),
        room_size=float(rng.uniform(20.0, 40.0)),
        wall_height=float(rng.uniform(3.0, 8.0)),
        sky_rgb=random_color(rng),
    )


def _sample_lighting(rng: np.random.Generator) -> Lighting:
    """A light from above at a random direction, tint and strengths."""
    light_dir = rng.normal(size=3)
    light_dir[2] = abs(light_dir[2]) + 0.3
    tint = 1.0 - 0.25 * rng.random(3)
    return Lighting(
        direction=tuple(float(v) for v in light_dir),  # type: ignore[arg-type]
        color=tuple(float(v) for v in tint),  # type: ignore[arg-type]
        ambient=float(rng.uniform(0.3, 0.8)),
        diffuse=float(rng.uniform(0.2, 0.7)),
        specular=float(rng.uniform(0.0, 0.3)),
    )


def sample_camera_pose(
    rng: np.random.Generator,
    layout: Layout,
    frame: int,
    cfg: RandomizationConfig | None = None,
    dt: float = 0.25,
) -> np.ndarray:
    """Camera pose ``T_W_C`` of frame ``frame`` of a sequence: the start moved along the layout's
    velocity, random yaw jitter, pitch and roll up to the configured limits."""
    cfg = cfg or RandomizationConfig()
    p = np.array([*layout.cam_xy, layout.cam_z]) + layout.cam_velocity * dt * frame
    p[2] = float(np.clip(p[2], 0.25, 3.0))
    yaw = layout.cam_yaw + rng.normal(0, 0.15)
    big = rng.random() < 0.5
    pitch = rng.uniform(-cfg.max_pitch, cfg.max_pitch) * (1.0 if big else 0.4)
    roll = rng.uniform(-cfg.max_roll, cfg.max_roll) * (1.0 if big else 0.4)
    R_W_B = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return make_T(R_W_B @ R_B_C_FORWARD, p)


def sample_effects(rng: np.random.Generator, cfg: RandomizationConfig | None = None) -> ImageEffects:
    """Exposure, blur and noise of one frame."""
    cfg = cfg or RandomizationConfig()
    gain = float(np.exp(rng.normal(0, 0.25)))
    gamma = float(np.exp(rng.normal(0, 0.15)))
    blur = float(rng.uniform(1.0, 6.0)) if rng.random() < cfg.p_blur else 0.0
    ang = float(rng.uniform(0, np.pi))
    noise = float(rng.uniform(1.0, 6.0)) if rng.random() < cfg.p_noise else 0.0
    defocus = float(rng.uniform(0.3, 1.0)) if rng.random() < cfg.p_defocus else 0.0
    vignette = float(rng.uniform(0.1, 0.6)) if rng.random() < cfg.p_vignette else 0.0
    return ImageEffects(gain, gamma, blur, ang, noise, defocus, vignette)


def apply_effects(
    image: np.ndarray, fx: ImageEffects, rng: np.random.Generator, mask: np.ndarray
) -> np.ndarray:
    """Apply exposure (gain, gamma), motion blur and sensor noise to an RGB or grey uint8 image;
    pixels outside ``mask`` (the image circle) stay black. Noise is one grey-level field added to
    every channel (luminance noise)."""
    import cv2

    img = image
    if fx.gain != 1.0 or fx.gamma != 1.0:
        lut = np.clip(np.arange(256) / 255.0 * fx.gain, 0.0, 1.0) ** fx.gamma
        img = cv2.LUT(img, np.rint(lut * 255.0).astype(np.uint8))
    if fx.blur_px >= 1.0:
        n = int(np.ceil(fx.blur_px)) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = np.cos(fx.blur_angle), np.sin(fx.blur_angle)
        for t in np.linspace(-fx.blur_px / 2, fx.blur_px / 2, 4 * n):
            k[int(round(c + t * dy)), int(round(c + t * dx))] += 1.0
        k /= k.sum()
        img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
    if fx.defocus_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), fx.defocus_sigma)
    if fx.vignette > 0:
        H, W = img.shape[:2]
        ys, xs = np.nonzero(mask)
        cy, cx = (ys.mean(), xs.mean()) if len(ys) else ((H - 1) / 2, (W - 1) / 2)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = (xx - np.float32(cx)) ** 2 + (yy - np.float32(cy)) ** 2
        r2 /= max(float(r2[mask].max()) if len(ys) else float(r2.max()), 1.0)
        gain_map = np.float32(1.0) - np.float32(fx.vignette) * r2
        if img.ndim == 3:
            gain_map = cv2.merge([gain_map] * img.shape[2])
        img = cv2.multiply(img, gain_map, dtype=cv2.CV_8U)
    if fx.noise_sigma > 0:
        # OpenCV's generator (fast), seeded from ``rng`` so the noise replays from the seed.
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        noise: np.ndarray = np.empty(img.shape[:2], np.float32)
        cv2.randn(noise, 0.0, float(fx.noise_sigma))  # type: ignore[call-overload]  # OpenCV takes scalar mean and std
        if img.ndim == 3:
            noise = cv2.merge([noise] * img.shape[2])
        img = cv2.add(img, noise, dtype=cv2.CV_8U)  # saturating, rounded
    else:
        img = img.copy() if img is image else img
    m = mask if img.ndim == 2 else mask[..., None]
    img *= m
    return img
