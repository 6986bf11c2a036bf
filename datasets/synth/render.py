"""Fisheye rendering with PyBullet's TinyRenderer: cube-map faces remapped through a camera model.

The fisheye image is assembled from up to six pinhole "faces" (front, right, left, down, up,
back; in practice 5 or fewer for a 170° lens). Everything that depends only on the camera is
computed once in :class:`FisheyeRenderer`: which face each fisheye pixel samples, each face's
cropped off-centre frustum (only the part of the face the image needs), its focal length (chosen
from the local sampling density of the fisheye, so faces are no larger than needed) and one
``cv2.remap`` map into an atlas of all faces. Each frame then costs one TinyRenderer call per
needed face plus one bilinear remap (colour) and one integer gather (segmentation, depth).

Convention: camera frame C is OpenCV's (x right, y down, z forward); ``T_W_C`` maps camera points
into the world; pixel-centre convention as :mod:`agilesight.calib.camera`. TinyRenderer's
half-pixel offset is corrected in :mod:`agilesight.datasets.synth.pinhole_gl`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agilesight.calib import Camera, FisheyeCamera, PinholeCamera
from agilesight.datasets.synth.pinhole_gl import depth_to_z, projection_matrix, view_matrix
from agilesight.errors import RenderError

__all__ = ["Face", "FisheyeRenderer", "Lighting", "RenderOutput", "render_pinhole"]

# Face name → rotation R_C_F (columns: the face camera's x, y, z axes in the fisheye camera frame).
_FACE_ROTATIONS: dict[str, np.ndarray] = {
    "front": np.eye(3),
    "right": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "left": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "down": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "back": np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
}


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer lighting of one frame (world-frame light direction, towards the light)."""

    direction: tuple[float, float, float] = (0.4, 0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.45
    specular: float = 0.05


@dataclass(frozen=True)
class Face:
    """One cube-map face: its rotation in the camera frame and its cropped pinhole intrinsics.

    Attributes:
        name: front, right, left, down, up or back.
        R_C_F: (3, 3) rotation of the face camera in the fisheye camera frame.
        camera: the face's (off-centre) pinhole camera.
        row0: first row of the face in the atlas.
    """

    name: str
    R_C_F: np.ndarray
    camera: PinholeCamera
    row0: int


@dataclass(frozen=True)
class RenderOutput:
    """One rendered frame.

    Attributes:
        image: (H, W, 3) uint8 RGB (black outside the image circle).
        seg: (H, W) int32 PyBullet body id per pixel (-1 background / outside the circle).
        distance: (H, W) float32 distance from the camera centre along each pixel's ray (metres;
            +inf where nothing was hit or outside the circle).
        inside: (H, W) bool, the pixels inside the image circle.
    """

    image: np.ndarray
    seg: np.ndarray
    distance: np.ndarray
    inside: np.ndarray


def _tiny():
    import pybullet as p

    return p


def _dominant_face(r: np.ndarray) -> np.ndarray:
    """Index (into :data:`_FACE_ROTATIONS`) of the face each ray ``r`` (N, 3) falls on: the
    dominant axis of the ray."""
    axes = {
        "front": r[:, 2],
        "right": r[:, 0],
        "left": -r[:, 0],
        "down": r[:, 1],
        "up": -r[:, 1],
        "back": -r[:, 2],
    }
    score = np.stack([axes[n] for n in _FACE_ROTATIONS], 1)
    return np.argmax(score, 1)


class FisheyeRenderer:
    """Renders a PyBullet scene through a :class:`FisheyeCamera` (or a :class:`PinholeCamera`).

    Args:
        camera: the camera model (424×400 T265 by default).
        quality: scale of the face resolutions relative to the fisheye's sampling density
            (1.0: a face pixel is no larger than a fisheye pixel for 85 % of the pixels).
        near, far: clipping distances (metres).
        margin: extra face pixels around each face's needed region (for bilinear sampling).
        percentile: which percentile of the per-pixel required focal lengths sizes a face (100:
            never coarser than the fisheye anywhere; lower values save pixels at the rim, where
            the fisheye samples tangentially densest).

    Attributes:
        faces: the faces rendered per frame (only those the image needs, each cropped).
        inside: (H, W) bool, the pixels with a valid ray.
    """

    def __init__(
        self,
        camera: Camera | None = None,
        quality: float = 1.0,
        near: float = 0.03,
        far: float = 80.0,
        margin: int = 2,
        percentile: float = 85.0,
    ) -> None:
        import cv2

        self.camera = camera if camera is not None else FisheyeCamera.t265()
        if quality <= 0:
            raise RenderError(f"quality must be positive, got {quality}")
        self.near, self.far = float(near), float(far)
        W, H = self.camera.width, self.camera.height
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        rays = self.camera.unproject(np.stack([u.ravel(), v.ravel()], 1))
        inside = np.isfinite(rays[:, 0])
        self.inside = inside.reshape(H, W)
        if not inside.any():
            raise RenderError("camera: no pixel of the image has a valid ray")
        r = np.where(inside[:, None], rays, 0.0)
        face_idx = _dominant_face(r)
        face_idx[~inside] = -1
        faces: list[Face] = []
        map_x = np.full(H * W, -10.0, np.float32)
        map_y = np.full(H * W, -10.0, np.float32)
        flat_idx = np.zeros(H * W, np.int64)
        dist_factor = np.zeros(H * W, np.float32)
        nearest: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        row0 = 0
        atlas_w = 0
        for fi, name in enumerate(_FACE_ROTATIONS):
            sel = np.nonzero(face_idx == fi)[0]
            if len(sel) == 0:
                continue
            face, uf, vf, z = self._face(name, sel, r, row0, quality, margin, percentile)
            w, h = face.camera.width, face.camera.height
            faces.append(face)
            map_x[sel] = uf
            map_y[sel] = vf + row0
            iu = np.clip(np.rint(uf).astype(np.int64), 0, w - 1)
            iv = np.clip(np.rint(vf).astype(np.int64), 0, h - 1) + row0
            nearest.append((sel, iu, iv))
            dist_factor[sel] = (1.0 / z).astype(np.float32)
            row0 += h
            atlas_w = max(atlas_w, w)
        self.faces: tuple[Face, ...] = tuple(faces)
        self.atlas_shape = (row0, atlas_w)
        for sel, iu, iv in nearest:
            flat_idx[sel] = iv * atlas_w + iu
        self._flat_idx = flat_idx.reshape(H, W)
        self._dist_factor = dist_factor.reshape(H, W)
        m1, m2 = cv2.convertMaps(map_x.reshape(H, W), map_y.reshape(H, W), cv2.CV_16SC2)
        self._map1, self._map2 = m1, m2
        self._mask3 = self.inside[..., None]
        self._atlas: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _face(
        self,
        name: str,
        sel: np.ndarray,
        r: np.ndarray,
        row0: int,
        quality: float,
        margin: int,
        percentile: float,
    ) -> tuple[Face, np.ndarray, np.ndarray, np.ndarray]:
        """Face ``name`` cropped to the rays ``r[sel]`` it serves, at row ``row0`` of the atlas:
        ``(face, u, v, z)`` with the rays' face pixel coordinates and depth (unit z in the face)."""
        R = _FACE_ROTATIONS[name]
        rf = r[sel] @ R  # rays in the face frame (R_C_F^T r)
        a = rf[:, 0] / rf[:, 2]
        b = rf[:, 1] / rf[:, 2]
        fa, fb = self._required_focal(sel, R, r, self.camera.width, self.camera.height, percentile)
        fa, fb = quality * fa, quality * fb
        a0, a1 = a.min(), a.max()
        b0, b1 = b.min(), b.max()
        w = int(np.ceil((a1 - a0) * fa)) + 1 + 2 * margin
        h = int(np.ceil((b1 - b0) * fb)) + 1 + 2 * margin
        cx = margin - a0 * fa
        cy = margin - b0 * fb
        cam = PinholeCamera(fa, fb, cx, cy, w, h)
        return Face(name, R, cam, row0), fa * a + cx, fb * b + cy, rf[:, 2]

    @staticmethod
    def _required_focal(
        sel: np.ndarray, R: np.ndarray, r: np.ndarray, W: int, H: int, percentile: float
    ) -> tuple[float, float]:
        """Face focal lengths (fa, fb) in px at which face pixels are no larger than fisheye pixels.

        The face's tangent-plane coordinates (a, b) are differentiated over the fisheye pixel grid:
        a changes by at most |∇a| per fisheye pixel, so a face with ``fa ≥ 1/|∇a|`` samples a at
        least as finely as the fisheye does (likewise b). The two axes are sized separately: at
        wide angles the fisheye samples tangentially denser than radially.
        """
        full = np.full((H * W, 3), np.nan)
        full[sel] = r[sel] @ R
        rf = full.reshape(H, W, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            a = rf[..., 0] / rf[..., 2]
            b = rf[..., 1] / rf[..., 2]
        out = []
        for c in (a, b):
            gu = c[:-1, 1:] - c[:-1, :-1]
            gv = c[1:, :-1] - c[:-1, :-1]
            g = np.hypot(gu, gv)
            g = g[np.isfinite(g) & (g > 0)]
            out.append(float(np.percentile(1.0 / g, percentile)) if len(g) else 50.0)
        return out[0], out[1]

    @property
    def face_pixels(self) -> int:
        """Total number of face pixels rendered per frame."""
        return int(sum(f.camera.width * f.camera.height for f in self.faces))

    def render(
        self,
        T_W_C: np.ndarray,
        client: int = 0,
        lighting: Lighting | None = None,
        shadow: bool = False,
        background_rgb: tuple[int, int, int] | None = None,
    ) -> RenderOutput:
        """Render the scene of PyBullet ``client`` seen from ``T_W_C`` (camera → world, 4×4).

        ``background_rgb`` fills the pixels where nothing was hit (TinyRenderer clears to white).
        """
        import cv2

        p = _tiny()
        lighting = lighting or Lighting()
        # Atlas buffers are reused between frames: every pixel the maps read is rewritten by its
        # face below, and the outputs are fresh arrays (remap, gathers).
        if self._atlas is None:
            Hh, Aw = self.atlas_shape
            self._atlas = (
                np.zeros((Hh, Aw, 3), np.uint8),
                np.full((Hh, Aw), np.inf, np.float32),
                np.full((Hh, Aw), -1, np.int32),
            )
        rgb, zbuf, seg = self._atlas
        T_W_C = np.asarray(T_W_C, dtype=float)
        for face in self.faces:
            T_W_F = T_W_C.copy()
            T_W_F[:3, :3] = T_W_C[:3, :3] @ face.R_C_F
            c = face.camera
            out = p.getCameraImage(
                c.width,
                c.height,
                view_matrix(T_W_F),
                projection_matrix(c.fx, c.fy, c.cx, c.cy, c.width, c.height, self.near, self.far),
                lightDirection=list(lighting.direction),
                lightColor=list(lighting.color),
                lightAmbientCoeff=lighting.ambient,
                lightDiffuseCoeff=lighting.diffuse,
                lightSpecularCoeff=lighting.specular,
                shadow=int(shadow),
                renderer=p.ER_TINY_RENDERER,
                physicsClientId=client,
            )
            r0 = face.row0
            px = np.asarray(out[2], dtype=np.uint8).reshape(c.height, c.width, 4)
            rgb[r0 : r0 + c.height, : c.width] = px[..., :3]
            d = np.asarray(out[3], dtype=np.float32).reshape(c.height, c.width)
            z = depth_to_z(d, self.near, self.far)
            z[d >= 1.0] = np.inf
            zbuf[r0 : r0 + c.height, : c.width] = z
            sf = np.asarray(out[4], dtype=np.int32).reshape(c.height, c.width)
            seg[r0 : r0 + c.height, : c.width] = sf
            if background_rgb is not None:
                rgb[r0 : r0 + c.height, : c.width][sf < 0] = background_rgb
        image = cv2.remap(rgb, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        image *= self._mask3
        seg_f = seg.reshape(-1)[self._flat_idx]
        seg_f[~self.inside] = -1
        dist = zbuf.reshape(-1)[self._flat_idx] * self._dist_factor
        dist[~self.inside] = np.inf
        return RenderOutput(image=image, seg=seg_f, distance=dist, inside=self.inside)


def render_pinhole(
    camera: PinholeCamera,
    T_W_C: np.ndarray,
    client: int = 0,
    lighting: Lighting | None = None,
    near: float = 0.03,
    far: float = 80.0,
    background_rgb: tuple[int, int, int] | None = None,
) -> np.ndarray:
    """One plain TinyRenderer render (H, W, 3 uint8 RGB) through a pinhole camera (the benchmark's
    anchor, and a reference for tests); ``background_rgb`` fills where nothing was hit."""
    p = _tiny()
    lighting = lighting or Lighting()
    c = camera
    out = p.getCameraImage(
        c.width,
        c.height,
        view_matrix(T_W_C),
        projection_matrix(c.fx, c.fy, c.cx, c.cy, c.width, c.height, near, far),
        lightDirection=list(lighting.direction),
        lightColor=list(lighting.color),
        lightAmbientCoeff=lighting.ambient,
        lightDiffuseCoeff=lighting.diffuse,
        lightSpecularCoeff=lighting.specular,
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    img = np.asarray(out[2], dtype=np.uint8).reshape(c.height, c.width, 4)[..., :3].copy()
    if background_rgb is not None:
        img[np.asarray(out[4]).reshape(c.height, c.width) < 0] = background_rgb
    return img
