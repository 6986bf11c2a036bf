"""What a mocap body is (:class:`ObjectInfo`) and log profiles (:class:`LogProfile`).

A log profile is a YAML file mapping other people's topic names and types onto the flight-log
contract of DESIGN.md, so that logs we did not write (realsense-ros, vicon_bridge, Nav2 …) can
be read by every command that takes ``--profile``::

    image_topic: /camera/fisheye1/image_raw   # Image or CompressedImage, stamp = exposure time
    camera: left.yaml                          # any camera file agilesight reads
    T_B_C: [0.1, 0.0, 0.0, -0.5, 0.5, -0.5, 0.5]   # x y z qx qy qz qw, used when /tf_static lacks it
    drone: /vicon/drone/drone                  # PoseStamped, TransformStamped, TFMessage child, ...
    objects:
      - {name: gate_1, topic: /vicon/gate_1/gate_1, class: gate, size: 1.5}
      - {name: pole_1, topic: /vicon/pole_1/pole_1, class: cylinder, length: 1.0}

Convention: a topic written ``/tf:base_link`` (or an entry with ``child: base_link``) selects the
transforms of one child frame from a ``tf2_msgs/msg/TFMessage`` topic; ``/tf:map.base_link`` (or
``parent: map``) composes the chain from ``map`` down to ``base_link`` through that topic and
``/tf_static``. ``T_M_O`` (7 numbers,
x y z qx qy qz qw) is the object frame O in the mocap body frame M; relative paths are read from
the profile's own folder.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.errors import FlightLogError
from agilesight.geometry import T_from_pose7, pose7_from_T

__all__ = ["LogProfile", "ObjectInfo", "TopicSpec"]

_OBJECT_CLASSES = ("gate", "cylinder")

#: Keys of a profile's top level, of its ``drone`` entry (when a mapping), of an object entry and of
#: an ``estimates`` entry (when a mapping).
PROFILE_KEYS = ("image_topic", "camera", "T_B_C", "drone", "objects", "estimates", "camera_info_topic")
DRONE_KEYS = ("topic", "child", "parent", "name", "T_M_O")
ESTIMATE_KEYS = ("topic", "child", "parent")
OBJECT_KEYS = ("name", "topic", "child", "parent", "class", "size", "length", "diameter", "T_M_O")


def _check_keys(d: dict, known: tuple[str, ...], where: str, aliases: tuple[str, ...] = ()) -> None:
    """One line naming the first key of ``d`` not in ``known`` (nor ``aliases``), with the
    closest known key when one is close."""
    for key in d:
        if key in known or key in aliases:
            continue
        close = difflib.get_close_matches(str(key), known, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise FlightLogError(f"{where}: unknown key {key!r} ({hint}known: {', '.join(known)})")


@dataclass(frozen=True, eq=False)
class ObjectInfo:
    """A scene object / mocap body.

    Attributes:
        name: body name (``/mocap/<name>``), e.g. ``gate_1``.
        cls: ``"gate"`` or ``"cylinder"`` (``"drone"`` is accepted for the drone itself).
        size: gate opening side (m).
        length, diameter: cylinder size (m).
        T_M_O: (4, 4) object frame O in the mocap body frame M.
    """

    name: str
    cls: str
    size: float = 1.5
    length: float = 1.0
    diameter: float = 0.1
    T_M_O: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        T = np.asarray(self.T_M_O, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"object {self.name}: T_M_O must be 4×4, got {T.shape}")
        object.__setattr__(self, "T_M_O", T)
        object.__setattr__(self, "size", float(self.size))
        object.__setattr__(self, "length", float(self.length))
        object.__setattr__(self, "diameter", float(self.diameter))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``T_M_O`` as 7 numbers x y z qx qy qz qw)."""
        return {
            "name": self.name,
            "class": self.cls,
            "size": self.size,
            "length": self.length,
            "diameter": self.diameter,
            "T_M_O": [float(v) for v in pose7_from_T(self.T_M_O)],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "object") -> ObjectInfo:
        """Inverse of :meth:`to_dict`; ``where`` names the source in errors."""
        if not isinstance(d, dict):
            raise FlightLogError(f"{where}: expected a mapping, got {type(d).__name__}")
        name = d.get("name")
        if not isinstance(name, str) or not name:
            raise FlightLogError(f"{where}: field 'name' missing or not a string")
        klass = d.get("class", d.get("cls"))
        if klass not in (*_OBJECT_CLASSES, "drone"):
            raise FlightLogError(f"{where} ({name}): field 'class' must be gate or cylinder, got {klass!r}")
        T = np.eye(4)
        if d.get("T_M_O") is not None:
            T = _pose7_field(d["T_M_O"], f"{where} ({name}) field 'T_M_O'")
        try:
            return cls(
                name=name,
                cls=klass,
                size=float(d.get("size", 1.5)),
                length=float(d.get("length", 1.0)),
                diameter=float(d.get("diameter", 0.1)),
                T_M_O=T,
            )
        except (TypeError, ValueError) as e:
            raise FlightLogError(f"{where} ({name}): {e}") from None


