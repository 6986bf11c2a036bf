"""An anchor-free YOLO-pose-style keypoint detector (CSP backbone, PAN neck, decoupled heads).

The architecture follows Ultralytics YOLOv8-pose (``yolov8-pose.yaml``): a C2f/CSP backbone with
SPPF, a PAN neck, and at strides 8/16/32 a decoupled head with a DFL box distribution
(``4 * reg_max`` bins), class logits, and keypoints ``x, y, visibility``. Width and depth
multipliers select the size; ``n`` is YOLOv8n, ``s8``/``p`` are smaller.

Convention: input ``(B, C, H, W)`` float in [0, 1], C = 1 (mono, like the T265) or 3 (BGR);
H and W multiples of 32. Raw output of :meth:`PoseModel.forward` in training mode is a list of
3 feature maps ``(B, 4*reg_max + nc + K*3, H/s, W/s)``; in eval mode (or :func:`decode`) it is
``(B, 4 + nc + K*3, A)``: box ``x1 y1 x2 y2`` in input pixels, class probabilities, keypoints
``x, y, v`` in input pixels with v a probability — decoded as Ultralytics' ``Pose`` head does:
``xy = (raw * 2 + anchor - 0.5) * stride`` with anchors at grid-cell centres.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from agilesight.errors import VisionError

__all__ = [
    "SCALES",
    "ModelConfig",
    "PoseModel",
    "build_model",
    "decode_outputs",
    "make_anchors",
    "yolov8n_pose_anchor_config",
]

#: name → (depth multiple, width multiple, max channels)
SCALES: dict[str, tuple[float, float, int]] = {
    "n": (0.33, 0.25, 1024),
    "t": (0.33, 0.1875, 1024),
    "p": (0.33, 0.125, 1024),
    "f": (0.33, 0.0625, 1024),
}
STRIDES: tuple[int, int, int] = (8, 16, 32)


@dataclass
class ModelConfig:
    """What a checkpoint must record to rebuild its network.

    Attributes:
        scale: key of :data:`SCALES`.
        nc: number of classes.
        kpt_shape: (K, 3) keypoints per object (padded to the largest class).
        class_kpts: keypoints actually used per class (gate 4, cylinder 3); the rest are masked.
        in_channels: 1 (mono) or 3 (BGR).
        imgsz: (height, width) the network is trained/exported at (multiples of 32).
        reg_max: DFL bins per box side.
        names: class id → name.
        head_width: 0 = Ultralytics' formula; else the hidden width of box/class heads.
    """

    scale: str = "p"
    nc: int = 2
    kpt_shape: tuple[int, int] = (4, 3)
    class_kpts: tuple[int, ...] = (4, 3)
    in_channels: int = 1
    imgsz: tuple[int, int] = (416, 448)
    reg_max: int = 16
    names: dict[int, str] = field(default_factory=lambda: {0: "gate", 1: "cylinder"})
    head_width: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["kpt_shape"] = list(self.kpt_shape)
        d["class_kpts"] = list(self.class_kpts)
        d["imgsz"] = list(self.imgsz)
        d["names"] = {int(k): str(v) for k, v in self.names.items()}
        return d

    @staticmethod
    def from_dict(d: dict) -> ModelConfig:
        return ModelConfig(
            scale=str(d["scale"]),
            nc=int(d["nc"]),
            kpt_shape=int_pair(d["kpt_shape"]),
            class_kpts=tuple(int(x) for x in d["class_kpts"]),
            in_channels=int(d["in_channels"]),
            imgsz=int_pair(d["imgsz"]),
            reg_max=int(d["reg_max"]),
            names={int(k): str(v) for k, v in d["names"].items()},
            head_width=int(d.get("head_width", 0)),
        )


def yolov8n_pose_anchor_config(in_channels: int = 3) -> ModelConfig:
    """YOLOv8n-pose at our input (2 classes, 4 keypoints): the speed anchor of the benchmark."""
    return ModelConfig(scale="n", in_channels=in_channels, reg_max=16)


def _autopad(k: int) -> int:
    return k // 2


def int_pair(v: Iterable[int | float | str]) -> tuple[int, int]:
    """Two whole numbers: ``imgsz`` (height, width) or ``kpt_shape`` (K, 3) as files or parsers give them."""
    a, b = (int(x) for x in v)
    return a, b


class Conv(nn.Module):
    """Conv2d + BatchNorm + SiLU (Ultralytics ``Conv``)."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, _autopad(k), bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.1)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    def __init__(self, c1: int, c2: int, shortcut: bool = True) -> None:
        super().__init__()
        self.cv1 = Conv(c1, c2, 3)
        self.cv2 = Conv(c2, c2, 3)
        self.add = shortcut and c1 == c2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    """CSP bottleneck with 2 convolutions (Ultralytics ``C2f``)."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = False) -> None:
        super().__init__()
        self.c = c2 // 2
        self.cv1 = Conv(c1, 2 * self.c, 1)
        self.cv2 = Conv((2 + n) * self.c, c2, 1)
        self.m = nn.ModuleList(Bottleneck(self.c, self.c, shortcut) for _ in range(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_ * 4, c2, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat((x, y1, y2, self.m(y2)), 1))


class DFL(nn.Module):
    """Expected value of a softmax distribution over ``reg_max`` bins (fixed 1×1 conv)."""

    proj: torch.Tensor  # buffer

    def __init__(self, reg_max: int) -> None:
        super().__init__()
        self.reg_max = reg_max
        self.register_buffer("proj", torch.arange(reg_max, dtype=torch.float32), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 4*R, A) → (B, 4, A)."""
        b, _, a = x.shape
        return (x.view(b, 4, self.reg_max, a).softmax(2) * self.proj.view(1, 1, -1, 1)).sum(2)


