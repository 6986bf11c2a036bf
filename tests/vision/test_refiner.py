"""The second-stage refiner: crop geometry, training, resume, export, detection, bad inputs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.errors import VisionError
from agilesight.vision.detect import Detector
from agilesight.vision.refiner import (
    CROP,
    ZOOM_SIDE,
    crop_image,
    crop_window,
    from_crop,
    load_refiner,
    pyramid,
    to_crop,
)

from .synthetic import make_dataset

TINY = ["--epochs", "2", "--batch", "16", "--width", "4", "--threads", "1"]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _blob(h: int, w: int, x: float, y: float, sigma: float) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.clip(250 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2)), 0, 255).astype(np.uint8)


def _centroid(img: np.ndarray) -> np.ndarray:
    f = img.astype(float)
    f = np.where(f > 0.05 * f.max(), f, 0)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return np.array([(f * xx).sum() / f.sum(), (f * yy).sum() / f.sum()])


@pytest.mark.parametrize(("side", "sigma"), [(60.0, 2.0), (96.0, 3.0), (330.0, 9.0)])
def test_a_point_lands_where_to_crop_says_at_every_pyramid_level(side, sigma):
    x, y = 211.3, 187.8
    img = _blob(400, 424, x, y, sigma)
    win = (x - side * 0.37, y - side * 0.61, side)
    crop = crop_image(pyramid(img), win, 96)
    uv = to_crop([x, y], win, 96)
    np.testing.assert_allclose(_centroid(crop), uv, atol=0.08 * max(1.0, 96 / side))
    np.testing.assert_allclose(from_crop(uv, win, 96), [x, y], atol=1e-9)


def test_crop_window_is_square_centred_and_at_least_min_side():
    x0, y0, s = crop_window(np.array([10.0, 20.0, 14.0, 120.0]), expand=1.5, min_side=24)
    assert s == pytest.approx(150.0) and (x0 + s / 2, y0 + s / 2) == pytest.approx((12.0, 70.0))
    assert crop_window(np.array([5.0, 5.0, 7.0, 8.0]), 1.5, 24)[2] == 24


@pytest.fixture(scope="module")
def refiner_run(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("refiner")
    data = make_dataset(root / "ds", 24, 4, (96, 96), seed=3)
    rc = main(["vision", "train-refiner", "--data", str(data), "--out", str(root / "run"), *TINY])
    assert rc == 0
    return data, root / "run"


def _train_from(data: Path, out: Path, init: Path) -> list[str]:
    """``vision train-refiner`` arguments of a run from ``init``'s weights."""
    return ["vision", "train-refiner", "--data", str(data), "--out", str(out), "--init", str(init)]


def test_training_writes_checkpoints_and_learns(refiner_run, tmp_path):
    data, run = refiner_run
    for f in ("last.pt", "refiner.pt", "results.csv", "candidates.npz"):
        assert (run / f).is_file()
    rows = (run / "results.csv").read_text().strip().splitlines()
    head = rows[0].split(",")
    kp = [float(r.split(",")[head.index("kpt_px")]) for r in rows[1:]]
    assert len(kp) == 2 and kp[1] < kp[0]
    # resume continues the same run to a later epoch
    import shutil

    run2 = tmp_path / "run"
    shutil.copytree(run, run2)
    args = ["vision", "train-refiner", "--data", str(data), "--out", str(run2), "--resume"]
    assert main([*args, *TINY[:1], "3", *TINY[2:]]) == 0
    epochs = [r.split(",")[0] for r in (run2 / "results.csv").read_text().strip().splitlines()[1:]]
    assert epochs == ["1", "2", "3"]
    # --init starts from trained weights: its first epoch beats the fresh run's first
    ft = tmp_path / "ft"
    args = _train_from(data, ft, run / "refiner.pt")
    assert main([*args, *TINY[:1], "1", *TINY[2:]]) == 0
    rows = (ft / "results.csv").read_text().strip().splitlines()
    assert float(rows[1].split(",")[rows[0].split(",").index("kpt_px")]) < kp[0]


