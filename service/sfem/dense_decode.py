"""Decoding the dense SFEM maps (``dense.py``) into segments and crossings; numpy only.

Seam maps → segments: each cell of the output grid takes the seam type of its most
probable map when that probability reaches the threshold; the mask of all such cells is
thinned to one skeleton (``skimage.morphology.skeletonize``) and traced into polylines
between its ends and junctions; each polyline is moved onto the ridge of the maps
(``ridge_offsets``, sub-cell), cut where its cells' type changes (``split_by_type``) and
simplified into straight pieces within ``max_deviation_px`` (``geometry.simplify_polyline``,
Ramer–Douglas–Peucker). A piece's confidence is the mean probability of its type along it.
Coordinates leave here in model-input pixels (cell centres: ``(i + 0.5) · stride``).

Crossing heatmaps → crossings: 3×3 peaks above the threshold, most confident first, as
CenterNet decodes (no NMS).

Garment map → gate (``gate_by_garment``): a model with a garment head keeps only the
segments that lie mostly on the garment and the crossings on or next to it. The cell holds
one garment, so the gate is the map's largest connected region (and any other at least
``garment.GATE_MIN_PART`` of its size within ``garment.GATE_JOIN_CELLS`` of it: a sleeve
cut off by a fold), widened by
``GATE_DILATION_CELLS``, since crossings sit on the garment's outline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from service.sfem.garment import GATE_DILATION_CELLS, garment_regions
from service.sfem.geometry import SegmentLabel, simplify_polyline

GATE_ON_FRACTION = 0.5  # share of a segment's points that must lie on the garment

# 8-neighbourhood offsets (dy, dx)
_STEPS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class Detection:
    """One decoded crossing: class index, confidence, centre and box size in pixels."""

    cls: int
    score: float
    cx: float
    cy: float
    w: float
    h: float


def detections_from_rows(rows: np.ndarray) -> list[Detection]:
    """(K, 6) decoded rows ``cls, score, cx, cy, w, h`` → ``Detection`` objects."""
    return [Detection(int(r[0]), *(float(v) for v in r[1:6])) for r in rows]


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def linspace_many(starts: np.ndarray, stops: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``np.linspace(start, stop, n)`` of every (start, stop, n ≥ 2), concatenated: the same
    float64 operations as numpy's own, element by element, so the very same values."""
    starts = np.asarray(starts, dtype=np.float64)
    stops = np.asarray(stops, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.int64)
    ends = np.cumsum(counts)
    delta = np.repeat(stops - starts, counts)
    div = np.repeat((counts - 1).astype(np.float64), counts)
    step = delta / div
    i = (np.arange(int(ends[-1]) if len(ends) else 0) - np.repeat(ends - counts, counts)).astype(
        np.float64
    )
    # numpy: y = i · step, or (i / div) · delta where the step is 0; then + start; the last = stop
    y = np.where(step == 0, i / div * delta, i * step) + np.repeat(starts, counts)
    y[ends - 1] = stops
    return y


MIN_TYPE_RUN_CELLS = 3  # a seam changes type along a path only for this many cells or more


def ridge_offsets(peak: np.ndarray) -> np.ndarray:
    """(2, H, W) sub-cell offsets (dx, dy) of each cell to the probability-weighted centre of
    its 3×3 neighbourhood in ``peak`` (H, W), the border repeated outwards.

    The skeleton of a seam two or three cells wide keeps one of its cells, so a traced path
    lies up to a cell (``stride`` input pixels) off the line the map is centred on; adding
    these offsets to its cells moves it onto the ridge.
    """
    padded = np.pad(np.asarray(peak, dtype=np.float64), 1, mode="edge")
    h, w = peak.shape
    total = np.zeros((h, w))
    sx = np.zeros((h, w))
    sy = np.zeros((h, w))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            v = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            total += v
            sx += v * dx
            sy += v * dy
    total = np.maximum(total, 1e-12)
    return np.stack([sx / total, sy / total])


