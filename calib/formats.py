"""Camera files: agilesight's own YAML, Kalibr camchain, OpenCV FileStorage YAML, ROS camera_info.

:func:`read_spec` reads the numbers of any of them (the format detected from the file's content),
:func:`agilesight.calib.camera.read_camera` the camera; :func:`write_camera` writes any of
them (``fmt``: ``agilesight``, ``kalibr``, ``opencv``, ``ros``) atomically.

agilesight schema (``model: kb4`` or ``model: pinhole``)::

    model: kb4            # Kannala-Brandt, 4 coefficients (OpenCV cv2.fisheye)
    width: 424
    height: 400
    fx: 143.11
    fy: 143.74
    cx: 209.485           # pixel-centre convention: the top-left pixel's centre is (0, 0)
    cy: 193.24
    k: [-0.00435, 0.03713, -0.03554, 0.00577]

Kalibr camchain (``pinhole-equi``; a camchain holds ``cam0:``, ``cam1:`` …, a bare camera block
is accepted too)::

    cam0:
      camera_model: pinhole
      distortion_model: equidistant          # pinhole cameras: radtan [0, 0, 0, 0] (or none)
      distortion_coeffs: [k1, k2, k3, k4]
      intrinsics: [fu, fv, pu, pv]
      resolution: [width, height]

OpenCV FileStorage YAML (as ``cv2.FileStorage`` writes it: ``%YAML:1.0`` / ``%YAML 1.2`` header,
``!!opencv-matrix`` nodes): ``camera_matrix`` 3×3, ``distortion_coefficients`` (4 values =
fisheye), ``image_width``, ``image_height`` and ``distortion_model: fisheye`` (also read:
``fisheye_model: 1``, ``equidistant``, ``kannala_brandt``; the key names of OpenCV's calibration
sample, ``Camera_Matrix`` …, are matched case-insensitively). Without a model key, 4 coefficients
mean fisheye; 5 or more mean radial-tangential, read as a pinhole camera only when all are zero.

ROS ``camera_info`` YAML (camera_calibration_parsers layout: ``image_width``, ``image_height``,
``camera_name``, ``camera_matrix: {rows, cols, data}``, ``distortion_model: equidistant``,
``distortion_coefficients: {rows, cols, data}``, ``rectification_matrix``,
``projection_matrix``; a ``CameraInfo`` message dump with ``width``/``height``/``K``/``D`` in ROS 1
or ROS 2 spelling is read too).

Decision on ``plumb_bob``: realsense-ros labels the T265's Kannala-Brandt model ``plumb_bob``
(realsense-ros #679, fixed by #1225) and publishes ``D = [k1, k2, k3, k4, 0]``. A ``plumb_bob``
file is read as equidistant when it is a T265's: it has 4 coefficients, or 5 with the fifth
exactly 0, **and** its camera name / frame id mentions ``fisheye`` or ``t265`` or its image size
is a T265's (848×800, or 424×400). Any other ``plumb_bob`` file is read as a pinhole camera when
its coefficients are all zero and refused otherwise (agilesight has no radial-tangential model).

Convention: all four formats share OpenCV's pixel-centre convention (the top-left pixel's centre
is (0, 0)), so the numbers are copied unchanged; Kalibr's ``pu, pv`` are OpenCV's ``cx, cy``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import yaml

from agilesight.errors import CameraFileError
from agilesight.fileio import atomic_write_text

if TYPE_CHECKING:
    from agilesight.calib.camera import Camera, FisheyeCamera

__all__ = [
    "FORMATS",
    "CameraSpec",
    "camera_info_fields",
    "camera_to_dict",
    "detect_format",
    "dumps_camera",
    "loads_spec",
    "read_spec",
    "spec_from_camera_info",
    "spec_from_dict",
    "write_camera",
]

#: The formats :func:`write_camera` writes (and :func:`read_spec` detects).
FORMATS: tuple[str, ...] = ("agilesight", "kalibr", "opencv", "ros")

_FISHEYE_NAMES = ("equidistant", "fisheye", "kannala_brandt", "kannala-brandt", "kb4", "equi")
_RADTAN_NAMES = ("plumb_bob", "radtan", "radial-tangential", "rational_polynomial")
_T265_SIZES = ((848, 800), (424, 400))


@dataclass(frozen=True)
class CameraSpec:
    """The numbers of a camera file, read and checked but not yet a camera:
    :func:`agilesight.calib.camera.camera_from_spec` builds the ``model``'s class from them (``kb4``:
    :class:`~agilesight.calib.camera.FisheyeCamera`, ``pinhole``:
    :class:`~agilesight.calib.camera.PinholeCamera`). ``field`` names the file's field the numbers
    came from, for the error when the camera refuses them (None: the agilesight schema's fields)."""

    model: str
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, ...]
    width: int
    height: int
    field: str | None = None