def test_candidate_cache_is_reused_only_for_the_same_images_and_detector(refiner_run):
    from agilesight.vision.data import load_split
    from agilesight.vision.refiner_train import _cached_candidates

    data, run = refiner_run
    _, ims = load_split(data, "train")
    cache = run / "candidates.npz"
    got = _cached_candidates(cache, ims, "shipped", 12)
    assert got is not None and len(got) == len(ims) and all(c.shape[1:] == (4,) for c in got)
    assert _cached_candidates(cache, ims[:-1], "shipped", 12) is None  # another image list
    assert _cached_candidates(cache, ims, "other.pt", 12) is None  # another detector
    assert _cached_candidates(run / "missing.npz", ims, "shipped", 12) is None


def test_onnx_export_matches_torch_and_detector_uses_it(refiner_run, tmp_path, capsys):
    data, run = refiner_run
    out = tmp_path / "refiner.onnx"
    assert (
        main(["vision", "export", "--model", str(run / "refiner.pt"), "--format", "onnx", "--out", str(out)])
        == 0
    )
    rt = load_refiner(run / "refiner.pt", threads=1)
    ro = load_refiner(out, threads=1)
    rng = np.random.default_rng(0)
    x = rng.random((3, 1, CROP, CROP)).astype(np.float32)
    np.testing.assert_allclose(ro._run(x), rt._run(x), atol=2e-4)
    img = cv2.imread(str(next((data.parent / "images" / "val").glob("*.png"))), cv2.IMREAD_GRAYSCALE)
    det = Detector.load(refiner=out, threads=1)
    det.set_operating_point(conf=0.0)
    objs = det.detect(img)
    (cap,) = det.operating_point.max_candidates
    assert len(objs) <= cap * 2
    cand = det._candidates(img)  # noqa: SLF001 - the candidates the refiner is given: capped per class
    assert all(sum(c.class_id == k for c in cand) <= cap for k in (0, 1))
    for o in objs:
        assert "stage1_score" in o.meta and o.keypoints.shape == ((4, 3) if o.class_id == 0 else (3, 3))
        assert o.kpt_conf.shape == o.kpt_spread.shape == (len(o.keypoints),)
        np.testing.assert_array_equal(o.keypoints[:, 2], np.where(o.kpt_conf >= 0.5, 2, 1))
        assert np.all(o.box_xyxy[2:] >= o.box_xyxy[:2])
    assert main(["vision", "val", "--data", str(data), "--refiner", str(out), "--json"]) == 0
    assert '"refiner"' in capsys.readouterr().out


def test_zoom_refines_only_large_objects_within_their_zoom_crop(refiner_run):
    from agilesight.detection import KeypointObject

    _, run = refiner_run
    ref = load_refiner(run / "refiner.pt", threads=1)
    corners = np.array([[40.0, 40, 2], [160, 42, 2], [158, 150, 2], [41, 148, 2]])
    big = KeypointObject(0, [20, 20, 180, 170], corners)
    small = KeypointObject(0, [20, 20, 44, 44], np.c_[corners[:, :2] * 0.2 + 22, corners[:, 2]])
    img = np.full((200, 220), 60, np.uint8)
    cv2.rectangle(img, (20, 20), (180, 170), 200, -1)
    cv2.rectangle(img, (40, 40), (160, 150), 30, -1)
    zb, zs = ref.zoom(pyramid(img), [big, small])
    assert zb.meta.get("zoomed") and "zoomed" not in zs.meta
    np.testing.assert_array_equal(zs.keypoints, small.keypoints)
    d = np.abs(zb.keypoints[:, :2] - big.keypoints[:, :2])
    assert np.isfinite(d).all() and d.max() <= ZOOM_SIDE * CROP / 2 + 1
    assert zb.kpt_spread.shape == (4,) and ((zb.kpt_spread > 0) & (zb.kpt_spread < np.inf)).all()
    # a zoom is fused with the estimate it starts from by their heatmap spreads: an estimate
    # far sharper than any zoom crop stays where it is
    sure = KeypointObject(0, big.box_xyxy, corners, kpt_spread=[1e-4] * 4)
    (zk,) = ref.zoom(pyramid(img), [sure])
    np.testing.assert_allclose(zk.keypoints[:, :2], corners[:, :2], atol=1e-3)


def test_shipped_detector_brings_its_refiner_and_other_detectors_do_not():
    from agilesight.vision.detect import shipped_refiner_path

    det = Detector.load(threads=1)
    assert (det.refiner is not None) == (shipped_refiner_path() is not None)
    assert Detector.load(refiner=None, threads=1).refiner is None