def trace_skeleton(skeleton: np.ndarray) -> list[np.ndarray]:
    """Polylines (K, 2) of ``x, y`` grid points covering a thin (8-connected) skeleton.

    Paths run between end points (one neighbour) and junctions (three or more); a closed
    loop with neither is cut at one of its pixels. Every skeleton edge is walked once.
    The neighbourhoods are computed with array operations; only the walk is a loop.
    """
    sk = np.asarray(skeleton, dtype=bool)
    ys, xs = np.nonzero(sk)  # row-major: pixels in (y, x) order
    n = len(ys)
    if n == 0:
        return []
    h, w = sk.shape
    index = np.full((h + 2, w + 2), -1, dtype=np.int64)
    index[ys + 1, xs + 1] = np.arange(n)
    # A diagonal step is dropped where a path through a shared 4-neighbour exists, so a
    # staircase or a corner is a chain, not a triangle of false junctions.
    columns = []
    for dy, dx in _STEPS:
        q = index[ys + 1 + dy, xs + 1 + dx]
        if dy and dx:
            q = np.where(
                (index[ys + 1 + dy, xs + 1] >= 0) | (index[ys + 1, xs + 1 + dx] >= 0), -1, q
            )
        columns.append(q)
    table = np.stack(columns, axis=1)
    neighbours = [row[row >= 0].tolist() for row in table]
    degree = (table >= 0).sum(axis=1)
    is_node = degree != 2
    used: set[tuple[int, int]] = set()
    paths: list[np.ndarray] = []

    def edge(a: int, b: int) -> tuple[int, int]:
        return (a, b) if a < b else (b, a)

    def walk(start: int, nxt: int) -> list[int]:
        path = [start, nxt]
        used.add(edge(start, nxt))
        prev, cur = start, nxt
        while not is_node[cur]:
            step = [q for q in neighbours[cur] if q != prev and edge(cur, q) not in used]
            if not step:
                break
            prev, cur = cur, step[0]
            used.add(edge(prev, cur))
            path.append(cur)
            if cur == start:
                break
        return path

    def as_xy(path: list[int]) -> np.ndarray:
        return np.stack([xs[path], ys[path]], axis=1).astype(np.float64)

    for node in np.flatnonzero(is_node & (degree > 0)).tolist():
        for q in neighbours[node]:
            if edge(node, q) not in used:
                paths.append(as_xy(walk(node, q)))
    # Loops with no node: start anywhere on them.
    for p in range(n):
        for q in neighbours[p]:
            if edge(p, q) not in used:
                paths.append(as_xy(walk(p, q)))
    return paths


