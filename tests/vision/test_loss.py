"""Loss and assigner on hand-made cases."""

from __future__ import annotations

import math

import pytest
import torch

from agilesight.vision.assigner import TaskAlignedAssigner, bbox_iou
from agilesight.vision.loss import PoseLoss, keypoint_oks_loss
from agilesight.vision.model import STRIDES, ModelConfig, build_model, make_anchors

H = W = 64


def _cfg() -> ModelConfig:
    return ModelConfig(scale="f", imgsz=(H, W), reg_max=16)


def _perfect_feats(
    cfg: ModelConfig, box: list[float], kpts: list[list[float]], garbage_kpt: int | None = None
):
    """Raw level maps whose every anchor predicts ``box`` (xyxy px) and ``kpts`` (K×3 px, v) exactly."""
    r, nk = cfg.reg_max, cfg.kpt_shape[0]
    feats = []
    for s in STRIDES:
        h, w = H // s, W // s
        anc, _ = make_anchors([(h, w)], (s,), 0.5)
        b = torch.tensor(box) / s
        d = torch.stack([anc[:, 0] - b[0], anc[:, 1] - b[1], b[2] - anc[:, 0], b[3] - anc[:, 1]], 1)
        d = d.clamp(0, r - 1.001)
        logits = torch.full((len(anc), 4, r), -30.0)
        lo = d.floor().long()
        wr = d - lo
        logits.scatter_(2, lo.unsqueeze(-1), torch.log(1 - wr + 1e-12).unsqueeze(-1))
        logits.scatter_(2, (lo + 1).unsqueeze(-1), torch.log(wr + 1e-12).unsqueeze(-1))
        cls = torch.full((len(anc), cfg.nc), -8.0)
        k = torch.tensor(kpts, dtype=torch.float32)
        raw = torch.zeros(len(anc), nk, 3)
        raw[..., 0] = (k[None, :, 0] / s - (anc[:, None, 0] - 0.5)) / 2
        raw[..., 1] = (k[None, :, 1] / s - (anc[:, None, 1] - 0.5)) / 2
        raw[..., 2] = torch.where(k[None, :, 2] > 0, 12.0, -12.0)
        if garbage_kpt is not None:
            raw[:, garbage_kpt, :2] = 5.0
            raw[:, garbage_kpt, 2] = 12.0
        x = torch.cat([logits.view(len(anc), -1), cls, raw.view(len(anc), -1)], 1)
        feats.append(x.t().reshape(1, -1, h, w).contiguous())
    return feats


def _targets(cls: int, box, kpts):
    return {
        "batch_idx": torch.tensor([0]),
        "cls": torch.tensor([float(cls)]),
        "bboxes": torch.tensor([box], dtype=torch.float32),
        "keypoints": torch.tensor([kpts], dtype=torch.float32),
    }


GATE_BOX = [12.0, 12.0, 44.0, 44.0]
GATE_KPTS = [[16.0, 16.0, 2], [40.0, 16.0, 2], [40.0, 40.0, 2], [16.0, 40.0, 1]]
CYL_BOX = [20.0, 8.0, 28.0, 56.0]
CYL_KPTS = [[24.0, 8.0, 2], [24.0, 32.0, 2], [24.0, 56.0, 2], [0.0, 0.0, 0]]


def test_perfect_prediction_gives_near_zero_box_and_keypoint_loss():
    cfg = _cfg()
    crit = PoseLoss(cfg)
    _, items = crit(_perfect_feats(cfg, GATE_BOX, GATE_KPTS), _targets(0, GATE_BOX, GATE_KPTS))
    box, kpt, kobj = items[0].item(), items[1].item(), items[2].item()
    assert box < 1e-3 and kpt < 1e-6 and kobj < 1e-3


def test_wrong_keypoints_give_a_large_keypoint_loss():
    cfg = _cfg()
    crit = PoseLoss(cfg)
    bad = [[k[0] + 6, k[1] - 5, k[2]] for k in GATE_KPTS]
    _, items = crit(_perfect_feats(cfg, GATE_BOX, bad), _targets(0, GATE_BOX, GATE_KPTS))
    assert items[1].item() > 1.0


def test_cylinder_fourth_keypoint_is_masked_out_of_the_loss():
    cfg = _cfg()
    crit = PoseLoss(cfg)
    feats = _perfect_feats(cfg, CYL_BOX, CYL_KPTS, garbage_kpt=3)
    _, items = crit(feats, _targets(1, CYL_BOX, CYL_KPTS))
    assert items[1].item() < 1e-6 and items[2].item() < 1e-3
    # the same garbage on a gate's (labelled) 4th corner is penalised
    gate_feats = _perfect_feats(cfg, GATE_BOX, GATE_KPTS, garbage_kpt=3)
    _, gitems = crit(gate_feats, _targets(0, GATE_BOX, GATE_KPTS))
    assert gitems[1].item() > 0.5


