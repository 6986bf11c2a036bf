"""Scene descriptions (plain frozen dataclasses) and their PyBullet realisation.

A :class:`SceneSpec` says what is in a scene: gates, cylinders, distractors, floor, walls, sky and
lighting, each with its pose and appearance. :class:`PyBulletScene` owns one PyBullet DIRECT client
and builds a spec into it deterministically (same spec → same body ids, same pixels), reusing the
built scene when only object poses change between frames.

Convention: poses ``T_W_O`` map object points into the world (z up). Gate frame: centre of the
opening, x along the normal, z up. Cylinder frame: base centre, z up. Colours are RGBA in [0, 1].
"""

from __future__ import annotations

import functools
import hashlib
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.datasets.synth.meshes import frame_boxes, gate_boxes, write_tiled_quad
from agilesight.errors import RenderError
from agilesight.geometry import make_T
from agilesight.objects import CylinderSpec, GateSpec

__all__ = [
    "Appearance",
    "CylinderObject",
    "Distractor",
    "Environment",
    "GateObject",
    "PyBulletScene",
    "SceneSpec",
    "TextureSpec",
    "make_texture",
]


@dataclass(frozen=True)
class TextureSpec:
    """A texture: ``kind`` in plain, checker, stripes, noise, grid, gradient (procedural, in
    ``color_a``/``color_b``), or photo (a crop of the image file ``path`` drawn from ``seed``)."""

    kind: str = "plain"
    color_a: tuple[int, int, int] = (255, 255, 255)
    color_b: tuple[int, int, int] = (0, 0, 0)
    scale: int = 8
    seed: int = 0
    size: int = 64
    path: str = ""


@dataclass(frozen=True)
class Appearance:
    """Colour (RGBA tint, multiplied with the texture) and texture of a body."""

    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    texture: TextureSpec | None = None


@dataclass(frozen=True)
class GateObject:
    """A square gate (labelled, class 0); ``stand`` adds an unlabelled post down to the floor."""

    name: str
    T_W_O: np.ndarray
    spec: GateSpec = field(default_factory=GateSpec)
    appearance: Appearance = field(default_factory=Appearance)
    stand: bool = False


@dataclass(frozen=True)
class CylinderObject:
    """A vertical cylinder obstacle (labelled, class 1); origin at the base centre."""

    name: str
    T_W_O: np.ndarray
    spec: CylinderSpec = field(default_factory=CylinderSpec)
    appearance: Appearance = field(default_factory=Appearance)


@dataclass(frozen=True)
class Distractor:
    """An unlabelled object: ``kind`` box (half extents), sphere (radius = half_extents[0]) or
    column (a thick cylinder: radius = half_extents[0], half length = half_extents[2]) or frame
    (a rectangular, non-square frame: half depth, half opening width, half opening height); the
    origin is the shape's centre."""

    kind: str
    T_W_O: np.ndarray
    half_extents: tuple[float, float, float]
    appearance: Appearance = field(default_factory=Appearance)


@dataclass(frozen=True)
class Environment:
    """Floor, optional walls (a square room of side ``room_size`` and height ``wall_height``) and
    the sky colour (RGB 0–255) that fills the background."""

    floor: Appearance = field(default_factory=Appearance)
    floor_tile_m: float = 2.0
    walls: bool = False
    wall: Appearance = field(default_factory=Appearance)
    room_size: float = 30.0
    wall_height: float = 6.0
    sky_rgb: tuple[int, int, int] = (200, 210, 225)
    floor_z: float = 0.0


@dataclass(frozen=True)
class SceneSpec:
    """Everything in a scene; poses may change per frame (see :meth:`with_poses`)."""

    gates: tuple[GateObject, ...] = ()
    cylinders: tuple[CylinderObject, ...] = ()
    distractors: tuple[Distractor, ...] = ()
    environment: Environment = field(default_factory=Environment)

    def layout_key(self) -> str:
        """A digest of everything but the object poses (equal keys → the same built bodies)."""
        h = hashlib.sha1()
        for g in self.gates:
            h.update(repr((g.name, g.spec, g.appearance, g.stand)).encode())
        for c in self.cylinders:
            h.update(repr((c.name, c.spec, c.appearance)).encode())
        for d in self.distractors:
            h.update(repr((d.kind, d.half_extents, d.appearance, np.round(d.T_W_O, 9).tobytes())).encode())
        h.update(repr(self.environment).encode())
        return h.hexdigest()

    def labelled(self) -> list[GateObject | CylinderObject]:
        """The labelled objects, gates first, in spec order."""
        return [*self.gates, *self.cylinders]


