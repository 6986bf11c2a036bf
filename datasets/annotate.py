"""``data annotate``: labels for free from a mocap flight log.

For each image (stamp ``t`` = exposure time, plus ``time_offset``): every mocap body's pose is
interpolated to ``t`` (:meth:`agilesight.trajectory.PoseSeries.interpolate`), the camera is
``T_W_C = T_W_B(t) · T_B_C``, each object's frame ``T_W_O = T_W_M(t) · T_M_O`` (the flight-log
reader applies ``T_M_O`` of the metadata or profile); its keypoints
(:mod:`agilesight.objects`: gate corners ordered as seen from the camera, cylinder top/middle/
bottom) are projected through the camera model. Visibility: 0 outside the image / field of
view, 1 hidden behind another known object (the ray camera → keypoint hits that object's
geometry: a gate's 4 frame bars as boxes, a cylinder as a capped cylinder — and so do the rays
to the points 1 px beside it, as the renderer's truth looks 1 px around), 2 otherwise; objects
with no visible keypoint are left out unless ``keep_occluded``.
The box is the extent of the projected outline (gate: outer frame edges, both faces; cylinder:
surface circles at several heights), clipped to the image. Images where a body's pose cannot
be interpolated (outside its series, or in a gap) are skipped and counted.

Convention: ``T_A_B`` maps points of B into A; pixels in the pixel-centre convention.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agilesight.datasets.labels import make_object
from agilesight.datasets.yolo import YoloWriter
from agilesight.detection import KeypointObject
from agilesight.errors import DatasetError
from agilesight.flightlog import FlightLog, LogProfile
from agilesight.geometry import invert_T, transform_points
from agilesight.objects import CLASS_IDS, cylinder_keypoints, gate_keypoints_seen_from

if TYPE_CHECKING:
    from agilesight.calib import Camera
    from agilesight.flightlog import FlightLog

__all__ = [
    "MocapScene",
    "SceneBody",
    "annotate_frame",
    "annotate_log",
    "mocap_scene",
    "outline_points",
    "ray_hits",
    "truth_keypoints_of_log",
    "TRUTH_TOPIC",
]


@dataclass(frozen=True)
class SceneBody:
    """One known object at one instant: name, class, dimensions, pose ``T_W_O`` (4×4)."""

    name: str
    cls: str
    T_W_O: np.ndarray
    size: float = 1.5
    bar_width: float = 0.15
    depth: float = 0.03
    length: float = 1.0
    diameter: float = 0.1


def _gate_bars(b: SceneBody) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 4 frame bars of a gate as (lo, hi) boxes in the gate frame (x normal, z up)."""
    h, w, d = b.size / 2, b.bar_width, b.depth / 2
    o = h + w
    return [
        (np.array([-d, -o, h]), np.array([d, o, o])),  # top
        (np.array([-d, -o, -o]), np.array([d, o, -h])),  # bottom
        (np.array([-d, -o, -h]), np.array([d, -h, h])),  # one side
        (np.array([-d, h, -h]), np.array([d, o, h])),  # other side
    ]


