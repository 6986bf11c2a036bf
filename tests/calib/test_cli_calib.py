"""``agilesight calib …`` end to end through ``agilesight.app.cli.main``, good and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.calib import FisheyeCamera, PinholeCamera
from agilesight.calib.camera import read_camera

BOARD = "checker:9x6:0.03"


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("board")
    assert (
        main(
            [
                "calib",
                "synth-board",
                "--out",
                str(out),
                "--views",
                "6",
                "--seed",
                "4",
                "--noise",
                "0.1",
                "--supersample",
                "2",
            ]
        )
        == 0
    )
    return out


def _images(src: Path, dst: Path, n: int | None = None) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("view_*.png"))[:n]:
        shutil.copy(p, dst / p.name)
    return dst


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("agilesight: error: ")
    return err[0]


def test_synth_board_writes_images_true_camera_and_poses(board_dir: Path) -> None:
    assert len(list(board_dir.glob("view_*.png"))) == 6
    assert read_camera(board_dir / "camera.yaml") == FisheyeCamera.t265()
    truth = json.loads((board_dir / "truth.json").read_text())
    assert truth["board"] == BOARD and len(truth["frames"]) == 6
    f = truth["frames"][0]
    assert np.asarray(f["T_C_B"]).shape == (4, 4) and np.asarray(f["corners_px"]).shape == (54, 2)


def test_calibrate_writes_camera_report_and_json(board_dir: Path, tmp_path: Path, capsys) -> None:
    cam_file = tmp_path / "cam.yaml"
    rep = tmp_path / "rep"
    js = tmp_path / "res.json"
    argv = ["calib", "calibrate", str(board_dir), "--board", BOARD, "--out", str(cam_file)]
    assert main([*argv, "--report", str(rep), "--json", str(js), "--format", "kalibr"]) == 0
    cam = read_camera(cam_file)
    assert isinstance(cam, FisheyeCamera)
    assert "cam0:" in cam_file.read_text()
    res = json.loads(js.read_text())
    for key in ("rms", "fx", "fy", "cx", "cy", "k", "views_used", "views_rejected"):
        assert key in res
    assert res["views_used"] + res["views_rejected"] == 6
    assert res["fx"] == pytest.approx(cam.fx) and abs(res["fx"] - 143.11) < 1.5
    assert {p.name for p in rep.iterdir()} == {"coverage.png", "report.json", "report.md"}
    assert "| fx |" in (rep / "report.md").read_text()


def test_calibrate_json_on_stdout(board_dir: Path, tmp_path: Path, capsys) -> None:
    argv = [
        "calib",
        "calibrate",
        str(board_dir),
        "--board",
        BOARD,
        "--out",
        str(tmp_path / "c.yaml"),
        "--json",
    ]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "kb4" and len(res["k"]) == 4


def test_unreadable_image_fails_with_its_name_and_writes_nothing(board_dir, tmp_path, capsys) -> None:
    d = _images(board_dir, tmp_path / "imgs")
    (d / "view_999.png").write_bytes(b"not a png at all")
    cam_file = tmp_path / "cam.yaml"
    assert main(["calib", "calibrate", str(d), "--board", BOARD, "--out", str(cam_file)]) == 2
    line = _error_line(capsys)
    assert "view_999.png" in line and "cannot read image" in line
    assert not cam_file.exists()
    # Opting in, the unreadable file is reported, not fatal.
    argv = [
        "calib",
        "calibrate",
        str(d),
        "--board",
        BOARD,
        "--out",
        str(cam_file),
        "--skip-unreadable",
        "--json",
    ]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert any(r["image"] == "view_999.png" and "unreadable" in r["reason"] for r in res["rejected"])


def test_board_spec_matching_no_view_fails(board_dir, tmp_path, capsys) -> None:
    cam_file = tmp_path / "cam.yaml"
    assert (
        main(["calib", "calibrate", str(board_dir), "--board", "checker:11x8:0.03", "--out", str(cam_file)])
        == 2
    )
    assert "no view shows a checker:11x8:0.03 board" in _error_line(capsys)
    assert not cam_file.exists()


def test_fewer_than_three_usable_views_fail(board_dir, tmp_path, capsys) -> None:
    d = _images(board_dir, tmp_path / "two", 2)
    cam_file = tmp_path / "cam.yaml"
    assert main(["calib", "calibrate", str(d), "--board", BOARD, "--out", str(cam_file)]) == 2
    assert "only 2 usable views" in _error_line(capsys)
    assert not cam_file.exists()


def test_directory_without_images_fails(tmp_path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("hello")
    cam_file = tmp_path / "cam.yaml"
    assert (
        main(["calib", "calibrate", str(tmp_path / "empty"), "--board", BOARD, "--out", str(cam_file)]) == 2
    )
    assert "no images" in _error_line(capsys)
    assert main(["calib", "calibrate", str(tmp_path / "nope"), "--board", BOARD, "--out", str(cam_file)]) == 2
    assert "not found" in _error_line(capsys)
    assert not cam_file.exists()


@pytest.mark.parametrize("spec", ["checker:9x6", "chess:9x6:0.03", "checker:9x6:abc"])
def test_malformed_board_fails(board_dir, tmp_path, capsys, spec) -> None:
    cam_file = tmp_path / "cam.yaml"
    assert main(["calib", "calibrate", str(board_dir), "--board", spec, "--out", str(cam_file)]) == 2
    assert "--board" in _error_line(capsys)
    assert not cam_file.exists()
    assert main(["calib", "synth-board", "--out", str(tmp_path / "o"), "--board", spec]) == 2
    assert "--board" in _error_line(capsys)


def test_existing_camera_file_is_kept_when_calibration_fails(board_dir, tmp_path, capsys) -> None:
    cam_file = tmp_path / "cam.yaml"
    cam_file.write_text("old contents\n")
    assert (
        main(["calib", "calibrate", str(board_dir), "--board", "checker:11x8:0.03", "--out", str(cam_file)])
        == 2
    )
    assert cam_file.read_text() == "old contents\n"
    assert [p.name for p in tmp_path.iterdir()] == ["cam.yaml"]  # no temporary files left


def test_synth_board_bad_camera_file_fails(tmp_path, capsys) -> None:
    bad = tmp_path / "cam.yaml"
    bad.write_text("cam0:\n  intrinsics: [1, 2]\n")
    assert main(["calib", "synth-board", "--camera", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "cam0.intrinsics" in _error_line(capsys)


def test_undistort_images_and_points(board_dir, tmp_path, capsys) -> None:
    out = tmp_path / "und"
    imgs = sorted(str(p) for p in board_dir.glob("view_00[0-1].png"))
    assert main(["calib", "undistort", "--camera", "t265", *imgs, "--out", str(out), "--fov", "100"]) == 0
    pin = read_camera(out / "pinhole.yaml")
    assert isinstance(pin, PinholeCamera) and (pin.width, pin.height) == (424, 400)
    assert len(list(out.glob("view_*.png"))) == 2

    cam = FisheyeCamera.t265()
    P = np.array([[0.1, -0.05, 1.0], [0.5, 0.3, 1.0], [-0.2, 0.1, 0.8]])
    pts = tmp_path / "px.csv"
    pts.write_text("u,v\n" + "\n".join(f"{u},{v}" for u, v in cam.project(P)) + "\n")
    res = tmp_path / "pin.txt"
    assert main(["calib", "undistort", "--points", str(pts), "--out", str(res), "--size", "640x480"]) == 0
    got = np.loadtxt(res)
    target = PinholeCamera.from_fov(640, 480, np.deg2rad(110.0))
    np.testing.assert_allclose(got, target.project(P), atol=1e-6)
    rays = tmp_path / "rays.txt"
    assert main(["calib", "undistort", "--points", str(pts), "--out", str(rays), "--rays"]) == 0
    np.testing.assert_allclose(np.loadtxt(rays), P / np.linalg.norm(P, axis=1, keepdims=True), atol=1e-9)


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--out", "X"], "either images or --points"),
        (["--points", "{pts}", "--out", "X", "--size", "64by48"], "--size"),
        (["--points", "{bad}", "--out", "X"], r"bad\.txt:3: expected two numbers"),
        (["--points", "{pts}", "--out", "X", "--fov", "200"], "--fov"),
        (["{txt}", "--out", "X"], "not an image file"),
    ],
)
def test_undistort_bad_input(tmp_path, capsys, argv, match) -> None:
    pts = tmp_path / "px.txt"
    pts.write_text("10 20\n30 40\n")
    bad = tmp_path / "bad.txt"
    bad.write_text("10 20\n# c\n30\n")
    txt = tmp_path / "t.txt"
    txt.write_text("x")
    out = tmp_path / "out.txt"
    argv = [a.format(pts=pts, bad=bad, txt=txt).replace("X", str(out)) for a in argv]
    assert main(["calib", "undistort", *argv]) == 2
    import re

    assert re.search(match, _error_line(capsys))
    assert not out.exists()


def test_help_has_examples(capsys) -> None:
    for sub in ("synth-board", "calibrate", "undistort"):
        with pytest.raises(SystemExit):
            main(["calib", sub, "--help"])
        assert "examples:" in capsys.readouterr().out


def test_camera_argument_picks_a_camchain_entry(tmp_path, capsys) -> None:
    from agilesight.calib.pipeline import load_camera_arg

    chain = tmp_path / "chain.yaml"
    FisheyeCamera.t265().save(chain, "kalibr")
    text = chain.read_text()
    chain.write_text(text + text.replace("cam0:", "cam1:").replace("143.11", "150.5"))
    assert load_camera_arg(f"{chain}:cam1").fx == 150.5
    assert load_camera_arg(str(chain)).fx == pytest.approx(143.11)
    assert load_camera_arg("t265-full") == FisheyeCamera.t265(1.0)
    pts = tmp_path / "p.txt"
    pts.write_text("200 190\n")
    assert (
        main(
            [
                "calib",
                "undistort",
                "--camera",
                f"{chain}:cam7",
                "--points",
                str(pts),
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "no camera 'cam7'" in _error_line(capsys)