def test_bad_refiner_files_are_one_line_errors(refiner_run, tmp_path, capsys):
    data, _ = refiner_run
    missing = tmp_path / "nope.onnx"
    assert main(["vision", "val", "--data", str(data), "--refiner", str(missing)]) == 2
    assert "nope.onnx: refiner file not found" in _one_line_error(capsys)
    from agilesight.vision.detect import shipped_model_path

    det_onnx = shipped_model_path()
    assert main(["vision", "val", "--data", str(data), "--refiner", str(det_onnx)]) == 2
    assert "lacks the agilesight_refiner metadata" in _one_line_error(capsys)
    det_pt = det_onnx.with_suffix(".pt")
    assert main(["vision", "val", "--data", str(data), "--refiner", str(det_pt)]) == 2
    assert "not a refiner checkpoint" in _one_line_error(capsys)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    assert main(["vision", "val", "--data", str(data), "--refiner", str(bad)]) == 2
    assert "bad.pt: not a readable agilesight checkpoint" in _one_line_error(capsys)


def test_train_refiner_bad_options_are_one_line_errors(refiner_run, tmp_path, capsys):
    data, run = refiner_run
    args = ["vision", "train-refiner", "--data", str(data)]
    assert main([*args, "--out", str(run), *TINY]) == 2
    assert "pass --resume to continue it, --overwrite" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r"), "--epochs", "0"]) == 2
    assert "--epochs and --batch must be at least 1" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r2"), "--resume"]) == 2
    assert "nothing to resume" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r4"), "--init", str(tmp_path / "none.pt")]) == 2
    assert "none.pt" in _one_line_error(capsys)
    with pytest.raises(SystemExit) as e:
        main([*args, "--out", str(tmp_path / "r5"), "--zoom-range", "4,0.5"])
    assert e.value.code == 2 and "expected LO,HI" in capsys.readouterr().err
    empty = make_dataset(tmp_path / "empty", 0, 0)
    assert main(["vision", "train-refiner", "--data", str(empty), "--out", str(tmp_path / "r3")]) == 2
    assert "has no images" in _one_line_error(capsys)
    assert not (tmp_path / "r3").exists()
    assert main([*args, "--out", str(run), "--resume", "--epochs", "2"]) == 2
    assert "the run is complete" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r7"), "--head-only", "--init", str(run / "refiner.pt")]) == 2
    assert "--head-only trains the final box head: needs --final-box" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r8"), "--head-only", "--final-box"]) == 2
    assert "--head-only needs --init" in _one_line_error(capsys)
    assert main([*args, "--out", str(tmp_path / "r9"), "--final-box", "--role", "corners"]) == 2
    assert "--final-box: object refiners only" in _one_line_error(capsys)
    assert main([*_train_from(data, tmp_path / "r10", run / "refiner.pt"), *TINY[:4], "--width", "8"]) == 2
    assert "weights do not fit the options' refiner" in _one_line_error(capsys)
    assert not any((tmp_path / r).exists() for r in ("r7", "r8", "r9", "r10"))


@pytest.fixture(scope="module")
def corner_run(refiner_run, tmp_path_factory) -> Path:
    data, _ = refiner_run
    out = tmp_path_factory.mktemp("corners") / "run"
    assert (
        main(["vision", "train-refiner", "--data", str(data), "--out", str(out), "--role", "corners", *TINY])
        == 0
    )
    return out


def test_corner_model_zooms_every_object_and_roles_are_checked(refiner_run, corner_run, tmp_path, capsys):
    from agilesight.detection import KeypointObject

    data, run = refiner_run
    cm = corner_run / "refiner.pt"
    assert not (corner_run / "candidates.npz").exists()  # keypoint crops need no candidates
    ref = load_refiner(run / "refiner.pt", threads=1, corners=cm)
    assert ref.corners is not None and ref.corners.cfg.crop == 32 and ref.corners.cfg.role == "corners"
    small = KeypointObject(
        0, [20, 20, 44, 44], np.array([[24.0, 24, 2], [40, 24, 2], [40, 40, 2], [24, 40, 2]])
    )
    img = np.full((64, 64), 60, np.uint8)
    (z,) = ref.zoom(pyramid(img), [small])
    assert z.meta.get("zoomed") and np.isfinite(z.keypoints).all()
    assert main(["vision", "val", "--data", str(data), "--refiner", str(cm)]) == 2
    assert "a 'corners' model, not an object refiner" in _one_line_error(capsys)
    args = ["vision", "val", "--data", str(data), "--refiner", str(run / "refiner.pt")]
    assert main([*args, "--corners", str(run / "refiner.pt")]) == 2
    assert "not a corner model" in _one_line_error(capsys)
    assert main([*args, "--corners", str(cm), "--json"]) == 0
    assert '"corners"' in capsys.readouterr().out


