"""Camera models: Kannala-Brandt fisheye (OpenCV ``cv2.fisheye``, 4 coefficients) and pinhole.

Convention: camera frame C is OpenCV's (x right, y down, z forward); pixel coordinates follow
OpenCV's pixel-centre convention: the centre of the top-left pixel is (0, 0), so the image spans
[-0.5, width - 0.5] × [-0.5, height - 0.5]. Scaling an image by ``s`` therefore maps a pixel
coordinate ``u`` to ``s·(u + 0.5) − 0.5`` (``fx' = s·fx``, ``cx' = s·(cx + 0.5) − 0.5``); see
:meth:`FisheyeCamera.scaled`.

Kannala-Brandt projection of a point (x, y, z): ``θ = atan2(√(x²+y²), z)``,
``θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``, ``u = fx · θd · x/ρ + cx``,
``v = fy · θd · y/ρ + cy``. For z > 0 this is exactly what ``cv2.fisheye.projectPoints``
computes (with zero skew); unlike OpenCV, it is also defined for rays beyond 90°. The formulas
live once, in :mod:`agilesight.calib.kb4`; :class:`FisheyeCamera` calls them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, cast, runtime_checkable

import numpy as np

from agilesight.calib import formats, kb4
from agilesight.calib.formats import CameraSpec
from agilesight.errors import CameraFileError

__all__ = [
    "Camera",
    "FisheyeCamera",
    "PinholeCamera",
    "camera_from_camera_info",
    "camera_from_dict",
    "camera_from_spec",
    "loads_camera",
    "read_camera",
]

# T265 fisheye 1 factory calibration at 848×800 (librealsense #3621).
_T265_FULL: dict[str, Any] = dict(
    fx=286.22,
    fy=287.48,
    cx=419.47,
    cy=386.98,
    k=(-0.00435, 0.03713, -0.03554, 0.00577),
    width=848,
    height=800,
)


def _as_points(P: np.ndarray, dim: int, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim == 1 and P.shape[0] == dim:
        P = P[None]
    if P.ndim != 2 or P.shape[1] != dim:
        raise ValueError(f"{name} must be N×{dim}, got shape {P.shape}")
    return P


def _set_intrinsics(cam: Any, names: tuple[str, ...]) -> None:
    """Make a frozen camera's ``names`` floats, refusing non-finite ones and focal lengths ≤ 0."""
    for name in names:
        v = float(getattr(cam, name))
        if not np.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
        object.__setattr__(cam, name, v)
    if cam.fx <= 0 or cam.fy <= 0:
        raise ValueError(f"fx and fy must be positive, got {cam.fx}, {cam.fy}")


