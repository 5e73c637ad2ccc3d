"""Garment segmentation from an overhead RGB image, with no model weights.

The coverage of eq. (7) counts the pixels of the garment mask. The paper takes that mask
from SAM; this module computes it from colour alone, in CIELAB, in one of two ways:

* with a reference image of the empty table of the cell (same camera, same resolution):
  the garment is what differs from that reference in a way a shadow cannot explain. A
  shadow scales the three RGB channels of the table by one factor (also after a power-law
  camera curve), so a change is the garment where the capture is brighter than the
  table, far darker than any shadow, or of another chromaticity (the residual after the
  best neutral scaling; a clipped table channel is rebuilt from the table's chromaticity,
  one material under one light); a neutral darkening is the garment's shadow, unless the
  garment encloses it (a print or a shaded fold that happens to match a darker table) or
  its colour is the nearby garment's rather than the table's (a fold turned from the light);
* without one: the table is a quadratic colour surface (uneven light, vignetting) fitted
  by trimmed least squares to the ring around the image centre; the garment is what
  differs from that surface, clear of the image frame, refined by GrabCut, which learns
  the garment's own colours from that first mask (light and printed shirts).

Both paths share the morphology and the component rule; the path without a reference
uses the shadow-tolerant CIELAB distance, threshold and hole policy, all documented on
:class:`SegmentationParams` and in ``docs/coverage.md``. The mask is computed at a working resolution (``work_size``) and
resampled to the image's size, so its cost does not grow with the camera's resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


class CoverageInputError(ValueError):
    """An image or mask given to the coverage functions is not usable (shape, dtype, size)."""


@dataclass(frozen=True)
class SegmentationParams:
    """Parameters of :func:`segment_garment`; the defaults were chosen on the real photos.

    Distances are CIELAB ΔE (L in 0..100) at the working resolution.
    """

    work_size: int = 512
    """Longest side of the working image; smaller images are processed as they are."""
    blur_sigma: float = 1.2
    """Gaussian blur (working pixels) before the colour distance, against fabric and table texture."""
    shadow_min_ratio: float = 0.8
    """A cast shadow keeps at least this fraction of the table's lightness L."""
    shadow_weight: float = 0.4
    """Weight of a lightness drop that stays within the shadow range (1 = no tolerance)."""
    min_delta: float = 8.0
    """Lowest garment threshold: below this ΔE a pixel is always table (camera noise, texture)."""
    max_delta: float = 15.0
    """Highest garment threshold, so that a very contrasted garment keeps its soft edges."""
    open_radius: int = 1
    """Opening radius (working px): removes annotation lines, specks of table texture."""
    close_radius: int = 2
    """Closing radius (working px): joins a garment cut by a dark fold or a thin print line."""
    min_part_fraction: float = 0.2
    """A component other than the main one is kept when at least this fraction of it and
    clear of the frame (arm shadows and objects at the table's edge reach the frame)."""
    max_hole_fraction: float = 0.01
    """Holes smaller than this fraction of the garment's area are filled (prints, highlights
    that match the table); larger holes, where the table is seen through the garment
    (between a sleeve and the body, an open neck on a single layer), are not garment."""
    table_delta: float = 12.0
    """Without a reference: a pixel this close to the table's colour surface grows the table."""
    grabcut_iterations: int = 3
    """Without a reference: GrabCut iterations that refine the colour-distance mask (0: none)."""
    grabcut_size: int = 256
    """Longest side at which GrabCut runs (its cost grows with the pixel count)."""
    table_keep: float = 0.5
    """Without a reference: fraction of the ring's pixels kept as table by each trimmed refit."""
    table_iterations: int = 4
    """Without a reference: trimmed refits of the table's colour surface."""

    change_noise: float = 5.0
    """With a reference: a brightness change counts beyond this many times the frame-to-frame
    noise (robust spread of the capture minus the reference, mostly table)."""
    chroma_delta: float = 15.0
    """With a reference: a chromaticity residual (RGB, 0..255) above this is garment at once,
    above JPEG chroma ringing and the blur at strong colour edges."""
    chroma_soft_delta: float = 3.0
    """With a reference: the residual averaged over ``chroma_sigma`` (away from the garment
    already found, whose edge would bleed into it) above this makes a darker pixel garment;
    also above ``chroma_noise`` times its median over the image."""
    chroma_alone_delta: float = 6.0
    """With a reference: the averaged residual above this is garment without any change in
    brightness (a garment as light as the table in another tint)."""
    chroma_sigma: float = 3.0
    """With a reference: Gaussian sigma (working px) of the residual's average; it spans a
    JPEG block, whose chroma errors change sign across it."""
    chroma_noise: float = 3.0
    """With a reference: the averaged residual must exceed this times its image median."""
    jpeg_chroma_delta: float = 2.0
    """With a reference: added to ``chroma_soft_delta`` times the share of pixels identical in
    the capture and the reference (JPEG blocks coarse enough to absorb the sensor noise; a
    block the garment's shadow changed then carries a chroma error of up to half a
    quantisation step, which the image median, taken mostly on those identical pixels,
    does not show)."""
    min_shadow_gain: float = 0.3
    """With a reference: a shadow keeps at least this fraction of the table's RGB values
    (cast shadow and contact darkening together); darker is garment."""
    bay_radius: int = 6
    """With a reference: neutral darkening in the garment's concavities narrower than this
    radius (working px) is garment (light print at the hem, a shaded fold at the edge)."""
    edge_band: int = 2
    """With a reference: in a band this wide (working px) around the outline a pixel is
    garment when its change not explained by a shadow is at least ``edge_fraction`` of the
    garment's nearby interior's: the edge at the half-way point of the blurred transition."""
    edge_fraction: float = 0.5
    """See ``edge_band``."""
    saturated: float = 250.0
    """With a reference: a table channel at or above this (0..255) is taken as clipped."""
    garment_colour_sigma: float = 4.0
    """With a reference: Gaussian sigma (working px) of the nearby garment's chromaticity
    that a pixel next to it is compared with (:func:`_grow_by_garment_colour`)."""
    garment_colour_margin: float = 1.5
    """With a reference: a pixel is garment when the garment's colour explains it better
    than the shadowed table's by this many times the residual's image median."""
    garment_colour_rounds: int = 3
    """With a reference: rounds of that growth, each from the garment found so far."""
    enclosed_change_fraction: float = 0.5
    """With a reference: a hole of any size in which this fraction of pixels differs from
    the reference (darker or changed) is garment; holes of the unchanged table are not."""

    def __post_init__(self) -> None:
        if self.work_size < 32:
            raise ValueError("work_size must be at least 32")
        if not 0.0 < self.shadow_min_ratio <= 1.0:
            raise ValueError("shadow_min_ratio must be in (0, 1]")
        if not 0.0 <= self.shadow_weight <= 1.0:
            raise ValueError("shadow_weight must be in [0, 1]")
        if not 0.0 < self.min_delta <= self.max_delta:
            raise ValueError("need 0 < min_delta <= max_delta")


