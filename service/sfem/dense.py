"""The dense SFEM formulation: per-pixel seam-type and crossing maps from one encoder–decoder.

The paper's SLE detects seam segments as boxes of 16 oriented classes (Algorithm 1). On
this project's CPU budget a box detector learns those thin, long objects slowly (see
``docs/perception.md``), so the shipped detectors predict dense maps instead and turn them
into the same outputs:

- **SLE head**: one probability map per seam type (``SEAM_TYPES``), trained on the
  ground-truth segments drawn as lines. Segments come back by thinning each type's mask
  (``skimage.morphology.skeletonize``), tracing the skeleton into polylines and
  simplifying them into straight pieces (``geometry.simplify_polyline``); Algorithm 1 then
  classes each piece into the 16 oriented categories, so the API's segments and boxes are
  exactly those of the paper's formulation.
- **SCD1 head**: one CenterNet heatmap per crossing type (``CROSSING_TYPES``) on the image.
- **Garment head** (optional, ``DenseConfig.garment``): the probability that a pixel is
  garment. Seams and crossings only exist on the garment, so the decoder drops what the
  other heads find off it (table edges, boxes, cables: ``dense_decode.gate_by_garment``).
  It is a context map, not one of the paper's detectors; it costs one 1-channel head.
- **SCD2**: the same network with only a crossing head, looking at the seam-map (the image
  with the SLE's segments drawn on it, ``seam_map.draw_seam_map``) at a smaller input size.

SLE and SCD1 share the encoder–decoder (one forward pass); their heads stay separate
modules and separate outputs (``seams``, ``crossings``) of the ONNX graph, so the paper's
three detectors keep their roles in the code, the cards and the API.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from service.sfem.blocks import SPPF, C2f, Conv

# the card and its config need no torch: they live in cards.py, which the service loads
from service.sfem.cards import DENSE_CHECKPOINT_VERSION as DENSE_CHECKPOINT_VERSION
from service.sfem.cards import DenseConfig
from service.sfem.cards import DenseModelCard as DenseModelCard
from service.sfem.cards import DenseTask as DenseTask
from service.sfem.cards import is_dense_folder as is_dense_folder

HEATMAP_PRIOR = 0.05
CROSSING_WEIGHT = 2.0
GARMENT_WEIGHT = 0.5


class DenseSeamNet(nn.Module):
    """Encoder (C2f stages to stride 32, SPPF) and a U-Net decoder to ``config.stride``.

    ``forward`` returns ``(seams, crossings)`` logits, each (N, C, S/stride, S/stride), and
    with ``config.garment`` a third, ``garment`` (N, 1, ...); a seam or crossing head the
    config leaves out returns a (N, 0, ...) tensor so the outputs keep their places.
    """

    def __init__(self, config: DenseConfig):
        super().__init__()
        self.config = config
        c2, c4, c8, c16, c32 = config.widths
        self.stem = Conv(config.in_channels, c2, 3, 2)
        self.down4 = nn.Sequential(Conv(c2, c4, 3, 2), C2f(c4, c4))
        self.down8 = nn.Sequential(Conv(c4, c8, 3, 2), C2f(c8, c8))
        self.down16 = nn.Sequential(Conv(c8, c16, 3, 2), C2f(c16, c16))
        self.down32 = nn.Sequential(Conv(c16, c32, 3, 2), C2f(c32, c32), SPPF(c32, c32))
        self.up16 = C2f(c32 + c16, c16)
        self.up8 = C2f(c16 + c8, c8)
        self.up4 = C2f(c8 + c4, c4)
        self.up2 = C2f(c4 + c2, c2) if config.stride == 2 else None
        out = c2 if config.stride == 2 else c4
        hidden = config.head_channels
        # The paper's detectors as heads on one trunk: SLE (seam types), SCD (crossings).
        self.sle_head = self._head(out, hidden, config.seam_types) if config.seam_types else None
        self.scd_head = (
            self._head(out, hidden, config.crossing_types) if config.crossing_types else None
        )
        self.garment_head = self._head(out, hidden, 1, prior=0.5) if config.garment else None

    @staticmethod
    def _head(c_in: int, hidden: int, c_out: int, prior: float = HEATMAP_PRIOR) -> nn.Sequential:
        head = nn.Sequential(Conv(c_in, hidden, 3), nn.Conv2d(hidden, c_out, 1))
        nn.init.constant_(head[-1].bias, -math.log((1 - prior) / prior))
        return head

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x2 = self.stem(x)
        x4 = self.down4(x2)
        x8 = self.down8(x4)
        x16 = self.down16(x8)
        x32 = self.down32(x16)
        y = self.up16(torch.cat([F.interpolate(x32, scale_factor=2.0, mode="nearest"), x16], 1))
        y = self.up8(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), x8], 1))
        y = self.up4(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), x4], 1))
        if self.up2 is not None:
            y = self.up2(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), x2], 1))
        empty = y[:, :0]
        seams = self.sle_head(y) if self.sle_head is not None else empty
        crossings = self.scd_head(y) if self.scd_head is not None else empty
        if self.garment_head is not None:
            return seams, crossings, self.garment_head(y)
        return seams, crossings


# --- losses ----------------------------------------------------------------------------------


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


def seam_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-pixel BCE (positives weighted, seams are thin) plus a soft Dice per map."""
    bce = F.binary_cross_entropy_with_logits(
        logits, target, pos_weight=torch.tensor(4.0, device=logits.device)
    )
    p = torch.sigmoid(logits)
    inter = (p * target).sum(dim=(2, 3))
    denom = p.sum(dim=(2, 3)) + target.sum(dim=(2, 3))
    dice = 1 - (2 * inter + 1) / (denom + 1)
    return bce + dice.mean()


def mask_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Plain per-pixel BCE plus a soft Dice: the garment is a large region, not a thin line."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    inter = (p * target).sum(dim=(2, 3))
    dice = 1 - (2 * inter + 1) / (p.sum(dim=(2, 3)) + target.sum(dim=(2, 3)) + 1)
    return bce + dice.mean()


def dense_loss(
    model_out: tuple[torch.Tensor, ...], targets: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, float]]:
    seams, crossings = model_out[0], model_out[1]
    parts: dict[str, torch.Tensor] = {}
    if len(model_out) > 2:
        parts["garment"] = GARMENT_WEIGHT * mask_loss(model_out[2], targets["garment"])
    if seams.shape[1]:
        parts["seams"] = seam_loss(seams, targets["seams"])
    if crossings.shape[1]:
        # Weighted up: a few crossing centres an image against thousands of seam pixels.
        parts["crossings"] = CROSSING_WEIGHT * focal_loss(crossings, targets["crossings"])
    total = sum(parts.values())
    return total, {k: float(v.detach()) for k, v in parts.items()}


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