def split_by_type(
    path: np.ndarray, cell_types: np.ndarray, min_run: int
) -> list[tuple[int, np.ndarray]]:
    """Cut a path (K, 2) into runs of one type: (type, sub-path), in order along it.

    ``cell_types`` (K,) is each point's type; a run shorter than ``min_run`` points is taken
    into the run before it (the first into the one after it), so a cell or two of another
    type along a seam does not cut it. Consecutive runs share their joining point, so the
    pieces stay connected."""
    types = np.asarray(cell_types).astype(int)
    change = np.flatnonzero(np.diff(types)) + 1
    starts = [0, *change.tolist()]
    ends = [*change.tolist(), len(types)]
    runs = [[int(types[a]), a, b] for a, b in zip(starts, ends, strict=True)]
    while len(runs) > 1:
        short = [i for i, (_, a, b) in enumerate(runs) if b - a < min_run]
        if not short:
            break
        i = short[0]
        into = i - 1 if i > 0 else 1
        lo, hi = min(runs[i][1], runs[into][1]), max(runs[i][2], runs[into][2])
        runs[into] = [runs[into][0], lo, hi]
        del runs[i]
        # Neighbours of one type that now touch are one run.
        merged = [runs[0]]
        for t, a, b in runs[1:]:
            if t == merged[-1][0]:
                merged[-1][2] = b
            else:
                merged.append([t, a, b])
        runs = merged
    return [(t, path[a : min(b + 1, len(path))]) for t, a, b in runs]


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
    h, w = prob.shape[1:]
    pieces: list[tuple[int, float, float, float, float]] = []  # (type, x1, y1, x2, y2)
    # One skeleton of every cell that is seam of some type, so that a seam whose cells
    # change their most probable type does not break into fragments; each traced path is
    # then cut where the type changes for a run of ``MIN_TYPE_RUN_CELLS``.
    mask = peak >= threshold
    if mask.sum() >= 2:
        offsets = ridge_offsets(peak)
        for path in trace_skeleton(skeletonize(mask)):
            if len(path) < 2:
                continue
            cx, cy = path[:, 0].astype(int), path[:, 1].astype(int)
            cell_types = best[cy, cx]
            ridge = path + offsets[:, cy, cx].T
            for t, run in split_by_type(ridge, cell_types, MIN_TYPE_RUN_CELLS):
                pixels = (run + 0.5) * stride
                pieces.extend((t, *ends) for ends in simplify_polyline(pixels, max_deviation_px))
    if not pieces:
        return []
    # All pieces at once: a piece's confidence is the mean of its type's probability at n
    # evenly spaced points along it (n from its length), each rounded to its grid cell.
    ts, x1, y1, x2, y2 = (np.array(column) for column in zip(*pieces, strict=True))
    length = np.hypot(x2 - x1, y2 - y1)
    keep = ~(length < min_length_px)
    ts, x1, y1, x2, y2, length = (a[keep] for a in (ts, x1, y1, x2, y2, length))
    counts = np.maximum(2, (length / stride).astype(np.int64) + 1)
    cx = np.clip((linspace_many(x1, x2, counts) / stride - 0.5).round().astype(int), 0, w - 1)
    cy = np.clip((linspace_many(y1, y2, counts) / stride - 0.5).round().astype(int), 0, h - 1)
    values = prob[np.repeat(ts, counts), cy, cx]
    ends = np.cumsum(counts).tolist()
    out = [
        (SegmentLabel(types[t], a, b, c, d), float(values[end - n : end].mean()))
        for t, a, b, c, d, n, end in zip(
            ts.tolist(),
            x1.tolist(),
            y1.tolist(),
            x2.tolist(),
            y2.tolist(),
            counts.tolist(),
            ends,
            strict=True,
        )
    ]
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


def garment_gate_map(garment_logits: np.ndarray, threshold: float) -> np.ndarray:
    """(h, w) bool: the garment regions (``garment.garment_regions``) of the map (1, h, w)
    or (h, w) above ``threshold``, widened by ``GATE_DILATION_CELLS``."""
    logits = np.asarray(garment_logits)
    return widen_gate(garment_regions(sigmoid(logits.reshape(logits.shape[-2:])), threshold))


def widen_gate(regions: np.ndarray) -> np.ndarray:
    """The garment regions (h, w) widened by ``GATE_DILATION_CELLS``: the gate."""
    size = 2 * GATE_DILATION_CELLS + 1
    return maximum_filter(regions.astype(np.uint8), size=size, mode="nearest") > 0


