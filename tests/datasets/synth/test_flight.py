"""``agilesight data flight``: a synthetic MCAP log read back through FlightLog."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.calib import FisheyeCamera
from agilesight.datasets.synth.dynamics import default_T_B_C
from agilesight.datasets.synth.scenarios import make_scenario
from agilesight.flightlog import FlightLog


@pytest.fixture(scope="module")
def small_camera(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cam") / "small.yaml"
    FisheyeCamera.t265().scaled(0.5).save(p)
    return p


@pytest.fixture(scope="module")
def log_path(tmp_path_factory, small_camera) -> Path:
    out = tmp_path_factory.mktemp("flight") / "case2.mcap"
    args = ["data", "flight", "--out", str(out), "--scenario", "case2", "--seed", "4", "--seconds", "1.0"]
    assert main([*args, "--camera", str(small_camera), "--mono"]) == 0
    return out


def test_log_has_images_camera_extrinsics_and_metadata(log_path):
    log = FlightLog.read(log_path)
    assert log.camera.width == 212 and log.camera.fx == pytest.approx(FisheyeCamera.t265().scaled(0.5).fx)
    np.testing.assert_allclose(log.T_B_C, default_T_B_C(), atol=1e-9)
    assert log.drone == "drone"
    assert {o.name for o in log.objects} == {"gate_1", "cylinder_1", "cylinder_2"}
    assert log.metadata["scenario"] == "case2" and log.metadata["seed"] == 4
    stamps = log.image_stamps_ns
    assert len(stamps) == 31  # 30 Hz over 1 s, both ends
    np.testing.assert_allclose(np.diff(stamps), 1e9 / 30, atol=1)
    st, img = next(iter(log.iter_images()))
    assert img.dtype == np.uint8 and img.shape == (200, 212)


def test_mocap_at_100_hz_matches_the_scenario_truth(log_path):
    log = FlightLog.read(log_path)
    sc = make_scenario("case2", np.random.default_rng([4, 0]))
    g = log.poses["gate_1"]
    assert len(g.stamps_ns) == 101
    t = (g.stamps_ns - g.stamps_ns[0]) / 1e9
    for k in (0, 50, 100):
        np.testing.assert_allclose(g.T[k], sc.gates[0].T_W_O(t[k]), atol=1e-6)
    d = log.poses["drone"]
    np.testing.assert_allclose(d.T[0][:3, 3], sc.drone_start, atol=1e-9)


def test_truth_keypoints_are_the_projections_of_the_mocap_poses(log_path):
    log = FlightLog.read(log_path)
    kps = log.keypoints()
    assert set(kps) == set(log.image_stamps_ns.tolist())
    from agilesight.geometry import invert_T, transform_points
    from agilesight.objects import cylinder_keypoints, gate_keypoints_seen_from

    cam = log.camera
    n = 0
    for st, objs in kps.items():
        T_W_B, _ = log.poses["drone"].interpolate(np.array([st]))
        T_W_C = T_W_B[0] @ log.T_B_C
        for o in objs:
            T_W_O, _ = log.poses[o.name].interpolate(np.array([st]))
            T_C_O = invert_T(T_W_C) @ T_W_O[0]
            if o.class_id == 0:
                kp = gate_keypoints_seen_from(invert_T(T_C_O)[:3, 3])
            else:
                kp = cylinder_keypoints()
            uv = cam.project(transform_points(T_C_O, kp))
            vis = o.keypoints[:, 2] > 0
            # (the drone pose is interpolated between 100 Hz mocap samples: a few millipixels)
            np.testing.assert_allclose(o.keypoints[vis, :2], uv[vis], atol=0.02)
            n += int(vis.sum())
    assert n > 20


def test_mocap_noise_and_latency(tmp_path, small_camera, capsys):
    out = tmp_path / "n.mcap"
    args = ["data", "flight", "--out", str(out), "--scenario", "real3", "--seed", "1", "--seconds", "0.3"]
    assert (
        main(
            [
                *args,
                "--camera",
                str(small_camera),
                "--mocap-noise",
                "0.01",
                "--mocap-latency",
                "0.1",
                "--json",
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert res["images"] == 10
    log = FlightLog.read(out)
    sc = make_scenario("real3", np.random.default_rng([1, 0]))
    p = log.poses["gate_1"].positions_xyz
    err = p - sc.gates[0].T_W_O(0.0)[:3, 3]
    assert 0.003 < err.std() < 0.03


def test_unknown_scenario_is_one_line_error(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert main(["data", "flight", "--out", str(out), "--scenario", "nope", "--seconds", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'nope'" in err and "case1" in err and "real2" in err
    assert not out.exists()


def test_invalid_camera_and_unwritable_output(tmp_path, capsys):
    bad = tmp_path / "cam.yaml"
    bad.write_text("model: kb4\nfx: [\n")
    out = tmp_path / "x.mcap"
    assert main(["data", "flight", "--out", str(out), "--scenario", "case1", "--camera", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert (
        main(["data", "flight", "--out", str(blocker / "x.mcap"), "--scenario", "case1", "--seconds", "0.1"])
        == 2
    )
    assert "cannot create" in capsys.readouterr().err
    assert main(["data", "flight", "--out", str(tmp_path), "--scenario", "case1", "--seconds", "0.1"]) == 2
    assert "directory" in capsys.readouterr().err
    assert main(["data", "flight", "--out", str(out), "--scenario", "case1", "--seconds", "-1"]) == 2
    assert main(["data", "flight", "--out", str(out), "--scenario", "case1", "--seed", "-3"]) == 2
    assert not out.exists()


def test_interrupted_flight_leaves_no_file(tmp_path, small_camera, monkeypatch):
    import agilesight.datasets.synth.flight as flight

    calls = {"n": 0}
    real = flight.label_objects

    def boom(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(flight, "label_objects", boom)
    out = tmp_path / "k.mcap"
    args = ["data", "flight", "--out", str(out), "--scenario", "case1", "--seconds", "0.5"]
    assert main([*args, "--camera", str(small_camera)]) == 130
    assert not out.exists()
    assert not list(tmp_path.glob(".*tmp"))


def test_every_scenario_writes_a_log(tmp_path, small_camera):
    from agilesight.datasets.synth.flight import FlightConfig, render_flight
    from agilesight.datasets.synth.scenarios import SCENARIOS

    cam = FisheyeCamera.t265().scaled(0.25)
    for name in SCENARIOS:
        out = tmp_path / f"{name}.mcap"
        res = render_flight(out, FlightConfig(scenario=name, seed=2, seconds=0.1, mono=True), cam)
        assert res["images"] == 4 and res["scenario"] == name
        log = FlightLog.read(out)
        assert log.metadata["scenario"] == name
        assert set(log.poses) == {"drone", *(o.name for o in log.objects)}


def test_lab_style_log_reads_through_its_profile_as_the_contract_log(tmp_path, small_camera, capsys):
    """``data flight --lab``: realsense/vicon topics, raw images, marker frames off the object
    frames, no camera info, /tf_static, metadata or true keypoints; read through the profile and
    camera file written beside it, it gives the same images and object poses as the contract log of
    the same flight, and ``data annotate`` labels it as the renderer's own truth."""
    from mcap.reader import make_reader

    from agilesight.datasets.yolo import read_yolo
    from agilesight.flightlog_read import read_pose_topic
    from agilesight.profile import LogProfile

    common = [
        "--scenario",
        "case2",
        "--seed",
        "4",
        "--seconds",
        "0.3",
        "--camera",
        str(small_camera),
        "--mono",
    ]
    ours, lab = tmp_path / "ours.mcap", tmp_path / "lab.mcap"
    assert main(["data", "flight", "--out", str(ours), *common]) == 0
    capsys.readouterr()
    assert main(["data", "flight", "--out", str(lab), *common, "--lab", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["profile"] == str(tmp_path / "lab_profile.yaml")
    with open(lab, "rb") as f:
        summary = make_reader(f).get_summary()
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types["/camera/fisheye1/image_raw"] == "sensor_msgs/msg/Image"
    assert types["/vicon/gate_1/gate_1"] == "geometry_msgs/msg/TransformStamped"
    assert not {"/truth/keypoints", "/camera/camera_info", "/tf_static"} & set(types)

    ref = FlightLog.read(ours)
    log = FlightLog.read(lab, profile=LogProfile.load(res["profile"]))
    assert log.camera.fx == pytest.approx(ref.camera.fx) and log.camera.width == ref.camera.width
    np.testing.assert_allclose(log.T_B_C, ref.T_B_C, atol=1e-9)
    np.testing.assert_array_equal(log.image_stamps_ns, ref.image_stamps_ns)
    for name in ("drone", "gate_1", "cylinder_1"):
        np.testing.assert_allclose(log.poses[name].T, ref.poses[name].T, atol=1e-9)
    raw = read_pose_topic(lab, "/vicon/gate_1/gate_1")  # the marker frame, not the object frame
    assert np.linalg.norm(raw.T[0][:3, 3] - ref.poses["gate_1"].T[0][:3, 3]) > 0.5
    (_, a), (_, b) = next(iter(log.iter_images())), next(iter(ref.iter_images()))
    assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).mean() < 2.0  # raw vs JPEG

    assert (
        main(["data", "annotate", str(lab), "--profile", res["profile"], "--out", str(tmp_path / "d")]) == 0
    )
    truth = ref.keypoints("/truth/keypoints")
    n = 0
    for im in read_yolo(tmp_path / "d").images:
        t = {o.name: o for o in truth[im.meta["stamp_ns"]]}
        for o in im.objects:
            sel = o.keypoints[:, 2] > 0
            assert np.abs(o.keypoints[sel, :2] - t[o.name].keypoints[sel, :2]).max() <= 0.5
            n += int(sel.sum())
    assert n > 10
