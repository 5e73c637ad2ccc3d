"""Every random range of a sampled look, in one frozen config.

``Span`` is a uniform draw between its two ends; ``Count`` an integer draw, both ends
included; a name ending in ``_p`` is the probability of the case it names, ``_sd`` the
standard deviation of a normal draw. Colours are sRGB in [0, 1] and factors multiply
them. Distances on the table are metres, on the fabric millimetres (``_mm``) and in
texture texels (``_texels``), angles degrees unless the name says radians.

Directions (a heading or an azimuth over a full turn, a rectangle's orientation over
half a turn), unit-variance noise fields and quantities drawn within another draw (a
stripe's phase within its period) are not ranges: they are drawn where they are used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Span = tuple[float, float]
Count = tuple[int, int]

PRINT_KINDS = ("plain", "stripes", "logo", "text", "allover", "two_tone")
TABLE_KINDS = ("white", "wood", "grey")


@dataclass(frozen=True)
class FabricRanges:
    """The garment's colour, its print and its fine wrinkles (``textures.py``)."""

    colour_jitter: float = 0.05  # brightness factor in 1 ± 2×, per-channel noise sd
    print_weights: tuple[float, ...] = (0.3, 0.15, 0.15, 0.15, 0.15, 0.1)  # PRINT_KINDS order
    ink_jitter: float = 0.05  # colour_jitter of a print's ink
    stripe_period_m: Span = (0.015, 0.08)
    stripe_duty: Span = (0.15, 0.5)  # share of a period that is inked
    stripe_along_v_p: float = 0.8  # stripes across the body (along v), else along u
    two_tone_split: Span = (0.35, 0.65)  # quantile of v where the second colour begins
    two_tone_upper_p: float = 0.5  # the second colour above the split, else below it
    allover_blur_texels: Span = (3.0, 12.0)  # size of the pattern's blobs
    allover_plain: Span = (0.6, 0.85)  # share of the fabric left without ink
    chest_print_size: Span = (0.4, 1.0)  # half side of a chest print / body's half width
    logo_circle_p: float = 0.5  # a round logo, else a square one
    chest_print_opacity: Span = (0.7, 0.95)
    text_rows: Count = (2, 5)
    text_row_extent: Span = (0.7, 1.0)  # each end of a row from the centre / half side
    text_letter_width: Span = (0.35, 0.7)  # of the row height
    text_letter_p: float = 0.85  # a letter, else a space
    wrinkle_sigma_v_texels: Span = (4.0, 8.0)  # the creases' width
    wrinkle_sigma_u_texels: Span = (10.0, 25.0)  # the creases' length
    wrinkle_blotch_texels: Span = (10.0, 20.0)  # a second, round height field
    wrinkle_slope: Span = (0.12, 0.3)  # sd of the slope that tilts the normals

    def __post_init__(self) -> None:
        if len(self.print_weights) != len(PRINT_KINDS):
            raise ValueError(f"print_weights needs one weight per kind of {PRINT_KINDS}")


@dataclass(frozen=True)
class StitchRanges:
    """The thread's colour and the stitch geometry of the seams (``stitches.py``)."""

    contrast_thread_p: float = 0.15  # a thread of a contrasting palette colour
    contrast_thread_jitter: float = 0.05  # its colour_jitter
    thread_on_dark: Span = (1.3, 1.8)  # brightness factor of the thread on dark fabric
    thread_darker: Span = (0.55, 0.8)  # on other fabric, a darker thread or ...
    thread_lighter: Span = (1.2, 1.5)  # ... a lighter one, equally likely
    dash_mm: Span = (3.0, 5.0)  # a dotted seam's dashes
    dash_gap_mm: Span = (2.0, 3.0)
    neckline_half_width_mm: Span = (12.0, 20.0)  # of the collar's rib band


@dataclass(frozen=True)
class LightRanges:
    """The lamp (``shading.py``)."""

    tilt_deg: Span = (0.0, 35.0)  # of the direction towards the light, from straight up
    warmth: Span = (-0.05, 0.05)  # red gain minus one; blue gain is one minus it
    ambient: Span = (0.35, 0.65)  # share of light that arrives from everywhere
    intensity: Span = (0.95, 1.2)
    falloff_centre_sd_m: float = 0.3  # table point under the lamp, around the garment
    falloff_per_m2: Span = (0.0, 0.35)  # brightness lost per m² away from that point
    shadow_strength: Span = (0.15, 0.45)  # darkening of the garment's cast shadow
    shadow_softness_m: Span = (0.004, 0.02)  # blur of the cast shadow


@dataclass(frozen=True)
class ArmShadowRanges:
    """The robot arms' soft shadows at both sides of the garment (``shading.py``)."""

    p: float = 0.6  # the arms hang over both sides of the table in the real cell
    side_offset_m: Span = (0.55, 0.8)  # across, from the garment's centre
    along_offset_m: Span = (-0.2, 0.3)
    radius_across_m: Span = (0.08, 0.18)
    radius_along_m: Span = (0.15, 0.35)
    strength: Span = (0.25, 0.6)  # darkening at the shadow's centre


@dataclass(frozen=True)
class LensRanges:
    """The camera's blur, noise, compression and tone curve (``shading.py``)."""

    blur_px: Span = (0.4, 1.4)  # Gaussian sigma at 640², scaled with the image size
    noise: Span = (0.004, 0.02)  # sensor noise sd, fraction of full scale
    jpeg_p: float = 0.7  # the image carries JPEG artefacts
    jpeg_quality: Count = (40, 94)
    exposure: Span = (0.85, 1.05)
    gamma: Span = (0.9, 1.1)


