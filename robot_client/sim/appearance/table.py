"""The table top (white, light wood, grey laminate) with its clutter, and the floor around it.

Most photographs show the table filling the frame; some show its edge and the floor
(``FLOOR_DEPTH_M`` below the top) around it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_client.sim.appearance.clutter import (
    TableTexture,
    add_clutter,
    add_objects_against_garment,
)
from robot_client.sim.appearance.ranges import (
    TABLE_KINDS,
    AgainstGarmentRanges,
    ClutterRanges,
    TableRanges,
    TangleRanges,
)
from robot_client.sim.appearance.textures import smooth_noise

TABLE_TEXEL_M = 0.003
FLOOR_DEPTH_M = 0.75  # the floor below the table top, seen where the table ends
TABLE_RGB = {"white": (0.82, 0.82, 0.81), "wood": (0.80, 0.75, 0.66), "grey": (0.64, 0.64, 0.62)}
FLOOR_RGB = (0.30, 0.29, 0.28)


@dataclass
class Table:
    kind: str
    extent: tuple[float, float, float, float]  # x0, y0, x1, y1 of the table top, metres
    texture: np.ndarray  # (Ty, Tx, 3) float32 over the extent, TABLE_TEXEL_M per texel
    floor_rgb: np.ndarray  # (3,)

    def albedo(self, xy: np.ndarray, on_table: np.ndarray) -> np.ndarray:
        """Colour (H, W, 3) of the table top at table points (H, W, 2), the floor off it."""
        x0, y0, _, _ = self.extent
        maps = ((xy - (x0, y0)) / TABLE_TEXEL_M).astype(np.float32)
        out = cv2.remap(
            self.texture,
            maps[..., 0],
            maps[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[~on_table] = self.floor_rgb
        return out


def sample_table(
    rng: np.random.Generator,
    centre_xy: tuple[float, float],
    ranges: TableRanges,
    clutter: ClutterRanges,
    against_garment: AgainstGarmentRanges,
    tangle: TangleRanges,
) -> Table:
    """A table top around the garment at ``centre_xy``, its clutter painted in."""
    kind = str(rng.choice(TABLE_KINDS, p=ranges.kind_weights))
    spread = ranges.brightness_sd[TABLE_KINDS.index(kind)]
    # Table tops vary in brightness much more than in hue.
    rgb = np.clip(
        np.asarray(TABLE_RGB[kind]) + rng.normal(0, spread) + rng.normal(0, ranges.hue_sd, 3),
        0,
        1,
    )
    margin = ranges.small_margin_m if rng.random() < ranges.small_p else ranges.large_margin_m
    x0 = centre_xy[0] - rng.uniform(*margin)
    x1 = centre_xy[0] + rng.uniform(*margin)
    y0 = centre_xy[1] - rng.uniform(*margin)
    y1 = centre_xy[1] + rng.uniform(*margin)
    tx = round((x1 - x0) / TABLE_TEXEL_M) + 1
    ty = round((y1 - y0) / TABLE_TEXEL_M) + 1
    tex = np.empty((ty, tx, 3), np.float32)
    tex[:] = rgb
    shade = rng.normal(0, ranges.shade_sd, (ty, tx)).astype(np.float32)
    shade += 0.02 * smooth_noise(rng, (ty, tx), 25)
    if kind == "wood":
        # Grain: noise stretched along x, with a few darker growth lines.
        grain = smooth_noise(rng, (ty, tx), 1.5, 40)
        shade += 0.012 * grain + 0.01 * np.sin(grain * 3.0)
    tex *= 1 + shade[..., None]
    painted = TableTexture(tex, (x0, y0), TABLE_TEXEL_M)
    add_clutter(painted, np.random.default_rng(rng.integers(2**63)), centre_xy, clutter)
    add_objects_against_garment(
        painted,
        np.random.default_rng(rng.integers(2**63)),
        centre_xy,
        against_garment,
        clutter.cable_px,
        tangle,
    )
    floor = np.clip(
        np.asarray(FLOOR_RGB) * rng.uniform(*ranges.floor_brightness)
        + rng.normal(0, ranges.floor_hue_sd, 3),
        0,
        1,
    )
    return Table(kind=kind, extent=(x0, y0, x1, y1), texture=np.clip(tex, 0, 1), floor_rgb=floor)
