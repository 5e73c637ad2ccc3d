"""Ground truth of a rendered scene: visible seam segments, visible crossings, mask, coverage.

Every seam polyline of the mesh is sampled about once per pixel, projected with the
camera and tested against the render's buffers: a sample is visible when the pixel it
falls on shows the garment and that pixel's triangle touches the sample's seam edge or
lies within ``depth_tolerance_m`` of the sample's depth (so a seam under a fold, or on
the underside, is not visible). A sample on the silhouette that rounds just off the
garment is moved to the neighbouring garment pixel that passes the test. Runs of visible
samples are split at occlusions (a hidden stretch of at most ``bridge_px`` is bridged, as a
person draws one stroke over a thin fold), smoothed over ``smooth_px`` and each whole run is
simplified into straight segments within ``max_deviation_px`` (paper, Sec. IV-A: a curved
seam becomes several straight segments),
and every segment is split until its endpoints lie on the garment mask and the rest of it
within one pixel of the mask (a seam on the silhouette runs along the mask's edge, so
its chords graze the pixels just outside). Crossings (paper, Fig. 3b)
are visible when their vertex is; their box is the crossing's radius projected.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np

from robot_client.sim.mesh import GarmentMesh
from robot_client.sim.render import RenderResult
from sis_contract.geometry import SegmentLabel, rdp_keep

_NEIGHBOURS = np.array(
    [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]
)


@dataclass(frozen=True)
class CrossingLabel:
    """A visible seam crossing: centre and box size in pixels (docs/DATASET.md ``crossings``)."""

    type: str
    x: float
    y: float
    w: float
    h: float


@dataclass
class SceneLabels:
    segments: list[SegmentLabel]
    crossings: list[CrossingLabel]
    mask: np.ndarray  # (H, W) bool
    coverage_px: int


def _visible(
    mesh: GarmentMesh,
    render: RenderResult,
    uv: np.ndarray,
    depth: np.ndarray,
    edge_a: np.ndarray,
    edge_b: np.ndarray,
    depth_tolerance_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Visibility (S,) of samples at pixels ``uv`` (S, 2) with depths (S,) on edges (a, b).

    Returns the flags and the samples' pixel positions, snapped onto the garment pixel
    that passed the test when the sample's own pixel did not.
    """
    n = render.imgsz
    faces = np.asarray(mesh.faces)
    base = np.round(uv).astype(np.int64)
    visible = np.zeros(len(uv), bool)
    snapped = uv.copy()
    for dx, dy in _NEIGHBOURS:
        col, row = base[:, 0] + dx, base[:, 1] + dy
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n) & ~visible
        c, r = col[inside], row[inside]
        f = render.face_id[r, c]
        on = f >= 0
        fc = faces[np.where(on, f, 0)]
        touches = np.any(fc == edge_a[inside, None], axis=1) | np.any(
            fc == edge_b[inside, None], axis=1
        )
        near = np.abs(render.depth[r, c] - depth[inside]) <= depth_tolerance_m
        ok = on & (touches | near)
        idx = np.flatnonzero(inside)[ok]
        visible[idx] = True
        if dx or dy:
            snapped[idx] = np.stack([c[ok], r[ok]], axis=1)
    # A sample in the border pixel may lie up to half a pixel beyond its centre.
    return visible, np.clip(snapped, 0, n - 1)


def _bridge_gaps(visible: np.ndarray, gap: int) -> np.ndarray:
    """``visible`` with hidden runs of at most ``gap`` samples between visible ones filled.

    A seam crossing a thin fold, or flickering at a pixel's edge, stays one run, as a person
    labelling the photo would draw one stroke over it.
    """
    if gap <= 0 or not visible.any():
        return visible
    out = visible.copy()
    change = np.flatnonzero(np.diff(np.concatenate([[1], visible.astype(np.int8), [1]])))
    for start, stop in zip(change[::2], change[1::2], strict=True):
        if start > 0 and stop < len(visible) and stop - start <= gap:
            out[start:stop] = True
    return out