def test_shipped_refiner_onnx_matches_its_checkpoint():
    """(The shipped corner model is int8: tests/vision/test_quantize.py compares it.)"""
    from agilesight.vision.detect import shipped_refiner_path
    from agilesight.vision.refiner import load_refiner_file

    onnx_path = shipped_refiner_path("refiner")
    ro = load_refiner_file(onnx_path, 1, None)
    rt = load_refiner_file(onnx_path.with_suffix(".pt"), 1, None)
    assert ro.cfg == rt.cfg and ro.cfg.role == "object"
    x = np.random.default_rng(1).random((4, 1, ro.cfg.crop, ro.cfg.crop)).astype(np.float32)
    np.testing.assert_allclose(ro._run(x), rt._run(x), atol=5e-4)


def test_corner_offset_sets_how_far_corner_crops_sit_from_their_keypoint(tmp_path, capsys):
    from agilesight.vision.data import load_split
    from agilesight.vision.refiner_train import RefinerTrainArgs, _Samples

    data = make_dataset(tmp_path / "ds", n_train=6, n_val=1, size=(160, 128), seed=4)
    _, ims = load_split(data, "train")
    samples = _Samples(ims, [np.zeros((0, 4))] * len(ims))
    from agilesight.vision.refiner import RefinerConfig

    cfg = RefinerConfig(crop=32, width=4, hm_stride=2, role="corners")

    def offsets(lo_hi) -> np.ndarray:
        a = RefinerTrainArgs(data=str(data), out="-", role="corners", corner_offset=lo_hi, zooms=20)
        items = samples._corner_epoch(np.random.default_rng(0), a, cfg)
        d = []
        for i, _, (x0, y0, s), j in items:
            kp = samples.objs[i][j].keypoints[:, :2]
            d.append(np.min(np.linalg.norm(kp - [x0 + s / 2, y0 + s / 2], axis=1)))
        return np.array(d)

    near, far = offsets((0.5, 1.0)), offsets((6.0, 8.0))
    assert len(near) > 50 and np.median(near) < 1.5 and np.median(far) > 5.0
    assert far.max() <= 0.35 * 32 * 1.25 * np.sqrt(2) + 1e-6  # clipped to the window
    with pytest.raises(SystemExit) as e:
        main(
            [
                "vision",
                "train-refiner",
                "--data",
                str(data),
                "--out",
                str(tmp_path / "r"),
                "--corner-offset",
                "0,2",
            ]
        )
    assert e.value.code == 2 and "--corner-offset" in capsys.readouterr().err


def test_refined_boxes_hold_their_visible_keypoints():
    from agilesight.datasets.synth.sampler import SamplerConfig, SampleRenderer

    with SampleRenderer(SamplerConfig(seed=3, mono=True)) as sr:  # frames 8–11: 3 gates, 2 poles
        frames = [sr.render(i).image for i in range(8, 12)]
    det = Detector.load(conf=0.05)
    assert det.refiner is not None
    n = 0
    for f in frames:
        for o in det.detect(f):
            k = o.keypoints[o.keypoints[:, 2] == 2, :2]
            assert (k >= o.box_xyxy[:2] - 1e-9).all() and (k <= o.box_xyxy[2:] + 1e-9).all()
            n += len(k)
    assert n >= 20