def gate_by_garment(
    segments: list[tuple[SegmentLabel, float]],
    rows: np.ndarray,
    gate: np.ndarray,
    stride: int,
) -> tuple[list[tuple[SegmentLabel, float]], np.ndarray]:
    """The segments and crossing rows (input pixels) that lie on the ``gate`` (h, w) map."""
    h, w = gate.shape

    def on(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        cx = np.clip((np.asarray(xs) / stride - 0.5).round().astype(int), 0, w - 1)
        cy = np.clip((np.asarray(ys) / stride - 0.5).round().astype(int), 0, h - 1)
        return gate[cy, cx]

    kept = []
    if segments:  # the share of n evenly spaced points on the gate, n from the length
        x1, y1, x2, y2 = np.array([(seg.x1, seg.y1, seg.x2, seg.y2) for seg, _ in segments]).T
        counts = np.maximum(2, (np.hypot(x2 - x1, y2 - y1) / stride).astype(np.int64) + 1)
        inside = on(linspace_many(x1, x2, counts), linspace_many(y1, y2, counts))
        starts = np.cumsum(counts) - counts
        share = np.add.reduceat(inside.astype(np.int64), starts) / counts
        kept = [item for item, ok in zip(segments, share >= GATE_ON_FRACTION, strict=True) if ok]
    rows = np.asarray(rows).reshape(-1, 6)
    if len(rows):
        rows = rows[on(rows[:, 2], rows[:, 3])]
    return kept, rows


@dataclass(frozen=True)
class Decoding:
    """What decoding needs of a model's card (``dense.DenseModelCard``)."""

    seam_types: tuple[str, ...]
    stride: int
    seam_threshold: float
    crossing_threshold: float
    max_deviation_px: float
    min_segment_px: float
    crossing_box_px: float
    garment_threshold: float

    @classmethod
    def of(cls, card) -> Decoding:
        return cls(
            tuple(card.seam_types),
            card.config.stride,
            card.seam_threshold,
            card.crossing_threshold,
            card.max_deviation_px,
            card.min_segment_px,
            card.crossing_box_px,
            card.garment_threshold,
        )


def decode_maps(
    seams: np.ndarray | None,
    crossings: np.ndarray | None,
    garment: np.ndarray | None,
    decoding: Decoding,
) -> tuple[list[tuple[SegmentLabel, float]], np.ndarray, np.ndarray | None]:
    """One image's raw logits → segments, crossing rows (model-input pixels) and the gate.

    ``seams`` (T, h, w), ``crossings`` (C, h, w) and ``garment`` (1, h, w) are the network's
    logits; a head left out (None, or no channels) decodes to nothing. With a garment map
    the segments and crossings are gated by it (``gate_by_garment``); the gate is returned,
    None without one. The service, the validation and the threshold sweep all decode here.
    """
    decoded = decode_all(seams, crossings, garment, decoding)
    return decoded.segments, decoded.rows, decoded.gate


@dataclass
class Decoded:
    """``decode_maps``'s results, and the probabilities and regions computed on the way."""

    segments: list[tuple[SegmentLabel, float]]
    rows: np.ndarray
    gate: np.ndarray | None  # (h, w) bool; None without a garment map
    seam_prob: np.ndarray | None  # (T, h, w); None without seam maps
    garment_prob: np.ndarray | None  # (h, w)
    garment_regions: np.ndarray | None  # (h, w) bool: the gate before its widening


def decode_all(
    seams: np.ndarray | None,
    crossings: np.ndarray | None,
    garment: np.ndarray | None,
    decoding: Decoding,
) -> Decoded:
    """``decode_maps``, keeping the seam and garment probabilities and the garment regions
    (at ``decoding.garment_threshold``), so that a caller needs not compute them again."""
    d = decoding
    seam_prob = sigmoid(seams) if seams is not None and len(seams) else None
    segs = (
        decode_seams(
            seam_prob,
            list(d.seam_types),
            d.stride,
            d.seam_threshold,
            d.max_deviation_px,
            d.min_segment_px,
        )
        if seam_prob is not None
        else []
    )
    rows = (
        decode_crossings(crossings, d.stride, d.crossing_threshold, d.crossing_box_px)
        if crossings is not None and len(crossings)
        else np.zeros((0, 6))
    )
    gate = garment_prob = regions = None
    if garment is not None:
        logits = np.asarray(garment)
        garment_prob = sigmoid(logits.reshape(logits.shape[-2:]))
        regions = garment_regions(garment_prob, d.garment_threshold)
        gate = widen_gate(regions)
        segs, rows = gate_by_garment(segs, rows, gate, d.stride)
    return Decoded(segs, rows, gate, seam_prob, garment_prob, regions)