def test_gradients_reach_every_layer():
    cfg = ModelConfig(scale="f", imgsz=(H, W))
    model = build_model(cfg).train()
    crit = PoseLoss(cfg)
    loss, _ = crit(model(torch.rand(2, 1, H, W)), _targets(0, GATE_BOX, GATE_KPTS))
    loss.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) > 0 for g in grads) > 0.9 * len(grads)


def test_keypoint_oks_loss_matches_formula():
    pred = torch.tensor([[[1.0, 2.0], [3.0, 3.0]]])
    gt = torch.tensor([[[1.0, 1.0], [3.0, 5.0]]])
    mask = torch.tensor([[1.0, 1.0]])
    area = torch.tensor([[4.0]])
    s = torch.tensor([0.5, 0.25])
    e = torch.tensor([1.0 / (1.0 * 4 * 2), 4.0 / (0.25 * 4 * 2)])
    want = (1 - torch.exp(-e)).mean()
    assert keypoint_oks_loss(pred, gt, mask, area, s).item() == pytest.approx(want.item(), rel=1e-5)


def test_assigner_picks_anchors_inside_the_box_topk():
    a = TaskAlignedAssigner(topk=3)
    xs = torch.arange(8) * 8 + 4.0
    anc = torch.stack(torch.meshgrid(xs, xs, indexing="xy"), -1).view(-1, 2)  # 64 anchors, px
    gt = torch.tensor([[[10.0, 10.0, 30.0, 30.0]]])
    # predictions: every anchor predicts the GT box, with descending score along the index
    pd_boxes = gt.expand(1, 64, 4).clone()
    scores = torch.linspace(0.9, 0.1, 64).view(1, 64, 1).repeat(1, 1, 2)
    labels, tb, ts, fg, idx = a(scores, pd_boxes, anc, torch.tensor([[[0.0]]]), gt, torch.ones(1, 1, 1))
    inside = (anc[:, 0] > 10) & (anc[:, 0] < 30) & (anc[:, 1] > 10) & (anc[:, 1] < 30)
    assert fg[0].sum() == 3
    assert inside[fg[0]].all()
    # the three chosen are the best-scored inside anchors
    best = torch.nonzero(inside).squeeze(1)[:3]
    assert set(torch.nonzero(fg[0]).squeeze(1).tolist()) == set(best.tolist())
    assert (tb[0, fg[0]] == gt[0, 0]).all() and (labels[0, fg[0]] == 0).all()
    assert ts[0, fg[0], 0].max().item() == pytest.approx(1.0, abs=1e-4)  # normalised by the best IoU (1)
    assert ts[0, ~fg[0]].sum() == 0


def test_assigner_gives_a_shared_anchor_to_the_gt_it_overlaps_most():
    a = TaskAlignedAssigner(topk=10)
    anc = torch.tensor([[20.0, 20.0]])
    gts = torch.tensor([[[0.0, 0.0, 40.0, 40.0], [15.0, 15.0, 60.0, 60.0]]])
    pd = torch.tensor([[[1.0, 1.0, 39.0, 39.0]]])
    _, tb, _, fg, idx = a(
        torch.full((1, 1, 2), 0.5), pd, anc, torch.tensor([[[0.0], [1.0]]]), gts, torch.ones(1, 2, 1)
    )
    assert fg[0, 0] and idx[0, 0] == 0


def test_ciou_of_identical_boxes_is_one_and_penalises_centre_offset():
    b = torch.tensor([0.0, 0.0, 10.0, 10.0])
    assert bbox_iou(b, b, ciou=True).item() == pytest.approx(1.0, abs=1e-6)
    shifted = torch.tensor([5.0, 0.0, 15.0, 10.0])
    iou = bbox_iou(b, shifted).item()
    ciou = bbox_iou(b, shifted, ciou=True).item()
    assert iou == pytest.approx(50 / 150, rel=1e-5)
    assert ciou == pytest.approx(iou - 25 / 325, rel=1e-4)
    assert math.isfinite(ciou)


def test_a_class_the_labels_leave_out_is_not_pushed_down_on_that_image():
    """cls_ignore: an image whose labels leave out cylinders pays no class loss for cylinder scores."""
    cfg = _cfg()
    crit = PoseLoss(cfg)
    low = _perfect_feats(cfg, GATE_BOX, GATE_KPTS)
    high = [f.clone() for f in low]
    for f in high:
        f[:, 4 * cfg.reg_max + 1] = 8.0  # every anchor scores "cylinder"
    t = _targets(0, GATE_BOX, GATE_KPTS)
    cls_low = crit(low, t)[1][3].item()
    cls_high = crit(high, t)[1][3].item()
    cls_high_ignored = crit(high, {**t, "cls_ignore": [(1,)]})[1][3].item()
    assert cls_high > 5 * cls_low
    assert cls_high_ignored == pytest.approx(crit(low, {**t, "cls_ignore": [(1,)]})[1][3].item(), rel=1e-5)
    assert cls_high_ignored < cls_low  # the ignored class's own (small) negative term is gone too