def make_anchors(
    shapes: list[tuple[int, int]], strides: tuple[int, ...], offset: float = 0.5, device=None, dtype=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor points (A, 2) in grid units (x, y; cell centres) and their strides (A, 1)."""
    pts, st = [], []
    for (h, w), s in zip(shapes, strides, strict=False):
        sx = torch.arange(w, device=device, dtype=dtype) + offset
        sy = torch.arange(h, device=device, dtype=dtype) + offset
        yy, xx = torch.meshgrid(sy, sx, indexing="ij")
        pts.append(torch.stack((xx, yy), -1).view(-1, 2))
        st.append(torch.full((h * w, 1), float(s), device=device, dtype=dtype))
    return torch.cat(pts), torch.cat(st)


class PoseHead(nn.Module):
    """Decoupled heads per level: box (DFL), class, keypoints (Ultralytics ``Pose``)."""

    def __init__(self, nc: int, nk: int, ch: tuple[int, ...], reg_max: int, head_width: int = 0) -> None:
        super().__init__()
        self.nc, self.nk, self.reg_max = nc, nk, reg_max
        c2 = head_width or max(16, ch[0] // 4, reg_max * 4)
        c3 = head_width or max(ch[0], min(nc, 100))
        c4 = max(ch[0] // 4, nk)
        self.cv2 = nn.ModuleList(
            nn.Sequential(Conv(x, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1)) for x in ch
        )
        self.cv3 = nn.ModuleList(
            nn.Sequential(Conv(x, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for x in ch
        )
        self.cv4 = nn.ModuleList(
            nn.Sequential(Conv(x, c4, 3), Conv(c4, c4, 3), nn.Conv2d(c4, nk, 1)) for x in ch
        )
        self.dfl = DFL(reg_max)

    def init_bias(self, imgsz: tuple[int, int]) -> None:
        """Ultralytics' prior: box bins 1.0, class logits for ~5 objects per 640² image."""
        for a, b, s in zip(self.cv2, self.cv3, STRIDES, strict=False):
            a[-1].bias.data[:] = 1.0  # type: ignore[index]  # nn.ModuleList yields Module (a Sequential)
            b[-1].bias.data[: self.nc] = math.log(5 / self.nc / (imgsz[0] * imgsz[1] / s**2))  # type: ignore[index]

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        return [torch.cat((self.cv2[i](x), self.cv3[i](x), self.cv4[i](x)), 1) for i, x in enumerate(feats)]


class PoseModel(nn.Module):
    """YOLOv8-pose-shaped network; see the module docstring for input/output conventions."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        gd, gw, mc = SCALES[cfg.scale]

        def ch(c: int) -> int:
            return max(8, int(math.ceil(min(c, mc) * gw / 8) * 8))

        def dn(n: int) -> int:
            return max(round(n * gd), 1)

        c1, c2, c3, c4, c5 = ch(64), ch(128), ch(256), ch(512), ch(1024)
        self.b0 = Conv(cfg.in_channels, c1, 3, 2)
        self.b1 = Conv(c1, c2, 3, 2)
        self.b2 = C2f(c2, c2, dn(3), True)
        self.b3 = Conv(c2, c3, 3, 2)
        self.b4 = C2f(c3, c3, dn(6), True)
        self.b5 = Conv(c3, c4, 3, 2)
        self.b6 = C2f(c4, c4, dn(6), True)
        self.b7 = Conv(c4, c5, 3, 2)
        self.b8 = C2f(c5, c5, dn(3), True)
        self.b9 = SPPF(c5, c5, 5)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.h12 = C2f(c5 + c4, c4, dn(3))
        self.h15 = C2f(c4 + c3, c3, dn(3))
        self.h16 = Conv(c3, c3, 3, 2)
        self.h18 = C2f(c3 + c4, c4, dn(3))
        self.h19 = Conv(c4, c4, 3, 2)
        self.h21 = C2f(c4 + c5, c5, dn(3))
        nk = cfg.kpt_shape[0] * cfg.kpt_shape[1]
        self.head = PoseHead(cfg.nc, nk, (c3, c4, c5), cfg.reg_max, cfg.head_width)
        self.head.init_bias(cfg.imgsz)
        self.export_mode = False

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw per-level maps, each (B, 4*reg_max + nc + K*3, H/s, W/s)."""
        x = self.b2(self.b1(self.b0(x)))
        p3 = self.b4(self.b3(x))
        p4 = self.b6(self.b5(p3))
        p5 = self.b9(self.b8(self.b7(p4)))
        n12 = self.h12(torch.cat((self.up(p5), p4), 1))
        n15 = self.h15(torch.cat((self.up(n12), p3), 1))
        n18 = self.h18(torch.cat((self.h16(n15), n12), 1))
        n21 = self.h21(torch.cat((self.h19(n18), p5), 1))
        return self.head([n15, n18, n21])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor] | torch.Tensor:
        feats = self.features(x)
        if self.training and not self.export_mode:
            return feats
        return decode_outputs(feats, self.cfg.nc, self.cfg.reg_max, self.cfg.kpt_shape, self.head.dfl)