@runtime_checkable
class Camera(Protocol):
    """What the solvers, renderer labels, trackers and datasets use of a camera model.

    :class:`FisheyeCamera` and :class:`PinholeCamera` derive from it and inherit :meth:`in_image`,
    :meth:`save` and :meth:`load`; any other class with these members is a ``Camera`` too (also for
    ``isinstance``). Pixel and frame conventions: see the module docstring.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix."""
        ...

    def scaled(self, s: float) -> Camera:
        """The same camera for an image resized by ``s`` (pixel-centre convention)."""
        ...

    def project(self, P_C: np.ndarray) -> np.ndarray:
        """Pixels (N×2) of camera-frame points (N×3); NaN where the model has no projection."""
        ...

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit rays (N×3) in the camera frame for pixels (N×2); NaN where the model has none."""
        ...

    def valid(self, P_C: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask of the camera-frame points the model can project."""
        ...

    def visible(self, P_C: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean (N,) mask of the valid points whose projection lands inside the image."""
        ...

    def project_jacobian(self, P_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N×2) and the Jacobian d(u, v)/d(x, y, z) (N×2×3) of the projection."""
        ...

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean (N,) mask of pixel coordinates inside the image (pixel-centre convention)."""
        uv = _as_points(uv, 2, "uv")
        lo = -0.5 + margin
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= lo)
            & (uv[:, 1] >= lo)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )

    def save(self, path: str | Path, fmt: str = "agilesight") -> None:
        """Write the camera file (``fmt``: agilesight, kalibr, opencv or ros)."""
        formats.write_camera(self, path, fmt)

    @staticmethod
    def load(path: str | Path) -> Camera:
        """Read any camera file agilesight knows (format detected from content)."""
        return read_camera(path)


@dataclass(frozen=True)
class FisheyeCamera(Camera):
    """Kannala-Brandt fisheye camera, numerically identical to OpenCV's ``cv2.fisheye`` model.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel-centre convention, see module docstring).
        k: the 4 distortion coefficients (k1, k2, k3, k4).
        width, height: image size in pixels.
        max_fov: full field-of-view limit in radians (default 170°: the T265 lens sees about 163° ± 5°); rays
            beyond it, or beyond the angle where the distortion polynomial stops increasing,
            are invalid.
    """

    #: the camera files' name of the model (the agilesight schema's ``model``)
    model: ClassVar[str] = "kb4"
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float]
    width: int
    height: int
    max_fov: float = field(default=np.deg2rad(170.0))

    def __post_init__(self) -> None:
        k = tuple(float(v) for v in np.asarray(self.k, dtype=float).reshape(-1))
        if len(k) != 4:
            raise ValueError(f"k must have 4 coefficients, got {len(k)}")
        object.__setattr__(self, "k", k)
        _set_intrinsics(self, ("fx", "fy", "cx", "cy", "max_fov"))
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"width and height must be positive, got {self.width}×{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        params = np.array([self.fx, self.fy, self.cx, self.cy, *k])
        params.flags.writeable = False
        object.__setattr__(self, "_kb4", params)
        object.__setattr__(self, "_theta_max", kb4.theta_max(k, min(self.max_fov / 2, np.pi)))

    # ------------------------------------------------------------------ presets and scaling
    @classmethod
    def t265(cls, scale: float = 0.5) -> FisheyeCamera:
        """The RealSense T265 fisheye-1 factory model, scaled (default: half resolution 424×400)."""
        return cls(**_T265_FULL).scaled(scale)

    def scaled(self, s: float) -> FisheyeCamera:
        """The same camera for an image resized by ``s`` (pixel-centre convention).

        ``fx' = s·fx``, ``cx' = s·(cx + 0.5) − 0.5``, size rounded to the nearest pixel.
        """
        return FisheyeCamera(
            fx=self.fx * s,
            fy=self.fy * s,
            cx=s * (self.cx + 0.5) - 0.5,
            cy=s * (self.cy + 0.5) - 0.5,
            k=self.k,
            width=round(self.width * s),
            height=round(self.height * s),
            max_fov=self.max_fov,
        )

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        """Distortion coefficients as OpenCV wants them, shape (4, 1)."""
        return np.asarray(self.k, dtype=float).reshape(4, 1)

    @property
    def theta_max(self) -> float:
        """Largest valid angle off the optical axis (radians)."""
        return self._theta_max  # type: ignore[attr-defined]

    @property
    def kb4_params(self) -> np.ndarray:
        """``[fx, fy, cx, cy, k1, k2, k3, k4]`` (8,) read-only: the ``params`` of :mod:`.kb4`."""
        return self._kb4  # type: ignore[attr-defined]

    @property
    def theta_d_max(self) -> float:
        """``θd(θ_max)``: the radius of the image circle in normalised (``(u − cx)/fx``) units."""
        return float(kb4.distortion(self.theta_max, *self.k)[0])

    # ------------------------------------------------------------------ projection
    def project(self, P_C: np.ndarray) -> np.ndarray:
        """Project camera-frame points (N×3) to pixels (N×2).

        Points at the camera centre, on the backward optical axis or non-finite give NaN. Use
        :meth:`valid` to know which rays are inside the model's field of view.
        """
        return kb4.project(self._kb4, _as_points(P_C, 3, "P_C"))  # type: ignore[attr-defined]

    def valid(self, P_C: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask: the ray of each point lies within the model's field of view."""
        P = _as_points(P_C, 3, "P_C")
        theta = np.arctan2(np.hypot(P[:, 0], P[:, 1]), P[:, 2])
        return np.isfinite(P).all(axis=1) & (theta <= self.theta_max) & (np.linalg.norm(P, axis=1) > 0)

    def visible(self, P_C: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Points in the field of view whose projection lands inside the image."""
        return self.valid(P_C) & self.in_image(self.project(P_C), margin)

    def project_jacobian(self, P_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N×2) and the Jacobian d(u, v)/d(x, y, z) (N×2×3) of the projection."""
        rows = kb4.project_jacobian(self._kb4, _as_points(P_C, 3, "P_C"))  # type: ignore[attr-defined]
        return rows[:, :2].copy(), rows[:, 2:].reshape(-1, 2, 3)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit rays (N×3) in the camera frame for pixels (N×2), by Newton inversion of θd(θ).

        Pixels outside the image circle (θd beyond θd(θ_max)) give NaN rays.
        """
        return kb4.unproject(self._kb4, self.theta_max, _as_points(uv, 2, "uv"))  # type: ignore[attr-defined]

    def image_circle_mask(self) -> np.ndarray:
        """Boolean (height, width) mask of pixels whose ray is within the field of view."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        rays = self.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
        return np.isfinite(rays[:, 0]).reshape(self.height, self.width)


@dataclass(frozen=True)
class PinholeCamera(Camera):
    """Plain pinhole camera without distortion (same conventions as :class:`FisheyeCamera`)."""

    model: ClassVar[str] = "pinhole"
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        _set_intrinsics(self, ("fx", "fy", "cx", "cy"))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov: float) -> PinholeCamera:
        """Centred pinhole camera with horizontal field of view ``hfov`` radians."""
        f = (width / 2) / np.tan(hfov / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, width, height)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, s: float) -> PinholeCamera:
        """The same camera for an image resized by ``s`` (pixel-centre convention)."""
        return PinholeCamera(
            self.fx * s,
            self.fy * s,
            s * (self.cx + 0.5) - 0.5,
            s * (self.cy + 0.5) - 0.5,
            round(self.width * s),
            round(self.height * s),
        )

    def project(self, P_C: np.ndarray) -> np.ndarray:
        """Project camera-frame points (N×3, z > 0 for meaningful results) to pixels (N×2)."""
        P = _as_points(P_C, 3, "P_C")
        with np.errstate(invalid="ignore", divide="ignore"):
            uv = np.stack([self.fx * P[:, 0] / P[:, 2] + self.cx, self.fy * P[:, 1] / P[:, 2] + self.cy], 1)
        uv[P[:, 2] <= 0] = np.nan
        return uv

    def valid(self, P_C: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask: points in front of the camera."""
        P = _as_points(P_C, 3, "P_C")
        return np.isfinite(P).all(axis=1) & (P[:, 2] > 0)

    def visible(self, P_C: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Points in front of the camera whose projection lands inside the image."""
        return self.valid(P_C) & self.in_image(self.project(P_C), margin)

    def project_jacobian(self, P_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N×2) and d(u, v)/d(x, y, z) (N×2×3)."""
        P = _as_points(P_C, 3, "P_C")
        x, y, z = P.T
        J = np.zeros((len(P), 2, 3))
        J[:, 0, 0] = self.fx / z
        J[:, 0, 2] = -self.fx * x / z**2
        J[:, 1, 1] = self.fy / z
        J[:, 1, 2] = -self.fy * y / z**2
        return self.project(P), J

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit rays (N×3) for pixels (N×2)."""
        uv = _as_points(uv, 2, "uv")
        r = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))], 1)
        return r / np.linalg.norm(r, axis=1, keepdims=True)


