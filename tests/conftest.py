"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "real-data"


@pytest.fixture(autouse=True, scope="session")
def _evo_settings_in_a_temporary_home(tmp_path_factory):
    """evo.tools writes ~/.evo/settings.json when first imported (its path is fixed at import):
    import it once with HOME in a temporary folder, so the tests leave the user's home alone."""
    import os

    home = os.environ.get("HOME")
    os.environ["HOME"] = str(tmp_path_factory.mktemp("home"))
    try:
        import evo.tools.settings  # noqa: F401
    except ImportError:  # the tests that need evo say so themselves
        pass
    finally:
        if home is None:
            del os.environ["HOME"]
        else:
            os.environ["HOME"] = home
    yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def real_data() -> Path:
    """The real logs in ../shared/real-data (tests using it skip when it is absent)."""
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real-data not present")
    return REAL_DATA


class RrdContents:
    """A .rrd read back with rerun's own reader (``rerun.chunk.RrdReader``): per entity its rows,
    each ``(timelines, components)`` — ``timelines`` maps ``time`` (seconds) and ``frame`` to the
    row's index values (empty for static rows), ``components`` maps ``Archetype:field`` to the
    logged value (non-null only)."""

    def __init__(self, path: Path) -> None:
        from rerun.chunk import RrdReader

        self.rows: dict[str, list[tuple[dict, dict]]] = {}
        for chunk in RrdReader(path).stream():
            cols = chunk.to_record_batch().to_pydict()
            timelines = [t for t in chunk.timeline_names if t in cols]
            comps = [c for c in cols if ":" in c]
            for r in range(chunk.num_rows):
                idx = {}
                for t in timelines:
                    v = cols[t][r]
                    idx[t] = v.total_seconds() if hasattr(v, "total_seconds") else v
                vals = {c: cols[c][r] for c in comps if cols[c][r] is not None}
                self.rows.setdefault(chunk.entity_path, []).append((idx, vals))

    @property
    def entities(self) -> set[str]:
        return {e for e in self.rows if not e.startswith("/__")}

    def times(self, entity: str, component: str, timeline: str = "time") -> list:
        """Sorted index values of the rows of ``entity`` that log ``component``."""
        return sorted(i[timeline] for i, v in self.rows.get(entity, []) if component in v and timeline in i)

    def latest(self, entity: str, component: str, t: float, timeline: str = "time"):
        """``component`` of ``entity`` as the viewer shows it at ``t`` (latest-at), None when it
        was never logged or an ``rr.Clear`` of the entity (or a recursive one of a parent) came
        after it."""
        best, t_data = None, None
        for i, v in self.rows.get(entity, []):
            ti = i.get(timeline, -np.inf)
            if component in v and ti <= t and (t_data is None or ti >= t_data):
                best, t_data = v[component], ti
        if t_data is None:
            return None
        for e, rows in self.rows.items():
            own = e == entity
            if not (own or entity.startswith(e.rstrip("/") + "/")):
                continue
            for i, v in rows:
                rec = v.get("Clear:is_recursive")
                if rec is not None and (own or bool(rec[0] if isinstance(rec, list) else rec)):
                    tc = i.get(timeline, -np.inf)
                    if t_data <= tc <= t:
                        return None
        return best


@pytest.fixture
def read_rrd():
    """``read_rrd(path) -> RrdContents``."""
    return RrdContents


