"""The SFEM detector (paper, Sec. IV-A) in plain torch: backbone, FPN, CenterNet head, loss.

The paper builds its SLE and SCDs on YOLOv3; no weights can be downloaded here, so the
project trains its own small detector instead: a YOLOv8n-like C2f/SPPF backbone, a
top-down FPN to a configurable output stride (8, or 4 for thin seams), and a
CenterNet-style head that predicts, per output cell, a per-class centre heatmap, the
box size and the sub-cell centre offset. Decoding needs no NMS: peaks of the heatmap
(3×3 max-pool) and a top-k. The same network serves the SLE (16 oriented seam classes,
Algorithm 1) and the SCDs (3 crossing classes); only ``num_classes`` changes. The
network's single output is the raw head map; decoding lives in ``inference.py`` so that
the onnxruntime and torch paths share it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

# the card and its config need no torch: they live in cards.py, which the service loads
from service.sfem.cards import CHECKPOINT_VERSION as CHECKPOINT_VERSION
from service.sfem.cards import DetectorConfig
from service.sfem.cards import ModelCard as ModelCard

# A heatmap prior of 0.1 (CenterNet's initial bias −2.19): the loss starts small and stable.
HEATMAP_PRIOR = 0.1


# --- building blocks ------------------------------------------------------------------


class Conv(nn.Module):
    """Conv → BatchNorm → SiLU, 'same' padding."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, s: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c_out)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    """Two 3×3 convs with a residual connection."""

    def __init__(self, c: int):
        super().__init__()
        self.cv1 = Conv(c, c, 3)
        self.cv2 = Conv(c, c, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.cv2(self.cv1(x))


class C2f(nn.Module):
    """CSP block with two convs and n bottlenecks whose every output is concatenated."""

    def __init__(self, c_in: int, c_out: int, n: int = 1):
        super().__init__()
        self.hidden = c_out // 2
        self.cv1 = Conv(c_in, 2 * self.hidden, 1)
        self.blocks = nn.ModuleList(Bottleneck(self.hidden) for _ in range(n))
        self.cv2 = Conv((2 + n) * self.hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = list(self.cv1(x).chunk(2, dim=1))  # 2 × (B, hidden, H, W)
        for block in self.blocks:
            parts.append(block(parts[-1]))
        return self.cv2(torch.cat(parts, dim=1))  # (B, c_out, H, W)


class SPPF(nn.Module):
    """Spatial pyramid pooling (fast): three chained 5×5 max-pools, concatenated."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        hidden = c_in // 2
        self.cv1 = Conv(c_in, hidden, 1)
        self.pool = nn.MaxPool2d(5, stride=1, padding=2)
        self.cv2 = Conv(4 * hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        p1 = self.pool(x)
        p2 = self.pool(p1)
        return self.cv2(torch.cat([x, p1, p2, self.pool(p2)], dim=1))


# --- the detector -----------------------------------------------------------------------


class SeamDetector(nn.Module):
    """Backbone (strides 2–32) → top-down FPN to ``config.stride`` → CenterNet head.

    Input (B, 3, S, S) with S a multiple of 32; output (B, num_classes + 4, S/stride,
    S/stride): channels [0, C) are heatmap logits, [C, C+2) the log box size in units of
    the stride, [C+2, C+4) the centre offset inside the cell in units of the stride.
    """

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        c2, c4, c8, c16, c32 = config.widths
        n = config.depth
        self.stem = Conv(3, c2, 3, 2)  # /2
        self.stage4 = nn.Sequential(Conv(c2, c4, 3, 2), C2f(c4, c4, n))  # /4
        self.stage8 = nn.Sequential(Conv(c4, c8, 3, 2), C2f(c8, c8, 2 * n))  # /8
        self.stage16 = nn.Sequential(Conv(c8, c16, 3, 2), C2f(c16, c16, 2 * n))  # /16
        self.stage32 = nn.Sequential(Conv(c16, c32, 3, 2), C2f(c32, c32, n), SPPF(c32, c32))
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.fuse16 = C2f(c32 + c16, c16, n)
        self.fuse8 = C2f(c16 + c8, c8, n)
        self.fuse4 = C2f(c8 + c4, c4, n) if config.stride == 4 else None
        c_head_in = c4 if config.stride == 4 else c8
        self.heatmap = self._branch(c_head_in, config.head_channels, config.num_classes)
        self.size = self._branch(c_head_in, config.head_channels, 2)
        self.offset = self._branch(c_head_in, config.head_channels, 2)
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1 - HEATMAP_PRIOR) / HEATMAP_PRIOR))

    @staticmethod
    def _branch(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
        return nn.Sequential(Conv(c_in, hidden, 3), nn.Conv2d(hidden, c_out, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % 32 or x.shape[-2] % 32:
            raise ValueError(
                f"input height and width must be multiples of 32, got {tuple(x.shape)}"
            )
        p4 = self.stage4(self.stem(x))  # (B, c4, S/4, S/4)
        p8 = self.stage8(p4)  # (B, c8, S/8, S/8)
        p16 = self.stage16(p8)  # (B, c16, S/16, S/16)
        p32 = self.stage32(p16)  # (B, c32, S/32, S/32)
        f16 = self.fuse16(torch.cat([self.up(p32), p16], dim=1))  # (B, c16, S/16, S/16)
        f = self.fuse8(torch.cat([self.up(f16), p8], dim=1))  # (B, c8, S/8, S/8)
        if self.fuse4 is not None:
            f = self.fuse4(torch.cat([self.up(f), p4], dim=1))  # (B, c4, S/4, S/4)
        return torch.cat([self.heatmap(f), self.size(f), self.offset(f)], dim=1)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# --- loss ----------------------------------------------------------------------------------


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel-wise focal loss (α = 2, β = 4), per object.

    ``target`` is the Gaussian-splatted heatmap, exactly 1 at object centres; negatives
    near a centre are down-weighted by (1 − target)^4.
    """
    pred = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    positive = target.eq(1).float()
    pos_loss = -torch.log(pred) * (1 - pred) ** 2 * positive
    neg_loss = -torch.log(1 - pred) * pred**2 * (1 - target) ** 4 * (1 - positive)
    num_pos = positive.sum().clamp(min=1.0)
    return (pos_loss.sum() + neg_loss.sum()) / num_pos


def detection_loss(
    head: torch.Tensor, targets: dict[str, torch.Tensor], size_weight: float = 1.0
) -> dict[str, torch.Tensor]:
    """Focal loss on the heatmap + L1 on log size and offset at object centres.

    The L1 terms are summed over their two channels and averaged over objects.

    ``targets`` as made by ``service.sfem.data.make_targets``: ``heatmap`` (B, C, H, W),
    ``size`` and ``offset`` (B, 2, H, W), ``mask`` (B, 1, H, W) with 1 at centre cells.
    """
    c = targets["heatmap"].shape[1]
    mask = targets["mask"]
    num = mask.sum().clamp(min=1.0)
    heat = focal_loss(head[:, :c], targets["heatmap"])
    size = (F.l1_loss(head[:, c : c + 2], targets["size"], reduction="none") * mask).sum() / num
    offset = (F.l1_loss(head[:, c + 2 :], targets["offset"], reduction="none") * mask).sum() / num
    total = heat + size_weight * size + offset
    return {"loss": total, "heatmap": heat, "size": size, "offset": offset}
