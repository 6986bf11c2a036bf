"""``data show``: rerun recordings that pass ``rerun rrd verify``, PNG overlays, bad input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.datasets.labels import make_object
from agilesight.datasets.show import GATE_RGB, draw_overlay
from agilesight.datasets.yolo import YoloWriter

RERUN = Path(sys.executable).with_name("rerun")


def _rerun(*args: str) -> subprocess.CompletedProcess:
    exe = str(RERUN) if RERUN.exists() else shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun CLI not found")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120)


def _dataset(root: Path) -> Path:
    gate = make_object(0, [[10, 20, 2], [60, 20, 2], [60, 70, 1], [10, 70, 2]], name="gate_1")
    cyl = make_object(1, [[100, 10, 2], [100, 40, 2], [100, 70, 2]], [96, 10, 104, 70])
    with YoloWriter(root) as w:
        w.add("train", "a_000001", np.full((96, 128), 40, np.uint8), [gate, cyl])
        w.add("train", "a_000002", np.full((96, 128, 3), 90, np.uint8), [])
        w.add("val", "b_000001", np.full((96, 128, 3), 90, np.uint8), [cyl])
    return root


def test_dataset_recording_verifies_and_points_sit_on_rerun_pixel_centres(tmp_path, capsys):
    ds = _dataset(tmp_path / "ds")
    rrd = tmp_path / "v.rrd"
    assert main(["data", "show", str(ds), "--out", str(rrd)]) == 0
    assert "showed 3 images (3 objects)" in capsys.readouterr().out
    r = _rerun("rrd", "verify", str(rrd))
    assert r.returncode == 0, r.stderr
    dump = _rerun("rrd", "print", "-vvv", str(rrd)).stdout
    # (10, 20) in pixel-centre coordinates is (10.5, 20.5) in rerun's convention
    assert "10.5, 20.5" in dump and "/image/skeleton" in dump and "/image/boxes" in dump


def test_flight_log_recording_and_png_overlays(tmp_path):
    from agilesight.calib import FisheyeCamera
    from agilesight.flightlog import FlightLogWriter

    cam = FisheyeCamera.t265()
    log = tmp_path / "f.mcap"
    gate = make_object(0, [[100, 100, 2], [200, 100, 2], [200, 200, 2], [100, 200, 2]])
    with FlightLogWriter(log) as w:
        w.camera_info(1, cam)
        for k in range(3):
            w.image(1_000_000 + k * 33_000_000, np.zeros((cam.height, cam.width), np.uint8))
            w.keypoints(1_000_000 + k * 33_000_000, [gate])
    rrd = tmp_path / "f.rrd"
    assert (
        main(["data", "show", str(log), "--out", str(rrd), "--png", str(tmp_path / "png"), "--max", "2"]) == 0
    )
    assert _rerun("rrd", "verify", str(rrd)).returncode == 0
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert len(pngs) == 2
    img = cv2.imread(str(pngs[0]))
    assert tuple(img[100, 100][::-1]) == GATE_RGB  # a filled dot on the keypoint


def test_overlay_marks_occluded_points_hollow():
    img = np.zeros((60, 80), np.uint8)
    o = make_object(0, [[10, 10, 2], [50, 10, 2], [50, 50, 1], [10, 50, 2]])
    out = draw_overlay(img, [o])
    assert out.shape == (60, 80, 3)
    assert tuple(out[10, 10][::-1]) == GATE_RGB
    lone = draw_overlay(img, [make_object(1, [[40, 30, 1], [0, 0, 0], [0, 0, 0]], [30, 20, 50, 40])])
    ring = lone[30, 43].astype(int)  # the grey ring around the occluded point; its centre stays dark
    assert ring.min() > 60 and ring.max() - ring.min() < 20 and lone[30, 40].max() < 60
    assert img.max() == 0  # input untouched


def test_show_bad_input(tmp_path, capsys):
    assert main(["data", "show", str(tmp_path / "none"), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "not found" in capsys.readouterr().err
    ds = _dataset(tmp_path / "ds")
    assert main(["data", "show", str(ds)]) == 2
    assert "--out" in capsys.readouterr().err
    next((ds / "images" / "train").glob("*.png")).write_bytes(b"broken")
    assert main(["data", "show", str(ds), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "unreadable image" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not list(tmp_path.glob(".x.rrd*"))


def test_every_frame_of_a_flight_log_is_on_the_timelines(tmp_path, capsys, read_rrd):
    from agilesight.calib import FisheyeCamera
    from agilesight.flightlog import FlightLogWriter

    cam = FisheyeCamera.t265()
    log = tmp_path / "f.mcap"
    gate = make_object(0, [[100, 100, 2], [200, 100, 2], [200, 200, 2], [100, 200, 2]])
    with FlightLogWriter(log) as w:
        w.camera_info(1, cam)
        for k in range(40):
            w.image(1_000_000 + k * 33_000_000, np.full((cam.height, cam.width), 5 * k, np.uint8))
            w.keypoints(1_000_000 + k * 33_000_000, [gate] if k < 30 else [])
    rrd = tmp_path / "f.rrd"
    assert main(["data", "show", str(log), "--out", str(rrd)]) == 0
    assert "showed 40 images (30 objects)" in capsys.readouterr().out
    assert _rerun("rrd", "verify", str(rrd)).returncode == 0
    r = read_rrd(rrd)
    assert r.times("/image", "EncodedImage:blob", "frame") == list(range(40))
    t = r.times("/image", "EncodedImage:blob", "time")
    np.testing.assert_allclose(t, np.arange(40) * 0.033, atol=1e-9)
    assert {"/image", "/image/keypoints", "/image/boxes", "/image/skeleton", "/info"} <= r.entities
    for e in ("/image/keypoints", "/image/boxes", "/info"):
        assert len(r.times(e, next(c for c in r.rows[e][0][1]), "frame")) == 40
    # an image without labels shows none of the earlier ones
    assert len(r.latest("/image/keypoints", "Points2D:positions", 29, "frame")) == 4
    assert r.latest("/image/keypoints", "Points2D:positions", 30, "frame") in (None, [])


def test_lab_log_without_keypoints_shows_the_projected_mocap_objects(tmp_path, capsys, read_rrd, lab_log):
    log, prof = lab_log.write(tmp_path)
    rrd = tmp_path / "lab.rrd"
    assert main(["data", "show", str(log), "--profile", str(prof), "--out", str(rrd)]) == 0
    assert f"showed {lab_log.N} images ({lab_log.N} objects)" in capsys.readouterr().out
    r = read_rrd(rrd)
    for j in (0, lab_log.N - 1):
        got = np.asarray(r.latest("/image/keypoints", "Points2D:positions", j, "frame"))
        np.testing.assert_allclose(got, lab_log.expected_truth(lab_log.stamp(j)) + 0.5, atol=1e-3)


def test_a_keypoint_topic_the_log_lacks_is_one_line(tmp_path, capsys):
    from agilesight.calib import FisheyeCamera
    from agilesight.flightlog import FlightLogWriter

    cam = FisheyeCamera.t265()
    log = tmp_path / "f.mcap"
    with FlightLogWriter(log) as w:
        w.camera_info(1, cam)
        w.image(1_000_000, np.zeros((cam.height, cam.width), np.uint8))
    rrd = tmp_path / "x.rrd"
    assert main(["data", "show", str(log), "--topic", "/detections", "--out", str(rrd)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "topic /detections not in the log" in err[0]
    assert not rrd.exists() and not list(tmp_path.glob(".x.rrd*"))
    # the default topic is optional: a log without it shows its images, with no labels
    assert main(["data", "show", str(log), "--out", str(rrd)]) == 0
    assert "showed 1 images (0 objects)" in capsys.readouterr().out
