"""``agilesight data render``: the YOLO-pose layout, determinism across shards and workers,
resuming, and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from agilesight.app.cli import main
from agilesight.calib import FisheyeCamera
from agilesight.datasets.synth.dataset_writer import label_line, shard_indices
from agilesight.detection import KeypointObject
from agilesight.errors import RenderError


@pytest.fixture(scope="module")
def small_camera(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cam") / "small.yaml"
    FisheyeCamera.t265().scaled(0.5).save(p)
    return p


def _render(out: Path, cam: Path, *extra: str, n: int = 6, seed: int = 7) -> int:
    return main(
        [
            "data",
            "render",
            "--out",
            str(out),
            "--images",
            str(n),
            "--seed",
            str(seed),
            "--camera",
            str(cam),
            *extra,
        ]
    )


def _files(out: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(out)): p.read_bytes()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.name not in ("data.yaml", "render.json")
    }


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, small_camera) -> Path:
    out = tmp_path_factory.mktemp("render") / "ds"
    assert _render(out, small_camera, "--seq-len", "3", "--val-fraction", "0.5", n=6) == 0
    return out


def test_layout_is_ultralytics_yolo_pose(rendered):
    d = yaml.safe_load((rendered / "data.yaml").read_text())
    assert "path" not in d  # Ultralytics and agilesight take the yaml's folder: the set can move
    assert d["train"] == "images/train" and d["val"] == "images/val"
    assert d["names"] == {0: "gate", 1: "cylinder"}
    assert d["kpt_shape"] == [4, 3] and d["flip_idx"] == [1, 0, 3, 2]
    images = sorted(rendered.glob("images/*/*.png"))
    assert len(images) == 6
    for img in images:
        split, stem = img.parent.name, img.stem
        assert (rendered / "labels" / split / f"{stem}.txt").is_file()
        assert (rendered / "meta" / split / f"{stem}.json").is_file()


def test_label_lines_are_normalised_and_padded(rendered):
    n_obj = 0
    for lab in rendered.glob("labels/*/*.txt"):
        for line in lab.read_text().splitlines():
            cols = line.split()
            assert len(cols) == 17
            vals = np.array([float(c) for c in cols])
            assert vals[0] in (0, 1)
            kp = vals[5:].reshape(4, 3)
            coords = np.r_[vals[1:5], kp[:, :2].ravel()]
            assert (coords >= 0).all() and (coords <= 1).all()
            assert set(kp[:, 2]) <= {0, 1, 2}
            assert (kp[kp[:, 2] == 0, :2] == 0).all()
            if vals[0] == 1:
                assert (kp[3] == 0).all()
            n_obj += 1
    assert n_obj > 0


def test_metadata_has_camera_pose_objects_and_sequence(rendered):
    for mp in rendered.glob("meta/*/*.json"):
        m = json.loads(mp.read_text())
        assert m["camera"]["model"] == "kb4" and m["camera"]["width"] == 212
        assert np.asarray(m["T_W_C"]).shape == (4, 4)
        assert m["seq_index"] == m["index"] // 3 and m["split"] == mp.parent.name
        assert m["seq"] == f"s7_q{m['seq_index']:06d}"
        for o in m["objects"]:
            assert o["class"] in ("gate", "cylinder")
            assert np.asarray(o["T_W_O"]).shape == (4, 4)
            assert np.asarray(o["keypoints_px"]).shape == ((4, 3) if o["class"] == "gate" else (3, 3))
    # A sequence never straddles the split.
    seqs: dict[int, set] = {}
    for mp in rendered.glob("meta/*/*.json"):
        m = json.loads(mp.read_text())
        seqs.setdefault(m["seq"], set()).add(m["split"])
    assert all(len(s) == 1 for s in seqs.values())


def test_labels_read_back_by_the_dataset_tools_match_the_metadata(rendered):
    yolo = pytest.importorskip("agilesight.datasets.yolo")
    ds = yolo.read_yolo(rendered)
    assert len(ds.images) == 6
    for im in ds.images:
        m = json.loads(yolo.meta_path_for(im.image_path).read_text())
        labelled = [o for o in m["objects"] if o["labelled"]]
        assert len(labelled) == len(im.objects)
        for o, mo in zip(im.objects, labelled, strict=True):
            kp = np.asarray(mo["keypoints_px"])
            vis = kp[:, 2] > 0
            np.testing.assert_allclose(o.keypoints[vis, :2], kp[vis, :2], atol=2e-3)


def test_same_seed_gives_identical_files_across_shards(tmp_path, small_camera, rendered):
    out = tmp_path / "sharded"
    extra = ("--seq-len", "3", "--val-fraction", "0.5")
    assert _render(out, small_camera, *extra, "--shard", "1/2") == 0
    assert len(list(out.glob("images/*/*.png"))) == 3
    assert _render(out, small_camera, *extra, "--shard", "0/2", "--resume") == 0
    assert _files(out) == _files(rendered)


@pytest.mark.slow
def test_workers_give_identical_files(tmp_path, small_camera, rendered):
    out = tmp_path / "workers"
    assert _render(out, small_camera, "--seq-len", "3", "--val-fraction", "0.5", "--workers", "2") == 0
    assert _files(out) == _files(rendered)


def test_another_seed_gives_other_images(tmp_path, small_camera, rendered):
    out = tmp_path / "other"
    assert _render(out, small_camera, "--seq-len", "1", "--val-fraction", "0.5", n=2, seed=8) == 0
    a = sorted(rendered.glob("images/*/*.png"))[0].read_bytes()
    b = sorted(out.glob("images/*/*.png"))[0].read_bytes()
    assert a != b


def test_resume_renders_only_missing_images(tmp_path, small_camera, capsys):
    out = tmp_path / "resume"
    assert _render(out, small_camera, "--val-fraction", "0", n=3) == 0
    victim = sorted(out.glob("labels/*/*.txt"))[1]
    img_before = {p: p.read_bytes() for p in out.glob("images/*/*.png")}
    victim.unlink()
    capsys.readouterr()
    assert _render(out, small_camera, "--val-fraction", "0", n=3) == 2  # not without --resume
    assert "--resume" in capsys.readouterr().err and not victim.exists()
    assert _render(out, small_camera, "--val-fraction", "0", "--json", "--resume", n=3) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["rendered"] == 1 and res["skipped"] == 2
    assert victim.is_file()
    assert {p: p.read_bytes() for p in out.glob("images/*/*.png")} == img_before


@pytest.mark.slow
def test_killed_render_leaves_no_partial_file_and_resumes(tmp_path, small_camera):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "agilesight", "data", "render", "--out", str(out), "--images", "400"]
    cmd += ["--seed", "7", "--camera", str(small_camera)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while len(list(out.glob("labels/*/*.txt"))) < 3 and time.time() - t0 < 60:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    labels = list(out.glob("labels/*/*.txt"))
    assert 3 <= len(labels) < 400
    for lab in labels:  # every label has its image and metadata
        split, stem = lab.parent.name, lab.stem
        assert (out / "meta" / split / f"{stem}.json").is_file()
        assert (out / "images" / split / f"{stem}.png").is_file()
    import cv2

    for p in out.rglob("*"):  # every visible file is complete
        if p.is_file() and not p.name.startswith("."):
            if p.suffix == ".png":
                assert cv2.imread(str(p)) is not None
            elif p.suffix == ".json":
                json.loads(p.read_text())
    assert (
        main(
            [
                "data",
                "render",
                "--out",
                str(out),
                "--images",
                "16",
                "--seed",
                "7",
                "--camera",
                str(small_camera),
                "--resume",
            ]
        )
        == 0
    )
    assert len(list(out.glob("labels/*/*.txt"))) >= 16


# ---------------------------------------------------------------------------------- bad input
def test_invalid_camera_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "cam.yaml"
    bad.write_text("model: kb4\nfx: 1\n")
    assert main(["data", "render", "--out", str(tmp_path / "o"), "--images", "1", "--camera", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_missing_camera_file_is_an_error(tmp_path, capsys):
    assert (
        main(["data", "render", "--out", str(tmp_path / "o"), "--images", "1", "--camera", "nope.yaml"]) == 2
    )
    assert "nope.yaml" in capsys.readouterr().err


def test_unwritable_output_is_an_error(tmp_path, small_camera, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert _render(blocker / "ds", small_camera, "--val-fraction", "0", n=1) == 2
    assert "cannot create" in capsys.readouterr().err
    assert blocker.read_text() == "x"


def test_other_settings_into_the_same_folder_are_refused(tmp_path, small_camera, capsys):
    out = tmp_path / "ds"
    assert _render(out, small_camera, "--val-fraction", "0", n=1) == 0
    before = _files(out)
    assert _render(out, small_camera, "--val-fraction", "0", "--mono", "--resume", n=2) == 2
    assert "render.json" in capsys.readouterr().err
    assert _files(out) == before


def test_bad_numbers_are_usage_errors(tmp_path, small_camera, capsys):
    assert _render(tmp_path / "a", small_camera, n=-1) == 2
    assert _render(tmp_path / "a", small_camera, "--workers", "0") == 2
    assert _render(tmp_path / "a", small_camera, seed=-1) == 2
    assert _render(tmp_path / "a", small_camera, "--max-distractors", "-1") == 2
    assert _render(tmp_path / "a", small_camera, "--frame-weight", "-0.5") == 2
    assert "--frame-weight" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    with pytest.raises(SystemExit) as e:
        _render(tmp_path / "a", small_camera, "--shard", "2/2")
    assert e.value.code == 2
    assert "--shard" in capsys.readouterr().err


def test_shard_indices_and_label_line():
    assert list(shard_indices(10, (1, 3))) == [1, 4, 7]
    with pytest.raises(RenderError, match="shard"):
        shard_indices(10, (3, 3))
    cyl = KeypointObject(1, [-3.0, 10.0, 30.0, 50.0], [[10.0, 10.0, 2], [11.0, 30.0, 1], [500.0, 50.0, 0]])
    cols = label_line(cyl, 100, 80).split()
    assert cols[0] == "1" and len(cols) == 17
    assert float(cols[1]) - float(cols[3]) / 2 == pytest.approx(0.0, abs=1e-6)  # box clipped at x = 0
    assert cols[5:8] == ["0.105000", "0.131250", "2"]  # (u + 0.5) / W
    assert cols[11:] == ["0", "0", "0", "0", "0", "0"]


def test_render_help_has_examples(capsys):
    with pytest.raises(SystemExit):
        main(["data", "render", "--help"])
    assert "agilesight data render --out" in capsys.readouterr().out


def test_jpeg_format_and_a_pinhole_camera(tmp_path):
    from agilesight.calib import PinholeCamera

    cam = tmp_path / "pin.yaml"
    PinholeCamera.from_fov(160, 120, np.deg2rad(90)).save(cam)
    out = tmp_path / "pin"
    assert _render(out, cam, "--format", "jpg", "--seq-len", "1", n=2) == 0
    imgs = sorted(out.glob("images/*/*.jpg"))
    assert len(imgs) == 2
    import cv2

    assert cv2.imread(str(imgs[0])).shape == (120, 160, 3)
    m = json.loads(next(out.glob("meta/*/*.json")).read_text())
    assert m["camera"]["model"] == "pinhole"
    assert _render(out, cam, "--format", "jpg", "--seq-len", "1", "--resume", n=2) == 0  # nothing to do
    assert sorted(out.glob("images/*/*.jpg")) == imgs


def test_gate_size_option_reaches_the_labels(tmp_path, small_camera):
    out = tmp_path / "g1"
    assert _render(out, small_camera, "--gate-size", "1.0", "--seq-len", "1", n=4, seed=3) == 0
    sizes = {
        o["size"]
        for mp in out.glob("meta/*/*.json")
        for o in json.loads(mp.read_text())["objects"]
        if o["class"] == "gate"
    }
    assert sizes == {1.0}


def test_a_set_rendered_before_the_distractor_options_resumes(tmp_path, small_camera, capsys):
    out = tmp_path / "old"
    assert _render(out, small_camera, "--val-fraction", "0", n=1) == 0
    sp = out / "render.json"
    st = json.loads(sp.read_text())
    for key in ("max_distractors", "frame_weight"):  # as a set rendered by an older agilesight
        del st["config"]["randomization"][key]
    sp.write_text(json.dumps(st))
    capsys.readouterr()
    assert _render(out, small_camera, "--val-fraction", "0", "--json", "--resume", n=2) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 1
    # other values of the new options are other settings
    assert _render(out, small_camera, "--val-fraction", "0", "--frame-weight", "1", "--resume", n=3) == 2
    assert "field 'config' differs" in capsys.readouterr().err


def test_distractor_options_reach_the_render_settings(tmp_path, small_camera):
    out = tmp_path / "hn"
    assert (
        _render(out, small_camera, "--max-distractors", "6", "--frame-weight", "1", "--seq-len", "1", n=2)
        == 0
    )
    rand = json.loads((out / "render.json").read_text())["config"]["randomization"]
    assert rand["max_distractors"] == 6 and rand["frame_weight"] == 1.0


def test_photo_textures_reach_the_render_and_its_settings(tmp_path, small_camera):
    import cv2

    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(1)
    cv2.imwrite(str(photos / "a.jpg"), rng.integers(0, 256, (64, 96, 3), dtype=np.uint8))
    (photos / "notes.txt").write_text("not a photo: skipped by its suffix")
    plain, textured = tmp_path / "plain", tmp_path / "tex"
    assert _render(plain, small_camera, "--seq-len", "1", "--val-fraction", "0", n=2, seed=5) == 0
    assert (
        _render(
            textured,
            small_camera,
            "--seq-len",
            "1",
            "--val-fraction",
            "0",
            "--textures",
            str(photos),
            "--photo-fraction",
            "1",
            n=2,
            seed=5,
        )
        == 0
    )
    rand = json.loads((textured / "render.json").read_text())["config"]["randomization"]
    assert rand["textures"] == [str((photos / "a.jpg").resolve())] and rand["p_photo"] == 1.0
    a, b = _files(plain), _files(textured)
    pngs = [k for k in a if k.endswith(".png")]
    assert pngs and all(a[k] != b[k] for k in pngs)


def test_bad_texture_folders_are_one_line_errors_and_write_nothing(tmp_path, small_camera, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.md").write_text("no images here")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.png").write_text("not a png")
    cases = [
        (["--textures", str(empty)], "no images"),
        (["--textures", str(tmp_path / "nope")], "not a folder"),
        (["--textures", str(bad)], "x.png"),
        (["--textures", str(empty), "--photo-fraction", "1.5"], "--photo-fraction"),
    ]
    for extra, msg in cases:
        out = tmp_path / "o"
        assert _render(out, small_camera, *extra, n=1) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1
        assert not out.exists()