def _smooth_run(points: np.ndarray, window: int, mask: np.ndarray) -> np.ndarray:
    """A run's samples averaged over ``2·window + 1`` neighbours; the ends stay where they are.

    The samples snap to whole pixels along the silhouette; smoothing that staircase lets the
    simplification follow the seam's course rather than its pixel steps. A sample whose
    average falls off the garment ``mask`` keeps its own position.
    """
    if window <= 0 or len(points) < 3:
        return points
    k = min(window, (len(points) - 1) // 2)
    padded = np.concatenate([np.repeat(points[:1], k, 0), points, np.repeat(points[-1:], k, 0)])
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    out = np.stack([np.convolve(padded[:, d], kernel, mode="valid") for d in range(2)], axis=1)
    out[0], out[-1] = points[0], points[-1]
    n = mask.shape[0]
    r = np.clip(np.round(out).astype(np.int64), 0, n - 1)
    off = ~mask[r[:, 1], r[:, 0]]
    out[off] = points[off]
    return out


def _on_mask(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether every pixel the straight line a–b passes through is on ``mask`` (grown)."""
    n = max(2, int(np.ceil(4 * np.hypot(*(b - a)))) + 1)  # four samples a pixel
    t = np.linspace(0, 1, n)[:, None]
    p = np.round(a + (b - a) * t).astype(np.int64)
    return bool(np.all(mask[p[:, 1], p[:, 0]]))


def _segments_of_run(
    points: np.ndarray, mask: np.ndarray, max_deviation: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Straight segments of one run of visible samples, each lying on the mask."""
    keep = np.flatnonzero(rdp_keep(points, max_deviation)).tolist()
    out = []
    for i, j in itertools.pairwise(keep):
        stack = [(i, j)]
        while stack:
            a, b = stack.pop()
            if _on_mask(mask, points[a], points[b]):
                out.append((points[a], points[b]))
            elif b - a > 1:  # a chord across a concave bit of the silhouette: split it
                m = (a + b) // 2
                stack += [(m, b), (a, m)]
    return out


def scene_labels(
    mesh: GarmentMesh,
    positions: np.ndarray,
    render: RenderResult,
    max_deviation_px: float = 3.0,
    min_length_px: float = 6.0,
    depth_tolerance_m: float = 0.004,
    bridge_px: float = 4.0,
    smooth_px: float = 3.0,
) -> SceneLabels:
    """The labels of one render (see the module docstring); lengths scale with the render.

    ``max_deviation_px``, ``min_length_px``, ``bridge_px`` and ``smooth_px`` are given for a
    640² image and scaled with ``render.imgsz``, so 640² and 1280² renders of a scene are
    labelled alike. ``bridge_px = smooth_px = 0`` with a 2 px deviation and a 4 px minimum
    length is the earlier piecewise labelling (kept for ``bench/label_lengths.py``).
    """
    positions = np.asarray(positions, dtype=float)
    scale = render.imgsz / 640
    max_dev, min_len = max_deviation_px * scale, min_length_px * scale
    bridge, smooth = round(bridge_px * scale), round(smooth_px * scale)
    camera, n = render.camera, render.imgsz
    # A chord between two garment pixels may round one pixel off, to a 4-neighbour.
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near_mask = cv2.dilate(render.mask.astype(np.uint8), cross) > 0
    segments: list[SegmentLabel] = []
    for seam in mesh.seams:
        v = np.asarray(seam.vertices)
        if len(v) < 2:
            continue
        p = positions[v]
        uv_v, _ = camera.project(p, n)
        per_edge = np.maximum(1, np.ceil(np.linalg.norm(np.diff(uv_v, axis=0), axis=1)).astype(int))
        edge = np.repeat(np.arange(len(v) - 1), per_edge)
        t = np.concatenate([np.arange(k) / k for k in per_edge])
        edge = np.append(edge, len(v) - 2)
        t = np.append(t, 1.0)
        samples = p[edge] + (p[edge + 1] - p[edge]) * t[:, None]
        uv, depth = camera.project(samples, n)
        visible, snapped = _visible(
            mesh, render, uv, depth, v[edge], v[edge + 1], depth_tolerance_m
        )
        visible = _bridge_gaps(visible, bridge)
        # Runs of consecutive visible samples: an occlusion (or the image border) splits them.
        change = np.flatnonzero(np.diff(np.concatenate([[0], visible.astype(np.int8), [0]])))
        for start, stop in zip(change[::2], change[1::2], strict=True):
            if stop - start < 2:
                continue
            run = _smooth_run(snapped[start:stop], smooth, render.mask)
            for a, b in _segments_of_run(run, near_mask, max_dev):
                if np.hypot(*(b - a)) >= min_len:
                    segments.append(SegmentLabel(seam.type, *map(float, (*a, *b))))
    crossings: list[CrossingLabel] = []
    for crossing in mesh.crossings:
        p = positions[[crossing.vertex]]
        uv, depth = camera.project(p, n)
        vertex = np.array([crossing.vertex])
        visible, snapped = _visible(mesh, render, uv, depth, vertex, vertex, depth_tolerance_m)
        if not visible[0]:
            continue
        x, y = snapped[0]
        size = 2 * crossing.radius_m * camera.focal_px(n) / depth[0]
        # Shrink the box about its centre so that it stays inside the image.
        w = min(size, 2 * (x + 0.5), 2 * (n - 0.5 - x))
        h = min(size, 2 * (y + 0.5), 2 * (n - 0.5 - y))
        crossings.append(CrossingLabel(crossing.type, float(x), float(y), float(w), float(h)))
    return SceneLabels(
        segments=segments,
        crossings=crossings,
        mask=render.mask,
        coverage_px=int(render.mask.sum()),
    )
