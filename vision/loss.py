"""YOLO-pose training loss: CIoU + DFL box, class BCE, OKS keypoint loss, visibility BCE.

Follows Ultralytics ``v8PoseLoss`` (gains box 7.5, cls 0.5, dfl 1.5, pose 12, kobj 1), with
per-keypoint sigmas and a per-class keypoint mask (a cylinder's padded 4th keypoint is neither
regressed nor trained as "invisible").

Convention: targets are a dict of tensors for a batch of B images at input size (H, W) pixels:
``batch_idx (N,)``, ``cls (N,)``, ``bboxes (N, 4)`` xyxy pixels, ``keypoints (N, K, 3)`` x y v
pixels (v COCO: 0 unlabelled, 1 occluded, 2 visible; v > 0 is regressed).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from agilesight.errors import VisionError
from agilesight.vision.assigner import TaskAlignedAssigner, bbox2dist, bbox_iou, dist2bbox
from agilesight.vision.model import STRIDES, ModelConfig, make_anchors

__all__ = ["DEFAULT_SIGMAS", "LossGains", "PoseLoss", "keypoint_oks_loss"]

#: Training sigmas per keypoint (fraction of sqrt(area), as COCO). Tighter than Ultralytics'
#: 1/K = 0.25 because corners are sharp, but not so tight that the loss saturates early in
#: training on small (20 px) gates: at 0.05 the loss barely moved in 200 iterations here.
DEFAULT_SIGMAS: tuple[float, ...] = (0.2, 0.2, 0.2, 0.2)


@dataclass
class LossGains:
    box: float = 7.5
    cls: float = 0.5
    dfl: float = 1.5
    pose: float = 12.0
    kobj: float = 1.0


def keypoint_oks_loss(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, area: torch.Tensor, sigmas: torch.Tensor
) -> torch.Tensor:
    """OKS keypoint loss (Ultralytics ``KeypointLoss``).

    Args: pred (N, K, ≥2), gt (N, K, ≥2) same unit; mask (N, K) float (1 = counts);
    area (N, 1) GT box area in that unit squared; sigmas (K,).
    Returns the scalar ``mean(factor * (1 - exp(-e)) * mask)`` with
    ``e = d² / ((2σ)² · area · 2)`` and ``factor = K / #counted``.
    """
    d = (pred[..., 0] - gt[..., 0]).pow(2) + (pred[..., 1] - gt[..., 1]).pow(2)
    factor = mask.shape[1] / (mask.sum(1) + 1e-9)
    e = d / ((2 * sigmas).pow(2) * (area + 1e-9) * 2)
    return (factor.view(-1, 1) * ((1 - torch.exp(-e)) * mask)).mean()


class PoseLoss(nn.Module):
    """Callable ``loss(feats, targets) -> (total, items)``; ``items`` = (box, kpt, kobj, cls, dfl)."""

    # buffers (register_buffer)
    sigmas: torch.Tensor
    class_kpt_mask: torch.Tensor
    proj: torch.Tensor

    def __init__(
        self, cfg: ModelConfig, sigmas: tuple[float, ...] | None = None, gains: LossGains | None = None
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.nc, self.reg_max = cfg.nc, cfg.reg_max
        self.nk = cfg.kpt_shape[0]
        self.gains = gains or LossGains()
        s = sigmas if sigmas is not None else DEFAULT_SIGMAS[: self.nk]
        if len(s) != self.nk:
            raise VisionError(f"sigmas has {len(s)} values, the model has {self.nk} keypoints")
        self.register_buffer("sigmas", torch.tensor(s, dtype=torch.float32))
        ck = torch.zeros(self.nc, self.nk)
        for c, n in enumerate(cfg.class_kpts):
            ck[c, :n] = 1.0
        self.register_buffer("class_kpt_mask", ck)
        self.register_buffer("proj", torch.arange(self.reg_max, dtype=torch.float32))
        self.assigner = TaskAlignedAssigner(topk=10, alpha=0.5, beta=6.0)

    def _dfl(self, pred_dist: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """(n, 4, R) logits, (n, 4) targets in bins → (n, 1) distribution focal loss."""
        tl = target.long()
        tr = tl + 1
        wl = tr - target
        wr = 1 - wl
        r = self.reg_max
        ce_l = F.cross_entropy(pred_dist.reshape(-1, r), tl.view(-1), reduction="none").view(tl.shape)
        ce_r = F.cross_entropy(pred_dist.reshape(-1, r), tr.clamp(max=r - 1).view(-1), reduction="none").view(
            tl.shape
        )
        return (ce_l * wl + ce_r * wr).mean(-1, keepdim=True)

    def forward(
        self, feats: list[torch.Tensor], targets: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        dev = feats[0].device
        b = feats[0].shape[0]
        p = self._predictions(feats)
        gt_cls, gt_box, gt_kpt, mask_gt = _padded_targets(targets, b, self.nk, dev)
        _, tbox, tscore, fg, tidx = self.assigner(
            p.cls.detach().sigmoid(),
            (p.box.detach() * p.strides).to(gt_box.dtype),
            p.anchors * p.strides,
            gt_cls,
            gt_box,
            mask_gt,
        )
        tss = max(float(tscore.sum()), 1.0)
        loss = torch.zeros(5, device=dev)
        bce = F.binary_cross_entropy_with_logits(p.cls, tscore.to(p.cls.dtype), reduction="none")
        if targets.get("cls_ignore") is not None:  # classes an image's labels leave out: no push either way
            keep = torch.ones(b, 1, self.nc, device=dev, dtype=bce.dtype)
            for i, cs in enumerate(targets["cls_ignore"]):
                keep[i, 0, [c for c in cs if 0 <= c < self.nc]] = 0.0
            bce = bce * keep
        loss[3] = bce.sum() / tss
        if fg.any():
            self._foreground_losses(loss, p, tbox, tscore, fg, tidx, gt_cls, gt_kpt, tss)
        g = self.gains
        gains = torch.tensor([g.box, g.pose, g.kobj, g.cls, g.dfl], device=dev)
        loss = loss * gains
        return loss.sum() * b, loss.detach()

    def _predictions(self, feats: list[torch.Tensor]) -> _Predictions:
        """The head's feature maps as per-anchor predictions, decoded to grid units."""
        dev = feats[0].device
        b = feats[0].shape[0]
        r, nc, nk = self.reg_max, self.nc, self.nk
        x = torch.cat([f.flatten(2) for f in feats], 2).float()  # (B, no, A)
        pdist, pcls, pkpt = x.split((4 * r, nc, nk * 3), 1)
        pdist = pdist.permute(0, 2, 1).contiguous()  # (B, A, 4R)
        pcls = pcls.permute(0, 2, 1).contiguous()  # (B, A, C)
        pkpt = pkpt.permute(0, 2, 1).contiguous().view(b, -1, nk, 3)  # (B, A, K, 3)
        shapes = [(f.shape[2], f.shape[3]) for f in feats]
        anchors, strides = make_anchors(shapes, STRIDES, 0.5, dev, torch.float32)
        # decode predictions (grid units)
        a = pdist.shape[1]
        dist = (pdist.view(b, a, 4, r).softmax(3) * self.proj.to(dev)).sum(3)
        pbox = dist2bbox(dist, anchors.unsqueeze(0))  # (B, A, 4)
        kxy = pkpt.clone()
        kxy[..., 0] = pkpt[..., 0] * 2.0 + (anchors[None, :, None, 0] - 0.5)
        kxy[..., 1] = pkpt[..., 1] * 2.0 + (anchors[None, :, None, 1] - 0.5)
        return _Predictions(pdist, pcls, pbox, kxy, anchors, strides)

    def _foreground_losses(
        self,
        loss: torch.Tensor,
        p: _Predictions,
        tbox: torch.Tensor,
        tscore: torch.Tensor,
        fg: torch.Tensor,
        tidx: torch.Tensor,
        gt_cls: torch.Tensor,
        gt_kpt: torch.Tensor,
        tss: float,
    ) -> None:
        """Set ``loss``'s box (0), keypoint (1), keypoint visibility (2) and DFL (4) terms from the
        anchors assigned to an object (``fg``)."""
        dev = loss.device
        r, nc = self.reg_max, self.nc
        b, a = p.dist.shape[:2]
        tbox_g = tbox / p.strides
        w = tscore.sum(-1)[fg].unsqueeze(-1)
        iou = bbox_iou(p.box[fg], tbox_g[fg], ciou=True).unsqueeze(-1)
        loss[0] = ((1.0 - iou) * w).sum() / tss
        tltrb = bbox2dist(p.anchors.unsqueeze(0).expand(b, -1, -1), tbox_g, r - 1)
        loss[4] = (self._dfl(p.dist[fg].view(-1, 4, r), tltrb[fg]) * w).sum() / tss
        # keypoints of the assigned GT, in grid units
        bidx = torch.arange(b, device=dev).view(-1, 1).expand(-1, a)[fg]
        gk = gt_kpt[bidx, tidx[fg]].clone()  # (n, K, 3)
        st = p.strides.view(1, -1, 1).expand(b, -1, 1)[fg]  # (n, 1)
        gk[..., :2] = gk[..., :2] / st.unsqueeze(-1)
        cls_fg = gt_cls[bidx, tidx[fg], 0].long().clamp(0, nc - 1)
        valid = self.class_kpt_mask[cls_fg]  # (n, K) keypoints this class has
        kmask = (gk[..., 2] != 0).float() * valid
        tb = tbox_g[fg]
        area = ((tb[:, 2] - tb[:, 0]) * (tb[:, 3] - tb[:, 1])).unsqueeze(-1)
        pk = p.kpt[fg]
        loss[1] = keypoint_oks_loss(pk, gk, kmask, area, self.sigmas.to(dev))
        vis = F.binary_cross_entropy_with_logits(pk[..., 2], (gk[..., 2] != 0).float(), reduction="none")
        loss[2] = (vis * valid).sum() / valid.sum().clamp(min=1)