def test_candidate_caps_are_per_class():
    from agilesight.datasets.synth.sampler import SamplerConfig, SampleRenderer

    with SampleRenderer(SamplerConfig(seed=3, mono=True)) as sr:
        frame = sr.render(9).image
    det = Detector.load(conf=0.001)

    def counts() -> list[int]:
        c = [o.class_id for o in det._candidates(frame)]
        return [c.count(0), c.count(1)]

    assert counts() == [4, 4]  # the default: 4 of each class
    # uncapped, the candidates do not depend on the final conf (val lowers it, and must measure
    # what detect() does), only on candidate_conf
    det.set_operating_point(max_candidates=64)
    boxes = [o.box_xyxy for o in det._candidates(frame)]
    det.set_operating_point(conf=0.25)
    np.testing.assert_array_equal(boxes, [o.box_xyxy for o in det._candidates(frame)])
    det.set_operating_point(candidate_conf=0.001)  # more candidates than the caps below
    assert len(det._candidates(frame)) > len(boxes)
    det.set_operating_point(max_candidates=(2, 6))
    assert counts() == [2, 6]
    det.set_operating_point(max_candidates=1)
    assert counts() == [1, 1]
    # caps that do not fit the classes are refused when set, and the point stays as it was
    with pytest.raises(VisionError, match=r"max_candidates \(2, 6, 1\): one whole number >= 1, or 2 of them"):
        det.set_operating_point(max_candidates=(2, 6, 1))
    with pytest.raises(VisionError, match="max_candidates"):
        det.operating_point = replace(det.operating_point, max_candidates=(2, 6, 1))
    assert det.operating_point.max_candidates == (1,) and counts() == [1, 1]


def test_mirrored_crops_map_back_onto_the_same_corners(monkeypatch):
    """The mirrored crop's prediction, mapped back, lands on the gate's own corners: with the
    channel swap (TL↔TR, BR↔BL) left out it lands on the opposite ones."""
    from agilesight.datasets.synth.sampler import SamplerConfig, SampleRenderer
    from agilesight.vision import refiner as R

    with SampleRenderer(SamplerConfig(seed=3, mono=True)) as sr:
        samples = [sr.render(i) for i in range(24)]
    det = Detector.load()
    ref = det.refiner
    assert det.operating_point.flip_min_height == 64.0
    flip: list[float | None] = [None]
    pyrs, boxes, truth = [], [], []
    for s in samples:
        for o in s.objects:
            if o.class_id == 0 and o.box_xyxy[3] - o.box_xyxy[1] >= 64 and (o.keypoints[:, 2] == 2).all():
                pyrs.append(pyramid(s.image))
                boxes.append(o.box_xyxy)
                truth.append(o.keypoints[:, :2])
    assert len(boxes) >= 5

    def errors() -> tuple[np.ndarray, np.ndarray]:
        """Keypoint errors (px) and box-edge errors (fraction of the box side)."""
        e, eb = [], []
        for pyr, b, t in zip(pyrs, boxes, truth, strict=True):
            (w,), raw = ref.predict(pyr, np.array([b]), flip[0])
            kp = ref.decode(w, raw[0]).keypoints
            e.append(np.linalg.norm(kp[:4, :2] - t, axis=1))
            # a candidate 15 % of its width to the right of the true box: the box comes back left
            c = b + np.array([1, 0, 1, 0]) * 0.15 * (b[2] - b[0])
            (w,), raw = ref.predict(pyr, np.array([c]), flip[0])
            d = ref.decode(w, raw[0]).box_offsets
            eb.append(np.abs(c + d * w[2] - b) / (b[2] - b[0]))
        return np.concatenate(e), np.concatenate(eb)

    single, single_box = errors()
    flip[0] = 64.0
    both, both_box = errors()
    assert np.median(both) < 4.0 and np.median(both) < np.median(single) + 0.5  # 2.9 and 3.1 px
    # box edges 0.044 and 0.042 of the width (0.12 with x0, x1 not swapped back)
    assert np.median(both_box) < np.median(single_box) + 0.02
    monkeypatch.setattr(R, "CHANNEL_FLIP", np.arange(7))
    assert np.median(errors()[0]) > 3 * np.median(both) + 5  # 23 px


def test_first_box_head_is_relative_to_the_candidate_and_window_square_is_the_crops_centre():
    """The first head's offsets are from the candidate box; the final head's reference is the window's
    central square (side ``window / expand``: it shows a 20 × 80 candidate's height, not its width)."""
    from agilesight.vision.refiner import Refiner, RefinerConfig, window_square

    cfg = RefinerConfig()
    cand = np.array([100.0, 50.0, 120.0, 130.0])
    win = crop_window(cand, cfg.expand, cfg.min_side)
    np.testing.assert_allclose(window_square(cfg, win), [70.0, 50.0, 150.0, 130.0])
    d = np.array([0.01, -0.02, 0.03, 0.04], np.float32)
    row = np.zeros(cfg.layout.width, np.float32)
    row[cfg.layout.box] = d
    ref = Refiner(cfg, lambda x: np.tile(row, (len(x), 1)), passes=1)
    (r,) = ref.refine_boxes(pyramid(np.zeros((200, 200), np.uint8)), cand[None])
    np.testing.assert_allclose(r.box_xyxy, cand + d * win[2], atol=1e-4)