def check_image(image: object, name: str = "image") -> np.ndarray:
    """Return ``image`` if it is an (H, W, 3) uint8 array of at least 8×8 pixels, else raise."""
    if not isinstance(image, np.ndarray):
        raise CoverageInputError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise CoverageInputError(f"{name} must be uint8 RGB, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise CoverageInputError(f"{name} must have shape (H, W, 3), got {image.shape}")
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise CoverageInputError(f"{name} is too small: {image.shape[1]}×{image.shape[0]}")
    return image


def segment_garment(
    image: np.ndarray,
    background: np.ndarray | None = None,
    params: SegmentationParams | None = None,
) -> np.ndarray:
    """Boolean (H, W) garment mask of an (H, W, 3) uint8 RGB overhead image.

    ``background`` is the empty table of the same cell at the same resolution; without
    it the table is estimated from the image itself. Raises :class:`CoverageInputError`.
    """
    params = params or SegmentationParams()
    check_image(image)
    if background is not None:
        check_image(background, "background")
        if background.shape != image.shape:
            raise CoverageInputError(
                f"background is {background.shape[1]}×{background.shape[0]} but the image is "
                f"{image.shape[1]}×{image.shape[0]}: the reference must come from the same camera"
            )
    height, width = image.shape[:2]
    small, lab = _working_image(image, params)
    if background is not None:
        mask = _segment_with_reference(small, _working_image(background, params)[0], lab, params)
    else:
        reference, region = _estimate_table(lab, params)
        distance = shadow_tolerant_distance(lab, reference, params)
        threshold = _threshold(distance[region], params)
        candidates = (distance > threshold) & region
        mask = _clean(candidates, lab, params)
        if params.grabcut_iterations > 0 and mask.any():
            mask = _refine_grabcut(small, mask, candidates, distance, params)
    if mask.shape != (height, width):
        # Bilinear on the 0/1 mask then 0.5: a smooth boundary instead of working-pixel steps.
        mask = cv2.resize(mask.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
        mask = mask > 0.5
    return mask


def shadow_tolerant_distance(
    lab: np.ndarray, reference: np.ndarray, params: SegmentationParams
) -> np.ndarray:
    """ΔE between ``lab`` and the table ``reference`` that discounts cast shadows.

    A shadow lowers the lightness by a factor r ≥ ``shadow_min_ratio`` and scales a and b
    with it, so chroma is compared against the reference scaled by r, and the part of the
    lightness drop within the shadow range is weighted by ``shadow_weight``. A brighter
    pixel, or a drop below the shadow range, counts in full: a dark shirt on a light table
    is far darker than any shadow the cell's lights cast.
    """
    light = lab[..., 0]
    light_ref = np.maximum(reference[..., 0], 1.0)
    ratio = np.clip(light / light_ref, 0.0, 1.0)
    chroma_scale = np.maximum(ratio, params.shadow_min_ratio)[..., None]
    d_chroma = lab[..., 1:] - reference[..., 1:] * chroma_scale
    drop = light_ref - light  # > 0 where darker than the table
    in_shadow = np.clip(drop, 0.0, (1.0 - params.shadow_min_ratio) * light_ref)
    d_light = np.where(drop > 0, params.shadow_weight * in_shadow + (drop - in_shadow), drop)
    return np.sqrt(d_light**2 + np.sum(d_chroma**2, axis=-1))


def _segment_with_reference(
    small: np.ndarray, small_background: np.ndarray, lab: np.ndarray, params: SegmentationParams
) -> np.ndarray:
    """The garment mask at the working size from the capture and the empty table's frame.

    Per pixel, with I and B the blurred RGB of the capture and of the reference, k the
    neutral gain that best maps B onto I and the residual I − k·B (what no shadow explains):

    * changed for sure: a residual above ``chroma_delta``, brighter than the table beyond
      the noise, or darker with k below ``min_shadow_gain``;
    * changed, weaker evidence: the residual averaged over ``chroma_sigma`` (on the pixels
      away from the first kind, so the garment's own edge does not bleed into its shadow)
      above ``chroma_soft_delta`` (raised where the frames are identical pixel for pixel:
      :func:`_chroma_floor`) on a darker pixel, or above ``chroma_alone_delta``;
    * darker and neutral: the garment's cast shadow or contact darkening, or a part of the
      garment of the table's tint that only looks like one.

    The garment is the changed pixels, opened and closed, within the main region of all the
    pixels that differ from the reference (the component rule of :func:`_clean`: the cell's
    clutter and objects are in the reference too, so only the garment and its shadow
    differ); then the pixels next to it of the garment's colour rather than the table's
    (:func:`_grow_by_garment_colour`: its folds turned from the light), the neutral
    darkening in its narrow concavities and holes, and the outline placed at the half-way
    point of the transition (:func:`_place_edge`). Where the reference is clipped, B is
    rebuilt from the table's chromaticity around it (:func:`_unclipped_table`).
    """
    image = _blurred_rgb(small, params.blur_sigma)
    table = _unclipped_table(_blurred_rgb(small_background, params.blur_sigma), params.saturated)
    diff = image - table
    brightness = diff.mean(axis=-1)
    noise = max(float(1.4826 * np.median(np.abs(brightness - np.median(brightness)))), 0.5)
    brighter = brightness > params.change_noise * noise
    darker = brightness < -params.change_noise * noise
    gain, residual = _neutral_fit(image, table)
    sure = (
        (np.linalg.norm(residual, axis=-1) > params.chroma_delta)
        | brighter
        | (darker & (gain < params.min_shadow_gain))
    )
    sure = cv2.morphologyEx(sure.astype(np.uint8), cv2.MORPH_OPEN, _disk(1)).astype(bool)
    weight = (cv2.dilate(sure.astype(np.uint8), _disk(2)) == 0).astype(np.float32)
    total = cv2.GaussianBlur(residual * weight[..., None], (0, 0), params.chroma_sigma)
    support = cv2.GaussianBlur(weight, (0, 0), params.chroma_sigma)
    averaged = np.linalg.norm(total / np.maximum(support, 1e-3)[..., None], axis=-1)
    soft_bar = max(
        _chroma_floor(small, small_background, params),
        params.chroma_noise * float(np.median(averaged)),
    )
    weak = (
        (darker | (averaged > params.chroma_alone_delta)) & (averaged > soft_bar) & (support > 0.05)
    )
    changed = sure | weak
    differs = changed | darker
    region = _clean(differs, lab, params)
    garment = _open_close(changed.astype(np.uint8), params).astype(bool) & region
    garment = _grow_by_garment_colour(image, residual, garment, sure & garment, params)
    if params.bay_radius > 0:
        closed = _padded_close(garment.astype(np.uint8), params.bay_radius).astype(bool)
        garment |= closed & differs
    garment = _fill_changed_holes(
        garment, differs, params.max_hole_fraction, params.enclosed_change_fraction
    )
    if params.edge_band > 0:
        shadow = np.clip(gain, params.min_shadow_gain, 1.0)[..., None]
        unexplained = np.linalg.norm(image - shadow * table, axis=-1)
        garment = _place_edge(garment, unexplained, params.edge_band, params.edge_fraction)
    return garment


def _chroma_floor(
    small: np.ndarray, small_background: np.ndarray, params: SegmentationParams
) -> float:
    """The lowest averaged chromaticity residual that counts as weak evidence of the garment.

    A camera's sensor noise makes two frames of the same table differ almost everywhere;
    a coarse JPEG quantisation absorbs that noise, and the unchanged table's blocks then
    decode to the same pixels in both frames. There the residual is zero and says nothing
    about a block that the garment's shadow changed: that block is quantised anew, and a
    chroma DC step of a low quality (up to 2.6 levels per pixel in Cb and Cr at quality 40)
    shifts the whole block's tint by up to half a step, consistently across the blocks of
    a smooth shadow, so that averaging does not remove it. The floor is
    ``chroma_soft_delta`` plus ``jpeg_chroma_delta`` times the share of identical pixels.
    """
    identical = float((small == small_background).all(axis=-1).mean())
    return params.chroma_soft_delta + params.jpeg_chroma_delta * identical


def _grow_by_garment_colour(
    image: np.ndarray,
    residual: np.ndarray,
    garment: np.ndarray,
    source: np.ndarray,
    params: SegmentationParams,
) -> np.ndarray:
    """Add the pixels next to the garment whose colour is the garment's rather than the table's.

    A fold turned from the light is the fabric's colour, darker; a shadow is the table's,
    darker. So a pixel is garment when the nearby garment's chromaticity (``source``, the
    pixels changed for sure, averaged within a Gaussian of ``garment_colour_sigma``)
    scaled by the best gain explains it better than the table's does (the residual of
    :func:`_neutral_fit`), by ``garment_colour_margin`` times the residual's median over
    the image (mostly table: camera noise and JPEG). The pixels added carry the colour on
    for the next of ``garment_colour_rounds`` rounds.
    """
    d_table = np.linalg.norm(residual, axis=-1)
    margin = max(1.0, params.garment_colour_margin * float(np.median(d_table)))
    start = garment.copy()
    mean = np.maximum(image.mean(axis=-1, keepdims=True), 1.0)
    for _ in range(params.garment_colour_rounds):
        known = source | (garment & ~start)
        inner = cv2.erode(known.astype(np.uint8), _disk(1)).astype(np.float32)
        support = cv2.GaussianBlur(inner, (0, 0), params.garment_colour_sigma)
        chroma = cv2.GaussianBlur(
            image / mean * inner[..., None], (0, 0), params.garment_colour_sigma
        )
        colour = chroma / np.maximum(support, 1e-6)[..., None]
        k = (image * colour).sum(-1) / np.maximum((colour * colour).sum(-1), 1e-6)
        d_garment = np.linalg.norm(image - k[..., None] * colour, axis=-1)
        evidence = cv2.GaussianBlur((d_table - d_garment).astype(np.float32), (0, 0), 1.0)
        grow = ~garment & (support > 0.05) & (evidence > margin)
        if not grow.any():
            break
        garment = garment | grow
    return garment


def _neutral_fit(image: np.ndarray, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The neutral gain k (H, W) that best maps ``table`` onto ``image`` and the residual.

    A table channel at or above ``saturated`` is clipped: its true value is at least the
    one recorded, and the table's colour there is rebuilt (:func:`_unclipped_table`) from
    the chromaticity of the unclipped table around it, since one material under one light
    has one chromaticity wherever it is brighter or darker. The gain is then the least
    squares one over the three channels, and the residual is what no gain explains.
    """
    gain = (image * table).sum(-1) / np.maximum((table * table).sum(-1), 6.5)
    residual = image - gain[..., None] * table
    return gain.astype(np.float32), residual.astype(np.float32)


def _unclipped_table(table: np.ndarray, saturated: float) -> np.ndarray:
    """The table's RGB with its clipped channels (at or above ``saturated``) rebuilt.

    The chromaticity (RGB over its mean) of a clipped pixel is that of the bright
    unclipped table around it: the average, within a Gaussian of an eighth of the image,
    of the pixels with no clipped channel and every channel above ``0.6 * saturated``
    (table, not the dark or coloured objects on it), else the median of those over the
    image, else neutral. Its scale is the one that fits its unclipped channels, and at
    least the one that reaches every recorded clipped value (a clipped channel records a
    lower bound): a pixel with all three clipped becomes the dimmest table of that
    chromaticity consistent with what was recorded.
    """
    clipped = table >= saturated
    if not clipped.any():
        return table
    mean = np.maximum(table.mean(axis=-1, keepdims=True), 1.0)
    chroma = table / mean
    bright = (~clipped.any(axis=-1)) & (table.min(axis=-1) > 0.6 * saturated)
    if bright.any():
        fallback = np.median(chroma[bright], axis=0)
        sigma = max(table.shape[:2]) / 8.0
        weight = bright.astype(np.float32)
        support = cv2.GaussianBlur(weight, (0, 0), sigma)
        local = cv2.GaussianBlur(chroma * weight[..., None], (0, 0), sigma)
        local = local / np.maximum(support, 1e-6)[..., None]
        near = (support > 1e-3)[..., None]
        colour = np.where(near, local, fallback)
    else:
        colour = np.ones_like(table)
    free = ~clipped
    num = (table * colour * free).sum(-1)
    den = (colour * colour * free).sum(-1)
    scale = np.where(den > 0, num / np.maximum(den, 1e-6), 0.0)
    bound = np.where(clipped, table / np.maximum(colour, 1e-3), 0.0).max(axis=-1)
    scale = np.maximum(scale, bound)
    rebuilt = np.where(clipped, np.maximum(table, scale[..., None] * colour), table)
    return rebuilt.astype(np.float32)


def _blurred_rgb(rgb: np.ndarray, sigma: float) -> np.ndarray:
    """Float RGB (0..255) blurred with ``sigma`` (none at 0)."""
    image = rgb.astype(np.float32)
    return cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0 else image


def _padded_close(mask: np.ndarray, radius: int) -> np.ndarray:
    """Closing that does not glue the mask to the frame (padded with background)."""
    pad = radius + 1
    padded = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    return cv2.morphologyEx(padded, cv2.MORPH_CLOSE, _disk(radius))[pad:-pad, pad:-pad]


def _open_close(m: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """The opening and closing of :class:`SegmentationParams` on a 0/1 uint8 mask."""
    if params.open_radius > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(params.open_radius))
    if params.close_radius > 0:
        m = _padded_close(m, params.close_radius)
    return m


def _fill_changed_holes(
    garment: np.ndarray, differs: np.ndarray, max_hole_fraction: float, changed_fraction: float
) -> np.ndarray:
    """Fill the small holes, and the holes of any size mostly made of changed pixels."""
    background = (~garment).astype(np.uint8)
    padded = cv2.copyMakeBorder(background, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(padded, connectivity=4)
    inner = labels[1:-1, 1:-1]
    areas = stats[:, cv2.CC_STAT_AREA]
    changed = np.bincount(inner.ravel(), weights=differs.ravel().astype(np.float64), minlength=n)
    fill = (areas < max_hole_fraction * int(garment.sum())) | (
        changed >= changed_fraction * np.maximum(areas, 1)
    )
    fill[labels[0, 0]] = False  # the outside
    fill[0] = False  # label 0 is the garment itself
    return garment | fill[inner]


def _place_edge(garment: np.ndarray, change: np.ndarray, band: int, fraction: float) -> np.ndarray:
    """Decide the pixels within ``band`` of the outline by their share of the interior's change.

    A blurred step crosses half its height at the true edge; the interior's change is its
    average over the garment eroded by 3 px, within a Gaussian of 2 px around each pixel:
    the garment's rim next to the edge (a shaded fold at the outline changes the table
    less than the lit garment behind it), not the whole interior.
    """
    g = garment.astype(np.uint8)
    interior = cv2.erode(g, _disk(3)).astype(np.float32)
    support = cv2.GaussianBlur(interior, (0, 0), 2.0)
    level = cv2.GaussianBlur(change * interior, (0, 0), 2.0) / np.maximum(support, 1e-6)
    near = (cv2.dilate(g, _disk(band)) > 0) & (cv2.erode(g, _disk(band)) == 0) & (support > 1e-3)
    return np.where(near, change >= fraction * level, garment)


def _working_image(image: np.ndarray, params: SegmentationParams) -> tuple[np.ndarray, np.ndarray]:
    """The image at the working size (uint8 RGB) and its blurred float CIELAB (L 0..100)."""
    height, width = image.shape[:2]
    scale = min(1.0, params.work_size / max(height, width))
    if scale < 1.0:
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    rgb: np.ndarray = image.astype(np.float32) / 255.0
    if params.blur_sigma > 0:
        rgb = cv2.GaussianBlur(rgb, (0, 0), params.blur_sigma)
    return image, cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab)


def _refine_grabcut(
    rgb: np.ndarray,
    mask: np.ndarray,
    candidates: np.ndarray,
    distance: np.ndarray,
    params: SegmentationParams,
) -> np.ndarray:
    """GrabCut (colour mixtures + a smooth boundary) seeded by the colour-distance mask.

    Without a reference the table model is only as good as its quadratic surface; a light
    or printed shirt then comes out in fragments. GrabCut learns the garment's own colours
    from the mask and the table's from the rest of the frame: the mask's core is certain
    garment, its convex hull probable garment (the fabric between the found fragments of a
    light shirt), the pixels very close to the table surface and the frame certain table,
    the rest probable table. It runs at ``grabcut_size`` (its cost grows with the
    pixel count); on a band two pixels wide around its boundary the colour-distance
    decision at the working resolution is kept, which restores the finer edge.
    """
    height, width = mask.shape
    scale = min(1.0, params.grabcut_size / max(height, width))
    size = (max(1, round(width * scale)), max(1, round(height * scale)))

    def shrink(array: np.ndarray, interpolation: int = cv2.INTER_NEAREST) -> np.ndarray:
        return array if scale == 1.0 else cv2.resize(array, size, interpolation=interpolation)

    seed = shrink(mask.astype(np.uint8)).astype(bool)
    trimap = np.full(seed.shape, cv2.GC_PR_BGD, np.uint8)
    trimap[_convex_hull(seed, 1, seed.shape)] = cv2.GC_PR_FGD
    trimap[shrink(distance) < 0.5 * params.min_delta] = cv2.GC_BGD
    trimap[cv2.erode(seed.astype(np.uint8), _disk(3)).astype(bool)] = cv2.GC_FGD
    trimap[[0, -1], :] = cv2.GC_BGD
    trimap[:, [0, -1]] = cv2.GC_BGD
    if not np.isin(trimap, (cv2.GC_FGD, cv2.GC_PR_FGD)).any():
        return mask
    models = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's k-means start: the same image gives the same mask
    image = np.ascontiguousarray(shrink(rgb, cv2.INTER_AREA)[..., ::-1])
    no_rect = (0, 0, 0, 0)  # what OpenCV makes of None; GC_INIT_WITH_MASK does not read it
    cv2.grabCut(image, trimap, no_rect, *models, params.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
    refined: np.ndarray = np.isin(trimap, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.float32)
    if scale < 1.0:
        refined = cv2.resize(refined, (width, height), interpolation=cv2.INTER_LINEAR)
    refined = (refined > 0.5).astype(np.uint8)
    band = cv2.dilate(refined, _disk(2)) > cv2.erode(refined, _disk(2))
    # Opened like the seed, so that thin lines drawn on the table do not stick to the edge.
    edge = cv2.morphologyEx(candidates.astype(np.uint8), cv2.MORPH_OPEN, _disk(params.open_radius))
    refined = np.where(band, edge.astype(bool), refined.astype(bool)).astype(np.uint8)
    garment, _ = _main_components(refined, params.min_part_fraction)
    return _fill_small_holes(garment, params.max_hole_fraction)


def _threshold(values: np.ndarray, params: SegmentationParams) -> float:
    """Otsu's threshold of the distances, clipped to [min_delta, max_delta]."""
    # Otsu on a 0..2·max_delta histogram: larger distances are garment whatever the split.
    top = 2.0 * params.max_delta
    scaled = np.clip(values / top * 255.0, 0, 255).astype(np.uint8).reshape(-1, 1)
    otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return float(np.clip(otsu / 255.0 * top, params.min_delta, params.max_delta))


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _clean(candidates: np.ndarray, lab: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """Morphology, the component rule and the hole policy of :class:`SegmentationParams`.

    The garment lies on the table, clear of the frame, while floors, walls, arm shadows
    and objects at the table's far edge reach the frame. So the main component is the
    largest one clear of the frame. When every large candidate reaches the frame, the
    garment is usually joined to such a region along a table edge it lies close to; a
    marker watershed on the colour image then splits them: one marker is the thickest
    part of the candidates near the image centre, the other the frame and the table.
    """
    m: np.ndarray = candidates.astype(np.uint8)
    if params.open_radius > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(params.open_radius))
    if params.close_radius > 0:
        # Pad so that the closing does not glue the garment to the frame.
        r = params.close_radius
        m = cv2.copyMakeBorder(m, r, r, r, r, cv2.BORDER_CONSTANT, value=0)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(r))[r:-r, r:-r]
    garment, clear = _main_components(m, params.min_part_fraction)
    if not clear and garment.any():
        garment = _split_from_frame(m.astype(bool), lab)
    return _fill_small_holes(garment, params.max_hole_fraction)


def _split_from_frame(candidates: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """The part of ``candidates`` around its thickest central blob, cut from the frame."""
    height, width = candidates.shape
    thickness = cv2.distanceTransform(candidates.astype(np.uint8), cv2.DIST_L2, 5)
    ys, xs = np.mgrid[0:height, 0:width]
    # Centre prior: a wide wall strip at the top must not outweigh the garment in the middle.
    centrality = 1.0 - 2.0 * np.maximum(np.abs(xs / width - 0.5), np.abs(ys / height - 0.5))
    peak = np.unravel_index(np.argmax(thickness * centrality), thickness.shape)
    core = thickness >= 0.5 * thickness[peak]
    _, labels = cv2.connectedComponents(core.astype(np.uint8), connectivity=8)
    core = labels == labels[peak]
    markers = np.zeros((height, width), np.int32)
    markers[cv2.erode((~candidates).astype(np.uint8), _disk(1)).astype(bool)] = 2
    markers[[0, -1], :] = 2
    markers[:, [0, -1]] = 2
    markers[core] = 1
    scaled = np.clip(lab * np.array([2.55, 1.0, 1.0], np.float32) + [0, 128, 128], 0, 255)
    cv2.watershed(scaled.astype(np.uint8), markers)
    return (markers == 1) & candidates


def _main_components(mask: np.ndarray, min_part_fraction: float) -> tuple[np.ndarray, bool]:
    """The garment's components in ``mask`` and whether the main one is clear of the frame."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool), False
    height, width = mask.shape
    x, y, w, h, areas = (stats[:, i].copy() for i in range(5))
    touches_frame = (x == 0) | (y == 0) | (x + w == width) | (y + h == height)
    areas[0] = 0
    clear = np.where(touches_frame, 0, areas)
    is_clear = clear.max() >= min_part_fraction * areas.max()
    main = int(np.argmax(clear if is_clear else areas))
    keep = (clear >= min_part_fraction * areas[main]) & (clear > 0)
    keep[main] = True
    return keep[labels], bool(is_clear)


def _fill_small_holes(garment: np.ndarray, max_hole_fraction: float) -> np.ndarray:
    """Fill the holes (background not connected to the frame) below the size limit."""
    background = (~garment).astype(np.uint8)
    padded = cv2.copyMakeBorder(background, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(padded, connectivity=4)
    outside = labels[0, 0]
    limit = max_hole_fraction * int(garment.sum())
    small = stats[:, cv2.CC_STAT_AREA] < limit
    small[outside] = False
    small[0] = False  # label 0 is the garment itself
    filled = garment | small[labels[1:-1, 1:-1]]
    return filled


def _estimate_table(lab: np.ndarray, params: SegmentationParams) -> tuple[np.ndarray, np.ndarray]:
    """The table's colour surface (H, W, 3) and region (H, W) bool, from the image alone.

    A quadratic colour surface per Lab channel (uneven light, vignetting) is fitted by
    trimmed least squares to the ring between the central half of the image, where the
    garment lies, and a 5 % margin: each refit keeps the ``table_keep`` fraction of ring
    pixels closest to the current surface, so the garment's and the floor's pixels in the
    ring drop out. The surface is then refitted to every pixel of the image close to it
    (the table's large connected regions), which carries it under the garment's edges.
    The region is the convex hull of those table pixels (a table is convex, also in
    perspective): floors and walls beyond the table's edges are outside it.
    """
    height, width = lab.shape[:2]
    # The surface is smooth: fitting it on a grid of about 128 px is as good, at a fraction
    # of the cost.
    step = max(1, max(height, width) // 128)
    basis = _quadratic_basis(height, width)
    small, small_basis = lab[::step, ::step], basis[::step, ::step]
    ring = _ring(*small.shape[:2])
    coefficients = _fit_surface(small, ring, small_basis)
    for _ in range(params.table_iterations):
        surface = _surface(small_basis, coefficients)
        distance = shadow_tolerant_distance(small, surface, params)
        cut = np.quantile(distance[ring], params.table_keep)
        coefficients = _fit_surface(small, ring & (distance <= cut), small_basis)
    surface = _surface(small_basis, coefficients)
    near = shadow_tolerant_distance(small, surface, params) < params.table_delta
    table = _large_components(near, params.min_part_fraction)
    if table.sum() <= 6:
        return _surface(basis, coefficients), np.ones((height, width), bool)
    coefficients = _fit_surface(small, table, small_basis)
    return _surface(basis, coefficients), _convex_hull(table, step, (height, width))


def _ring(height: int, width: int) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width]
    u = np.abs(xs / max(width - 1, 1) - 0.5)
    v = np.abs(ys / max(height - 1, 1) - 0.5)
    outer = (u < 0.45) & (v < 0.45)
    inner = (u < 0.25) & (v < 0.25)
    return outer & ~inner


def _quadratic_basis(height: int, width: int) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    x = xs / max(width - 1, 1) - 0.5
    y = ys / max(height - 1, 1) - 0.5
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)


def _fit_surface(lab: np.ndarray, table: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Least-squares coefficients (6, 3) of a quadratic surface per Lab channel over ``table``."""
    a = basis[table].astype(np.float64)
    # Normal equations: 6 unknowns on coordinates in [-0.5, 0.5] are well conditioned, and
    # a 6×6 solve is far cheaper than an SVD of the whole design matrix.
    return np.linalg.solve(a.T @ a + 1e-6 * np.eye(6), a.T @ lab[table].astype(np.float64))


def _surface(basis: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    return (basis @ coefficients).astype(np.float32)


def _large_components(mask: np.ndarray, fraction: float) -> np.ndarray:
    """The components of ``mask`` of at least ``fraction`` of the largest one's area."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[:, cv2.CC_STAT_AREA].copy()
    areas[0] = 0
    return (areas >= fraction * areas.max())[labels] & (labels > 0)


def _convex_hull(mask: np.ndarray, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Convex hull of ``mask`` (sampled every ``step`` pixels) drawn at full ``shape``."""
    points = cv2.findNonZero(mask.astype(np.uint8)) * step
    region = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(region, cv2.convexHull(points), 1)
    return region.astype(bool)