@dataclass(frozen=True)
class TopicSpec:
    """Where a pose series lives in a log: a topic, and for TFMessage topics a child frame
    (the transform from its parent) or a parent and a child (the chain between them).

    Convention: ``/tf:CHILD`` is the child's transform from its direct parent; ``/tf:PARENT.CHILD``
    (evo's form) is ``T_PARENT_CHILD`` composed through the tree of that topic and ``/tf_static``.
    """

    topic: str
    child: str | None = None
    parent: str | None = None

    @classmethod
    def parse(cls, value: Any, where: str) -> TopicSpec:
        """From ``"/topic"``, ``"/tf:child"``, ``"/tf:parent.child"`` or ``{topic, child, parent}``."""
        parent = None
        if isinstance(value, dict):
            topic = value.get("topic")
            child = value.get("child")
            parent = value.get("parent")
        else:
            topic, child = value, None
        if not isinstance(topic, str) or not topic:
            raise FlightLogError(f"{where}: a topic name is required, got {value!r}")
        if child is None and ":" in topic:
            topic, child = topic.split(":", 1)
            if "." in child:
                parent, child = child.split(".", 1)
        if parent is not None and not child:
            raise FlightLogError(f"{where}: a parent frame needs a child frame too")
        return cls(topic=topic, child=child or None, parent=parent or None)

    def __str__(self) -> str:
        if self.parent:
            return f"{self.topic}:{self.parent}.{self.child}"
        return f"{self.topic}:{self.child}" if self.child else self.topic