def _kb4(cam: Camera) -> bool:
    """Whether ``cam`` is a Kannala-Brandt camera (its ``model``, as the agilesight schema names it)."""
    return getattr(cam, "model", None) == "kb4"


def _coefficients(cam: Camera) -> list[float]:
    return [float(v) for v in cast("FisheyeCamera", cam).k]


# ---------------------------------------------------------------------------------- agilesight
def camera_to_dict(cam: Camera) -> dict:
    """agilesight schema dictionary of a camera."""
    model = getattr(cam, "model", None)
    if model not in ("kb4", "pinhole"):
        raise TypeError(f"not a camera: {type(cam).__name__}")
    d = {"model": model, "width": cam.width, "height": cam.height}
    d.update(fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy)
    return {**d, "k": list(cast("FisheyeCamera", cam).k)} if model == "kb4" else d


def spec_from_dict(d: dict, source: str = "<dict>") -> CameraSpec:
    """The camera of an agilesight schema dictionary; errors name the source and field."""
    if not isinstance(d, dict):
        raise CameraFileError(f"{source}: expected a mapping, got {type(d).__name__}")
    model = d.get("model", "kb4")

    def num(name: str) -> float:
        if name not in d:
            raise CameraFileError(f"{source}: missing field '{name}'")
        try:
            return float(d[name])
        except (TypeError, ValueError):
            raise CameraFileError(f"{source}: field '{name}' is not a number: {d[name]!r}") from None

    fx, fy, cx, cy = num("fx"), num("fy"), num("cx"), num("cy")
    width, height = int(num("width")), int(num("height"))
    if model == "kb4":
        k = d.get("k")
        if not isinstance(k, list | tuple) or len(k) != 4:
            raise CameraFileError(f"{source}: field 'k' must be a list of 4 numbers")
        try:
            k1, k2, k3, k4 = (float(v) for v in k)
        except (TypeError, ValueError):
            raise CameraFileError(f"{source}: field 'k' must be a list of 4 numbers") from None
        return CameraSpec("kb4", fx, fy, cx, cy, (k1, k2, k3, k4), width, height)
    if model == "pinhole":
        return CameraSpec("pinhole", fx, fy, cx, cy, (), width, height)
    raise CameraFileError(f"{source}: field 'model' must be 'kb4' or 'pinhole', got {model!r}")


