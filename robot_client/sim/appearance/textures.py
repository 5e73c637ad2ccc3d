"""Fabric textures in uv space: knit, print, stitch lines and fine wrinkles.

Fabric is textured in uv space, one texture per panel and side (front and back panels
overlap in uv, so they cannot share one). A print is plain, stripes, a chest logo,
text-like blocks, an all-over pattern or a two-tone body; the seams' stitch lines
(``stitches.py``) are painted over it, so the camera sees a seam exactly where the fabric
carrying it is visible, which is what the depth-tested labels (``labels.py``) mark.
"""

from __future__ import annotations

import cv2
import numpy as np

from robot_client.sim.appearance.colour import contrast_colour
from robot_client.sim.appearance.ranges import FabricRanges, StitchRanges, draw_count
from robot_client.sim.appearance.stitches import (
    blend,
    seam_panels,
    stitch_strokes,
    thread_colour,
)
from robot_client.sim.mesh import GarmentMesh

TEXEL_M = 0.001  # fabric texture resolution: 1 mm resolves stitches at 1280² renders


def smooth_noise(
    rng: np.random.Generator, shape: tuple[int, int], sigma_y: float, sigma_x: float | None = None
) -> np.ndarray:
    """Unit-variance Gaussian noise smoothed over ``sigma`` texels, made at a coarser scale.

    Blurring a large texture with a wide kernel is the slow part of a look; noise drawn
    on a grid ``sigma / 3`` times coarser and resized up is indistinguishable and cheap.
    """
    sigma_x = sigma_y if sigma_x is None else sigma_x
    fy, fx = max(1.0, sigma_y / 3), max(1.0, sigma_x / 3)
    small = (max(2, int(shape[0] / fy) + 2), max(2, int(shape[1] / fx) + 2))
    noise: np.ndarray = rng.normal(0, 1, small).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), sigmaX=sigma_x / fx, sigmaY=sigma_y / fy)
    noise = cv2.resize(
        noise, (int(small[1] * fx), int(small[0] * fy)), interpolation=cv2.INTER_CUBIC
    )
    noise = noise[: shape[0], : shape[1]]
    return (noise - noise.mean()) / (noise.std() + 1e-6)


def bilinear(tex: np.ndarray, layer: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of layered textures ``tex`` (L, T, T, C) at texels ``st`` (N, 2)."""
    i0 = st.astype(np.int64)
    f = (st - i0).astype(np.float32)
    x0, y0, fx, fy = i0[:, 0], i0[:, 1], f[:, 0:1], f[:, 1:2]
    top = tex[layer, y0, x0].astype(np.float32) * (1 - fx) + tex[layer, y0, x0 + 1] * fx
    bottom = tex[layer, y0 + 1, x0].astype(np.float32) * (1 - fx) + tex[layer, y0 + 1, x0 + 1] * fx
    result: np.ndarray = top * (1 - fy) + bottom * fy
    return result


def wrinkles(rng: np.random.Generator, size: int, ranges: FabricRanges) -> np.ndarray:
    """Slopes of fine wrinkles: the gradient of a smooth, stretched random height field.

    The physics mesh (2–4 cm edges) cannot fold finer than its edges; real jersey shows
    creases of a few millimetres to centimetres, which this adds to the shading only.
    """
    height = smooth_noise(
        rng,
        (size, size),
        rng.uniform(*ranges.wrinkle_sigma_v_texels),
        rng.uniform(*ranges.wrinkle_sigma_u_texels),
    )
    height += 0.5 * smooth_noise(rng, (size, size), rng.uniform(*ranges.wrinkle_blotch_texels))
    gy, gx = np.gradient(height)
    slope = np.stack([gx, gy], axis=-1)
    scale = rng.uniform(*ranges.wrinkle_slope) / (slope.std() + 1e-9)
    return (slope * scale).astype(np.float32)


def fabric_textures(
    mesh: GarmentMesh,
    rgb: np.ndarray,
    print_kind: str,
    rng: np.random.Generator,
    fabric: FabricRanges,
    stitches: StitchRanges,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outside and inside textures (P, T, T, 3) uint8 of every panel, and the uv of texel 0."""
    uv = np.asarray(mesh.uv, dtype=float)
    margin = 0.02
    origin = uv.min(axis=0) - margin
    size = int(np.ceil((uv.max(axis=0) - origin + margin).max() / TEXEL_M)) + 1
    n_panels = int(mesh.face_panel.max()) + 1
    knit = _knit(rng, size)
    base = np.empty((size, size, 3), np.float32)
    base[:] = rgb
    base *= 1 + knit[..., None]
    ss = np.arange(size) * TEXEL_M
    u_m, v_m = np.meshgrid(ss + origin[0], ss + origin[1])
    decorated = _decorate(base, print_kind, mesh, rgb, u_m, v_m, origin, rng, fabric)
    outside = np.repeat(decorated[None], n_panels, axis=0)
    if print_kind in ("logo", "text"):  # chest prints are on the front panel only
        outside[1:] = base
    inside = (
        outside * 0.82
        if print_kind in ("stripes", "two_tone")
        else np.repeat(base[None] * 0.82, n_panels, axis=0)
    )
    thread = thread_colour(rgb, rng, stitches)
    mm = 1.0 / (TEXEL_M * 1000)  # texels per millimetre
    for seam in mesh.seams:
        pts = (uv[np.asarray(seam.vertices)] - origin) / TEXEL_M
        if len(pts) < 2:
            continue
        strokes = stitch_strokes(outside.shape[1:3], pts, seam.type, thread, rng, stitches, mm)
        for p in seam_panels(mesh, seam):
            for layer in (outside, inside):
                for canvas, colour, strength in strokes:
                    blend(layer[p], canvas, colour, strength)
    return _to_uint8(outside), _to_uint8(inside), origin


def _to_uint8(a: np.ndarray) -> np.ndarray:
    return np.clip(a * 255 + 0.5, 0, 255).astype(np.uint8)


def _knit(rng: np.random.Generator, size: int) -> np.ndarray:
    """Relative brightness variation of a jersey knit: fine wales along v, soft blotches."""
    fine = cv2.GaussianBlur(
        rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), sigmaX=0.5, sigmaY=1.5
    )
    blotch = smooth_noise(rng, (size, size), 30)
    knit: np.ndarray = 0.05 * fine / (fine.std() + 1e-6) + 0.025 * blotch
    return knit


