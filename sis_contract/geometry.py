"""The labelled seam segment and the simplification of a curved seam into straight ones.

A seam line segment f^SL = [j, x1, y1, x2, y2] (paper, Sec. IV-A) is a seam type and two
endpoints in continuous image coordinates (origin at the top-left corner, x right, y
down). The simulator's ground truth, the dataset files and the service's detectors all
speak in these; a curved seam becomes straight segments by Ramer–Douglas–Peucker.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from sis_contract.vocabulary import SEAM_TYPES


@dataclass(frozen=True)
class SegmentLabel:
    """A straight seam line segment f^SL of seam type ``type`` between two endpoints.

    The type must be one of ``SEAM_TYPES`` and the coordinates finite; numpy scalars are
    stored as plain floats so that labels compare and serialise alike.
    """

    type: str
    x1: float
    y1: float
    x2: float
    y2: float

    def __post_init__(self) -> None:
        if self.type not in SEAM_TYPES:
            raise ValueError(
                f"unknown seam type {self.type!r}; expected one of {', '.join(SEAM_TYPES)}"
            )
        for name in ("x1", "y1", "x2", "y2"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"segment coordinate {name} must be finite, got {value}")
            object.__setattr__(self, name, value)

    @property
    def length(self) -> float:
        return math.hypot(self.x2 - self.x1, self.y2 - self.y1)


def distance_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The distance of each of ``points`` (N, 2) to the segment a–b (a point when a = b)."""
    ab = b - a
    length_sq = float(ab @ ab)
    if length_sq == 0.0:
        return np.linalg.norm(points - a, axis=1)
    t = np.clip((points - a) @ ab / length_sq, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def rdp_keep(points: np.ndarray, max_deviation: float) -> np.ndarray:
    """Ramer–Douglas–Peucker: which of ``points`` (N, 2) a simplified polyline keeps.

    The end vertices are kept, and the polyline is split recursively at the vertex
    farthest from the chord while that distance exceeds ``max_deviation``; every vertex
    then lies within ``max_deviation`` of the kept chord that replaces it. The distance is
    to the chord segment rather than its line, so a closed polyline (first vertex repeated
    at the end) and a hairpin are handled.
    """
    pts = np.asarray(points, dtype=float)
    keep = np.zeros(len(pts), dtype=bool)
    if len(pts) == 0:
        return keep
    keep[0] = keep[-1] = True
    stack = [(0, len(pts) - 1)]  # explicit stack: long seams would exceed Python's recursion
    while stack:
        start, end = stack.pop()
        if end - start < 2:
            continue
        distances = distance_to_segment(pts[start + 1 : end], pts[start], pts[end])
        farthest = int(np.argmax(distances))
        if distances[farthest] > max_deviation:
            split = start + 1 + farthest
            keep[split] = True
            stack.append((start, split))
            stack.append((split, end))
    return keep


def simplify_polyline(
    points: np.ndarray, max_deviation_px: float
) -> list[tuple[float, float, float, float]]:
    """Straight segments (x1, y1, x2, y2) following a polyline within a maximum deviation.

    ``rdp_keep`` over the polyline with repeated consecutive vertices dropped; fewer than
    two distinct vertices give no segment.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"polyline points must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("polyline points must be finite")
    if not max_deviation_px >= 0:
        raise ValueError(f"max_deviation_px must be non-negative, got {max_deviation_px}")
    if len(pts) > 1:
        repeated = np.all(pts[1:] == pts[:-1], axis=1)
        pts = pts[np.concatenate([[True], ~repeated])]
    if len(pts) < 2:
        return []
    kept = pts[rdp_keep(pts, max_deviation_px)]
    return [
        (float(a[0]), float(a[1]), float(b[0]), float(b[1])) for a, b in itertools.pairwise(kept)
    ]