@dataclass(frozen=True)
class TableRanges:
    """The table top's colour, size and texture, and the floor (``table.py``)."""

    kind_weights: tuple[float, ...] = (0.45, 0.2, 0.35)  # TABLE_KINDS order
    brightness_sd: tuple[float, ...] = (0.05, 0.05, 0.07)  # TABLE_KINDS order
    hue_sd: float = 0.012  # per channel; tops vary in brightness much more than in hue
    small_p: float = 0.5  # a table whose edges, and the floor, may be in view
    small_margin_m: Span = (0.4, 0.85)  # from the garment's centre to each edge
    large_margin_m: Span = (1.2, 1.8)
    shade_sd: float = 0.01  # texel-to-texel brightness noise
    floor_brightness: Span = (0.4, 1.4)  # factor on the floor's base colour
    floor_hue_sd: float = 0.015

    def __post_init__(self) -> None:
        for name in ("kind_weights", "brightness_sd"):
            if len(getattr(self, name)) != len(TABLE_KINDS):
                raise ValueError(f"{name} needs one value per kind of {TABLE_KINDS}")


@dataclass(frozen=True)
class ClutterRanges:
    """Boxes, paper and cables at the table's edges (``clutter.py``)."""

    clear_p: float = 0.25  # a table without clutter
    keep_out_m: float = 0.42  # no clutter this close to the garment's centre
    distance_m: Span = (0.42, 0.85)  # of an object's or a cable's start from that centre
    objects: Count = (2, 8)
    length_m: Span = (0.03, 0.35)
    width_m: Span = (0.03, 0.25)
    any_angle_p: float = 0.5  # turned any way, else near the table's axes
    axis_angle_sd_deg: float = 5.0
    colour_sd: float = 0.03  # per channel, around a CLUTTER_RGB colour
    shadow_offset_sd_m: float = 0.012  # of an object's soft shadow, per axis
    rim_darkening: Span = (0.5, 0.8)  # factor on the object's colour
    rim_px: Count = (1, 3)
    cables_mean: float = 1.5  # Poisson mean of the cables on a table
    cable_steps: int = 40  # CABLE_STEP_M steps at most, fewer where a cable reaches the keep-out
    cable_turn_sd_rad: float = 0.25  # per step
    cable_grey: Span = (0.03, 0.25)
    cable_px: Count = (2, 4)  # every dark cable's width, here and against the garment


@dataclass(frozen=True)
class AgainstGarmentRanges:
    """Dark objects and their cables where the garment lies (``clutter.py``)."""

    p: float = 0.4  # a table with such objects
    objects: Count = (1, 2)
    distance_m: Span = (0.12, 0.38)  # of an object's centre from the garment's centre
    length_m: Span = (0.18, 0.45)
    width_m: Span = (0.035, 0.08)
    colour_sd: float = 0.02  # per channel, around one of the two dark CLUTTER_RGB colours
    rim_brightening: Span = (1.2, 2.0)
    rim_px: Count = (1, 2)
    cable_heading_sd_rad: float = 0.6  # the cable leaves the object's end off its axis
    cable_steps: Count = (15, 44)  # of CABLE_STEP_M
    cable_turn_sd_rad: float = 0.3
    cable_grey: Span = (0.03, 0.2)
    tangle_p: float = 0.5  # a tangle of light cables at the object's other end


@dataclass(frozen=True)
class TangleRanges:
    """A bundle of light cables with a white plug among them (``clutter.py``)."""

    cables: Count = (3, 7)
    heading_sd_rad: float = 0.9  # of each cable, around the object's axis
    start_sd_m: float = 0.01  # of each cable's start, around the object's end
    steps: Count = (12, 44)  # of TANGLE_STEP_M
    loop_p: float = 0.08  # per step, a loop begins
    loop_steps: Count = (6, 11)  # of 2π/9 each
    loop_left_p: float = 0.5  # a loop turns left, else right
    turn_sd_rad: float = 0.5  # per step outside a loop
    grey: Span = (0.55, 0.97)
    px: Count = (1, 2)
    rim_darkening: Span = (0.55, 0.8)
    plug_length_m: Span = (0.02, 0.04)
    plug_width_m: Span = (0.015, 0.025)
    plug_white: Span = (0.85, 0.98)


@dataclass(frozen=True)
class AppearanceRanges:
    """All ranges of ``sample_appearance``; the defaults are the simulated cell's."""

    fabric: FabricRanges = field(default_factory=FabricRanges)
    stitches: StitchRanges = field(default_factory=StitchRanges)
    light: LightRanges = field(default_factory=LightRanges)
    arms: ArmShadowRanges = field(default_factory=ArmShadowRanges)
    lens: LensRanges = field(default_factory=LensRanges)
    table: TableRanges = field(default_factory=TableRanges)
    clutter: ClutterRanges = field(default_factory=ClutterRanges)
    against_garment: AgainstGarmentRanges = field(default_factory=AgainstGarmentRanges)
    tangle: TangleRanges = field(default_factory=TangleRanges)


DEFAULT_RANGES = AppearanceRanges()


def draw_count(rng: np.random.Generator, count: Count) -> int:
    """An integer from ``count``'s low to its high end, both included."""
    lo, hi = count
    return int(rng.integers(lo, hi + 1))
