"""Camera files: round trips for every format, OpenCV's own FileStorage as the reference."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from agilesight.calib import FisheyeCamera, PinholeCamera
from agilesight.calib.camera import read_camera
from agilesight.calib.formats import FORMATS, write_camera
from agilesight.errors import CameraFileError

T265 = FisheyeCamera.t265()
PIN = PinholeCamera(300.5, 301.25, 319.5, 239.25, 640, 480)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("cam", [T265, FisheyeCamera.t265(1.0), PIN], ids=["t265", "t265full", "pinhole"])
def test_every_format_round_trips_exactly(tmp_path: Path, fmt: str, cam) -> None:
    path = tmp_path / f"cam_{fmt}.yaml"
    write_camera(cam, path, fmt)
    back = read_camera(path)
    assert type(back) is type(cam)
    assert back == cam


def test_camera_save_and_load_use_the_formats(tmp_path: Path) -> None:
    T265.save(tmp_path / "c.yaml", "kalibr")
    assert FisheyeCamera.load(tmp_path / "c.yaml") == T265


def test_opencv_file_written_by_cv2_filestorage_is_read(tmp_path: Path) -> None:
    path = tmp_path / "cv.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", T265.width)
    fs.write("image_height", T265.height)
    fs.write("camera_matrix", T265.K)
    fs.write("distortion_coefficients", T265.D)
    fs.write("distortion_model", "fisheye")
    fs.release()
    assert path.read_text().startswith("%YAML")
    assert read_camera(path) == T265


def test_opencv_file_we_write_is_read_by_cv2_filestorage(tmp_path: Path) -> None:
    path = tmp_path / "ours.yaml"
    write_camera(T265, path, "opencv")
    assert path.read_text().startswith("%YAML:1.0\n")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), T265.K)
    np.testing.assert_array_equal(fs.getNode("distortion_coefficients").mat(), T265.D)
    assert int(fs.getNode("image_width").real()) == 424
    assert int(fs.getNode("image_height").real()) == 400
    assert fs.getNode("distortion_model").string() == "fisheye"
    fs.release()


def test_opencv_sample_style_keys_and_no_model_key_mean_fisheye(tmp_path: Path) -> None:
    path = tmp_path / "sample.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_Width", 424)
    fs.write("image_Height", 400)
    fs.write("Camera_Matrix", T265.K)
    fs.write("Distortion_Coefficients", T265.D)
    fs.release()
    assert read_camera(path) == T265


KALIBR_CHAIN = """\
cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.00435, 0.03713, -0.03554, 0.00577]
  distortion_model: equidistant
  intrinsics: [286.22, 287.48, 419.47, 386.98]
  resolution: [848, 800]
  rostopic: /camera/fisheye1/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999, 0.001, 0.002, -0.064]
  - [-0.001, 0.9999, 0.003, 0.0001]
  - [-0.002, -0.003, 0.9999, 0.0002]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [-0.00527, 0.03863, -0.03663, 0.00610]
  distortion_model: equidistant
  intrinsics: [285.23, 286.33, 422.04, 397.02]
  resolution: [848, 800]
  rostopic: /camera/fisheye2/image_raw
"""


def test_kalibr_camchain_reads_cam0_by_default_and_a_chosen_camera(tmp_path: Path) -> None:
    path = tmp_path / "camchain.yaml"
    path.write_text(KALIBR_CHAIN)
    assert read_camera(path) == FisheyeCamera.t265(1.0)
    cam1 = read_camera(path, camera="cam1")
    assert (cam1.fx, cam1.cx, cam1.k[0]) == (285.23, 422.04, -0.00527)
    with pytest.raises(CameraFileError, match=r"camchain\.yaml: no camera 'cam5'.*cam0, cam1"):
        read_camera(path, camera="cam5")


ROS_T265_ECHO = """\
header:
  seq: 4470
  frame_id: "camera_fisheye1_optical_frame"
