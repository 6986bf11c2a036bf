"""Flight log writer/reader: round trips, ROS 2 tool compatibility, profiles and bad input."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.calib.camera import FisheyeCamera, PinholeCamera
from agilesight.detection import KeypointObject
from agilesight.errors import FlightLogError
from agilesight.flightlog import FlightLog, FlightLogWarning, FlightLogWriter, LogProfile, ObjectInfo
from agilesight.flightlog_msgs import header, msgdef, pose_dict, transform_dict
from agilesight.geometry import T_from_pose7, make_T, rot_z

T0 = 1_700_000_000_000_000_000


def _T(i: int) -> np.ndarray:
    R = Rotation.from_euler("xyz", [0.1 * i, -0.05 * i, 0.3 * i]).as_matrix()
    return make_T(R, [0.5 * i, -0.2 * i, 1.0 + 0.01 * i])


def _write_flight(path: Path, n: int = 10, fmt: str = "png", color: bool = False) -> dict:
    rng = np.random.default_rng(0)
    cam = FisheyeCamera.t265()
    T_B_C = T_from_pose7([0.1, 0.0, 0.02, -0.5, 0.5, -0.5, 0.5])
    objs = [ObjectInfo("gate_1", "gate", size=1.4), ObjectInfo("cylinder_1", "cylinder", length=1.2)]
    imgs = []
    with FlightLogWriter(path) as w:
        w.set_metadata(scenario="real2", seed=7, drone="drone", objects=objs, extra={"fps": 30})
        w.camera_info(T0, cam)
        w.tf_static(T0, parent="body", child="camera", T_parent_child=T_B_C)
        for i in range(n):
            t = T0 + i * 33_333_333
            img = rng.integers(0, 255, (400, 424, 3) if color else (400, 424), dtype=np.uint8)
            imgs.append(img)
            w.image(t, img, fmt=fmt)
            w.pose(t, _T(i), name="drone")
            w.pose(t, make_T(rot_z(0.3), [4, 1, 1.5]), name="gate_1")
            w.pose(t, make_T(np.eye(3), [2, -1, 0]), name="cylinder_1")
            w.twist(t, "drone", [1.0, 0.0, 0.1], [0.0, 0.0, 0.2])
            kp = np.array([[10.0, 20, 2], [30, 20, 2], [30, 40, 1], [10, 40, 0]])
            w.keypoints(t, [KeypointObject(0, [10, 20, 30, 40], kp, name="gate_1", meta={"distance": 3.5})])
            det = KeypointObject(
                1,
                [1, 2, 3, 4],
                np.ones((3, 3)),
                0.8,
                "",
                {"stage1_score": 0.5},
                [0.9, 0.4, 0.7],
                [1.0, 2.5, 0.5],
            )
            w.keypoints(t, [det], topic="/detections")
            cov = np.diag([0.01, 0.02, 0.03, 0.1, 0.2, 0.3 + i])
            w.estimate(t, "gate_0", _T(i), cov)
            w.cmd_vel(t, [1.0, 2.0, 3.0 + i], yaw_rate=0.1 * i)
    return {"cam": cam, "T_B_C": T_B_C, "objs": objs, "imgs": imgs, "n": n}


@pytest.fixture
def flight(tmp_path: Path) -> tuple[Path, dict]:
    p = tmp_path / "flight.mcap"
    return p, _write_flight(p)


def test_round_trip_of_every_record(flight: tuple[Path, dict]) -> None:
    path, ref = flight
    log = FlightLog.read(path)
    assert log.camera == ref["cam"]
    np.testing.assert_allclose(log.T_B_C, ref["T_B_C"], atol=1e-12)
    assert log.drone == "drone"
    assert [(o.name, o.cls, o.size, o.length) for o in log.objects] == [
        ("gate_1", "gate", 1.4, 1.0),
        ("cylinder_1", "cylinder", 1.5, 1.2),
    ]
    assert log.metadata["scenario"] == "real2" and log.metadata["seed"] == 7 and log.metadata["fps"] == 30
    assert set(log.poses) == {"drone", "gate_1", "cylinder_1"}
    stamps = T0 + np.arange(ref["n"]) * 33_333_333
    np.testing.assert_array_equal(log.poses["drone"].stamps_ns, stamps)
    np.testing.assert_allclose(log.poses["drone"].T, np.stack([_T(i) for i in range(ref["n"])]), atol=1e-12)
    np.testing.assert_array_equal(log.image_stamps_ns, stamps)
    imgs = list(log.iter_images())
    assert [s for s, _ in imgs] == list(stamps)
    for (_, got), want in zip(imgs, ref["imgs"], strict=True):
        np.testing.assert_array_equal(got, want)  # png is lossless, mono stays mono
    kp = log.keypoints()
    assert sorted(kp) == list(stamps)
    o = kp[int(stamps[0])][0]
    assert o.class_id == 0 and o.name == "gate_1" and o.meta == {"distance": 3.5}
    np.testing.assert_array_equal(o.keypoints[:, 2], [2, 2, 1, 0])
    np.testing.assert_array_equal(o.box_xyxy, [10, 20, 30, 40])
    det = log.keypoints("/detections")[int(stamps[3])][0]
    assert det.class_name == "cylinder" and det.keypoints.shape == (3, 3) and det.score == pytest.approx(0.8)
    # a detection's keypoint confidences and spreads come back typed, not in meta
    assert det.meta == {"stage1_score": 0.5} and o.kpt_conf is None and o.kpt_spread is None
    np.testing.assert_array_equal(det.kpt_conf, [0.9, 0.4, 0.7])
    np.testing.assert_array_equal(det.kpt_spread, [1.0, 2.5, 0.5])
    np.testing.assert_allclose(log.estimates["gate_0"].T[4], _T(4), atol=1e-12)
    np.testing.assert_allclose(
        log.estimate_covariances["gate_0"][4], np.diag([0.01, 0.02, 0.03, 0.1, 0.2, 4.3])
    )
    ts, tv, tw = log.twists["drone"]
    np.testing.assert_array_equal(ts, stamps)
    np.testing.assert_allclose(tv[0], [1.0, 0.0, 0.1]) and np.testing.assert_allclose(tw[0], [0, 0, 0.2])
    st, v, yr = log.cmd_vel
    np.testing.assert_array_equal(st, stamps)
    np.testing.assert_allclose(v[2], [1, 2, 5]) and np.testing.assert_allclose(yr, 0.1 * np.arange(ref["n"]))


def test_jpeg_colour_images_decode_as_bgr(tmp_path: Path) -> None:
    p = tmp_path / "c.mcap"
    img = np.zeros((40, 50, 3), np.uint8)
    img[..., 0] = 200  # blue in BGR
    with FlightLogWriter(p) as w:
        w.image(5, img, fmt="jpeg", quality=95)
    ((stamp, got),) = list(FlightLog.read(p).iter_images())
    assert stamp == 5 and got.shape == (40, 50, 3)
    assert abs(int(got[..., 0].mean()) - 200) <= 2 and got[..., 2].mean() < 3


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_ros2_reader_decodes_every_message_with_standard_types(flight: tuple[Path, dict]) -> None:
    from mcap_ros2.reader import read_ros2_messages

    path, ref = flight
    types: dict[str, str] = {}
    count = 0
    for m in read_ros2_messages(str(path)):
        types[m.channel.topic] = m.schema.name
        count += 1
        if m.channel.topic == "/mocap/drone":
            assert m.ros_msg.header.frame_id == "world"
            assert m.log_time_ns == m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec
    assert types == {
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
        "/mocap/drone": "geometry_msgs/msg/PoseStamped",
        "/mocap/gate_1": "geometry_msgs/msg/PoseStamped",
        "/mocap/cylinder_1": "geometry_msgs/msg/PoseStamped",
        "/mocap/drone/twist": "geometry_msgs/msg/TwistStamped",
        "/truth/keypoints": "agilesight_msgs/msg/KeypointArray",
        "/detections": "agilesight_msgs/msg/KeypointArray",
        "/estimates/gate_0": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/cmd_vel": "geometry_msgs/msg/TwistStamped",
    }
    assert count == 2 + 10 * 9


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_camera_info_is_equidistant_with_k1_to_k4(flight: tuple[Path, dict]) -> None:
    from mcap_ros2.reader import read_ros2_messages

    path, ref = flight
    (m,) = list(read_ros2_messages(str(path), topics=["/camera/camera_info"]))
    info = m.ros_msg
    cam = ref["cam"]
    assert info.distortion_model == "equidistant"
    np.testing.assert_array_equal(info.d, cam.k)
    np.testing.assert_array_equal(np.reshape(info.k, (3, 3)), cam.K)
    assert (info.width, info.height) == (424, 400)


def test_pinhole_camera_is_plumb_bob_with_zero_distortion(tmp_path: Path) -> None:
    p = tmp_path / "p.mcap"
    cam = PinholeCamera.from_fov(320, 240, np.deg2rad(90))
    with FlightLogWriter(p) as w:
        w.camera_info(0, cam)
    assert FlightLog.read(p).camera == cam


def test_evo_reads_the_mocap_and_estimate_topics(flight: tuple[Path, dict]) -> None:
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    path, ref = flight
    with Reader(path) as r:
        drone = file_interface.read_bag_trajectory(r, "/mocap/drone")
        est = file_interface.read_bag_trajectory(r, "/estimates/gate_0")
    ours = FlightLog.read(path)
    np.testing.assert_allclose(drone.positions_xyz, ours.poses["drone"].positions_xyz, atol=1e-12)
    np.testing.assert_allclose(drone.timestamps, ours.poses["drone"].t, atol=1e-9)
    q_wxyz = drone.orientations_quat_wxyz
    np.testing.assert_allclose(
        Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]]).as_matrix(), ours.poses["drone"].T[:, :3, :3], atol=1e-12
    )
    assert est.num_poses == ref["n"]


def test_writer_is_atomic_and_leaves_old_file_on_error(tmp_path: Path) -> None:
    p = tmp_path / "f.mcap"
    p.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with FlightLogWriter(p) as w:
            w.pose(1, np.eye(4))
            raise RuntimeError("boom")
    assert p.read_bytes() == b"old"
    assert list(tmp_path.iterdir()) == [p]
    w = FlightLogWriter(tmp_path / "g.mcap")
    w.pose(1, np.eye(4))
    assert not (tmp_path / "g.mcap").exists()  # only after close
    w.close()
    assert len(FlightLog.read(tmp_path / "g.mcap").poses["drone"]) == 1
    w2 = FlightLogWriter(tmp_path / "h.mcap")
    w2.pose(1, np.eye(4))
    del w2  # dropped without close: no output, no temporary file left
    assert sorted(q.name for q in tmp_path.iterdir()) == ["f.mcap", "g.mcap"]
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "g.mcap").stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


def test_writer_rejects_bad_shapes(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "f.mcap") as w:
        with pytest.raises(ValueError, match="4×4"):
            w.pose(1, np.eye(3))
        with pytest.raises(ValueError, match="uint8"):
            w.image(1, np.zeros((4, 4), np.float32))
        with pytest.raises(ValueError, match="6×6"):
            w.estimate(1, "gate_0", np.eye(4), np.eye(3))
        with pytest.raises(ValueError, match="jpeg or png"):
            w.image(1, np.zeros((4, 4), np.uint8), fmt="bmp")


# ------------------------------------------------------------------ bad input
def test_missing_file_and_not_an_mcap(tmp_path: Path) -> None:
    with pytest.raises(FlightLogError, match="not found"):
        FlightLog.read(tmp_path / "nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_text("t x y z\n")
    with pytest.raises(FlightLogError, match="not an MCAP file"):
        FlightLog.read(bad)
    with pytest.raises(FlightLogError, match="not a file"):
        FlightLog.read(tmp_path)


def test_truncated_file_keeps_messages_before_the_cut_with_a_warning(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    with FlightLogWriter(full, chunk_size=2000) as w:
        for i in range(400):
            w.pose(T0 + i * 5_000_000, _T(i))
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(
        FlightLogWarning, match=r"truncated or corrupt MCAP near byte \d+.*kept the \d+ messages"
    ):
        log = FlightLog.read(cut)
    n = len(log.poses["drone"])
    assert 50 < n < 400
    np.testing.assert_allclose(log.poses["drone"].T, np.stack([_T(i) for i in range(n)]), atol=1e-12)
    cut.write_bytes(data[:12])
    with pytest.raises(FlightLogError, match="truncated or corrupt MCAP"):
        FlightLog.read(cut)


def _raw_writer(path: Path):
    from mcap_ros2.writer import Writer

    f = open(path, "wb")
    return f, Writer(f)


def _pose_msg(t: int, T: np.ndarray) -> dict:
    return {"header": header(t, "world"), "pose": pose_dict(T)}


def test_nan_unsorted_and_duplicate_poses_are_repaired_with_counts(tmp_path: Path) -> None:
    p = tmp_path / "messy.mcap"
    f, w = _raw_writer(p)
    sc = w.register_msgdef("geometry_msgs/msg/PoseStamped", msgdef("geometry_msgs/msg/PoseStamped"))
    order = [0, 1, 2, 4, 3, 5, 5, 6, 7, 8, 9]
    for i in order:
        w.write_message("/mocap/drone", sc, _pose_msg(T0 + i * 10_000_000, _T(i)), log_time=T0 + i)
    nan = _T(10)
    nan[0, 3] = np.nan
    w.write_message("/mocap/drone", sc, _pose_msg(T0 + 10 * 10_000_000, nan), log_time=T0 + 10)
    w.write_message(
        "/mocap/drone", sc, {"header": header(T0 + 11 * 10_000_000, "world"), "pose": {}}, log_time=T0 + 11
    )
    w.finish()
    f.close()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        log = FlightLog.read(p)
    msgs = [str(r.message) for r in rec if issubclass(r.category, FlightLogWarning)]
    assert any("skipped 2 of 13 poses with NaN" in m for m in msgs), msgs
    assert any("1 timestamps out of order" in m for m in msgs), msgs
    assert any("dropped 1 poses with duplicate timestamps" in m for m in msgs), msgs
    s = log.poses["drone"]
    np.testing.assert_array_equal(s.stamps_ns, T0 + np.arange(10) * 10_000_000)
    np.testing.assert_allclose(s.T, np.stack([_T(i) for i in range(10)]), atol=1e-12)


def test_gaps_are_reported_and_recorded(tmp_path: Path) -> None:
    p = tmp_path / "gap.mcap"
    stamps = [T0 + i * 5_000_000 for i in range(100)] + [
        T0 + 2_000_000_000 + i * 5_000_000 for i in range(100)
    ]
    with FlightLogWriter(p) as w:
        for i, t in enumerate(stamps):
            w.pose(t, _T(i))
    with pytest.warns(
        FlightLogWarning, match=r"/mocap/drone: 1 gaps in the poses \(largest 1\.505 s after t = 0\.495 s\)"
    ):
        log = FlightLog.read(p)
    np.testing.assert_array_equal(log.pose_gaps["drone"], [[stamps[99], stamps[100]]])


# ------------------------------------------------------------------ profiles / other people's logs
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_profile_reads_nav2_turtlebot_log(real_data: Path) -> None:
    prof = LogProfile.from_dict(
        {
            "drone": "/amcl_pose",
            "objects": [
                {"name": "odom", "topic": "/odom", "class": "cylinder"},
                {"name": "base", "topic": "/tf:base_link", "class": "gate"},
            ],
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)  # the real log has gaps
        log = FlightLog.read(real_data / "nav2_turtlebot.mcap", prof)
    from mcap_ros2.reader import read_ros2_messages

    ref = [
        m.ros_msg for m in read_ros2_messages(str(real_data / "nav2_turtlebot.mcap"), topics=["/amcl_pose"])
    ]
    s = log.poses["drone"]
    assert log.drone == "drone" and len(s) == len({(m.header.stamp.sec, m.header.stamp.nanosec) for m in ref})
    p0 = ref[0].pose.pose.position
    np.testing.assert_allclose(s.positions_xyz[0], [p0.x, p0.y, p0.z])
    assert len(log.poses["odom"]) > 100 and len(log.poses["base"]) > 100
    assert [o.name for o in log.objects] == ["odom", "base"]
    assert log.topics["/odom"] == "nav_msgs/msg/Odometry"


def test_profile_errors_name_the_missing_topic_and_tf_frames(real_data: Path, tmp_path: Path) -> None:
    path = real_data / "nav2_turtlebot.mcap"
    prof_path = tmp_path / "p.yaml"
    prof_path.write_text("drone: /vicon/drone/drone\n")
    with pytest.raises(
        FlightLogError, match=r"topic /vicon/drone/drone not in the log \(profile .*p.yaml, field drone\)"
    ):
        FlightLog.read(path, LogProfile.load(prof_path))
    with pytest.raises(FlightLogError, match="carries frames base_link, left_wheel, odom, right_wheel"):
        FlightLog.read(path, LogProfile.from_dict({"drone": "/tf"}))
    with pytest.raises(FlightLogError, match="no transform to child frame 'camera'"):
        FlightLog.read(path, LogProfile.from_dict({"drone": {"topic": "/tf", "child": "camera"}}))
    with pytest.raises(FlightLogError, match="not an image type"):
        FlightLog.read(path, LogProfile.from_dict({"image_topic": "/odom"}))


def test_profile_yaml_resolves_camera_relative_to_its_folder(tmp_path: Path) -> None:
    d = tmp_path / "profiles"
    d.mkdir()
    FisheyeCamera.t265(scale=1.0).save(d / "left.yaml")
    (d / "p.yaml").write_text(
        "image_topic: /camera/fisheye1/image_raw\n"
        "camera: left.yaml\n"
        "T_B_C: [0.1, 0.0, 0.0, -0.5, 0.5, -0.5, 0.5]\n"
        "drone: /vicon/drone/drone\n"
        "objects:\n"
        "  - {name: gate_1, topic: /vicon/gate_1/gate_1, class: gate, size: 1.5,\n"
        "     T_M_O: [0, 0, -0.1, 0, 0, 0, 1]}\n"
        "  - {name: pole_1, topic: /vicon/pole_1/pole_1, class: cylinder, length: 1.0}\n"
    )
    prof = LogProfile.load(d / "p.yaml")
    assert prof.camera == d / "left.yaml"
    np.testing.assert_allclose(prof.T_B_C, T_from_pose7([0.1, 0, 0, -0.5, 0.5, -0.5, 0.5]))
    assert [(o.name, o.cls) for o in prof.object_infos] == [("gate_1", "gate"), ("pole_1", "cylinder")]
    np.testing.assert_allclose(prof.object_infos[0].T_M_O[:3, 3], [0, 0, -0.1])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("drone: [1, 2\n", r"line \d+: not a valid YAML"),
        ("dron: /x\n", r"bad.yaml: unknown key 'dron' \(did you mean 'drone'\?"),
        (
            "objects:\n  - {name: g, topic: /g, class: gate}\n"
            "  - {name: p, topic: /p, class: cylinder, lenght: 2}\n",
            r"bad.yaml: objects\[1\] \(p\): unknown key 'lenght' \(did you mean 'length'\?",
        ),
        (
            "objects:\n  - {name: g, topic: /g, clas: gate}\n",
            r"objects\[0\] \(g\): unknown key 'clas' \(did you mean 'class'\?",
        ),
        (
            "objects:\n  - {topic: /g, class: gate, colour: red}\n",
            r"objects\[0\]: unknown key 'colour' \(known: name,",
        ),
        (
            "estimates:\n  gate_1: {topic: /tf, chlid: gate_1}\n",
            r"estimates.gate_1: unknown key 'chlid' \(did you mean 'child'\?",
        ),
        (
            "drone: {topic: /d, T_M_B: [0, 0, 0, 0, 0, 0, 1]}\n",
            r"field 'drone': unknown key 'T_M_B' \(did you mean 'T_M_O'\?",
        ),
        (
            "objects:\n  - {name: g, topic: /g, class: tree}\n",
            r"objects\[0\] \(g\): field 'class' must be gate or cylinder",
        ),
        ("objects:\n  - {name: g, class: gate}\n", r"objects\[0\] \(g\): field 'topic' missing"),
        ("T_B_C: [1, 2, 3]\n", "field 'T_B_C': expected 7 finite numbers"),
        ("- a\n", "expected a YAML mapping"),
    ],
)
def test_bad_profile_names_file_and_field(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(FlightLogError, match=match):
        LogProfile.load(p)


def test_profile_reads_vicon_transforms_raw_images_and_applies_T_M_O(tmp_path: Path) -> None:
    p = tmp_path / "vicon.mcap"
    f, w = _raw_writer(p)
    ts = w.register_msgdef("geometry_msgs/msg/TransformStamped", msgdef("geometry_msgs/msg/TransformStamped"))
    im = w.register_msgdef("sensor_msgs/msg/Image", msgdef("sensor_msgs/msg/Image"))
    rgb = np.zeros((8, 6, 3), np.uint8)
    rgb[..., 0] = 255  # red in RGB
    for i in range(5):
        t = T0 + i * 10_000_000
        for body in ("drone", "gate_1"):
            msg = {"header": header(t, "world"), "child_frame_id": body, "transform": transform_dict(_T(i))}
            w.write_message(f"/vicon/{body}/{body}", ts, msg, log_time=t + 3_000_000)
        img = {
            "header": header(t, "fisheye1"),
            "height": 8,
            "width": 6,
            "encoding": "rgb8",
            "is_bigendian": 0,
            "step": 6 * 3 + 2,
            "data": np.concatenate([rgb.reshape(8, 18), np.zeros((8, 2), np.uint8)], axis=1).tobytes(),
        }
        w.write_message("/camera/fisheye1/image_raw", im, img, log_time=t + 1)
    w.finish()
    f.close()
    prof = LogProfile.from_dict(
        {
            "image_topic": "/camera/fisheye1/image_raw",
            "drone": "/vicon/drone/drone",
            "objects": [
                {
                    "name": "gate_1",
                    "topic": "/vicon/gate_1/gate_1",
                    "class": "gate",
                    "T_M_O": [0, 0, -0.5, 0, 0, 0, 1],
                }
            ],
        }
    )
    log = FlightLog.read(p, prof)
    np.testing.assert_array_equal(
        log.poses["drone"].stamps_ns, T0 + np.arange(5) * 10_000_000
    )  # header, not log time
    T_M_O = make_T(np.eye(3), [0, 0, -0.5])
    np.testing.assert_allclose(log.poses["gate_1"].T[2], _T(2) @ T_M_O, atol=1e-12)
    (stamp, got), *_ = list(log.iter_images())
    assert stamp == T0 and got.shape == (8, 6, 3)
    np.testing.assert_array_equal(got[..., 2], 255)  # came back as BGR
    np.testing.assert_array_equal(got[..., 0], 0)


def test_keypoints_of_a_missing_topic_is_an_error(flight: tuple[Path, dict]) -> None:
    path, _ = flight
    with pytest.raises(FlightLogError, match="topic /nothing not in the log"):
        FlightLog.read(path).keypoints("/nothing")


def test_tf_chain_parent_child_composes_moving_and_static_links(tmp_path: Path) -> None:
    p = tmp_path / "tf.mcap"
    f, w = _raw_writer(p)
    sc = w.register_msgdef("tf2_msgs/msg/TFMessage", msgdef("tf2_msgs/msg/TFMessage"))

    def tf(t: int, parent: str, child: str, T: np.ndarray) -> dict:
        return {
            "transforms": [
                {"header": header(t, parent), "child_frame_id": child, "transform": transform_dict(T)}
            ]
        }

    def map_odom(s: float) -> np.ndarray:
        return make_T(rot_z(0.1 * s), [0.2 * s, -0.1 * s, 0.0])

    def odom_base(s: float) -> np.ndarray:
        return make_T(rot_z(0.5 * s), [np.sin(s), np.cos(s), 0.0])

    T_base_laser = make_T(rot_z(np.pi / 2), [0.1, 0.0, 0.3])
    w.write_message("/tf_static", sc, tf(T0, "base_link", "laser", T_base_laser), log_time=T0)
    for k in range(0, 11):  # map → odom at 2 Hz over 5 s
        t = T0 + k * 500_000_000
        w.write_message("/tf", sc, tf(t, "map", "odom", map_odom(k * 0.5)), log_time=t)
    for k in range(0, 251):  # odom → base_link at 50 Hz
        t = T0 + k * 20_000_000
        w.write_message("/tf", sc, tf(t, "odom", "base_link", odom_base(k * 0.02)), log_time=t)
    w.finish()
    f.close()
    prof = LogProfile.from_dict({"drone": "/tf:map.laser"})
    assert prof.drone.parent == "map" and prof.drone.child == "laser"
    s = FlightLog.read(p, prof).poses["drone"]
    assert len(s) == 251
    i = 137  # between map → odom samples: that link is interpolated (linear / slerp)
    ts = i * 0.02
    k0 = int(ts // 0.5)
    a = (ts - 0.5 * k0) / 0.5
    T_mo = make_T(
        rot_z(0.1 * (0.5 * k0 + 0.5 * a)),
        map_odom(0.5 * k0)[:3, 3] * (1 - a) + map_odom(0.5 * k0 + 0.5)[:3, 3] * a,
    )
    np.testing.assert_allclose(s.T[i], T_mo @ odom_base(ts) @ T_base_laser, atol=1e-9)
    with pytest.raises(
        FlightLogError, match="no transform chain from 'world' to 'laser': frame 'map' has no parent"
    ):
        FlightLog.read(p, LogProfile.from_dict({"drone": "/tf:world.laser"}))


def test_tf_chain_on_nav2_map_to_base_link_follows_amcl(real_data: Path) -> None:
    from agilesight.tracking.evaluation import ape

    prof = LogProfile.from_dict(
        {"drone": "/tf:map.base_link", "objects": [{"name": "amcl", "topic": "/amcl_pose", "class": "gate"}]}
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)
        log = FlightLog.read(real_data / "nav2_turtlebot.mcap", prof)
    r = ape(log.poses["amcl"], log.poses["drone"], t_max_diff=0.05)
    assert r.stats["n"] > 100 and r.stats["rmse"] < 0.1  # the localiser's pose and its own tf agree


def _realsense_camera_info(path: Path, model: str, d: list[float], frame_id: str) -> None:
    """A CameraInfo the way realsense-ros records the T265 (no other topic needed here)."""
    from mcap_ros2.writer import Writer

    cam = FisheyeCamera.t265()
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CameraInfo", msgdef("sensor_msgs/msg/CameraInfo"))
        msg = {
            "header": header(T0, frame_id),
            "height": 800,
            "width": 848,
            "distortion_model": model,
            "d": d,
            "k": [2 * cam.fx, 0.0, 2 * cam.cx + 0.5, 0.0, 2 * cam.fy, 2 * cam.cy + 0.5, 0.0, 0.0, 1.0],
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "p": [0.0] * 12,
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        w.write_message("/camera/fisheye1/camera_info", schema, msg, log_time=T0, publish_time=T0)
        w.finish()


def test_camera_info_reads_as_the_ros_camera_file_reader_reads_it(tmp_path: Path) -> None:
    from agilesight.calib.camera import loads_camera

    k = [-0.0077, 0.0435, -0.0407, 0.0077]
    p = tmp_path / "rs.mcap"
    # realsense-ros labels the T265's equidistant model plumb_bob (5 numbers, the last 0)
    _realsense_camera_info(p, "plumb_bob", [*k, 0.0], "camera_fisheye1_optical_frame")
    cam = FlightLog.read(p).camera
    assert (
        isinstance(cam, FisheyeCamera) and cam.k == pytest.approx(k) and (cam.width, cam.height) == (848, 800)
    )
    K = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    ros_yaml = (
        "image_width: 848\nimage_height: 800\ncamera_name: camera_fisheye1_optical_frame\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: {K}}}\n"
        f"distortion_model: plumb_bob\ndistortion_coefficients: {{rows: 1, cols: 5, data: {[*k, 0.0]}}}\n"
    )
    assert loads_camera(ros_yaml, "rs.yaml") == cam
    # a real radial-tangential model is not read: one warning naming the topic, no camera
    p2 = tmp_path / "radtan.mcap"
    _realsense_camera_info(p2, "plumb_bob", [0.1, -0.2, 0.001, 0.002, 0.05], "camera_color_optical_frame")
    with pytest.warns(FlightLogWarning, match="fisheye1/camera_info.*radial-tangential"):
        assert FlightLog.read(p2).camera is None