def decode_outputs(
    feats: list[torch.Tensor], nc: int, reg_max: int, kpt_shape: tuple[int, int], dfl: DFL
) -> torch.Tensor:
    """Raw level maps → (B, 4 + nc + K*3, A): box xyxy px, class probs, keypoints x y v (px, prob)."""
    b = feats[0].shape[0]
    shapes = [(f.shape[2], f.shape[3]) for f in feats]
    anchors, strides = make_anchors(shapes, STRIDES, 0.5, feats[0].device, feats[0].dtype)
    x = torch.cat([f.flatten(2) for f in feats], 2)  # (B, no, A)
    box, cls, kpt = x.split((4 * reg_max, nc, kpt_shape[0] * kpt_shape[1]), 1)
    dist = dfl(box)  # (B, 4, A)
    a = anchors.t().unsqueeze(0)  # (1, 2, A)
    st = strides.t().unsqueeze(0)  # (1, 1, A)
    xyxy = torch.cat((a - dist[:, :2], a + dist[:, 2:]), 1) * st
    k = kpt.view(b, kpt_shape[0], kpt_shape[1], -1)
    kx = (k[:, :, 0] * 2.0 + (a[:, 0:1] - 0.5)) * st
    ky = (k[:, :, 1] * 2.0 + (a[:, 1:2] - 0.5)) * st
    parts = [kx, ky]
    if kpt_shape[1] == 3:
        parts.append(k[:, :, 2].sigmoid())
    kd = torch.stack(parts, 2).view(b, kpt_shape[0] * kpt_shape[1], -1)
    return torch.cat((xyxy, cls.sigmoid(), kd), 1)


def build_model(cfg: ModelConfig) -> PoseModel:
    """A freshly initialised network for ``cfg`` (validated)."""
    if cfg.scale not in SCALES:
        raise VisionError(f"unknown model scale {cfg.scale!r} (choose from {', '.join(SCALES)})")
    if cfg.in_channels not in (1, 3):
        raise VisionError(f"in_channels must be 1 or 3, got {cfg.in_channels}")
    if any(int(s) % 32 for s in cfg.imgsz):
        raise VisionError(f"imgsz {cfg.imgsz[1]}x{cfg.imgsz[0]} must be multiples of 32")
    if len(cfg.class_kpts) != cfg.nc or max(cfg.class_kpts) > cfg.kpt_shape[0]:
        raise VisionError(
            f"class_kpts {list(cfg.class_kpts)} does not fit nc={cfg.nc}, kpt_shape={cfg.kpt_shape}"
        )
    return PoseModel(cfg)
