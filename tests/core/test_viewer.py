"""``agilesight view`` writes a rerun recording that rerun itself accepts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.app.viewer import end_stamps, error_series, object_color
from agilesight.calib import FisheyeCamera
from agilesight.detection import KeypointObject, box_from_keypoints
from agilesight.flightlog import FlightLog, FlightLogWriter, ObjectInfo
from agilesight.geometry import R_B_C_FORWARD, invert_T, make_T, transform_points
from agilesight.objects import gate_keypoints_seen_from


def _write_flight(path: Path, with_estimates: bool, noisy_images: bool = False) -> None:
    cam = FisheyeCamera.t265()
    T_B_C = make_T(R_B_C_FORWARD, [0.1, 0, 0])
    T_W_G = make_T(np.eye(3), [4.0, 0.0, 1.5])
    with FlightLogWriter(path) as w:
        w.set_metadata(scenario="test", seed=0, drone="drone", objects=[ObjectInfo("gate_1", "gate")])
        w.camera_info(1_000_000_000, cam)
        w.tf_static(1_000_000_000, "body", "camera", T_B_C)
        for i in range(10):
            s = 1_000_000_000 + i * 33_333_333
            T_W_B = make_T(np.eye(3), [0.1 * i, 0.0, 1.5])
            w.pose(s, T_W_B, name="drone")
            w.pose(s, T_W_G, name="gate_1")
            T_C_G = invert_T(T_W_B @ T_B_C) @ T_W_G
            P = transform_points(T_C_G, gate_keypoints_seen_from(invert_T(T_C_G)[:3, 3]))
            uv = cam.project(P)
            kp = np.hstack([uv, np.full((4, 1), 2.0)])
            img = np.full((400, 424), 40 + i, np.uint8)
            if noisy_images:
                img = np.random.default_rng(i).integers(0, 255, (400, 424), dtype=np.uint8)
            w.image(s, img)
            w.keypoints(s, [KeypointObject(0, box_from_keypoints(kp), kp, name="gate_1")])
            if with_estimates:
                T_est = T_W_G.copy()
                T_est[0, 3] += 0.1
                w.estimate(s, "gate_1", T_est, np.eye(6) * 0.01)
                w.cmd_vel(s, np.array([1.0, 0.0, 0.0]))
                w.keypoints(
                    s, [KeypointObject(0, box_from_keypoints(kp), kp, score=0.9)], topic="/detections"
                )


def _verify(rrd: Path) -> None:
    rerun = Path(sys.executable).with_name("rerun")
    r = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_view_writes_a_verified_recording_with_tracks(tmp_path: Path) -> None:
    flight = tmp_path / "f.mcap"
    _write_flight(flight, with_estimates=True)
    rrd = tmp_path / "v.rrd"
    assert main(["view", str(flight), "--tracks", str(flight), "--out", str(rrd)]) == 0
    assert rrd.stat().st_size > 10_000
    _verify(rrd)


def test_error_series_pairs_tracks_with_truth(tmp_path: Path) -> None:
    flight = tmp_path / "f.mcap"
    _write_flight(flight, with_estimates=True)
    log = FlightLog.read(flight)
    errs = error_series(log, log)
    s, e = errs["gate_1"]
    assert len(s) == 10 and np.allclose(e, 0.1, atol=1e-6)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["view", "missing.mcap", "--out", "x.rrd"], "missing.mcap: flight log not found"),
        (["view", "FLIGHT", "--out", "x.png"], "must end in .rrd"),
        (["view", "FLIGHT", "--out", "x.rrd", "--max-images", "-1"], "--max-images must be >= 0"),
        (["view", "FLIGHT", "--out", "x.rrd", "--profile", "none.yaml"], "none.yaml: log profile not found"),
        (["view", "FLIGHT", "--out", "x.rrd", "--profile", "BADPROFILE"], "unknown key 'image'"),
        (["view", "FLIGHT", "--out", "x.rrd", "--tracks", "none.mcap"], "none.mcap: tracks log not found"),
        (["view", "FLIGHT", "--out", "DIR.rrd"], "is a directory"),
    ],
)
def test_view_bad_input_is_one_line_exit_2(tmp_path: Path, capsys, argv, match) -> None:
    flight = tmp_path / "f.mcap"
    _write_flight(flight, with_estimates=False)
    (tmp_path / "bad.yaml").write_text("image: /camera/image\n")
    (tmp_path / "d.rrd").mkdir()
    subst = {
        "FLIGHT": str(flight),
        "BADPROFILE": str(tmp_path / "bad.yaml"),
        "DIR.rrd": str(tmp_path / "d.rrd"),
    }
    argv = [subst.get(a, a) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
    assert not (tmp_path / "x.rrd").exists() and not list(tmp_path.glob(".x.rrd*"))


def test_until_leaves_out_later_data(tmp_path: Path) -> None:
    flight = tmp_path / "f.mcap"
    _write_flight(flight, with_estimates=True, noisy_images=True)
    full, cut = tmp_path / "full.rrd", tmp_path / "cut.rrd"
    assert main(["view", str(flight), "--tracks", str(flight), "--out", str(full)]) == 0
    assert main(["view", str(flight), "--tracks", str(flight), "--out", str(cut), "--until", "0.1"]) == 0
    _verify(cut)
    assert cut.stat().st_size < 0.6 * full.stat().st_size


# ---------------------------------------------------------------- a lab's own log, through --profile
def _write_tracks(path: Path, lab_log) -> None:
    """What 'agilesight track' writes: /detections every image (a detection in images 0-4, none
    after), track gate_1 published in images 0-5, track gate_2 in images 2-9."""
    with FlightLogWriter(path) as w:
        for j in range(lab_log.N):
            s = lab_log.stamp(j)
            kp = np.hstack([lab_log.expected_truth(s), np.full((4, 1), 2.0)])
            dets = [KeypointObject(0, box_from_keypoints(kp), kp, score=0.8)] if j < 5 else []
            w.keypoints(s, dets, topic="/detections")
            if j <= 5:
                w.estimate(s, "gate_1", lab_log.GATE, np.eye(6) * 0.01)
            if j >= 2:
                w.estimate(s, "gate_2", lab_log.GATE @ make_T(np.eye(3), [0, 1, 0]), np.eye(6) * 0.02)


def _packed(rgb: tuple[int, int, int]) -> int:
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_lab_log_with_profile_and_tracks(tmp_path: Path, capsys, read_rrd, lab_log) -> None:
    log, prof = lab_log.write(tmp_path)
    tracks, rrd = tmp_path / "tracks.mcap", tmp_path / "lab.rrd"
    _write_tracks(tracks, lab_log)
    argv = ["view", str(log), "--profile", str(prof), "--tracks", str(tracks), "--out", str(rrd)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "10 images, 2 tracks" in out and "projected from the mocap objects, on 10 images" in out
    _verify(rrd)
    r = read_rrd(rrd)
    t = r.times("/camera/image", "EncodedImage:blob")
    assert len(t) == lab_log.N
    assert {
        "/world/drone",
        "/world/truth/gate_1",
        "/world/tracks/gate_1",
        "/world/tracks/gate_2",
    } <= r.entities
    # true keypoints: the gate's corners projected from the mocap poses (+0.5: rerun's pixel centres)
    for j in (0, 3, 9):
        got = np.asarray(r.latest("/camera/image/truth/points", "Points2D:positions", t[j]))
        np.testing.assert_allclose(got, lab_log.expected_truth(lab_log.stamp(j)) + 0.5, atol=1e-3)
    # the detection seen in images 0-4 is gone from image 5 on
    box = "Boxes2D:half_sizes"
    assert r.latest("/camera/image/detections/boxes", box, t[4]) is not None
    for j in (5, 6, 9):
        assert r.latest("/camera/image/detections/boxes", box, t[j]) is None
        assert r.latest("/camera/image/detections/points", "Points2D:positions", t[j]) is None
    # track gate_1 ends after image 5; gate_2 runs to the end
    ell = "Ellipsoids3D:centers"
    assert r.latest("/world/tracks/gate_1", ell, t[5]) is not None
    assert r.latest("/world/tracks/gate_1", ell, t[6]) is None
    assert r.latest("/world/tracks/gate_1/pose", "TransformAxes3D:axis_length", t[8]) is None
    assert r.latest("/world/tracks/gate_2", ell, t[9]) is not None
    # one colour per track id, and pose axes on the drone and the objects
    c1 = r.latest("/world/tracks/gate_1", "Ellipsoids3D:colors", t[0])
    c2 = r.latest("/world/tracks/gate_2", "Ellipsoids3D:colors", t[9])
    assert c1 == [_packed(object_color("gate_1"))] and c2 == [_packed(object_color("gate_2"))] and c1 != c2
    for e in ("/world/drone", "/world/truth/gate_1"):
        assert r.latest(e, "TransformAxes3D:axis_length", 0.0) is not None
    # the error series pairs track gate_1 (at the true pose) with the vicon gate
    assert r.latest("/error/gate_1/position", "Scalars:scalars", t[3]) == pytest.approx([0.0], abs=1e-6)


def test_lab_log_without_camera_leaves_truth_out(tmp_path: Path, capsys, read_rrd, lab_log) -> None:
    log, prof = lab_log.write(tmp_path, camera=False)
    rrd = tmp_path / "lab.rrd"
    assert main(["view", str(log), "--profile", str(prof), "--out", str(rrd)]) == 0
    assert "true keypoints: none (no camera model" in capsys.readouterr().out
    _verify(rrd)
    r = read_rrd(rrd)
    assert len(r.times("/camera/image", "EncodedImage:blob")) == lab_log.N
    assert r.times("/camera/image/truth/points", "Points2D:positions") == []


def test_fly_log_of_mocap_and_commands(tmp_path: Path, read_rrd) -> None:
    """What 'agilesight fly --log' writes: metadata, mocap poses and /cmd_vel, no images."""
    log, rrd = tmp_path / "fly.mcap", tmp_path / "fly.rrd"
    assert (
        main(["fly", "--scenario", "case1", "--episodes", "1", "--time-limit", "2", "--log", str(log)]) == 0
    )
    flight = FlightLog.read(log)
    n_cmd, n_pose = len(flight.cmd_vel[0]), len(flight.poses["drone"])
    assert n_cmd > 40 and not len(flight.image_stamps_ns)
    assert main(["view", str(log), "--out", str(rrd)]) == 0
    _verify(rrd)
    r = read_rrd(rrd)
    t = r.times("/cmd/vel/x", "Scalars:scalars")
    assert len(t) == n_cmd
    assert r.latest("/cmd/vel/x", "Scalars:scalars", t[-1]) == pytest.approx([flight.cmd_vel[1][-1, 0]])
    assert len(r.times("/world/drone", "Transform3D:translation")) == n_pose
    assert {f"/world/truth/{o.name}" for o in flight.objects} <= r.entities
    assert not any(e.startswith("/camera") for e in r.entities)


def test_without_tracks_the_logs_own_estimates_are_drawn(tmp_path: Path, read_rrd) -> None:
    flight, rrd = tmp_path / "f.mcap", tmp_path / "v.rrd"
    _write_flight(flight, with_estimates=True)
    assert main(["view", str(flight), "--out", str(rrd)]) == 0
    r = read_rrd(rrd)
    assert len(r.times("/world/tracks/gate_1", "Ellipsoids3D:centers")) == 10
    assert len(r.times("/camera/image/detections/boxes", "Boxes2D:half_sizes")) == 10


def test_end_stamps_with_and_without_a_frame_clock() -> None:
    clock = np.arange(10) * 100
    np.testing.assert_array_equal(end_stamps([0, 100, 200, 600, 700], clock), [300, 800])
    np.testing.assert_array_equal(end_stamps([700, 800, 900], clock), [])
    np.testing.assert_array_equal(end_stamps([0, 10, 20, 30, 100, 110]), [50, 130])


def test_object_colors_are_stable_and_tell_ids_apart() -> None:
    for stem in ("gate_", "cylinder_", "pole_"):
        names = [f"{stem}{i}" for i in range(10)]
        a = np.asarray([object_color(n) for n in names], float)
        assert [object_color(n) for n in names] == [tuple(int(v) for v in c) for c in a]
        d = np.linalg.norm(a[:, None] - a[None], axis=2)
        assert d[np.triu_indices(len(a), 1)].min() > 40  # ids 0-9 of one class: far apart in RGB
    assert object_color("gate_1") != object_color("cylinder_1")


@pytest.mark.slow
def test_real_nav2_log_with_its_own_estimates_through_a_profile(
    real_data: Path, tmp_path: Path, capsys, read_rrd
):
    """A ROS 2 recording no one here wrote: the robot from the /tf chain map → base_link, the
    profile's estimates /odom (Odometry) and /amcl_pose drawn as tracks."""
    prof, rrd = tmp_path / "nav2.yaml", tmp_path / "nav2.rrd"
    prof.write_text("drone: /tf:map.base_link\nestimates: {odom: /odom, amcl: /amcl_pose}\n")
    log = real_data / "nav2_turtlebot.mcap"
    assert main(["view", str(log), "--profile", str(prof), "--out", str(rrd)]) == 0
    out, err = capsys.readouterr()
    assert "0 images, 2 tracks" in out and "agilesight: warning:" in err and "/tf:map.base_link" in err
    _verify(rrd)
    import warnings

    from agilesight.flightlog import FlightLogWarning, LogProfile

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)
        flight = FlightLog.read(log, LogProfile.load(prof))
    r = read_rrd(rrd)
    for name in ("odom", "amcl"):
        assert len(r.times(f"/world/tracks/{name}", "Ellipsoids3D:centers")) == len(flight.estimates[name])
    # /amcl_pose is published when the filter updates: a track is cleared two median intervals
    # into each longer pause, while /odom (27 Hz) goes on
    t0 = r_t0(flight)
    amcl, odom = flight.estimates["amcl"].stamps_ns, flight.estimates["odom"].stamps_ns
    tol = 2 * np.median(np.diff(amcl))
    pauses = np.flatnonzero(np.diff(amcl) > tol + 0.2e9)
    assert len(pauses) >= 3
    for g in pauses:
        t = amcl[g] + tol + 0.1e9
        assert r.latest("/world/tracks/amcl", "Ellipsoids3D:centers", (t - t0) / 1e9) is None
        assert r.latest("/world/tracks/amcl", "Ellipsoids3D:centers", (amcl[g] - t0) / 1e9) is not None
        if np.any((odom <= t) & (odom > t - 2 * np.median(np.diff(odom)))):
            assert r.latest("/world/tracks/odom", "Ellipsoids3D:centers", (t - t0) / 1e9) is not None


def r_t0(flight) -> int:
    """The recording's time origin: the log's first image, pose or estimate stamp."""
    series = list(flight.poses.values()) + list(flight.estimates.values())
    firsts = [int(s.stamps_ns[0]) for s in series if len(s)]
    firsts += [int(flight.image_stamps_ns[0])] if len(flight.image_stamps_ns) else []
    return min(firsts)
