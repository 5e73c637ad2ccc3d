"""Stitch lines of the seams, drawn into the fabric textures by seam type (paper, Fig. 3).

Solid seams are a continuous thin dark/light line pair, dotted ones rows of dashes,
inward ones a folded-in ridge (shadow line, highlight, soft band), the neckline a rib
band. Each seam's strokes are drawn once and painted into every panel and side that
carries it (``seam_panels``).
"""

from __future__ import annotations

import cv2
import numpy as np

from robot_client.sim.appearance.colour import contrast_colour
from robot_client.sim.appearance.ranges import StitchRanges
from robot_client.sim.mesh import GarmentMesh, Seam

Stroke = tuple[np.ndarray, np.ndarray, float]  # canvas (uint8), colour (3,), strength


def seam_panels(mesh: GarmentMesh, seam: Seam) -> list[int]:
    """Panels whose fabric carries ``seam``: those with a face on one of its edges."""
    if seam.panel is not None:
        return [int(seam.panel)]
    v = np.asarray(seam.vertices)
    on_seam = np.isin(mesh.faces, v)
    touching = on_seam.sum(axis=1) >= 2
    return sorted({int(p) for p in np.unique(mesh.face_panel[touching])})


def thread_colour(rgb: np.ndarray, rng: np.random.Generator, ranges: StitchRanges) -> np.ndarray:
    """Stitching thread: the fabric's colour, a bit darker or lighter, sometimes contrasting."""
    if rng.random() < ranges.contrast_thread_p:
        return contrast_colour(rgb, rng, ranges.contrast_thread_jitter)
    # A thread a little off the fabric's tone; on very dark fabric only a lighter one shows.
    factor = (
        rng.uniform(*ranges.thread_on_dark)
        if rgb.mean() < 0.2
        else rng.choice([rng.uniform(*ranges.thread_darker), rng.uniform(*ranges.thread_lighter)])
    )
    return np.clip(rgb * factor + (0.04 if rgb.mean() < 0.2 else 0.0), 0, 1)


def blend(tex: np.ndarray, canvas: np.ndarray, colour: np.ndarray, strength: float) -> None:
    """Paint ``colour`` into ``tex`` where ``canvas`` is drawn, only over its bounding box."""
    x, y, w, h = cv2.boundingRect(canvas)
    if w == 0 or h == 0:
        return
    alpha = (canvas[y : y + h, x : x + w].astype(np.float32) / 255.0)[..., None] * strength
    sub = tex[y : y + h, x : x + w]
    sub *= 1 - alpha
    sub += alpha * colour


def _offset(pts: np.ndarray, d: float) -> np.ndarray:
    """The polyline ``pts`` (K, 2) moved sideways by ``d`` texels."""
    t = np.gradient(pts, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-9
    return pts + d * np.stack([-t[:, 1], t[:, 0]], axis=1)


def _resample(pts: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` texels along the polyline (arc length)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.arange(0.0, s[-1] + 1e-9, step)
    return np.stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])], axis=1)


def _polyline(canvas: np.ndarray, pts: np.ndarray, width: float) -> None:
    cv2.polylines(
        canvas,
        [np.round(pts * 4).astype(np.int32)],
        False,
        255,
        max(1, round(width)),
        cv2.LINE_AA,
        shift=2,
    )


def stitch_strokes(
    shape: tuple[int, int],
    pts: np.ndarray,
    kind: str,
    thread: np.ndarray,
    rng: np.random.Generator,
    ranges: StitchRanges,
    mm: float,
) -> list[Stroke]:
    """The strokes of one seam of ``kind`` along ``pts`` (K, 2, texels), ``mm`` texels a mm.

    A seam on the garment's contour shows only its inner half, as a real overlocked edge
    does.
    """

    def canvas() -> np.ndarray:
        return np.zeros(shape, np.uint8)

    dark, light = canvas(), canvas()
    if kind == "solid":
        _polyline(dark, pts, 3.0 * mm)
        for side in (-1, 1):
            _polyline(light, _offset(pts, side * 3.5 * mm), 2.0 * mm)
        return [(dark, thread * 0.55, 0.8), (light, np.minimum(thread * 1.5 + 0.12, 1), 0.5)]
    if kind == "dotted":
        # Rows of dashes, as a cover-stitched hem shows them: a dash joins consecutive fine
        # samples whose arc length falls in the "on" part of the stitch period.
        dash, gap = rng.uniform(*ranges.dash_mm) * mm, rng.uniform(*ranges.dash_gap_mm) * mm
        step = 0.5
        for off in (-3.0 * mm, 3.0 * mm):
            fine = np.round(_resample(_offset(pts, off), step) * 4).astype(np.int32)
            on = (np.arange(len(fine)) * step) % (dash + gap) < dash
            pieces = [fine[i : i + 2] for i in np.flatnonzero(on[:-1] & on[1:])]
            cv2.polylines(dark, pieces, False, 255, max(1, round(1.6 * mm)), cv2.LINE_AA, shift=2)
        _polyline(light, pts, 5 * mm)
        return [(light, np.clip(thread * 0.9, 0, 1), 0.15), (dark, thread * 0.8, 0.85)]
    if kind == "inward":
        # The allowance folded under makes a ridge: a soft shadow band, a highlight on its
        # lit flank and a dark crease line.
        band = canvas()
        _polyline(band, pts, 12 * mm)
        band = cv2.GaussianBlur(band, (0, 0), 2.5 * mm)
        _polyline(light, _offset(pts, 2.5 * mm), 2.0 * mm)
        _polyline(dark, pts, 2.2 * mm)
        return [
            (band, thread * 0.5, 0.3),
            (light, np.minimum(thread * 1.6 + 0.15, 1), 0.45),
            (dark, thread * 0.35, 0.8),
        ]
    if kind == "neckline":
        width = rng.uniform(*ranges.neckline_half_width_mm) * mm
        band, ribs = canvas(), canvas()
        _polyline(band, pts, 2 * width)
        along = _resample(pts, 2.5 * mm)
        pairs = np.stack([_offset(along, -width), _offset(along, width)], axis=1)
        cv2.polylines(
            ribs, list(np.round(pairs * 4).astype(np.int32)), False, 255, 1, cv2.LINE_AA, shift=2
        )
        for side in (-1, 1):
            _polyline(dark, _offset(pts, side * width), 1.8 * mm)
        return [(band, thread * 0.8, 0.4), (ribs, thread * 0.6, 0.3), (dark, thread * 0.45, 0.75)]
    raise ValueError(f"unknown seam type {kind!r}")