class LabLog:
    """A flight log written the way a lab records it, and its log profile: realsense-ros raw
    mono8 images on ``/camera/fisheye1/image_raw``, vicon_bridge ``TransformStamped`` bodies
    ``/vicon/<body>/<body>`` (100 Hz), no CameraInfo, no ``/tf_static``, no metadata, no true
    keypoints. The drone flies at 0.5 m/s along x towards a gate at (4, 0, 1.5)."""

    T0 = 1_700_000_000_000_000_000
    N = 10  #: images, 30 Hz

    @staticmethod
    def camera():
        from agilesight.calib import FisheyeCamera

        return FisheyeCamera.t265()

    @staticmethod
    def T_B_C() -> np.ndarray:
        from agilesight.geometry import R_B_C_FORWARD, make_T

        return make_T(R_B_C_FORWARD, [0.1, 0, 0])

    GATE = np.array([[1.0, 0, 0, 4.0], [0, 1, 0, 0.0], [0, 0, 1, 1.5], [0, 0, 0, 1]])

    @classmethod
    def T_W_B(cls, t_ns: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = (0.5 * (t_ns - cls.T0) / 1e9, 0.0, 1.5)
        return T

    @classmethod
    def stamp(cls, j: int) -> int:
        """Exposure stamp of image ``j``."""
        return cls.T0 + 5_000_000 + j * 33_333_333

    @classmethod
    def expected_truth(cls, stamp: int) -> np.ndarray:
        """The gate's 4 keypoints (pixels) seen from the drone at ``stamp``, computed directly."""
        from agilesight.geometry import invert_T, transform_points
        from agilesight.objects import gate_keypoints_seen_from

        T_C_G = invert_T(cls.T_W_B(stamp) @ cls.T_B_C()) @ cls.GATE
        P = transform_points(T_C_G, gate_keypoints_seen_from(invert_T(T_C_G)[:3, 3]))
        return cls.camera().project(P)

    @classmethod
    def write(cls, folder: Path, camera: bool = True) -> tuple[Path, Path]:
        """Write ``lab.mcap`` and ``lab.yaml`` (with ``camera: cam.yaml`` and ``T_B_C`` unless
        not ``camera``) into ``folder``; returns both paths."""
        import yaml
        from mcap_ros2.writer import Writer

        from agilesight.flightlog_msgs import header, msgdef, transform_dict
        from agilesight.geometry import pose7_from_T

        cam = cls.camera()
        path = folder / "lab.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            ts = w.register_msgdef(
                "geometry_msgs/msg/TransformStamped", msgdef("geometry_msgs/msg/TransformStamped")
            )
            im = w.register_msgdef("sensor_msgs/msg/Image", msgdef("sensor_msgs/msg/Image"))
            for k in range(40):
                t = cls.T0 + k * 10_000_000
                for body, T in (("drone", cls.T_W_B(t)), ("gate_1", cls.GATE)):
                    msg = {
                        "header": header(t, "world"),
                        "child_frame_id": body,
                        "transform": transform_dict(T),
                    }
                    w.write_message(f"/vicon/{body}/{body}", ts, msg, log_time=t)
            for j in range(cls.N):
                t = cls.stamp(j)
                img = {
                    "header": header(t, "camera_fisheye1_optical_frame"),
                    "height": cam.height,
                    "width": cam.width,
                    "encoding": "mono8",
                    "is_bigendian": 0,
                    "step": cam.width,
                    "data": np.full((cam.height, cam.width), 30 + 10 * j, np.uint8).tobytes(),
                }
                w.write_message("/camera/fisheye1/image_raw", im, img, log_time=t + 1)
            w.finish()
        prof = {
            "image_topic": "/camera/fisheye1/image_raw",
            "drone": "/vicon/drone/drone",
            "objects": [{"name": "gate_1", "topic": "/vicon/gate_1/gate_1", "class": "gate", "size": 1.5}],
        }
        if camera:
            cam.save(folder / "cam.yaml")
            prof.update(camera="cam.yaml", T_B_C=[float(v) for v in pose7_from_T(cls.T_B_C())])
        (folder / "lab.yaml").write_text(yaml.safe_dump(prof))
        return path, folder / "lab.yaml"


@pytest.fixture
def lab_log() -> type[LabLog]:
    """The :class:`LabLog` writer (``lab_log.write(tmp_path)``) and its expected truth."""
    return LabLog
