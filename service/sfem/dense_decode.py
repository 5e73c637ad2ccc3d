"""Decoding the dense SFEM maps (``dense.py``) into segments and crossings; numpy only.

Seam maps → segments: each pixel of the output grid takes the seam type of its most
probable map when that probability reaches the threshold; each type's mask is thinned to
a one-pixel skeleton (``skimage.morphology.skeletonize``), the skeleton is traced into
polylines between its ends and junctions, and every polyline is simplified into straight
pieces within ``max_deviation_px`` (``geometry.simplify_polyline``, Ramer–Douglas–Peucker).
A piece's confidence is the mean probability of its type along it. Coordinates leave
here in model-input pixels (cell centres: ``(i + 0.5) · stride``).

Crossing heatmaps → crossings: 3×3 peaks above the threshold, most confident first, as
CenterNet decodes (no NMS).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter

from service.sfem.geometry import SegmentLabel, simplify_polyline

# 8-neighbourhood offsets (dy, dx)
_STEPS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def trace_skeleton(skeleton: np.ndarray) -> list[np.ndarray]:
    """Polylines (K, 2) of ``x, y`` grid points covering a thin (8-connected) skeleton.

    Paths run between end points (one neighbour) and junctions (three or more); a closed
    loop with neither is cut at one of its pixels. Every skeleton edge is walked once.
    """
    sk = np.asarray(skeleton, dtype=bool)
    ys, xs = np.nonzero(sk)
    if len(ys) == 0:
        return []
    h, w = sk.shape
    on = set(zip(ys.tolist(), xs.tolist(), strict=True))

    def neighbours(p: tuple[int, int]) -> list[tuple[int, int]]:
        # A diagonal step is dropped where a path through a shared 4-neighbour exists, so a
        # staircase or a corner is a chain, not a triangle of false junctions.
        y, x = p
        return [
            (y + dy, x + dx)
            for dy, dx in _STEPS
            if 0 <= y + dy < h
            and 0 <= x + dx < w
            and (y + dy, x + dx) in on
            and not (dy and dx and ((y + dy, x) in on or (y, x + dx) in on))
        ]

    degree = {p: len(neighbours(p)) for p in on}
    nodes = {p for p, d in degree.items() if d != 2}
    used: set[frozenset] = set()
    paths: list[np.ndarray] = []

    def walk(start: tuple[int, int], nxt: tuple[int, int]) -> list[tuple[int, int]]:
        path = [start, nxt]
        used.add(frozenset((start, nxt)))
        prev, cur = start, nxt
        while cur not in nodes:
            step = [q for q in neighbours(cur) if q != prev and frozenset((cur, q)) not in used]
            if not step:
                break
            prev, cur = cur, step[0]
            used.add(frozenset((prev, cur)))
            path.append(cur)
            if cur == start:
                break
        return path

    for node in sorted(nodes):
        if degree[node] == 0:
            continue
        for q in neighbours(node):
            if frozenset((node, q)) not in used:
                paths.append(np.array([(x, y) for y, x in walk(node, q)], dtype=np.float64))
    # Loops with no node: start anywhere on them.
    for p in sorted(on):
        for q in neighbours(p):
            if frozenset((p, q)) not in used:
                paths.append(np.array([(x, y) for y, x in walk(p, q)], dtype=np.float64))
    return paths


def decode_seams(
    prob: np.ndarray,
    types: list[str] | tuple[str, ...],
    stride: int,
    threshold: float,
    max_deviation_px: float,
    min_length_px: float,
) -> list[tuple[SegmentLabel, float]]:
    """(T, H, W) seam probabilities → (segment in input pixels, confidence), best first."""
    from skimage.morphology import skeletonize

    prob = np.asarray(prob, dtype=np.float64)
    if prob.ndim != 3 or prob.shape[0] != len(types):
        raise ValueError(f"seam maps must be ({len(types)}, H, W), got {prob.shape}")
    best = prob.argmax(axis=0)
    peak = prob.max(axis=0)
    out: list[tuple[SegmentLabel, float]] = []
    for t, name in enumerate(types):
        mask = (best == t) & (peak >= threshold)
        if mask.sum() < 2:
            continue
        skeleton = skeletonize(mask)
        for path in trace_skeleton(skeleton):
            if len(path) < 2:
                continue
            pixels = (path + 0.5) * stride
            for x1, y1, x2, y2 in simplify_polyline(pixels, max_deviation_px):
                if np.hypot(x2 - x1, y2 - y1) < min_length_px:
                    continue
                n = max(2, int(np.hypot(x2 - x1, y2 - y1) / stride) + 1)
                cx = np.clip(
                    ((np.linspace(x1, x2, n)) / stride - 0.5).round().astype(int),
                    0,
                    prob.shape[2] - 1,
                )
                cy = np.clip(
                    ((np.linspace(y1, y2, n)) / stride - 0.5).round().astype(int),
                    0,
                    prob.shape[1] - 1,
                )
                score = float(prob[t, cy, cx].mean())
                out.append((SegmentLabel(name, x1, y1, x2, y2), score))
    out.sort(key=lambda item: -item[1])
    return out


def decode_crossings(
    heat_logits: np.ndarray, stride: int, threshold: float, box_px: float, top_k: int = 30
) -> np.ndarray:
    """(C, H, W) crossing logits → (K, 6) rows ``cls, score, cx, cy, w, h`` in input pixels."""
    heat = sigmoid(heat_logits)
    if heat.ndim != 3:
        raise ValueError(f"crossing maps must be (C, H, W), got {heat.shape}")
    peaks = heat == maximum_filter(heat, size=(1, 3, 3), mode="constant", cval=0.0)
    scores = np.where(peaks & (heat >= threshold), heat, 0.0)
    flat = scores.ravel()
    k = min(top_k, int(np.count_nonzero(flat)))
    if k == 0:
        return np.zeros((0, 6))
    best = np.argpartition(-flat, k - 1)[:k]
    best = best[np.argsort(-flat[best], kind="stable")]
    cls, ys, xs = np.unravel_index(best, heat.shape)
    # Sub-cell position: the probability-weighted centre of the 3×3 neighbourhood.
    fx, fy = [], []
    for c, y, x in zip(cls, ys, xs, strict=True):
        y0, y1 = max(0, y - 1), min(heat.shape[1], y + 2)
        x0, x1 = max(0, x - 1), min(heat.shape[2], x + 2)
        patch = heat[c, y0:y1, x0:x1]
        gy, gx = np.mgrid[y0:y1, x0:x1]
        total = patch.sum()
        fx.append((patch * gx).sum() / total)
        fy.append((patch * gy).sum() / total)
    return np.stack(
        [
            cls.astype(np.float64),
            flat[best],
            (np.array(fx) + 0.5) * stride,
            (np.array(fy) + 0.5) * stride,
            np.full(k, box_px),
            np.full(k, box_px),
        ],
        axis=1,
    )