height: 800
width: 848
distortion_model: "plumb_bob"
D: [-0.00435, 0.03713, -0.03554, 0.00577, 0.0]
K: [286.22, 0.0, 419.47, 0.0, 287.48, 386.98, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [286.22, 0.0, 419.47, 0.0, 0.0, 287.48, 386.98, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def test_ros_plumb_bob_from_a_t265_is_read_as_equidistant(tmp_path: Path) -> None:
    path = tmp_path / "t265_info.yaml"
    path.write_text(ROS_T265_ECHO)
    assert read_camera(path) == FisheyeCamera.t265(1.0)


def test_ros_plumb_bob_with_real_radtan_distortion_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "webcam.yaml"
    path.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: webcam\n"
        "camera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [-0.2, 0.05, 0.001, 0.0, 0.0]}\n"
    )
    with pytest.raises(CameraFileError, match=r"webcam\.yaml: field 'distortion_model'.*radial-tangential"):
        read_camera(path)


def test_ros_plumb_bob_with_zero_distortion_is_a_pinhole(tmp_path: Path) -> None:
    path = tmp_path / "pin.yaml"
    write_camera(PIN, path, "ros")
    assert "plumb_bob" in path.read_text()
    assert read_camera(path) == PIN


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("just a string\n", r"bad\.yaml: not a camera file"),
        ("model: kb4\nfx: [1\n", r"bad\.yaml: not valid YAML"),
        ("model: kb4\nwidth: 10\nheight: 10\nfx: 1\nfy: 1\ncx: 1\ncy: 1\nk: [1, 2]\n", r"field 'k'"),
        (
            "cam0:\n  camera_model: pinhole\n  intrinsics: [1, 2, 3]\n  resolution: [4, 5]\n",
            r"cam0\.intrinsics",
        ),
        ("cam0:\n  camera_model: omni\n  intrinsics: [1, 2, 3, 4]\n", r"cam0\.camera_model.*omni"),
        (
            "cam0:\n  distortion_model: equidistant\n  distortion_coeffs: [0, 0]\n"
            "  intrinsics: [1, 2, 3, 4]\n  resolution: [4, 5]\n",
            r"cam0\.distortion_coeffs.*4 numbers",
        ),
        ("cam0:\n  intrinsics: [1, 2, 3, 4]\n", r"missing field 'cam0\.resolution'"),
        (
            "%YAML:1.0\n---\nimage_width: 4\nimage_height: 4\ncamera_matrix: !!opencv-matrix\n"
            "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 2., 0., 1., 2. ]\n",
            r"camera_matrix\.data.*rows×cols",
        ),
        (
            "%YAML:1.0\n---\nimage_height: 4\ncamera_matrix: !!opencv-matrix\n"
            "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 2., 0., 1., 2., 0., 0., 1. ]\n",
            r"missing field 'image_width'",
        ),
        (
            "image_width: 8\nimage_height: 8\ndistortion_model: equidistant\n"
            "camera_matrix: {rows: 3, cols: 3, data: [1, 0, 2, 0, 1, 2, 0, 0, 1]}\n"
            "distortion_coefficients: {rows: 1, cols: 3, data: [0, 0, x]}\n",
            r"field 'distortion_coefficients\.data' must be a list of numbers",
        ),
        (
            "image_width: 8\nimage_height: -8\ndistortion_model: equidistant\n"
            "camera_matrix: {rows: 3, cols: 3, data: [1, 0, 2, 0, 1, 2, 0, 0, 1]}\n",
            r"field 'image_height' must be a positive integer",
        ),
        (
            "image_width: 8\nimage_height: 8\ndistortion_model: equidistant\n"
            "camera_matrix: {rows: 3, cols: 3, data: [1, 0.5, 2, 0, 1, 2, 0, 0, 1]}\n"
            "distortion_coefficients: {rows: 1, cols: 4, data: [0, 0, 0, 0]}\n",
            r"field 'camera_matrix' has a non-zero skew",
        ),
    ],
)
def test_bad_camera_files_raise_one_line_naming_file_and_field(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CameraFileError, match=match) as ei:
        read_camera(path)
    assert "\n" not in str(ei.value)
    assert "bad.yaml" in str(ei.value)


def test_missing_file_and_unknown_format_raise(tmp_path: Path) -> None:
    with pytest.raises(CameraFileError, match=r"nope\.yaml: cannot read camera file"):
        read_camera(tmp_path / "nope.yaml")
    with pytest.raises(CameraFileError, match="unknown camera file format 'xml'"):
        write_camera(T265, tmp_path / "x.yaml", "xml")
    assert not (tmp_path / "x.yaml").exists()
