"""Letterbox, dataset tensors and targets, built-in augmentation, NMS."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agilesight.detection import KeypointObject
from agilesight.errors import DatasetError
from agilesight.vision.data import AugmentConfig, PoseDataset, basic_augment, collate, letterbox, load_split
from agilesight.vision.nms import nms, postprocess

from .synthetic import draw_scene, make_dataset


def test_letterbox_pads_a_t265_frame_without_resampling():
    img = np.random.default_rng(0).integers(0, 255, (400, 424), dtype=np.uint8)
    out, lb = letterbox(img, (416, 448))
    assert out.shape == (416, 448) and lb.r == 1.0 and (lb.left, lb.top) == (12, 8)
    assert np.array_equal(out[8:408, 12:436], img)
    xy = np.array([[0.0, 0.0], [423.0, 399.0]])
    assert np.allclose(lb.to_input(xy), xy + [12, 8])
    assert np.allclose(lb.to_image(lb.to_input(xy)), xy)


def test_letterbox_downscale_maps_pixel_centres_like_cv2_resize():
    yy, xx = np.mgrid[0:400, 0:424]
    img = np.round(250 * np.exp(-((xx - 200.3) ** 2 + (yy - 100.6) ** 2) / (2 * 5.0**2))).astype(np.uint8)
    out, lb = letterbox(img, (224, 224))
    o = out.astype(float)
    o[: lb.top], o[lb.top + int(round(400 * lb.scale_xy[1])) :] = 0, 0  # padding rows
    ys, xs = np.nonzero(o > 0)
    w = o[ys, xs]
    centre = np.array([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()])
    assert out.shape == (224, 224) and lb.r < 1
    assert np.allclose(lb.to_input(np.array([[200.3, 100.6]]))[0], centre, atol=0.05)


def test_dataset_rows_hold_letterboxed_labels(tmp_path):
    data = make_dataset(tmp_path / "ds", 3, 1, (60, 50))
    ds, ims = load_split(data, "train")
    pds = PoseDataset(ims, (64, 64), 1, 4)
    img, rows, lb = pds[0]
    assert img.shape == (1, 64, 64) and (lb.left, lb.top) == (2, 7)
    o = ims[0].objects[0]
    assert rows[0, 0] == o.class_id
    assert np.allclose(rows[0, 5:].reshape(4, 3)[:, :2], o.keypoints[:, :2] + [2, 7], atol=1e-4)
    imgs, t, _ = collate([pds[0], pds[1]])
    assert imgs.shape == (2, 1, 64, 64) and float(imgs.max()) <= 1.0
    assert t["keypoints"].shape[1:] == (4, 3) and len(t["batch_idx"]) == len(t["cls"])


def test_cylinder_rows_pad_the_fourth_keypoint_with_zeros(tmp_path):
    data = make_dataset(tmp_path / "ds", 12, 1, (64, 64), seed=3)
    _, ims = load_split(data, "train")
    pds = PoseDataset(ims, (64, 64), 1, 4)
    cyl = [r for i in range(len(pds)) for r in pds[i][1] if r[0] == 1]
    assert cyl and all(np.all(r[5 + 9 :] == 0) for r in cyl)


def test_flip_swaps_gate_corners_and_keeps_cylinder_order():
    rng = np.random.default_rng(1)
    img, objs = draw_scene(rng, 64, 64)
    cyl = KeypointObject(1, np.array([10, 5, 14, 50.0]), np.array([[12, 5, 2], [12, 27, 2], [12, 50, 2.0]]))
    cfg = AugmentConfig(fliplr=1.0, scale=0, translate=0, brightness=0, contrast=0, noise=0, blur=0)
    out, o2 = basic_augment(img, [objs[0], cyl], rng, cfg)
    assert np.array_equal(out, img[:, ::-1])
    g0, g1 = objs[0].keypoints, o2[0].keypoints
    assert np.allclose(g1[0, :2], [63 - g0[1, 0], g0[1, 1]])  # new TL = mirrored old TR
    assert np.allclose(o2[1].keypoints[:, 1], cyl.keypoints[:, 1])


def test_dataset_rejects_images_of_another_size(tmp_path):
    data = make_dataset(tmp_path / "ds", 2, 1, (64, 64))
    odd = tmp_path / "ds" / "images" / "train" / "train_0001.png"
    cv2.imwrite(str(odd), np.zeros((40, 64), np.uint8))
    _, ims = load_split(data, "train")
    with pytest.raises(DatasetError, match=r"train_0001.png: image size 64x40 differs"):
        PoseDataset(ims, (64, 64), 1, 4)


def test_empty_split_is_an_error(tmp_path):
    data = make_dataset(tmp_path / "ds", 2, 0, (64, 64))
    with pytest.raises(DatasetError, match="split 'val' has no images"):
        load_split(data, "val")


def test_nms_agrees_with_opencv():
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 100, (60, 2))
    wh = rng.uniform(5, 40, (60, 2))
    boxes = np.column_stack([xy, xy + wh])
    scores = rng.random(60)
    keep = nms(boxes, scores, 0.5)
    ref = cv2.dnn.NMSBoxes(np.column_stack([xy, wh]).tolist(), scores.tolist(), 0.0, 0.5)
    assert sorted(keep.tolist()) == sorted(np.asarray(ref).ravel().tolist())


def test_postprocess_is_class_aware():
    nc, nk = 2, 4
    pred = np.zeros((4 + nc + 3 * nk, 3), np.float32)
    pred[:4] = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [1, 1, 10, 10]], np.float32).T
    pred[4:6] = np.array([[0.9, 0.1], [0.1, 0.8], [0.7, 0.2]]).T
    rows = postprocess(pred, nc, nk, conf=0.25, iou=0.5)
    assert len(rows) == 2 and sorted(rows[:, 5].tolist()) == [0.0, 1.0]


def test_colour_frames_become_their_brightest_channel_whatever_the_file(tmp_path):
    from agilesight.vision.data import grey_of, read_image, to_channels

    img = np.full((20, 30, 3), 90, np.uint8)  # a grey room
    img[5:15, 10:20] = (0, 120, 255)  # an orange bar (BGR)
    g = grey_of(img)
    assert g.shape == (20, 30) and g[10, 15] == 255 and g[0, 0] == 90
    # luminance would put the orange (0.299·255 + 0.587·120 ≈ 147) near the grey room
    assert cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)[10, 15] < 160
    assert np.array_equal(to_channels(img, 1), g)
    for name, data in (("c.png", img), ("c.jpg", img), ("a.png", cv2.cvtColor(img, cv2.COLOR_BGR2BGRA))):
        cv2.imwrite(str(tmp_path / name), data, [cv2.IMWRITE_JPEG_QUALITY, 100])
        want = grey_of(cv2.imread(str(tmp_path / name), cv2.IMREAD_COLOR))
        assert np.array_equal(read_image(tmp_path / name, 1), want), name
        assert read_image(tmp_path / name, 3).shape == (20, 30, 3)
    cv2.imwrite(str(tmp_path / "m.png"), g)
    assert np.array_equal(read_image(tmp_path / "m.png", 1), g)