@pytest.mark.parametrize("quality, final_box", [(True, False), (False, False), (True, True)])
def test_output_layout_names_the_networks_heads(quality, final_box):
    """The columns :attr:`RefinerConfig.layout` names hold what each head of the network computes."""
    import torch

    from agilesight.vision.refiner import N_KPT_CHANNELS, RefinerConfig, build_refiner, split_rows

    cfg = RefinerConfig(width=4, quality=quality, final_box=final_box)
    torch.manual_seed(0)
    net = build_refiner(cfg).eval()
    x = torch.rand(3, 1, cfg.crop, cfg.crop)
    with torch.no_grad():
        raw = net(x).numpy()
        hm, cls, box, vis, q, fb = net.heads(x)
        uv, _ = net.soft_argmax(hm)
    width = 1 + cfg.nc + quality + 4 + 4 * N_KPT_CHANNELS + 4 * final_box
    assert raw.shape == (3, cfg.layout.width) == (3, width)
    h = split_rows(cfg, raw)
    np.testing.assert_allclose(h.probs, torch.softmax(cls, -1).numpy(), atol=1e-6)
    np.testing.assert_allclose(h.box, box.numpy(), atol=1e-6)
    np.testing.assert_allclose(h.kpts[..., :2], uv.numpy(), atol=1e-5)
    np.testing.assert_allclose(h.kpts[..., 2], torch.sigmoid(vis).numpy(), atol=1e-6)
    assert (h.spread > 0).all() and h.spread.shape == (3, N_KPT_CHANNELS)
    assert (h.quality is None) == (not quality) and (h.final_box is None) == (not final_box)
    if quality:
        np.testing.assert_allclose(h.quality, torch.sigmoid(q[:, 0]).numpy(), atol=1e-6)
    if final_box:
        np.testing.assert_allclose(h.final_box, fb.numpy(), atol=1e-6)
    with pytest.raises(VisionError, match="expected"):
        split_rows(cfg, raw[:, :-1])