def make_texture(spec: TextureSpec) -> np.ndarray:
    """The texture image (size × size × 3 uint8 RGB) of a :class:`TextureSpec` (deterministic)."""
    n = int(spec.size)
    if spec.kind == "photo":
        return _photo_crop(spec.path, spec.seed, n)
    a = np.array(spec.color_a, dtype=float)
    b = np.array(spec.color_b, dtype=float)
    yy, xx = np.mgrid[0:n, 0:n]
    s = max(int(spec.scale), 1)
    if spec.kind == "plain":
        t: np.ndarray = np.zeros((n, n))
    elif spec.kind == "checker":
        t = ((xx // s + yy // s) % 2).astype(float)
    elif spec.kind == "stripes":
        t = ((xx // s) % 2).astype(float)
    elif spec.kind == "grid":
        t = ((xx % s == 0) | (yy % s == 0)).astype(float)
    elif spec.kind == "gradient":
        t = xx / max(n - 1, 1)
    elif spec.kind == "noise":
        rng = np.random.default_rng(spec.seed)
        coarse = rng.random((max(n // s, 2), max(n // s, 2)))
        import cv2

        t = cv2.resize(coarse, (n, n), interpolation=cv2.INTER_LINEAR)
        t = 0.7 * t + 0.3 * rng.random((n, n))
    else:
        raise RenderError(
            f"texture kind {spec.kind!r} unknown (plain, checker, stripes, grid, gradient, noise, photo)"
        )
    img = a[None, None] * (1 - t[..., None]) + b[None, None] * t[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=64)
def _photo(path: str) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None or min(img.shape[:2]) < 8:
        raise RenderError(f"{path}: not an image OpenCV can read (a texture photo)")
    return img[..., ::-1].copy()


def _photo_crop(path: str, seed: int, n: int) -> np.ndarray:
    """A square crop (¼ to all of the short side, anywhere, a quarter turn or mirrored at random)
    of the photo at ``path``, resampled to ``n`` × ``n`` RGB; deterministic in ``seed``."""
    import cv2

    img = _photo(path)
    rng = np.random.default_rng(seed)
    h, w = img.shape[:2]
    side = max(int(min(h, w) * rng.uniform(0.25, 1.0)), 8)
    y = int(rng.integers(0, h - side + 1))
    x = int(rng.integers(0, w - side + 1))
    crop = np.rot90(img[y : y + side, x : x + side], int(rng.integers(0, 4)))
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    return cv2.resize(np.ascontiguousarray(crop), (n, n), interpolation=cv2.INTER_AREA)


class PyBulletScene:
    """One PyBullet DIRECT client holding a built :class:`SceneSpec`.

    ``body_names`` maps PyBullet body ids to the labelled objects' names after :meth:`build`.
    Use as a context manager or call :meth:`close`.
    """

    def __init__(self) -> None:
        import pybullet as p

        self._p = p
        self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise RenderError("could not start a PyBullet DIRECT client")
        self._tmp = tempfile.TemporaryDirectory(prefix="agilesight_synth_")
        self.folder = Path(self._tmp.name)
        self._key: str | None = None
        self.body_of: dict[str, int] = {}
        self.body_names: dict[int, str] = {}
        self.spec: SceneSpec | None = None
        self._stand_of: dict[str, tuple[int, float]] = {}

    def __enter__(self) -> PyBulletScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the client and remove the temporary mesh/texture files."""
        if self.client >= 0:
            try:
                self._p.disconnect(self.client)
            except Exception:  # noqa: BLE001 - already gone
                pass
            self.client = -1
        self._tmp.cleanup()

    # ------------------------------------------------------------------ building
    def _texture_id(self, spec: TextureSpec | None, cache: dict) -> int:
        if spec is None:
            spec = TextureSpec()
        if spec in cache:
            return cache[spec]
        import cv2

        digest = hashlib.sha1(repr(spec).encode()).hexdigest()[:16]
        path = self.folder / f"tex_{digest}.png"
        if not path.exists():
            cv2.imwrite(str(path), make_texture(spec)[..., ::-1])
        tid = self._p.loadTexture(str(path), physicsClientId=self.client)
        cache[spec] = tid
        return tid

    def _paint(self, body: int, app: Appearance, cache: dict) -> None:
        tid = self._texture_id(app.texture, cache)
        self._p.changeVisualShape(
            body, -1, rgbaColor=list(app.rgba), textureUniqueId=tid, physicsClientId=self.client
        )

    def _body(self, visual: int, T: np.ndarray) -> int:
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        return self._p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=visual,
            basePosition=T[:3, 3].tolist(),
            baseOrientation=q.tolist(),
            physicsClientId=self.client,
        )

    def build(self, spec: SceneSpec) -> None:
        """Make the client hold ``spec``: rebuilt from scratch when its layout changed, else only
        the labelled objects are moved to their new poses."""
        key = spec.layout_key()
        if key == self._key and self.spec is not None:
            self.set_poses(spec)
            self.spec = spec
            return
        p, cid = self._p, self.client
        p.resetSimulation(physicsClientId=cid)
        cache: dict = {}
        self.body_of, self.body_names = {}, {}
        self._stand_of = {}
        env = spec.environment
        # Floor (and walls): tiled quads.
        L = env.room_size if env.walls else 200.0
        quad = write_tiled_quad(self.folder, L / max(env.floor_tile_m, 1e-3))
        vf = p.createVisualShape(
            p.GEOM_MESH, fileName=str(quad), meshScale=[L / 2, L / 2, 1.0], physicsClientId=cid
        )
        floor = self._body(vf, make_T(np.eye(3), [0.0, 0.0, env.floor_z]))
        self._paint(floor, env.floor, cache)
        if env.walls:
            hw = env.wall_height / 2
            wquad = write_tiled_quad(self.folder, 4.0)
            vw = p.createVisualShape(
                p.GEOM_MESH, fileName=str(wquad), meshScale=[L / 2, hw, 1.0], physicsClientId=cid
            )
            for yaw in (0.0, np.pi / 2, np.pi, 3 * np.pi / 2):
                # Quad normal (+z local) must face the room centre; quad y local = world up.
                n = -np.array([np.cos(yaw), np.sin(yaw), 0.0])
                yv = np.array([0.0, 0.0, 1.0])
                xv = np.cross(yv, n)
                R = np.stack([xv, yv, n], 1)
                T = make_T(R, -n * L / 2 + [0.0, 0.0, env.floor_z + hw])
                self._paint(self._body(vw, T), env.wall, cache)
        for d in spec.distractors:
            he = list(d.half_extents)
            if d.kind == "box":
                v = p.createVisualShape(p.GEOM_BOX, halfExtents=he, physicsClientId=cid)
            elif d.kind == "sphere":
                v = p.createVisualShape(p.GEOM_SPHERE, radius=he[0], physicsClientId=cid)
            elif d.kind == "column":
                v = p.createVisualShape(p.GEOM_CYLINDER, radius=he[0], length=2 * he[2], physicsClientId=cid)
            elif d.kind == "frame":
                half, centres = frame_boxes(he[1], he[2], 0.08, 2 * he[0])
                v = p.createVisualShapeArray(
                    [p.GEOM_BOX] * 4, halfExtents=half, visualFramePositions=centres, physicsClientId=cid
                )
            else:
                raise RenderError(f"distractor kind {d.kind!r} unknown (box, sphere, column, frame)")
            self._paint(self._body(v, d.T_W_O), d.appearance, cache)
        for g in spec.gates:
            half, centres = gate_boxes(g.spec)
            v = p.createVisualShapeArray(
                [p.GEOM_BOX] * 4, halfExtents=half, visualFramePositions=centres, physicsClientId=cid
            )
            b = self._body(v, g.T_W_O)
            self._paint(b, g.appearance, cache)
            self._register(g.name, b)
            if g.stand:
                self._add_stand(g, env.floor_z, cache)
        for c in spec.cylinders:
            v = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=c.spec.diameter / 2,
                length=c.spec.length,
                visualFramePosition=[0.0, 0.0, c.spec.length / 2],
                physicsClientId=cid,
            )
            b = self._body(v, c.T_W_O)
            self._paint(b, c.appearance, cache)
            self._register(c.name, b)
        self._key = key
        self.spec = spec

    def _register(self, name: str, body: int) -> None:
        if name in self.body_of:
            raise RenderError(f"scene: object name {name!r} used twice")
        self.body_of[name] = body
        self.body_names[body] = name

    @staticmethod
    def _stand_pose(g: GateObject, floor_z: float) -> tuple[np.ndarray, float]:
        bottom = g.T_W_O[:3, 3] - g.T_W_O[:3, 2] * (g.spec.size / 2 + g.spec.bar_width)
        h = float(bottom[2] - floor_z)
        return make_T(np.eye(3), [bottom[0], bottom[1], floor_z + h / 2]), h

    def _add_stand(self, g: GateObject, floor_z: float, cache: dict) -> None:
        T, h = self._stand_pose(g, floor_z)
        if h <= 0.05:
            return
        v = self._p.createVisualShape(
            self._p.GEOM_BOX, halfExtents=[0.02, 0.02, h / 2], physicsClientId=self.client
        )
        b = self._body(v, T)
        self._paint(b, g.appearance, cache)
        self._stand_of[g.name] = (b, h)

    def set_poses(self, spec: SceneSpec) -> None:
        """Move the labelled objects of the built scene to the poses in ``spec``."""
        for o in spec.labelled():
            b = self.body_of.get(o.name)
            if b is None:
                raise RenderError(f"scene: object {o.name!r} is not in the built scene")
            q = Rotation.from_matrix(o.T_W_O[:3, :3]).as_quat()
            self._p.resetBasePositionAndOrientation(
                b, o.T_W_O[:3, 3].tolist(), q.tolist(), physicsClientId=self.client
            )
            if o.name in self._stand_of and isinstance(o, GateObject):
                sb, h0 = self._stand_of[o.name]
                T, h = self._stand_pose(o, spec.environment.floor_z)
                if abs(h - h0) > 1e-6:
                    raise RenderError(f"scene: gate {o.name!r} with a stand must not change height")
                self._p.resetBasePositionAndOrientation(
                    sb, T[:3, 3].tolist(), [0.0, 0.0, 0.0, 1.0], physicsClientId=self.client
                )