class _Predictions(NamedTuple):
    """Per-anchor predictions of one batch (B images, A anchors), boxes and keypoints in grid units."""

    #: (B, A, 4 * reg_max) box side distributions (logits)
    dist: torch.Tensor
    #: (B, A, C) class logits
    cls: torch.Tensor
    #: (B, A, 4) boxes x1 y1 x2 y2
    box: torch.Tensor
    #: (B, A, K, 3) keypoints x, y and the visibility logit
    kpt: torch.Tensor
    #: (A, 2) anchor centres (grid units), (A, 1) their strides (px)
    anchors: torch.Tensor
    strides: torch.Tensor


def _padded_targets(
    targets: dict[str, torch.Tensor], b: int, nk: int, dev: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A batch's labels padded to (B, M, …), M the most labels of one image: classes (B, M, 1),
    boxes (B, M, 4), keypoints (B, M, K, 3) and the mask of real labels (B, M, 1)."""
    bi = targets["batch_idx"].long().to(dev)
    counts = torch.bincount(bi, minlength=b) if bi.numel() else torch.zeros(b, dtype=torch.long, device=dev)
    m = int(counts.max()) if bi.numel() else 0
    gt_cls = torch.zeros(b, m, 1, device=dev)
    gt_box = torch.zeros(b, m, 4, device=dev)
    gt_kpt = torch.zeros(b, m, nk, 3, device=dev)
    mask_gt = torch.zeros(b, m, 1, device=dev)
    if m:
        order = torch.argsort(bi, stable=True)
        bi_s = bi[order]
        starts = torch.cumsum(counts, 0) - counts
        slot = torch.arange(len(bi_s), device=dev) - starts[bi_s]
        gt_cls[bi_s, slot, 0] = targets["cls"].float().to(dev)[order]
        gt_box[bi_s, slot] = targets["bboxes"].float().to(dev)[order]
        gt_kpt[bi_s, slot] = targets["keypoints"].float().to(dev)[order]
        mask_gt[bi_s, slot, 0] = 1.0
    return gt_cls, gt_box, gt_kpt, mask_gt
