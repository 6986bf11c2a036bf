"""``data annotate``: mocap-log auto-labels match the projected truth; occlusion; bad logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.app.cli import main
from agilesight.calib import FisheyeCamera
from agilesight.datasets.annotate import SceneBody, annotate_frame, ray_hits
from agilesight.datasets.labels import make_object
from agilesight.datasets.yolo import read_yolo
from agilesight.flightlog import FlightLog, FlightLogWriter, ObjectInfo
from agilesight.geometry import R_B_C_FORWARD, invert_T, make_T, rot_z, transform_points
from agilesight.objects import cylinder_keypoints, gate_keypoints_seen_from

CAM = FisheyeCamera.t265()
T_B_C = make_T(R_B_C_FORWARD, [0.1, 0.0, -0.02])
GATE_T = make_T(rot_z(np.pi + 0.2), [5.0, 0.3, 1.5])
CYL_T = make_T(np.eye(3), [4.0, -1.0, 0.6])
V, YAW_RATE = np.array([1.0, 0.2, 0.0]), 0.5


def _T_W_B(t: float) -> np.ndarray:
    return make_T(rot_z(YAW_RATE * t - 0.4), np.array([0.0, 0.0, 1.5]) + V * t)


def _truth(t: float) -> list:
    T_W_C = _T_W_B(t) @ T_B_C
    T_C_W = invert_T(T_W_C)
    out = []
    p_G = transform_points(invert_T(GATE_T), T_W_C[:3, 3][None])[0]
    for cls, T, kp_O in (
        (0, GATE_T, gate_keypoints_seen_from(p_G, 1.5)),
        (1, CYL_T, cylinder_keypoints(1.0)),
    ):
        P_C = transform_points(T_C_W @ T, kp_O)
        ok = CAM.visible(P_C)
        kp = np.zeros((len(kp_O), 3))
        kp[ok, :2] = CAM.project(P_C)[ok]
        kp[ok, 2] = 2
        out.append(make_object(cls, kp, name="gate_1" if cls == 0 else "pole_1"))
    return out


def write_log(path: Path, truth_lag: float = 0.0, camera: bool = True, seconds: float = 1.0) -> Path:
    """Mocap 100 Hz, images 30 Hz between mocap samples; truth at image time + truth_lag."""
    with FlightLogWriter(path) as w:
        w.set_metadata(
            scenario="test",
            seed=0,
            drone="drone",
            objects=[ObjectInfo("gate_1", "gate", size=1.5), ObjectInfo("pole_1", "cylinder", length=1.0)],
        )
        if camera:
            w.camera_info(1, CAM)
        w.tf_static(1, "body", "camera", T_B_C)
        for k in range(int(seconds * 100) + 11):
            t_ns = 1_000_000 + k * 10_000_000
            w.pose(t_ns, _T_W_B(t_ns / 1e9), name="drone")
            # the gate's mocap body frame M is offset from the object frame: T_M_O = I here
            w.pose(t_ns, GATE_T, name="gate_1")
            w.pose(t_ns, CYL_T, name="pole_1")
        img = np.zeros((CAM.height, CAM.width), np.uint8)
        for j in range(int(seconds * 30)):
            t_ns = 50_000_000 + j * 33_333_333
            w.image(t_ns, img, fmt="png")
            w.keypoints(t_ns, _truth(t_ns / 1e9 + truth_lag))
    return path


def _compare(out: Path, log: Path) -> float:
    truth = FlightLog.read(log).keypoints("/truth/keypoints")
    ds = read_yolo(out)
    assert len(ds.images) == len(truth)
    worst = 0.0
    for im in ds.images:
        objs = {o.name: o for o in truth[im.meta["stamp_ns"]]}
        assert {o.name for o in im.objects} == {n for n, o in objs.items() if o.visible.any()}
        for o in im.objects:
            t = objs[o.name]
            np.testing.assert_array_equal(o.keypoints[:, 2] > 0, t.keypoints[:, 2] > 0)
            sel = t.keypoints[:, 2] > 0
            worst = max(worst, float(np.abs(o.keypoints[sel, :2] - t.keypoints[sel, :2]).max()))
    return worst


def test_labels_match_projected_truth_within_half_a_pixel(tmp_path, capsys):
    log = write_log(tmp_path / "f.mcap")
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "ds"), "--val", "0.2"]) == 0
    assert _compare(tmp_path / "ds", log) <= 0.5
    assert main(["data", "check", str(tmp_path / "ds"), "--quiet"]) == 0


def test_time_offset_is_applied(tmp_path):
    log = write_log(tmp_path / "f.mcap", truth_lag=0.03)
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "a")]) == 0
    assert _compare(tmp_path / "a", log) > 0.5
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "b"), "--time-offset", "0.03"]) == 0
    assert _compare(tmp_path / "b", log) <= 0.5


def test_keypoints_hidden_by_other_objects_are_occluded():
    T_W_C = make_T(R_B_C_FORWARD, [0.0, 0.0, 0.0])
    gate = SceneBody("g", "gate", make_T(np.eye(3), [5.0, 0.0, 0.0]))
    # a thick pole on the line of sight to the corner at (5, 0.75, 0.75)
    pole = SceneBody("p", "cylinder", make_T(np.eye(3), [2.5, 0.375, 0.2]), length=0.4, diameter=0.2)
    # a pole behind the gate whose top is hidden by the gate's top bar, bottom seen through the opening
    far = SceneBody("f", "cylinder", make_T(np.eye(3), [8.0, 0.0, 0.0]), length=1.3, diameter=0.1)
    g, p, f = annotate_frame(T_W_C, CAM, [gate, pole, far])
    P_W = transform_points(gate.T_W_O, gate_keypoints_seen_from([-5.0, 0, 0], 1.5))
    hidden = [j for j in range(4) if np.allclose(P_W[j], [5, 0.75, 0.75])]
    assert len(hidden) == 1
    assert g.keypoints[hidden[0], 2] == 1 and (np.delete(g.keypoints[:, 2], hidden[0]) == 2).all()
    assert (p.keypoints[:, 2] == 2).all()
    assert f.keypoints[0, 2] == 1 and f.keypoints[2, 2] == 2
    assert g.meta["distance"] == pytest.approx(5.0)
    # the gate's box holds the projected outer frame, wider than its corners
    assert g.box_xyxy[0] < g.keypoints[:, 0].min() - 1 and g.box_xyxy[2] > g.keypoints[:, 0].max() + 1


def test_fully_hidden_objects_are_left_out_unless_asked():
    T_W_C = make_T(R_B_C_FORWARD, [0.0, 0.0, 0.5])
    wall = SceneBody("wall", "cylinder", make_T(np.eye(3), [3.0, 0.0, -0.5]), length=2.0, diameter=0.6)
    thin = SceneBody("thin", "cylinder", make_T(np.eye(3), [6.0, 0.0, 0.0]), length=1.0, diameter=0.05)
    assert [o.name for o in annotate_frame(T_W_C, CAM, [wall, thin])] == ["wall"]
    kept = annotate_frame(T_W_C, CAM, [wall, thin], keep_occluded=True)
    assert [o.name for o in kept] == ["wall", "thin"] and (kept[1].keypoints[:, 2] == 1).all()


def test_ray_tests_against_gate_bars_and_cylinder():
    gate = SceneBody("g", "gate", np.eye(4))
    assert ray_hits(np.array([-3.0, 0, 0.8]), np.array([3.0, 0, 0.8]), gate)  # through the top bar
    assert not ray_hits(np.array([-3.0, 0, 0.0]), np.array([3.0, 0, 0.0]), gate)  # through the opening
    cyl = SceneBody("c", "cylinder", make_T(np.eye(3), [0.0, 0, 0]), length=1.0, diameter=0.2)
    assert ray_hits(np.array([-3.0, 0, 0.5]), np.array([3.0, 0, 0.5]), cyl)
    assert not ray_hits(np.array([-3.0, 0, 1.2]), np.array([3.0, 0, 1.2]), cyl)
    assert not ray_hits(np.array([-3.0, 0, 0.5]), np.array([-0.5, 0, 0.5]), cyl)  # stops before it


def test_object_frame_offset_T_M_O_from_metadata(tmp_path):
    """A mocap body whose marker frame differs from the object frame (T_M_O) is labelled in the
    object frame."""
    T_M_O = make_T(Rotation.from_euler("z", 0.3).as_matrix(), [0.0, 0.0, -0.2])
    path = tmp_path / "o.mcap"
    with FlightLogWriter(path) as w:
        w.set_metadata(drone="drone", objects=[ObjectInfo("gate_1", "gate", T_M_O=T_M_O)])
        w.camera_info(1, CAM)
        w.tf_static(1, "body", "camera", T_B_C)
        for k in range(1, 30):
            w.pose(k * 10_000_000, _T_W_B(0.0), name="drone")
            w.pose(k * 10_000_000, GATE_T @ invert_T(T_M_O), name="gate_1")
        w.image(100_000_000, np.zeros((CAM.height, CAM.width), np.uint8), fmt="png")
    assert main(["data", "annotate", str(path), "--out", str(tmp_path / "d")]) == 0
    (o,) = read_yolo(tmp_path / "d").images[0].objects
    t = _truth(0.0)[0]
    np.testing.assert_allclose(o.keypoints[:, :2], t.keypoints[:, :2], atol=1e-4)


def test_bad_logs_exit_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n garbage")
    assert main(["data", "annotate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.mcap" in err[0]
    nocam = write_log(tmp_path / "nocam.mcap", camera=False, seconds=0.2)
    assert main(["data", "annotate", str(nocam), "--out", str(tmp_path / "o")]) == 2
    assert "no camera model" in capsys.readouterr().err
    assert main(["data", "annotate", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "o" / "data.yaml").exists()


@pytest.mark.slow
def test_synthetic_flight_labels_match_renderer_truth(tmp_path):
    """On a rendered flight (``data flight``) the auto-labels equal the renderer's truth:
    the same objects, the same visibility, keypoints within 0.5 px."""
    log = tmp_path / "f.mcap"
    rc = main(
        [
            "data",
            "flight",
            "--out",
            str(log),
            "--scenario",
            "case1",
            "--seed",
            "0",
            "--seconds",
            "2",
            "--fps",
            "10",
        ]
    )
    if rc != 0:
        pytest.skip("data flight (the renderer) is not available")
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "ds")]) == 0
    truth = FlightLog.read(log).keypoints("/truth/keypoints")
    ds = read_yolo(tmp_path / "ds")
    n = 0
    for im in ds.images:
        t = {o.name: o for o in truth[im.meta["stamp_ns"]]}
        assert {o.name for o in im.objects} == set(t)
        for o in im.objects:
            np.testing.assert_array_equal(o.keypoints[:, 2], t[o.name].keypoints[:, 2])
            sel = o.keypoints[:, 2] > 0
            assert np.abs(o.keypoints[sel, :2] - t[o.name].keypoints[sel, :2]).max() <= 0.5
            n += int(sel.sum())
    assert n > 20


def test_profile_maps_foreign_topics_camera_file_and_extrinsics(tmp_path):
    """A log with other topic names, no CameraInfo, no /tf_static and no metadata, read through
    a log profile (camera file, T_B_C, drone and object topics)."""
    import yaml

    from agilesight.geometry import pose7_from_T

    path = tmp_path / "lab.mcap"
    with FlightLogWriter(path) as w:
        for k in range(1, 40):
            t_ns = k * 10_000_000
            w.pose(t_ns, _T_W_B(t_ns / 1e9), name="quad")
            w.pose(t_ns, GATE_T, name="g1")
        for j in range(3):
            w.image(
                50_000_000 + j * 33_333_333,
                np.zeros((CAM.height, CAM.width), np.uint8),
                topic="/cam/img",
                fmt="png",
            )
    CAM.save(tmp_path / "cam.yaml")
    prof = {
        "image_topic": "/cam/img",
        "camera": "cam.yaml",
        "T_B_C": [float(v) for v in pose7_from_T(T_B_C)],
        "drone": "/mocap/quad",
        "objects": [{"name": "gate_1", "topic": "/mocap/g1", "class": "gate", "size": 1.5}],
    }
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(prof))
    assert (
        main(
            [
                "data",
                "annotate",
                str(path),
                "--profile",
                str(tmp_path / "p.yaml"),
                "--out",
                str(tmp_path / "d"),
            ]
        )
        == 0
    )
    ds = read_yolo(tmp_path / "d")
    assert len(ds.images) == 3
    for im in ds.images:
        (o,) = im.objects
        t = _truth(im.meta["stamp_ns"] / 1e9)[0]
        np.testing.assert_allclose(o.keypoints, t.keypoints, atol=1e-4)


def test_val_is_never_empty_on_a_log_shorter_than_the_val_window(tmp_path):
    """A 1 s log never reaches the last 20 % of a 10 s window; its last frames go to val instead."""
    log = write_log(tmp_path / "f.mcap")
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "ds"), "--val", "0.2"]) == 0
    ds = read_yolo(tmp_path / "ds")
    stamps = {s: sorted(im.meta["stamp_ns"] for im in ds.images if im.split == s) for s in ("train", "val")}
    assert len(stamps["val"]) == 6 and len(stamps["train"]) == 24
    assert min(stamps["val"]) > max(stamps["train"])  # one contiguous block at the end


def test_a_single_frame_cannot_be_split_and_nothing_is_written(tmp_path, capsys):
    log = write_log(tmp_path / "one.mcap", seconds=0.04)
    assert len(FlightLog.read(log).image_stamps_ns) == 1
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "o"), "--val", "0.2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "one.mcap" in err[0] and "--val" in err[0]
    assert not (tmp_path / "o").exists()
    assert main(["data", "annotate", str(log), "--out", str(tmp_path / "o")]) == 0  # --val 0: all train


def test_annotate_into_a_rendered_set_is_refused_and_overwrite_replaces_it(tmp_path, capsys):
    log = write_log(tmp_path / "f.mcap", seconds=0.2)
    out = tmp_path / "ds"
    (out / "images" / "train").mkdir(parents=True)
    (out / "images" / "train" / "s0_0000001.png").write_bytes(b"not ours")
    (out / "render.json").write_text("{}")
    assert main(["data", "annotate", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0]
    assert sorted(p.name for p in out.rglob("*")) == ["images", "render.json", "s0_0000001.png", "train"]
    assert main(["data", "annotate", str(log), "--out", str(out), "--overwrite"]) == 0
    assert not (out / "render.json").exists() and not (out / "images" / "train" / "s0_0000001.png").exists()
    assert len(read_yolo(out).images) == 6
