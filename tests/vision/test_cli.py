"""End to end on a tiny drawn dataset: train, resume, val, export, detect, and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.detection import KeypointObject
from agilesight.vision.detect import Detector

from .synthetic import make_dataset

TINY = ["--imgsz", "64x64", "--scale", "f", "--batch", "4", "--reg-max", "8", "--head-width", "16"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("vision")
    data = make_dataset(root / "ds", 8, 4, (64, 64), seed=1)
    rc = main(["vision", "train", "--data", str(data), "--out", str(root / "run"), "--epochs", "1", *TINY])
    assert rc == 0
    return data, root / "run"


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_train_writes_checkpoints_history_and_plot(trained):
    _, run = trained
    for f in ("last.pt", "best.pt", "results.csv", "results.png"):
        assert (run / f).is_file()
    header = (run / "results.csv").read_text().splitlines()[0]
    assert "pose_loss" in header and "kpt_map50_95" in header


def test_resume_continues_from_last_epoch(trained, tmp_path):
    data, run = trained
    import shutil

    run2 = tmp_path / "run"
    shutil.copytree(run, run2)
    rc = main(
        ["vision", "train", "--data", str(data), "--out", str(run2), "--epochs", "2", "--resume", *TINY]
    )
    assert rc == 0
    rows = (run2 / "results.csv").read_text().strip().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1", "2"]


def test_init_fine_tunes_at_the_checkpoints_size_or_at_a_new_imgsz(trained, tmp_path):
    """The network is fully convolutional: ``--init`` keeps the checkpoint's input size unless
    ``--imgsz`` names another, and then starts from the same weights at that size."""
    import torch

    data, run = trained
    base = ["vision", "train", "--data", str(data), "--epochs", "1", "--init", str(run / "best.pt")]
    assert main([*base, "--out", str(tmp_path / "same"), "--scale", "f", "--batch", "4"]) == 0
    big_args = ["--imgsz", "96x128", "--batch", "4", "--epochs", "2", "--save-period", "1"]
    assert main([*base, "--out", str(tmp_path / "big"), *big_args]) == 0
    assert sorted(p.name for p in (tmp_path / "big").glob("epoch*.pt")) == ["epoch1.pt", "epoch2.pt"]
    assert not list((tmp_path / "same").glob("epoch*.pt"))  # --save-period 0: last.pt and best.pt only
    e1 = torch.load(tmp_path / "big" / "epoch1.pt", weights_only=True)
    assert e1["epoch"] == 0 and Detector.load(tmp_path / "big" / "epoch1.pt").config.imgsz == (128, 96)
    init = torch.load(run / "best.pt", weights_only=True)
    same = torch.load(tmp_path / "same" / "last.pt", weights_only=True)
    big = torch.load(tmp_path / "big" / "last.pt", weights_only=True)
    assert same["config"]["imgsz"] == init["config"]["imgsz"] == [64, 64]
    assert big["config"]["imgsz"] == [128, 96] and big["train_args"]["imgsz"] == [128, 96]
    assert {k: v.shape for k, v in big["model"].items()} == {k: v.shape for k, v in init["model"].items()}
    assert Detector.load(tmp_path / "big" / "last.pt").config.imgsz == (128, 96)


def test_val_json_has_the_contract_keys(trained, capsys):
    data, run = trained
    rc = main(["vision", "val", "--model", str(run / "best.pt"), "--data", str(data), "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    for k in (
        "kpt_px_error_mean",
        "kpt_px_error_median",
        "kpt_map50_95",
        "box_map50_95",
        "kpt_map50_95_strict",
        "pck",
    ):
        assert k in m
    for c in ("gate", "cylinder"):
        assert {"precision", "recall", "kpt_px_error_mean"} <= set(m["per_class"][c])
    # the table prints each class's R@P≥0.97 with the score threshold that gives it (the --conf to use)
    assert main(["vision", "val", "--model", str(run / "best.pt"), "--data", str(data)]) == 0
    out = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(out) if line.startswith("class") and "R@P.97" in line)
    assert out[head].split()[4:6] == ["R@P.97", "at"]
    for c, line in zip(("gate", "cylinder"), out[head + 1 : head + 3], strict=True):
        f = line.split()
        assert f[0] == c
        assert float(f[4]) == pytest.approx(m["per_class"][c]["recall_at_p97"], abs=1e-4)
        assert float(f[5]) == pytest.approx(m["per_class"][c]["conf_at_p97"], abs=1e-3)


def test_onnx_and_torch_outputs_agree_and_torchscript_exports(trained, tmp_path):
    _, run = trained
    onnx_path = tmp_path / "det.onnx"
    assert (
        main(
            ["vision", "export", "--model", str(run / "best.pt"), "--format", "onnx", "--out", str(onnx_path)]
        )
        == 0
    )
    ts_path = tmp_path / "det.torchscript"
    assert (
        main(
            [
                "vision",
                "export",
                "--model",
                str(run / "best.pt"),
                "--format",
                "torchscript",
                "--out",
                str(ts_path),
            ]
        )
        == 0
    )
    img = np.random.default_rng(0).integers(0, 255, (60, 50), dtype=np.uint8)
    a = Detector.load(run / "best.pt").raw(img)
    b = Detector.load(onnx_path).raw(img)
    assert a.shape == b.shape and np.abs(a - b).max() < 1e-3
    import torch

    ts = torch.jit.load(str(ts_path))
    x, _ = Detector.load(run / "best.pt").preprocess(img)
    assert np.abs(ts(torch.from_numpy(x)).detach().numpy()[0] - a).max() < 1e-3


def test_detect_returns_keypoint_objects_in_image_pixels(trained, tmp_path, capsys):
    data, run = trained
    det = Detector.load(run / "best.pt", conf=0.0)
    img = cv2.imread(str(sorted((data.parent / "images" / "val").iterdir())[0]), cv2.IMREAD_GRAYSCALE)
    objs = det.detect(img)
    assert objs and all(isinstance(o, KeypointObject) for o in objs)
    assert {len(o.keypoints) for o in objs} <= {3, 4}
    # a folder through the CLI, with annotated images and a JSON
    out = tmp_path / "out"
    rc = main(
        [
            "vision",
            "detect",
            str(data.parent / "images" / "val"),
            "--model",
            str(run / "best.pt"),
            "--out",
            str(out),
            "--conf",
            "0.01",
        ]
    )
    assert rc == 0
    res = json.loads((out / "detections.json").read_text())
    assert len(res["images"]) == 4 and len(list(out.glob("*.png"))) == 4


def test_corrupt_checkpoint_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    data = make_dataset(tmp_path / "ds", 1, 1)
    assert main(["vision", "val", "--model", str(bad), "--data", str(data)]) == 2
    assert "bad.pt: not a readable agilesight checkpoint" in _one_line_error(capsys)


def test_kpt_shape_mismatch_is_a_one_line_error(trained, tmp_path, capsys):
    _, run = trained
    data = make_dataset(tmp_path / "ds", 1, 1)
    import yaml

    y = yaml.safe_load(data.read_text())
    y["kpt_shape"], y["flip_idx"] = [5, 3], [1, 0, 3, 2, 4]
    data.write_text(yaml.safe_dump(y))
    lbl = next((tmp_path / "ds" / "labels" / "val").glob("*.txt"))
    lbl.write_text("".join(line + " 0 0 0\n" for line in lbl.read_text().splitlines()))
    assert main(["vision", "val", "--model", str(run / "best.pt"), "--data", str(data)]) == 2
    assert "kpt_shape [5, 3] does not match the model's [4, 3]" in _one_line_error(capsys)


def test_empty_dataset_is_a_one_line_error(tmp_path, capsys):
    data = make_dataset(tmp_path / "ds", 0, 0)
    assert main(["vision", "train", "--data", str(data), "--out", str(tmp_path / "run"), *TINY]) == 2
    assert "has no images" in _one_line_error(capsys)
    assert not (tmp_path / "run" / "last.pt").exists()


def test_images_of_unexpected_size_are_a_one_line_error(tmp_path, capsys):
    data = make_dataset(tmp_path / "ds", 2, 1)
    cv2.imwrite(str(tmp_path / "ds" / "images" / "train" / "train_0000.png"), np.zeros((48, 64), np.uint8))
    assert main(["vision", "train", "--data", str(data), "--out", str(tmp_path / "run"), *TINY]) == 2
    assert "differs from the dataset's" in _one_line_error(capsys)


def test_detect_rejects_a_non_image_array(trained):
    _, run = trained
    from agilesight.errors import VisionError

    with pytest.raises(VisionError, match="expected a uint8 image"):
        Detector.load(run / "best.pt").detect(np.zeros((64, 64), np.float32))


def test_negative_save_period_is_a_one_line_error(tmp_path, capsys):
    data = make_dataset(tmp_path / "ds", 2, 1)
    out = tmp_path / "run"
    args = ["vision", "train", "--data", str(data), "--out", str(out), "--save-period", "-1", *TINY]
    assert main(args) == 2
    assert "--save-period -1" in _one_line_error(capsys)
    assert not out.exists()


def test_resume_without_last_checkpoint_is_an_error(tmp_path, capsys):
    data = make_dataset(tmp_path / "ds", 2, 1)
    assert (
        main(["vision", "train", "--data", str(data), "--out", str(tmp_path / "none"), "--resume", *TINY])
        == 2
    )
    assert "nothing to resume" in _one_line_error(capsys)


def test_detect_reads_a_flight_log(trained, tmp_path, capsys):
    data, run = trained
    from agilesight.flightlog import FlightLogWriter

    log = tmp_path / "f.mcap"
    imgs = sorted((data.parent / "images" / "val").iterdir())[:2]
    with FlightLogWriter(log) as w:
        for i, p in enumerate(imgs):
            w.image(1_000_000_000 + i * 50_000_000, cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), fmt="png")
    rc = main(["vision", "detect", str(log), "--model", str(run / "best.pt"), "--conf", "0.01", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["stamp_ns"] for r in res["images"]] == [1_000_000_000, 1_050_000_000]


def test_detect_on_a_missing_source_is_a_one_line_error(trained, tmp_path, capsys):
    _, run = trained
    assert main(["vision", "detect", str(tmp_path / "nope.png"), "--model", str(run / "best.pt")]) == 2
    assert "nope.png: source not found" in _one_line_error(capsys)


def test_shipped_model_loads_and_its_onnx_matches_its_checkpoint():
    from agilesight.vision.detect import WEIGHTS_DIR

    if not (WEIGHTS_DIR / "detector.onnx").is_file():
        pytest.skip("no shipped model")
    det = Detector.load()
    assert det.backend == "onnx" and det.config.kpt_shape == (4, 3)
    frame = np.random.default_rng(0).integers(0, 255, (400, 424), dtype=np.uint8)
    a = det.raw(frame)
    if (WEIGHTS_DIR / "detector.pt").is_file():
        b = Detector.load(WEIGHTS_DIR / "detector.pt").raw(frame)
        assert np.abs(a - b).max() < 1e-2
    objs = Detector.load(conf=0.0).detect(frame)
    assert objs and all(len(o.keypoints) == (4 if o.class_id == 0 else 3) for o in objs)
    assert all(np.isfinite(o.keypoints).all() and 0 <= o.score <= 1 for o in objs)


@pytest.mark.slow
def test_torchrun_ddp_on_cpu_splits_the_data_and_writes_once(tmp_path):
    """DDP through torchrun with the gloo backend (--device cpu): two processes, each half the
    training set per epoch, gradients averaged; rank 0 alone validates and writes."""
    import subprocess
    import sys

    import torch

    data = make_dataset(tmp_path / "ds", 8, 2, (64, 64), seed=2)
    run = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "agilesight", "vision", "train", "--data", str(data), "--out", str(run), "--epochs", "2"]
    cmd += [*TINY, "--device", "cpu", "--threads", "1"]
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    ck = torch.load(run / "last.pt", weights_only=True)
    assert ck["train_args"]["world_size"] == 2
    # 8 images, batch 4 over 2 processes: 4 images and 1 batch each per epoch (2 batches alone)
    assert [h["batches"] for h in ck["history"]] == [1, 1]
    rows = (run / "results.csv").read_text().strip().splitlines()[1:]
    assert len(rows) == 2  # one writer
    det = Detector.load(run / "best.pt")
    assert det.config.imgsz == (64, 64)
    assert r.stdout.count("best.pt") <= 1  # the summary printed by rank 0 only


def test_detect_on_a_log_without_images_is_a_one_line_error(trained, real_data, tmp_path, capsys):
    """A real ROS 2 log without a camera (nav2 TurtleBot): one line naming some of its topics."""
    _, run = trained
    src = real_data / "nav2_turtlebot.mcap"
    out = tmp_path / "out"
    assert main(["vision", "detect", str(src), "--model", str(run / "best.pt"), "--out", str(out)]) == 2
    err = _one_line_error(capsys)
    assert "nav2_turtlebot.mcap: no image topic" in err and "/" in err.split("topics:")[1]
    assert not out.exists()


@pytest.fixture(scope="module")
def rendered_frames(tmp_path_factory) -> Path:
    """Eight rendered 424×400 frames with gates and cylinders in a folder."""
    from agilesight.datasets.synth.sampler import SamplerConfig, SampleRenderer

    folder = tmp_path_factory.mktemp("frames")
    with SampleRenderer(SamplerConfig(seed=3, mono=True)) as sr:
        for i in range(8):
            cv2.imwrite(str(folder / f"f{i}.png"), sr.render(i).image)
    return folder


def test_candidate_options_set_the_two_stage_operating_point(rendered_frames, tmp_path, capsys):
    """``--candidates 1`` hands the refiner one candidate per class: at most one gate and one
    cylinder per frame, fewer detections than the default 4; the values reach the detector."""
    import argparse

    from agilesight.app.detector_args import apply_candidate_args
    from agilesight.vision.operating_point import OperatingPoint

    def counts(*extra: str) -> list[int]:
        rc = main(["vision", "detect", str(rendered_frames), "--json", "--conf", "0.1", *extra])
        assert rc == 0
        return [len(e["detections"]) for e in json.loads(capsys.readouterr().out)["images"]]

    one, default = counts("--candidates", "1"), counts()
    assert max(one) <= 2 and sum(one) < sum(default)
    from agilesight.errors import UsageError

    det = Detector.load()
    with pytest.raises(UsageError):  # one bad value: nothing is set
        apply_candidate_args(
            det, argparse.Namespace(candidates="8,4", candidate_conf=2.0, second_pass_min=None)
        )
    assert det.operating_point == OperatingPoint()
    from agilesight.errors import VisionError

    for bad in ({"max_candidates": (8, 4, 2)}, {"max_candidates": 0.5}, {"second_pass_min": -1.0}):
        with pytest.raises(VisionError):
            det.set_operating_point(candidate_conf=0.5, **bad)
    assert det.operating_point == OperatingPoint()
    with pytest.raises(VisionError, match="only with a refiner"):
        Detector.load(refiner=None).set_operating_point(max_candidates=8)
    ns = argparse.Namespace(candidates="8,4", candidate_conf=0.001, second_pass_min=0.2)
    apply_candidate_args(det, ns)
    p = det.operating_point
    assert (p.max_candidates, p.candidate_conf, p.second_pass_min) == ((8, 4), 0.001, 0.2)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--candidates", "0"], "--candidates 0: one whole number >= 1"),
        (["--candidates", "2,x"], "--candidates 2,x: one whole number >= 1"),
        (["--candidates", "1,2,3"], "--candidates 1,2,3: one whole number >= 1, or 2 of them"),
        (["--candidate-conf", "1.5"], "--candidate-conf 1.5: must be in [0, 1]"),
        (["--second-pass-min", "-0.1"], "--second-pass-min -0.1: must be in [0, 1]"),
        (["--refiner", "none", "--candidates", "8"], "--candidates: only with a refiner"),
    ],
)
def test_bad_candidate_options_are_one_line_errors_and_write_nothing(
    rendered_frames, tmp_path, capsys, args, message
):
    out = tmp_path / "det_out"
    assert main(["vision", "detect", str(rendered_frames), "--out", str(out), *args]) == 2
    assert message in _one_line_error(capsys)
    assert not out.exists()


def test_refiner_shipped_puts_the_shipped_second_stage_behind_any_detector(tmp_path):
    """``--refiner shipped`` names the package's refiner (and then ``--corners auto`` its corner
    model) behind another one-stage file; an explicit path to the shipped refiner does the same."""
    from agilesight.app.detector_args import refiner_option
    from agilesight.vision.detect import shipped_model_path, shipped_refiner_path

    if shipped_refiner_path() is None:
        pytest.skip("no shipped second stage")
    other = tmp_path / "stage1.onnx"
    other.write_bytes(shipped_model_path().read_bytes())
    assert (
        Detector.load(other).refiner is None
    )  # auto: the shipped second stage only with the shipped detector
    ref = refiner_option("shipped")
    assert ref == str(shipped_refiner_path()) and refiner_option("shipped", "corners") == str(
        shipped_refiner_path("corners")
    )
    det = Detector.load(other, refiner=ref)
    assert det.refiner is not None and det.refiner.corners is not None
    assert Detector.load(other, refiner=ref, corners=None).refiner.corners is None
    assert refiner_option("none") is None and refiner_option("auto") == "auto"


def test_detect_writes_coco_results_for_a_coco_ground_truth(tmp_path, capsys):
    """``vision detect --coco-gt``: results with the ground truth's image and category ids, each
    category's own keypoint count, COCO's pixel origin; the shipped model's gate corners land on the
    labelled ones. A source image the ground truth does not name is refused before anything is written."""
    ds, coco_dir, out = tmp_path / "ds", tmp_path / "coco", tmp_path / "dets"
    render = ["data", "render", "--out", str(ds), "--images", "30", "--seed", "2", "--mono"]
    assert main([*render, "--val-fraction", "1"]) == 0
    assert main(["data", "convert", str(ds), "--to", "coco", "--out", str(coco_dir)]) == 0
    gt_path = coco_dir / "val.json"
    src = coco_dir / "images" / "val"
    args = ["vision", "detect", str(src), "--coco-gt", str(gt_path), "--conf", "0.3", "--out", str(out)]
    assert main(args) == 0
    gt = json.loads(gt_path.read_text())
    res = json.loads((out / "coco_results.json").read_text())
    dets = json.loads((out / "detections.json").read_text())["images"]
    cats = {c["id"]: c for c in gt["categories"]}
    ids = {im["id"] for im in gt["images"]}
    assert len(res) == sum(len(d["detections"]) for d in dets) > 0
    assert all(
        r["image_id"] in ids and len(r["keypoints"]) == 3 * len(cats[r["category_id"]]["keypoints"])
        for r in res
    )
    gate = next(c["id"] for c in gt["categories"] if c["name"] == "gate")

    def corner_errors(shift: float) -> list[float]:
        """Per visible corner, against the detection nearest to each labelled gate that was found."""
        errs: list[float] = []
        for a in (a for a in gt["annotations"] if a["category_id"] == gate):
            g = np.reshape(a["keypoints"], (4, 3))
            vis = g[:, 2] > 0
            mine = (r for r in res if r["image_id"] == a["image_id"] and r["category_id"] == gate)
            cand = [
                np.linalg.norm(np.reshape(r["keypoints"], (4, 3))[vis, :2] + shift - g[vis, :2], axis=1)
                for r in mine
            ]
            best = min(cand, key=np.mean, default=None)
            if best is not None and best.mean() < 10.0:  # found (misses are the detector's business)
                errs += list(best)
        return errs

    errs = corner_errors(0.0)
    assert len(errs) >= 40 and np.median(errs) < 1.5
    assert np.median(errs) < min(
        np.median(corner_errors(-0.5)), np.median(corner_errors(0.5))
    )  # COCO's origin

    capsys.readouterr()
    (tmp_path / "more").mkdir()
    cv2.imwrite(str(tmp_path / "more" / "stranger.png"), np.zeros((40, 40), np.uint8))
    bad = [
        "vision",
        "detect",
        str(tmp_path / "more"),
        "--coco-gt",
        str(gt_path),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(bad) == 2
    assert "stranger.png" in _one_line_error(capsys) and not (tmp_path / "o").exists()
    assert main(["vision", "detect", str(src), "--coco-gt", str(gt_path)]) == 2
    assert "--out" in _one_line_error(capsys)