def _chest(mesh: GarmentMesh) -> tuple[np.ndarray, float]:
    """Chest centre in uv and the body's half-width: between the neck points and the middle."""
    uv = np.asarray(mesh.uv, dtype=float)
    front = np.unique(mesh.faces[mesh.face_panel == 0])
    centre = uv[front].mean(axis=0)
    necks = [c.vertex for c in mesh.crossings if c.type == "neck_point"]
    if necks:
        centre = centre + 0.45 * (uv[necks].mean(axis=0) - centre)
    width = np.ptp(uv[front, 0]) / 4
    return centre, float(width)


def _decorate(
    base: np.ndarray,
    kind: str,
    mesh: GarmentMesh,
    rgb: np.ndarray,
    u_m: np.ndarray,
    v_m: np.ndarray,
    origin: np.ndarray,
    rng: np.random.Generator,
    ranges: FabricRanges,
) -> np.ndarray:
    """``base`` with the print of ``kind`` in an ink that contrasts with ``rgb``."""
    out = base.copy()
    ink = contrast_colour(rgb, rng, ranges.ink_jitter)
    if kind == "stripes":
        period = rng.uniform(*ranges.stripe_period_m)
        duty = rng.uniform(*ranges.stripe_duty)
        phase = rng.uniform(0, period)
        along = v_m if rng.random() < ranges.stripe_along_v_p else u_m
        band = ((along + phase) % period) < duty * period
        out[band] = out[band] * 0.3 + ink * 0.7
    elif kind == "two_tone":
        split = np.quantile(v_m[np.isfinite(v_m)], rng.uniform(*ranges.two_tone_split))
        part = v_m > split if rng.random() < ranges.two_tone_upper_p else v_m < split
        out[part] = out[part] / np.maximum(rgb, 1e-3) * ink
    elif kind == "allover":
        size = base.shape[0]
        noise = cv2.GaussianBlur(
            rng.normal(0, 1, (size, size)).astype(np.float32),
            (0, 0),
            rng.uniform(*ranges.allover_blur_texels),
        )
        blobs = noise > np.quantile(noise, rng.uniform(*ranges.allover_plain))
        out[blobs] = out[blobs] * 0.25 + ink * 0.75
    elif kind in ("logo", "text"):
        centre, half_width = _chest(mesh)
        c = ((centre - origin) / TEXEL_M).astype(int)
        s = int(half_width * rng.uniform(*ranges.chest_print_size) / TEXEL_M)
        canvas = np.zeros(base.shape[:2], np.uint8)
        if kind == "logo":
            if rng.random() < ranges.logo_circle_p:
                cv2.circle(canvas, tuple(c), s, 255, -1, cv2.LINE_AA)
            else:
                cv2.rectangle(canvas, tuple(c - s), tuple(c + s), 255, -1, cv2.LINE_AA)
            _text_blocks(canvas, c, s, rng, ranges, value=0)
        else:
            _text_blocks(canvas, c, s, rng, ranges, value=255)
        opacity = rng.uniform(*ranges.chest_print_opacity)
        alpha = (canvas.astype(np.float32) / 255.0)[..., None] * opacity
        out = out * (1 - alpha) + ink * alpha
    return out


def _text_blocks(
    canvas: np.ndarray,
    c: np.ndarray,
    s: int,
    rng: np.random.Generator,
    ranges: FabricRanges,
    value: int,
) -> None:
    """Rows of letter-sized blocks, like the slogans printed on many shirts."""
    rows = draw_count(rng, ranges.text_rows)
    height = max(3, int(2 * s / (rows * 1.6)))
    for r in range(rows):
        y = int(c[1] - s + r * height * 1.6 + 0.3 * height)
        x = int(c[0] - s * rng.uniform(*ranges.text_row_extent))
        end = int(c[0] + s * rng.uniform(*ranges.text_row_extent))
        while x < end:
            w = int(height * rng.uniform(*ranges.text_letter_width))
            if rng.random() < ranges.text_letter_p:
                cv2.rectangle(canvas, (x, y), (x + w, y + height), value, -1)
            x += w + max(1, int(height * 0.2))
