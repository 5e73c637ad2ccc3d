"""One sampled look of a scene, and the per-pixel colours the renderer asks of it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot_client.sim.appearance.colour import GARMENT_PALETTE, jitter_colour
from robot_client.sim.appearance.ranges import DEFAULT_RANGES, PRINT_KINDS, AppearanceRanges
from robot_client.sim.appearance.shading import (
    ArmShadow,
    Lens,
    Light,
    arm_shadow_factor,
    finish,
    irradiance,
    sample_arm_shadows,
    sample_lens,
    sample_light,
)
from robot_client.sim.appearance.table import Table, sample_table
from robot_client.sim.appearance.textures import TEXEL_M, bilinear, fabric_textures, wrinkles
from robot_client.sim.mesh import GarmentMesh


@dataclass
class Appearance:
    """One sampled look of a scene; see the package docstring."""

    print_kind: str
    garment_rgb: np.ndarray
    outside: np.ndarray  # (P, T, T, 3) uint8 fabric textures seen from the outside, per panel
    inside: np.ndarray  # (P, T, T, 3) uint8 the same fabric seen from the inside
    tex_origin: np.ndarray  # (2,) uv (metres) of texel (0, 0)
    light: Light
    table: Table
    lens: Lens
    wrinkles: np.ndarray  # (T, T, 2) float32 slope of fine wrinkles, in uv texels
    arm_shadows: list[ArmShadow] = field(default_factory=list)
    noise_seed: int = 0

    # --- per-pixel colours used by the renderer ---------------------------------------
    def _texels(self, uv: np.ndarray) -> np.ndarray:
        t = self.outside.shape[1]
        return np.clip((uv - self.tex_origin) / TEXEL_M, 0, t - 1.001)

    def fabric_albedo(self, panel: np.ndarray, outside: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Fabric colour (N, 3) in [0, 1] at uv points (N, 2) of panels (N,), bilinear."""
        panel = np.clip(panel, 0, self.outside.shape[0] - 1)
        st = self._texels(uv)
        result = np.zeros((len(uv), 3), np.float32)
        for tex, sel in ((self.outside, outside), (self.inside, ~outside)):
            if sel.any():
                result[sel] = bilinear(tex, panel[sel], st[sel]) / 255.0
        return result

    def wrinkle_slope(self, uv: np.ndarray) -> np.ndarray:
        """Slope (N, 2) of the fabric's fine wrinkles at uv points, to tilt the normals."""
        return bilinear(self.wrinkles[None], np.zeros(len(uv), np.int64), self._texels(uv))

    def table_albedo(self, xy: np.ndarray, on_table: np.ndarray) -> np.ndarray:
        """Colour (H, W, 3) of the table top at table points (H, W, 2), the floor off it."""
        return self.table.albedo(xy, on_table)

    def irradiance(self, normals: np.ndarray | None, xy: np.ndarray) -> np.ndarray:
        """Light (N, 3) reaching surfaces with unit ``normals`` (None: the table's, up) at ``xy``."""
        return irradiance(self.light, normals, xy)

    def arm_shadow_factor(self, xy: np.ndarray) -> np.ndarray:
        """Multiplicative darkening (N,) of the arms' soft shadows at table points."""
        return arm_shadow_factor(self.arm_shadows, xy)

    def finish(self, linear: np.ndarray) -> np.ndarray:
        """From scene colours (H, W, 3) in [0, 1] to a camera image (H, W, 3) uint8."""
        return finish(self.lens, self.noise_seed, linear)


def sample_appearance(
    mesh: GarmentMesh,
    rng: np.random.Generator,
    centre_xy: tuple[float, float],
    ranges: AppearanceRanges = DEFAULT_RANGES,
) -> Appearance:
    """Draw a look for ``mesh`` lying around ``centre_xy`` on the table, within ``ranges``."""
    fabric = ranges.fabric
    garment_rgb = jitter_colour(
        GARMENT_PALETTE[rng.integers(len(GARMENT_PALETTE))], rng, fabric.colour_jitter
    )
    print_kind = str(rng.choice(PRINT_KINDS, p=fabric.print_weights))
    outside, inside, origin = fabric_textures(
        mesh, garment_rgb, print_kind, rng, fabric, ranges.stitches
    )
    slopes = wrinkles(rng, outside.shape[1], fabric)
    light = sample_light(rng, centre_xy, ranges.light)
    table = sample_table(
        rng, centre_xy, ranges.table, ranges.clutter, ranges.against_garment, ranges.tangle
    )
    arms = sample_arm_shadows(rng, centre_xy, ranges.arms)
    lens = sample_lens(rng, ranges.lens)
    return Appearance(
        print_kind=print_kind,
        garment_rgb=garment_rgb,
        outside=outside,
        inside=inside,
        tex_origin=origin,
        wrinkles=slopes,
        light=light,
        table=table,
        lens=lens,
        arm_shadows=arms,
        noise_seed=int(rng.integers(2**31)),
    )