def camera_from_spec(spec: CameraSpec, source: str = "<dict>") -> Camera:
    """The camera of a camera file's numbers (:mod:`agilesight.calib.formats`); a CameraFileError naming
    ``source`` and the field when the model refuses them (e.g. a focal length ≤ 0)."""
    try:
        if spec.model == "kb4":
            k = cast("tuple[float, float, float, float]", spec.k)  # the model checks that there are 4
            return FisheyeCamera(spec.fx, spec.fy, spec.cx, spec.cy, k, spec.width, spec.height)
        return PinholeCamera(spec.fx, spec.fy, spec.cx, spec.cy, spec.width, spec.height)
    except ValueError as e:
        where = f"{source}: field '{spec.field}'" if spec.field is not None else source
        raise CameraFileError(f"{where}: {e}") from None


def read_camera(path: str | Path, camera: str | None = None) -> Camera:
    """Read a camera file in any format :mod:`agilesight.calib.formats` knows (detected from its
    content; ``camera``: the entry of a Kalibr camchain, default ``cam0``)."""
    return camera_from_spec(formats.read_spec(path, camera), str(path))


def loads_camera(text: str, source: str = "<string>", camera: str | None = None) -> Camera:
    """The camera of the text of a camera file (see :func:`read_camera`)."""
    return camera_from_spec(formats.loads_spec(text, source, camera), source)


def camera_from_dict(d: dict, source: str = "<dict>") -> Camera:
    """The camera of an agilesight schema dictionary; errors name the source and field."""
    return camera_from_spec(formats.spec_from_dict(d, source), source)


def camera_from_camera_info(info: dict, source: str = "<CameraInfo>") -> Camera:
    """The camera of a ROS CameraInfo message's fields (by the rules of
    :func:`agilesight.calib.formats.spec_from_camera_info`: equidistant as KB4, plumb_bob zeros as a pinhole,
    realsense-ros's ``plumb_bob`` T265 as equidistant)."""
    return camera_from_spec(formats.spec_from_camera_info(info, source), source)