def _pose7_field(value: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise FlightLogError(f"{where}: expected 7 numbers x y z qx qy qz qw, got {value!r}") from None
    if arr.size == 16:
        return arr.reshape(4, 4)
    if arr.size != 7 or not np.all(np.isfinite(arr)):
        raise FlightLogError(f"{where}: expected 7 finite numbers x y z qx qy qz qw, got {value!r}")
    try:
        return T_from_pose7(arr)
    except ValueError as e:
        raise FlightLogError(f"{where}: {e}") from None


@dataclass(frozen=True, eq=False)
class LogProfile:
    """Topic mapping for logs we did not write (see the module docstring for the YAML keys).

    Attributes:
        image_topic: images (``sensor_msgs/msg/Image`` mono8/bgr8/rgb8 or ``CompressedImage``).
        camera: camera file path (already resolved against the profile's folder) or None.
        T_B_C: (4, 4) camera in body, used when ``/tf_static`` lacks it, or None.
        drone: where the drone pose is; ``drone_name`` is its name in ``FlightLog.poses``.
        drone_T_M_B: (4, 4) body frame in the drone's mocap frame.
        objects: ``(ObjectInfo, TopicSpec)`` pairs.
        estimates: track name → where its estimated pose is (any pose-carrying type).
        camera_info_topic: CameraInfo topic used when ``camera`` is not given.
        path: the profile file (None when built in code).
    """

    image_topic: str | None = None
    camera: Path | None = None
    T_B_C: np.ndarray | None = None
    drone: TopicSpec | None = None
    drone_name: str = "drone"
    drone_T_M_B: np.ndarray = field(default_factory=lambda: np.eye(4))
    objects: tuple[tuple[ObjectInfo, TopicSpec], ...] = ()
    estimates: tuple[tuple[str, TopicSpec], ...] = ()
    camera_info_topic: str | None = None
    path: Path | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any], base_dir: Path | None = None, where: str = "profile") -> LogProfile:
        """Build from the parsed YAML mapping; relative paths resolve against ``base_dir``."""
        if not isinstance(d, dict):
            raise FlightLogError(f"{where}: expected a YAML mapping at the top level")
        _check_keys(d, PROFILE_KEYS, where)
        image_topic = d.get("image_topic")
        if image_topic is not None and not isinstance(image_topic, str):
            raise FlightLogError(f"{where}: field 'image_topic' must be a topic name")
        camera = None
        if d.get("camera") is not None:
            if not isinstance(d["camera"], str):
                raise FlightLogError(f"{where}: field 'camera' must be a file path")
            camera = Path(d["camera"])
            if not camera.is_absolute() and base_dir is not None:
                camera = base_dir / camera
        T_B_C = None if d.get("T_B_C") is None else _pose7_field(d["T_B_C"], f"{where}: field 'T_B_C'")
        drone = None
        drone_name = "drone"
        drone_T = np.eye(4)
        if d.get("drone") is not None:
            if isinstance(d["drone"], dict):
                _check_keys(d["drone"], DRONE_KEYS, f"{where}: field 'drone'")
            drone = TopicSpec.parse(d["drone"], f"{where}: field 'drone'")
            if isinstance(d["drone"], dict):
                drone_name = str(d["drone"].get("name", "drone"))
                if d["drone"].get("T_M_O") is not None:
                    drone_T = _pose7_field(d["drone"]["T_M_O"], f"{where}: field 'drone.T_M_O'")
        objects = []
        raw_objects = d.get("objects") or []
        if not isinstance(raw_objects, list):
            raise FlightLogError(f"{where}: field 'objects' must be a list")
        for i, o in enumerate(raw_objects):
            w = f"{where}: objects[{i}]"
            if isinstance(o, dict):
                named = f"{w} ({o['name']})" if isinstance(o.get("name"), str) and o["name"] else w
                _check_keys(o, OBJECT_KEYS, named, aliases=("cls",))
            info = ObjectInfo.from_dict(o, w)
            if "topic" not in o:
                raise FlightLogError(f"{w} ({info.name}): field 'topic' missing")
            objects.append((info, TopicSpec.parse(o if ("child" in o or "parent" in o) else o["topic"], w)))
        names = [o.name for o, _ in objects] + ([drone_name] if drone else [])
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise FlightLogError(f"{where}: object name {dup[0]!r} used twice")
        estimates = []
        raw_est = d.get("estimates") or {}
        if not isinstance(raw_est, dict):
            raise FlightLogError(f"{where}: field 'estimates' must map track names to topics")
        for name, spec in raw_est.items():
            if isinstance(spec, dict):
                _check_keys(spec, ESTIMATE_KEYS, f"{where}: estimates.{name}")
            estimates.append((str(name), TopicSpec.parse(spec, f"{where}: estimates.{name}")))
        cit = d.get("camera_info_topic")
        return cls(
            image_topic=image_topic,
            camera=camera,
            T_B_C=T_B_C,
            drone=drone,
            drone_name=drone_name,
            drone_T_M_B=drone_T,
            objects=tuple(objects),
            estimates=tuple(estimates),
            camera_info_topic=cit,
            path=None,
        )

    @classmethod
    def load(cls, path: str | Path) -> LogProfile:
        """Read a profile YAML; a bad file raises :class:`FlightLogError` naming file and field."""
        import yaml

        p = Path(path)
        if not p.is_file():
            raise FlightLogError(f"{p}: log profile not found")
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError) as e:
            mark = getattr(e, "problem_mark", None)
            line = f" line {mark.line + 1}" if mark is not None else ""
            raise FlightLogError(f"{p}{line}: not a valid YAML log profile ({type(e).__name__})") from None
        prof = cls.from_dict(data, base_dir=p.parent, where=str(p))
        object.__setattr__(prof, "path", p)
        return prof

    @property
    def object_infos(self) -> list[ObjectInfo]:
        """The objects the profile describes."""
        return [o for o, _ in self.objects]