def _ray_box(p0: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Smallest t ≥ 0 where p0 + t·d enters the box, or inf."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - p0) * inv, (hi - p0) * inv
    t1 = np.where(np.isnan(t1), -np.inf, t1)
    t2 = np.where(np.isnan(t2), np.inf, t2)
    tmin = np.max(np.minimum(t1, t2))
    tmax = np.min(np.maximum(t1, t2))
    if tmax < max(tmin, 0.0):
        return np.inf
    return max(tmin, 0.0)


def _ray_cylinder(p0: np.ndarray, d: np.ndarray, r: float, length: float) -> float:
    """Smallest t ≥ 0 where p0 + t·d hits a capped cylinder (axis z, base z = 0), or inf."""
    best = np.inf
    a = d[0] ** 2 + d[1] ** 2
    if a > 1e-15:
        b = 2 * (p0[0] * d[0] + p0[1] * d[1])
        c = p0[0] ** 2 + p0[1] ** 2 - r * r
        disc = b * b - 4 * a * c
        if disc >= 0:
            for t in ((-b - np.sqrt(disc)) / (2 * a), (-b + np.sqrt(disc)) / (2 * a)):
                if t >= 0 and 0 <= p0[2] + t * d[2] <= length:
                    best = min(best, t)
    if abs(d[2]) > 1e-15:
        for zc in (0.0, length):
            t = (zc - p0[2]) / d[2]
            if t >= 0:
                q = p0 + t * d
                if q[0] ** 2 + q[1] ** 2 <= r * r:
                    best = min(best, t)
    if p0[0] ** 2 + p0[1] ** 2 <= r * r and 0 <= p0[2] <= length:
        best = 0.0
    return best


def ray_hits(p_W_from: np.ndarray, p_W_to: np.ndarray, body: SceneBody, margin: float = 0.01) -> bool:
    """True when the segment from ``p_W_from`` to ``p_W_to`` passes through ``body``'s geometry
    more than ``margin`` metres before reaching ``p_W_to``."""
    T_O_W = invert_T(body.T_W_O)
    p0 = transform_points(T_O_W, p_W_from[None])[0]
    p1 = transform_points(T_O_W, p_W_to[None])[0]
    seg = p1 - p0
    n = float(np.linalg.norm(seg))
    if n < 1e-9:
        return False
    d = seg / n
    if body.cls == "gate":
        t = min(_ray_box(p0, d, lo, hi) for lo, hi in _gate_bars(body))
    else:
        t = _ray_cylinder(p0, d, body.diameter / 2, body.length)
    return bool(t < n - margin)


def outline_points(body: SceneBody, p_O_cam: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) points (object frame) whose projection bounds the object's image: gate outer frame
    edges on both faces, cylinder surface circles at 5 heights."""
    if body.cls == "gate":
        o, d = body.size / 2 + body.bar_width, body.depth / 2
        s = np.linspace(-o, o, 17)
        pts = []
        for x in (-d, d):
            for v in s:
                pts += [[x, v, o], [x, v, -o], [x, -o, v], [x, o, v]]
        return np.array(pts)
    r = body.diameter / 2
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    return np.array([[r * np.cos(t), r * np.sin(t), z] for z in np.linspace(0, body.length, 5) for t in a])


def _hidden(
    p_W_cam: np.ndarray,
    P_W: np.ndarray,
    P_C: np.ndarray,
    R_W_C: np.ndarray,
    fx: float,
    others: list[SceneBody],
    margin: float,
    radius_px: float,
) -> bool:
    """Hidden when the ray to the keypoint and the rays to points ``radius_px`` pixels beside it
    (left, right, up, down at the keypoint's distance) are all blocked by ``others``."""
    if not others:
        return False
    step = radius_px * float(np.linalg.norm(P_C)) / fx
    offsets = [np.zeros(3)] + (
        [R_W_C @ d * step for d in np.eye(3)[:2]] + [-R_W_C @ d * step for d in np.eye(3)[:2]]
        if radius_px > 0
        else []
    )
    return all(any(ray_hits(p_W_cam, P_W + off, o, margin) for o in others) for off in offsets)


def annotate_frame(
    T_W_C: np.ndarray,
    camera: Camera,
    bodies: list[SceneBody],
    min_keypoints: int = 1,
    occlusion_margin: float = 0.01,
    radius_px: float = 1.0,
    keep_occluded: bool = False,
) -> list[KeypointObject]:
    """Labels of ``bodies`` seen by a camera at ``T_W_C`` (see the module docstring).

    A keypoint is occluded (v = 1) when the rays to it and to the points ``radius_px`` pixels
    beside it all hit another body (as the renderer's truth, which looks for the object within
    1 px of the keypoint). Objects with fewer than ``min_keypoints`` keypoints in the image, or
    (unless ``keep_occluded``) none visible, are left out. ``meta`` of each object: ``T_C_O``
    (4×4 list) and ``distance`` (m, camera to object origin).
    """
    T_C_W = invert_T(T_W_C)
    p_W_cam = T_W_C[:3, 3]
    fx = float(camera.fx)
    out = []
    for b in bodies:
        T_O_W = invert_T(b.T_W_O)
        if b.cls == "gate":
            kp_O = gate_keypoints_seen_from(transform_points(T_O_W, p_W_cam[None])[0], b.size)
            cls = CLASS_IDS["gate"]
        elif b.cls == "cylinder":
            kp_O = cylinder_keypoints(b.length)
            cls = CLASS_IDS["cylinder"]
        else:
            continue
        P_W = transform_points(b.T_W_O, kp_O)
        P_C = transform_points(T_C_W, P_W)
        ok = np.asarray(camera.visible(P_C), dtype=bool)
        if ok.sum() < min_keypoints:
            continue
        uv = camera.project(P_C)
        kp = np.zeros((len(P_C), 3))
        others = [o for o in bodies if o is not b]
        for j in np.flatnonzero(ok):
            hidden = _hidden(p_W_cam, P_W[j], P_C[j], T_W_C[:3, :3], fx, others, occlusion_margin, radius_px)
            kp[j] = (uv[j, 0], uv[j, 1], 1.0 if hidden else 2.0)
        if not keep_occluded and not (kp[:, 2] == 2).any():
            continue
        Q_C = transform_points(T_C_W @ b.T_W_O, outline_points(b))
        qv = np.asarray(camera.valid(Q_C), dtype=bool)
        q = camera.project(Q_C[qv]) if qv.any() else np.zeros((0, 2))
        q = np.concatenate([q, uv[ok]])
        q = q[np.isfinite(q).all(1)]
        w, h = camera.width, camera.height
        lo = np.maximum(q.min(0), -0.5)
        hi = np.minimum(q.max(0), [w - 0.5, h - 0.5])
        T_C_O = T_C_W @ b.T_W_O
        meta = {"T_C_O": T_C_O.tolist(), "distance": float(np.linalg.norm(T_C_O[:3, 3]))}
        out.append(make_object(cls, kp, np.concatenate([lo, hi]), name=b.name, meta=meta))
    return out


@dataclass(frozen=True)
class MocapScene:
    """The camera and the known objects of a flight log at given image stamps.

    Attributes:
        stamps_ns: (N,) the image stamps; ``ok`` (N,) where every pose could be interpolated.
        T_W_C: (N, 4, 4) camera poses ``T_W_B(t) · T_B_C`` (undefined where not ``ok``).
        camera: the log's camera model. infos: the objects (gate / cylinder).
        T_W_O: object name → (N, 4, 4) poses.
    """

    stamps_ns: np.ndarray
    ok: np.ndarray
    T_W_C: np.ndarray
    camera: Camera
    infos: tuple
    T_W_O: dict

    def bodies(self, i: int) -> list[SceneBody]:
        """The objects at stamp ``i``."""
        return [
            SceneBody(o.name, o.cls, self.T_W_O[o.name][i], size=o.size, length=o.length, diameter=o.diameter)
            for o in self.infos
        ]

    def labels(self, i: int, min_keypoints: int = 1, keep_occluded: bool = False) -> list[KeypointObject]:
        """The projected keypoint labels at stamp ``i`` (empty where not ``ok``)."""
        if not self.ok[i]:
            return []
        return annotate_frame(
            self.T_W_C[i],
            self.camera,
            self.bodies(i),
            min_keypoints=min_keypoints,
            keep_occluded=keep_occluded,
        )


def mocap_scene(log, stamps_ns: np.ndarray, time_offset: float = 0.0) -> MocapScene:
    """Camera and object poses of ``log`` (a :class:`~agilesight.flightlog.FlightLog`) at the
    stamps ``stamps_ns + time_offset``; raises :class:`DatasetError` (one line) when the log
    lacks the camera model, the extrinsics, the drone's or an object's mocap poses."""
    path = log.path
    if log.camera is None:
        raise DatasetError(f"{path}: no camera model (no CameraInfo; give one with --profile)")
    if log.T_B_C is None:
        raise DatasetError(f"{path}: no camera extrinsics T_B_C (no /tf_static; give T_B_C with --profile)")
    if log.drone not in log.poses:
        raise DatasetError(f"{path}: no mocap poses of the drone {log.drone!r}")
    infos = tuple(o for o in log.objects if o.cls in ("gate", "cylinder"))
    missing = [o.name for o in infos if o.name not in log.poses]
    if not infos:
        raise DatasetError(f"{path}: no objects (gate/cylinder) in the metadata or profile")
    if missing:
        raise DatasetError(f"{path}: no mocap poses for object(s) {', '.join(missing)}")
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    t_query = stamps + int(round(time_offset * 1e9))
    T_B, ok = log.poses[log.drone].interpolate(t_query)
    ok = np.asarray(ok, dtype=bool).copy()
    T_W_O = {}
    for o in infos:
        T, v = log.poses[o.name].interpolate(t_query)
        T_W_O[o.name] = T
        ok &= np.asarray(v, dtype=bool)
    return MocapScene(stamps, ok, np.asarray(T_B) @ log.T_B_C, log.camera, infos, T_W_O)


def annotate_log(
    log_path: str | Path,
    out: str | Path,
    time_offset: float = 0.0,
    profile: str | Path | None = None,
    val: float = 0.0,
    every: int = 1,
    min_keypoints: int = 1,
    image_ext: str = ".png",
    progress: Callable | None = None,
    keep_occluded: bool = False,
) -> dict:
    """Auto-label every ``every``-th image of a flight log into a YOLO-pose dataset at ``out``.

    ``val`` > 0 sends contiguous blocks of frames to val (the last ``val`` fraction of each
    10-second window), so that neighbouring frames do not straddle train and val; a log too short
    for that to reach val sends its last ``val`` fraction of frames there instead, so val is never
    empty (fewer than 2 frames to label: DatasetError, nothing written). Per-image
    metadata: ``seq`` (the log's stem), ``stamp_ns``, ``T_W_C``, ``objects`` (name, class,
    ``T_W_O``, labelled).

    Returns:
        ``{"images", "objects", "skipped", "data_yaml"}``.
    """
    prof = LogProfile.load(profile) if profile else None
    log = FlightLog.read(log_path, profile=prof)
    stamps = np.asarray(log.image_stamps_ns, dtype=np.int64)
    scene = mocap_scene(log, stamps, time_offset)
    if len(stamps) == 0:
        raise DatasetError(f"{log_path}: no images")
    index_of = {int(s): i for i, s in enumerate(stamps)}
    out = Path(out)
    seq = Path(log_path).stem
    n_img = n_obj = skipped = 0
    it = log.iter_images()
    if progress is not None:
        it = progress(it, "annotate", total=len(stamps))
    t0 = int(stamps[0])
    split_of = _frame_splits(stamps, scene.ok, every, val, t0, log_path)
    with YoloWriter(out, image_ext=image_ext) as w:
        for k, (stamp, img) in enumerate(it):
            i = index_of.get(int(stamp))
            if i is not None and i % max(1, every):
                continue
            if i is None or not scene.ok[i]:
                skipped += 1
                continue
            T_W_C, bodies = scene.T_W_C[i], scene.bodies(i)
            objs = annotate_frame(
                T_W_C, log.camera, bodies, min_keypoints=min_keypoints, keep_occluded=keep_occluded
            )
            split = split_of[i]
            names = {o.name for o in objs}
            meta = {
                "seq": f"{seq}:{int((int(stamp) - t0) // 10_000_000_000)}" if val > 0 else seq,
                "stamp_ns": int(stamp),
                "time_offset": time_offset,
                "T_W_C": T_W_C.tolist(),
                "objects": [
                    {"name": b.name, "class": b.cls, "T_W_O": b.T_W_O.tolist(), "labelled": b.name in names}
                    for b in bodies
                ],
            }
            w.add(split, f"{seq}_{k:06d}", img, objs, meta)
            n_img += 1
            n_obj += len(objs)
    return {"images": n_img, "objects": n_obj, "skipped": skipped, "data_yaml": str(out / "data.yaml")}


def _frame_splits(
    stamps: np.ndarray, ok: np.ndarray, every: int, val: float, t0: int, log_path: str | Path
) -> dict[int, str]:
    """Split of every frame to label (index into ``stamps``; see :func:`annotate_log`)."""
    use = [i for i in range(len(stamps)) if i % max(1, every) == 0 and ok[i]]
    if not use:
        raise DatasetError(
            f"{log_path}: no image could be labelled ({len(stamps) - int(ok.sum())} outside the mocap series)"
        )
    if val <= 0:
        return dict.fromkeys(use, "train")
    if val >= 1:
        return dict.fromkeys(use, "val")
    if len(use) < 2:
        raise DatasetError(
            f"{log_path}: --val {val:g} needs at least 2 frames to label, this log has {len(use)} "
            "(use --val 0, or a longer log / smaller --every)"
        )
    out = {}
    for i in use:
        phase = ((int(stamps[i]) - t0) / 1e9) % 10.0
        out[i] = "val" if phase >= 10.0 * (1 - val) else "train"
    n_val = min(max(1, round(val * len(use))), len(use) - 1)
    if "val" not in out.values():
        out.update(dict.fromkeys(use[-n_val:], "val"))
    if "train" not in out.values():
        out.update(dict.fromkeys(use[: len(use) - n_val], "train"))
    return out


#: The topic of a log's true keypoints (the renderer's; `data annotate --topic`'s default).
TRUTH_TOPIC = "/truth/keypoints"


def truth_keypoints_of_log(flight: FlightLog) -> tuple[Callable[[int], list[KeypointObject]], str, str]:
    """True keypoints of a flight log's images, and where they come from.

    From the log's ``/truth/keypoints`` when it has that topic; else the mocap objects'
    keypoints projected through the camera, as ``data annotate`` labels them, when the log (or
    its profile) gives the camera model, the extrinsics and the drone's and objects' mocap
    poses; else none.

    Returns:
        ``(keypoints_at, source, note)``: ``keypoints_at(image_stamp_ns)`` the objects of one
        image (projected when first asked for); source ``/truth/keypoints``, ``mocap`` or
        ``none``; note says why there are none.
    """
    if TRUTH_TOPIC in flight.topics:
        kps = flight.keypoints(TRUTH_TOPIC)
        return (lambda stamp: kps.get(int(stamp), [])), TRUTH_TOPIC, ""
    stamps = np.asarray(flight.image_stamps_ns, dtype=np.int64)
    if len(stamps) == 0:
        return (lambda stamp: []), "none", "no images"
    try:
        scene = mocap_scene(flight, stamps)
    except DatasetError as e:
        return (lambda stamp: []), "none", str(e).split(": ", 1)[-1]
    index_of = {int(s): i for i, s in enumerate(stamps)}

    def at(stamp: int) -> list[KeypointObject]:
        i = index_of.get(int(stamp))
        return [] if i is None else scene.labels(i)

    return at, "mocap", ""