# ---------------------------------------------------------------------------------- helpers
class _Fields:
    """Typed access to a mapping that raises one-line errors naming the source and field path."""

    def __init__(self, d: Any, source: str, prefix: str = "", case_insensitive: bool = False) -> None:
        if not isinstance(d, dict):
            where = f"field '{prefix.rstrip('.')}'" if prefix else "file"
            raise CameraFileError(f"{source}: {where} must be a mapping, got {type(d).__name__}")
        self.d = d
        self.source = source
        self.prefix = prefix
        self.lower = {str(k).lower(): k for k in d} if case_insensitive else None

    def key(self, name: str) -> Any:
        if name in self.d:
            return name
        if self.lower is not None and name.lower() in self.lower:
            return self.lower[name.lower()]
        return None

    def has(self, *names: str) -> bool:
        return any(self.key(n) is not None for n in names)

    def get(self, *names: str) -> Any:
        for n in names:
            k = self.key(n)
            if k is not None:
                return self.d[k]
        return None

    def name(self, *names: str) -> str:
        for n in names:
            k = self.key(n)
            if k is not None:
                return f"{self.prefix}{k}"
        return f"{self.prefix}{names[0]}"

    def fail(self, field: str, what: str) -> CameraFileError:
        return CameraFileError(f"{self.source}: field '{field}' {what}")

    def require(self, *names: str) -> Any:
        v = self.get(*names)
        if v is None:
            raise CameraFileError(f"{self.source}: missing field '{self.name(*names)}'")
        return v

    def numbers(self, *names: str, n: int | tuple[int, ...] | None = None) -> list[float]:
        v = self.require(*names)
        field = self.name(*names)
        if isinstance(v, dict):  # {rows, cols, data} / !!opencv-matrix
            v = _Fields(v, self.source, field + ".").require("data")
            field += ".data"
        if not isinstance(v, list | tuple):
            raise self.fail(field, f"must be a list of numbers, got {v!r}")
        try:
            out = [float(x) for x in v]
        except (TypeError, ValueError):
            raise self.fail(field, f"must be a list of numbers, got {v!r}") from None
        allowed = (n,) if isinstance(n, int) else n
        if allowed is not None and len(out) not in allowed:
            want = " or ".join(str(a) for a in allowed)
            raise self.fail(field, f"must have {want} numbers, got {len(out)}")
        return out

    def integer(self, *names: str) -> int:
        v = self.require(*names)
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise self.fail(self.name(*names), f"is not an integer: {v!r}") from None
        if f != int(f) or f <= 0:
            raise self.fail(self.name(*names), f"must be a positive integer, got {v!r}")
        return int(f)

    def text(self, *names: str, default: str = "") -> str:
        v = self.get(*names)
        return default if v is None else str(v)


def _build(field: str, fisheye: bool, fx, fy, cx, cy, k, w, h) -> CameraSpec:
    if fisheye:
        return CameraSpec("kb4", fx, fy, cx, cy, tuple(k), w, h, field)
    return CameraSpec("pinhole", fx, fy, cx, cy, (), w, h, field)


def _K_parts(K: list[float], f: _Fields, field: str) -> tuple[float, float, float, float]:
    if abs(K[1]) > 1e-9 * max(abs(K[0]), 1.0):
        raise f.fail(field, f"has a non-zero skew {K[1]!r} (not supported)")
    if K[3] != 0 or K[6] != 0 or K[7] != 0 or K[8] != 1:
        raise f.fail(field, "is not a camera matrix [fx 0 cx; 0 fy cy; 0 0 1]")
    return K[0], K[4], K[2], K[5]


# ---------------------------------------------------------------------------------- Kalibr
def _kalibr_block(d: dict, source: str, camera: str | None) -> tuple[dict, str]:
    cams = sorted((k for k in d if re.fullmatch(r"cam\d+", str(k))), key=lambda s: int(str(s)[3:]))
    if cams:
        name = camera or "cam0"
        if name not in d:
            raise CameraFileError(
                f"{source}: no camera '{name}' in the camchain (it has {', '.join(map(str, cams))})"
            )
        return d[name], f"{name}."
    if camera not in (None, "cam0"):
        raise CameraFileError(f"{source}: no camera '{camera}' (the file holds one bare camera block)")
    return d, ""


def _from_kalibr(d: dict, source: str, camera: str | None) -> CameraSpec:
    block, prefix = _kalibr_block(d, source, camera)
    f = _Fields(block, source, prefix)
    cam_model = f.text("camera_model", default="pinhole")
    if cam_model != "pinhole":
        raise f.fail(f.name("camera_model"), f"is {cam_model!r}: only 'pinhole' (pinhole-equi) is supported")
    fu, fv, pu, pv = f.numbers("intrinsics", n=4)
    w, h = (int(v) for v in f.numbers("resolution", n=2))
    dist = f.text("distortion_model", default="none").lower()
    coeffs = f.numbers("distortion_coeffs") if f.has("distortion_coeffs") else []
    if dist in _FISHEYE_NAMES:
        if len(coeffs) != 4:
            raise f.fail(f.name("distortion_coeffs"), f"must have 4 numbers, got {len(coeffs)}")
        return _build(prefix + "intrinsics", True, fu, fv, pu, pv, coeffs, w, h)
    if dist in ("none", *_RADTAN_NAMES):
        if any(c != 0 for c in coeffs):
            raise f.fail(
                f.name("distortion_model"),
                f"is {dist!r} with non-zero coefficients: only equidistant or zero distortion is supported",
            )
        return _build(prefix + "intrinsics", False, fu, fv, pu, pv, [], w, h)
    raise f.fail(f.name("distortion_model"), f"is {dist!r}: expected 'equidistant' (or none/radtan zeros)")