def test_a_final_box_head_gives_the_box_and_the_first_head_frames_the_crops():
    """With ``final_box`` the refined box is the final head's offsets from the window's central square,
    while the next pass crops around the first head's box: after two passes whose first head keeps the
    candidate, the box is the candidate's window square plus the final offsets (cropping around the
    final box instead gives another window, another box). Mirrored crops map both heads back."""
    from dataclasses import replace

    from agilesight.vision.refiner import Refiner, RefinerConfig, mirrored_mean

    cfg = replace(RefinerConfig(), final_box=True)
    assert RefinerConfig.from_dict(cfg.to_dict()) == cfg
    d = cfg.to_dict()
    del d["final_box"]
    assert RefinerConfig.from_dict(d).final_box is False  # checkpoints before the field
    L = cfg.layout
    assert L.final_box == slice(L.spread.stop, L.width) and L.width == L.spread.stop + 4
    d_f = np.array([0.05, -0.1, -0.02, 0.15], np.float32)
    row = np.zeros(L.width, np.float32)
    row[L.final_box] = d_f  # the first head's offsets are 0: the framing box stays the candidate

    cand = np.array([100.0, 50.0, 120.0, 130.0])
    pyr = pyramid(np.zeros((200, 200), np.uint8))
    ref = Refiner(cfg, lambda x: np.tile(row, (len(x), 1)), passes=2)
    (r,) = ref.refine_boxes(pyr, cand[None])
    x0, y0, s = crop_window(cand, cfg.expand, cfg.min_side)
    np.testing.assert_allclose(r.box_xyxy, np.array([70.0, 50.0, 150.0, 130.0]) + d_f * s, atol=1e-4)

    raw = np.zeros((1, L.width), np.float32)
    raw[0, L.box] = [0.1, 0.2, 0.3, 0.4]
    raw[0, L.final_box] = d_f
    mir = raw.copy()
    mir[0, L.box] = [-0.3, 0.2, -0.1, 0.4]
    mir[0, L.final_box] = [-d_f[2], d_f[1], -d_f[0], d_f[3]]
    mir[0, L.spread] = 1.0
    raw[0, L.spread] = 1.0
    out = mirrored_mean(cfg, raw, mir)
    np.testing.assert_allclose(out[0, L.box], [0.1, 0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(out[0, L.final_box], d_f, atol=1e-6)


def test_head_only_training_changes_only_the_final_box_head(refiner_run, tmp_path):
    """``--final-box --head-only`` from a trained refiner: the final head starts as the first box head and
    learns; every other weight (batch-norm statistics too) is the init's, so its keypoints do not move."""
    import torch

    from agilesight.vision.checkpoint import load_checkpoint

    data, run = refiner_run
    out = tmp_path / "head"
    args = _train_from(data, out, run / "refiner.pt")
    assert main([*args, "--final-box", "--head-only", *TINY]) == 0
    old, new = load_checkpoint(run / "refiner.pt"), load_checkpoint(out / "refiner.pt")
    assert new["config"]["final_box"] is True and not old["config"].get("final_box", False)
    for k, v in old["model"].items():
        assert torch.equal(v, new["model"][k]), k
    assert not torch.equal(new["model"]["box_final.weight"], old["model"]["box.weight"])
    rows = (out / "results.csv").read_text().strip().splitlines()
    fb = [float(r.split(",")[rows[0].split(",").index("final_box")]) for r in rows[1:]]
    assert len(fb) == 2 and fb[1] < fb[0]


def test_second_passes_do_not_depend_on_conf():
    """A candidate scoring below ``second_pass_min`` after the first pass is not refined again at any conf:
    ``vision val`` lowers conf to 0.001 and must measure what ``detect()`` (conf 0.25) returns."""
    from agilesight.detection import KeypointObject
    from agilesight.vision.operating_point import OperatingPoint
    from agilesight.vision.refiner import Refiner, RefinerConfig

    cfg = RefinerConfig()
    L = cfg.layout
    calls = []

    def run(x):  # the first pass scores the gate 0.03, a second one would score it 0.9
        row = np.zeros((len(x), L.width), np.float32)
        row[:, 1] = 0.03 if not calls else 0.9
        row[:, 0] = 1 - row[:, 1]
        row[:, L.quality] = 1.0  # predicted IoU
        row[:, L.spread] = 1.0
        calls.append(len(x))
        return row

    ref = Refiner(cfg, run, passes=2)
    cand = [KeypointObject(0, np.array([50.0, 50.0, 90.0, 90.0]), np.zeros((4, 3)), score=0.5)]
    img = np.zeros((200, 200), np.uint8)
    for conf in (0.001, 0.25):
        calls.clear()
        got = ref.apply(img, cand, OperatingPoint(conf=conf, refined_iou=0.5, flip_min_height=None))
        assert calls == [1]  # one pass only
        assert [round(o.score, 3) for o in got] == ([0.03] if conf < 0.03 else [])


def test_a_crop_that_may_be_an_unlabelled_class_pays_background_or_that_class():
    """A background crop on a frame whose labels leave out cylinders: its class loss is
    -log P(background or cylinder), and its quality (IoU) target is not used."""
    import torch

    from agilesight.vision.refiner import RefinerConfig, build_refiner
    from agilesight.vision.refiner_train import N_KPT_CHANNELS, _loss

    torch.manual_seed(0)
    cfg = RefinerConfig(crop=64, width=8, quality=True)
    model = build_refiner(cfg).eval()
    x = np.random.default_rng(0).random((1, 1, 64, 64)).astype(np.float32)
    z = np.zeros
    batch = [
        x,
        z(1, np.int64),
        np.ones(1, np.float32),
        z(1, np.float32),
        z((1, 4), np.float32),
        z((1, N_KPT_CHANNELS, 2), np.float32),
        z((1, N_KPT_CHANNELS), np.float32),
        z((1, N_KPT_CHANNELS), np.float32),
        z((1, N_KPT_CHANNELS), np.float32),
        z((1, 4), np.float32),
    ]
    with torch.no_grad():
        p = model.heads(torch.from_numpy(x))[1].softmax(1)[0].numpy()
        _, plain = _loss(model, [*batch, z((1, 1 + cfg.nc), np.float32)], cfg)
        _, partial = _loss(model, [*batch, np.array([[1.0, 0.0, 1.0]], np.float32)], cfg)
    assert plain["cls"] == pytest.approx(-np.log(p[0]), rel=1e-4)
    assert partial["cls"] == pytest.approx(-np.log(p[0] + p[2]), rel=1e-4)
    assert plain["quality"] > 0 and partial["quality"] == 0