def _to_kalibr(cam: Camera) -> str:
    fisheye = _kb4(cam)
    block = {
        "camera_model": "pinhole",
        "distortion_model": "equidistant" if fisheye else "radtan",
        "distortion_coeffs": _coefficients(cam) if fisheye else [0.0, 0.0, 0.0, 0.0],
        "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy],
        "resolution": [cam.width, cam.height],
        "rostopic": "/cam0/image_raw",
    }
    return yaml.safe_dump({"cam0": block}, sort_keys=False, default_flow_style=None)


# ---------------------------------------------------------------------------------- OpenCV
class _OpenCVLoader(yaml.SafeLoader):
    """SafeLoader that reads ``!!opencv-matrix`` nodes as plain mappings."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    return loader.construct_mapping(node, deep=True)


for _tag in ("tag:yaml.org,2002:opencv-matrix", "tag:yaml.org,2002:opencv-nd-matrix"):
    _OpenCVLoader.add_constructor(_tag, _opencv_matrix)


def _strip_directive(text: str) -> str:
    lines = text.splitlines()
    if lines and lines[0].lstrip().startswith("%YAML"):
        lines = lines[1:]
    return "\n".join(lines) + "\n"


def _matrix(f: _Fields, name: str, shape: tuple[int, int] | None) -> list[float]:
    m = f.require(name)
    field = f.name(name)
    if isinstance(m, dict):
        mf = _Fields(m, f.source, field + ".")
        data = mf.numbers("data")
        if mf.has("rows") and mf.has("cols"):
            rows, cols = mf.integer("rows"), mf.integer("cols")
            if rows * cols != len(data):
                raise f.fail(field + ".data", f"has {len(data)} numbers, rows×cols = {rows}×{cols}")
            if shape is not None and (rows, cols) != shape:
                raise f.fail(field, f"must be {shape[0]}×{shape[1]}, got {rows}×{cols}")
        return data
    return f.numbers(name, n=None if shape is None else shape[0] * shape[1])


def _from_opencv(d: dict, source: str) -> CameraSpec:
    f = _Fields(d, source, case_insensitive=True)
    K = _matrix(f, f.name("camera_matrix"), (3, 3))
    fx, fy, cx, cy = _K_parts(K, f, f.name("camera_matrix"))
    w = f.integer("image_width")
    h = f.integer("image_height")
    dname = f.name("distortion_coefficients")
    D = _matrix(f, dname, None) if f.has("distortion_coefficients") else []
    model = f.text("distortion_model").lower()
    fisheye_flag = f.get("fisheye_model")
    if model in _FISHEYE_NAMES or (fisheye_flag not in (None, 0, "0", False)):
        fisheye = True
    elif model in (*_RADTAN_NAMES, "none", "pinhole"):
        fisheye = False
    elif model:
        raise f.fail(f.name("distortion_model"), f"is {model!r}: expected fisheye or plumb_bob")
    else:
        fisheye = len(D) == 4
    if fisheye:
        if len(D) != 4:
            raise f.fail(dname, f"must have 4 numbers for a fisheye camera, got {len(D)}")
        return _build(f.name("camera_matrix"), True, fx, fy, cx, cy, D, w, h)
    if any(c != 0 for c in D):
        raise f.fail(dname, "holds radial-tangential distortion (not supported: fisheye or zero only)")
    return _build(f.name("camera_matrix"), False, fx, fy, cx, cy, [], w, h)


def _fmt_matrix(name: str, rows: int, cols: int, data: list[float]) -> str:
    vals = ", ".join(repr(float(v)) for v in data)
    return f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {vals} ]\n"


def _to_opencv(cam: Camera) -> str:
    fisheye = _kb4(cam)
    K = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    D = _coefficients(cam) if fisheye else [0.0] * 5
    return (
        "%YAML:1.0\n---\n"
        f"image_width: {cam.width}\n"
        f"image_height: {cam.height}\n"
        + _fmt_matrix("camera_matrix", 3, 3, K)
        + _fmt_matrix("distortion_coefficients", len(D), 1, D)
        + f'distortion_model: "{"fisheye" if fisheye else "plumb_bob"}"\n'
    )


# ---------------------------------------------------------------------------------- ROS
def _is_t265(f: _Fields, w: int, h: int) -> bool:
    names = " ".join(str(x) for x in (f.get("camera_name"), f.get("frame_id"))).lower()
    header = f.get("header")
    if isinstance(header, dict):
        names += " " + str(header.get("frame_id", "")).lower()
    return "fisheye" in names or "t265" in names or (w, h) in _T265_SIZES


def _from_ros(d: dict, source: str) -> CameraSpec:
    f = _Fields(d, source)
    kname = "camera_matrix" if f.has("camera_matrix") else ("K" if f.has("K") else "k")
    K = _matrix(f, kname, (3, 3))
    fx, fy, cx, cy = _K_parts(K, f, f.name(kname))
    w = f.integer("image_width", "width")
    h = f.integer("image_height", "height")
    dname = next((n for n in ("distortion_coefficients", "D", "d") if f.has(n)), "distortion_coefficients")
    D = _matrix(f, dname, None) if f.has(dname) else []
    model = f.text("distortion_model").lower()
    if model in _FISHEYE_NAMES:
        if len(D) != 4:
            raise f.fail(f.name(dname), f"must have 4 numbers for equidistant, got {len(D)}")
        return _build(f.name(kname), True, fx, fy, cx, cy, D, w, h)
    if model in _RADTAN_NAMES or model in ("", "none"):
        if all(c == 0 for c in D):
            return _build(f.name(kname), False, fx, fy, cx, cy, [], w, h)
        t265_shape = len(D) == 4 or (len(D) == 5 and D[4] == 0)
        if model == "plumb_bob" and t265_shape and _is_t265(f, w, h):
            # realsense-ros's mislabelled T265 (see the module docstring).
            return _build(f.name(kname), True, fx, fy, cx, cy, D[:4], w, h)
        raise f.fail(
            f.name("distortion_model"),
            f"is {model or 'missing'!r} with non-zero coefficients: radial-tangential distortion is not "
            "supported (a T265 file mislabelled by realsense-ros: set distortion_model: equidistant)",
        )
    raise f.fail(f.name("distortion_model"), f"is {model!r}: expected equidistant (or plumb_bob zeros)")


def camera_info_fields(cam: Camera) -> dict:
    """The calibration fields of a ROS ``sensor_msgs/msg/CameraInfo`` for ``cam``: ``equidistant``
    with ``d`` = k1..k4 for a FisheyeCamera, ``plumb_bob`` with zeros for a PinholeCamera; ``k``,
    ``r``, ``p`` row-major."""
    fisheye = _kb4(cam)
    fx, fy, cx, cy = float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)
    return {
        "height": int(cam.height),
        "width": int(cam.width),
        "distortion_model": "equidistant" if fisheye else "plumb_bob",
        "d": _coefficients(cam) if fisheye else [0.0] * 5,
        "k": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def spec_from_camera_info(info: dict, source: str = "<CameraInfo>") -> CameraSpec:
    """The camera of a ROS CameraInfo message's fields (``k``, ``d``, ``distortion_model``,
    ``width``, ``height``, optionally ``header.frame_id``), by the rules of the ROS camera files:
    equidistant as KB4, plumb_bob zeros as a pinhole, realsense-ros's ``plumb_bob`` T265 (4
    coefficients, a fisheye frame or T265 size) as equidistant. CameraFileError naming ``source``
    and the field otherwise."""
    return _from_ros(info, source)


def _to_ros(cam: Camera) -> str:
    f = camera_info_fields(cam)
    d = {
        "image_width": f["width"],
        "image_height": f["height"],
        "camera_name": "camera",
        "camera_matrix": {"rows": 3, "cols": 3, "data": f["k"]},
        "distortion_model": f["distortion_model"],
        "distortion_coefficients": {"rows": 1, "cols": len(f["d"]), "data": f["d"]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": f["r"]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": f["p"]},
    }
    return yaml.safe_dump(d, sort_keys=False, default_flow_style=None)


# ---------------------------------------------------------------------------------- detection
def _parse(text: str, source: str) -> tuple[Any, bool]:
    opencv = text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text
    try:
        if opencv:
            return yaml.load(_strip_directive(text), Loader=_OpenCVLoader), True  # noqa: S506 - SafeLoader
        return yaml.safe_load(text), False
    except yaml.YAMLError as e:
        raise CameraFileError(f"{source}: not valid YAML ({str(e).splitlines()[0]})") from None


def detect_format(d: Any, opencv_syntax: bool = False) -> str | None:
    """Which camera file format a parsed YAML document is (one of :data:`FORMATS`), or None."""
    if not isinstance(d, dict):
        return None
    if opencv_syntax:
        return "opencv"
    if "fx" in d and ("model" in d or "k" in d):
        return "agilesight"
    if any(re.fullmatch(r"cam\d+", str(k)) for k in d) or "intrinsics" in d:
        return "kalibr"
    lower = {str(k).lower() for k in d}
    if "camera_matrix" in lower:
        cm = next(v for k, v in d.items() if str(k).lower() == "camera_matrix")
        if isinstance(cm, dict) and "dt" in cm:
            return "opencv"
        if "distortion_model" in d or "camera_name" in d or "projection_matrix" in d:
            return "ros"
        return "opencv"
    if ("K" in d or "k" in d) and ("width" in d or "height" in d):
        return "ros"
    if "fx" in d:
        return "agilesight"
    return None


def loads_spec(text: str, source: str = "<string>", camera: str | None = None) -> CameraSpec:
    """The camera of the text of a camera file in any known format (see the module docstring).

    ``camera`` picks a camera of a Kalibr camchain (default ``cam0``).
    """
    d, opencv = _parse(text, source)
    fmt = detect_format(d, opencv)
    if fmt is None:
        raise CameraFileError(
            f"{source}: not a camera file "
            "(expected agilesight, Kalibr camchain, OpenCV or ROS camera_info YAML)"
        )
    if fmt == "opencv":
        return _from_opencv(d, source)
    if fmt == "kalibr":
        return _from_kalibr(d, source, camera)
    if fmt == "ros":
        return _from_ros(d, source)
    return spec_from_dict(d, source)


def read_spec(path: str | Path, camera: str | None = None) -> CameraSpec:
    """Read a camera file (format detected from its content; ``camera``: Kalibr camchain entry)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise CameraFileError(f"{path}: cannot read camera file ({e.strerror})") from None
    except UnicodeDecodeError:
        raise CameraFileError(f"{path}: not a text file") from None
    return loads_spec(text, str(path), camera)


def dumps_camera(cam: Camera, fmt: str = "agilesight") -> str:
    """Text of a camera file in format ``fmt`` (one of :data:`FORMATS`)."""
    if fmt == "agilesight":
        return yaml.safe_dump(camera_to_dict(cam), sort_keys=False)
    if fmt == "kalibr":
        return _to_kalibr(cam)
    if fmt == "opencv":
        return _to_opencv(cam)
    if fmt == "ros":
        return _to_ros(cam)
    raise CameraFileError(f"unknown camera file format {fmt!r} (expected one of {', '.join(FORMATS)})")


def write_camera(cam: Camera, path: str | Path, fmt: str = "agilesight") -> None:
    """Write a camera file atomically (``fmt``: agilesight, kalibr, opencv or ros)."""
    atomic_write_text(path, dumps_camera(cam, fmt))
