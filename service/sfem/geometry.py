"""Seam segment geometry: Algorithm 1 of the paper, its inverse, and recategorisation.

A seam line segment f^SL = [j, x1, y1, x2, y2] (seam type j, two endpoints in pixels) is
turned into the SLE's oriented box f^S = [s_ij, x, y, ŵ, ĥ] by Algorithm 1 (paper,
Sec. IV-A). The orientation subclass is never stored: a geometric augmentation moves the
endpoints (flips, 90° turns, arbitrary affine maps) and the box and class are recomputed
from the moved endpoints with ``segment_to_box``, which is the paper's "recategorization".
A curved seam becomes straight segments with Ramer–Douglas–Peucker simplification.
The segment itself and the simplification are the contract's (``sis_contract.geometry``).

Coordinates are continuous image coordinates: origin at the top-left corner of the
image, x to the right, y DOWN, pixel (col i, row j) covering [i, i+1) × [j, j+1), so an
image of width W spans x in [0, W]. Because y points down, an "up-diagonal" segment runs
from bottom-left to top-right as the image is displayed (x grows while y shrinks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from service.sfem.vocabulary import sle_class, split_sle_class
from sis_contract.geometry import SegmentLabel, simplify_polyline


@dataclass(frozen=True)
class OrientedBox:
    """The SLE's detection target f^S: class s_ij, box centre (cx, cy) and size (ŵ, ĥ)."""

    cls: int
    cx: float
    cy: float
    w: float
    h: float

    def __post_init__(self) -> None:
        split_sle_class(self.cls)  # raises on a class outside 0..15
        object.__setattr__(self, "cls", int(self.cls))
        for name, field in (("cx", self.cx), ("cy", self.cy), ("w", self.w), ("h", self.h)):
            value = float(field)
            if not math.isfinite(value):
                raise ValueError(f"box field {name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.w < 0 or self.h < 0:
            raise ValueError(f"box size must be non-negative, got w={self.w}, h={self.h}")

    @property
    def type(self) -> str:
        return split_sle_class(self.cls)[0]

    @property
    def orientation(self) -> str:
        return split_sle_class(self.cls)[1]


def segment_to_box(seg: SegmentLabel, lambda_thres: float) -> OrientedBox | None:
    """Algorithm 1 (paper, Sec. IV-A): bounding-box-based categorisation of a segment.

    The two endpoints are the diagonal vertices of the box (centre x, y; sides w, h).
    Then, with λ = ``lambda_thres``:

    - w < λ and h < λ: the label is dropped (``None``);
    - w < λ, h ≥ λ: vertical, ŵ = int(h/2), ĥ = h;
    - w ≥ λ, h < λ: horizontal, ŵ = w, ĥ = int(w/2);
    - otherwise (both sides ≥ λ): up-diagonal when (x1 < x2 and y1 > y2) or
      (x1 > x2 and y1 < y2), else down-diagonal; ŵ = w, ĥ = h.

    The paper writes the conditions with strict inequalities on both sides (w < λ and
    h > λ), which leaves a side exactly equal to λ undecided: read literally, w < λ with
    h = λ would fall into the diagonal branches and give a nearly vertical segment a
    diagonal class with a box thinner than λ. We decide that "< λ" means "too thin" and a
    side equal to λ is long enough, so w < λ = h is vertical, h < λ = w is horizontal, and
    both sides ≥ λ with one or both equal to λ is diagonal. In the diagonal branch both
    sides are ≥ λ > 0, so x1 ≠ x2 and y1 ≠ y2 and the endpoint order always decides;
    down-diagonal is (x1 < x2 and y1 < y2) or (x1 > x2 and y1 > y2), top-left to
    bottom-right on the displayed image (y points down).
    """
    if not lambda_thres > 0:
        raise ValueError(f"lambda_thres must be positive, got {lambda_thres}")
    cx = (seg.x1 + seg.x2) / 2
    cy = (seg.y1 + seg.y2) / 2
    w = abs(seg.x2 - seg.x1)
    h = abs(seg.y2 - seg.y1)
    w_hat, h_hat = w, h
    thin_w = w < lambda_thres
    thin_h = h < lambda_thres
    if thin_w and thin_h:
        return None
    if thin_w:
        orientation = "vertical"
        w_hat = int(h / 2)
    elif thin_h:
        orientation = "horizontal"
        h_hat = int(w / 2)
    elif (seg.x1 < seg.x2 and seg.y1 > seg.y2) or (seg.x1 > seg.x2 and seg.y1 < seg.y2):
        orientation = "up_diagonal"
    else:
        orientation = "down_diagonal"
    return OrientedBox(sle_class(seg.type, orientation), cx, cy, w_hat, h_hat)


def box_to_segment(box: OrientedBox) -> SegmentLabel:
    """The inverse of Algorithm 1: the segment an oriented box stands for.

    Diagonal classes join the two box corners of their orientation (down-diagonal:
    top-left → bottom-right; up-diagonal: bottom-left → top-right), so box → segment →
    box is exact. Vertical and horizontal classes lost the thin side in Algorithm 1 (ŵ or
    ĥ was replaced by half the long side); their segment is the box's centre line with
    the long side as its length. Segment → box → segment therefore moves each endpoint of
    a flattened segment perpendicular to it by half its thin side, which is < λ/2.
    Endpoints come out left to right (top to bottom for vertical).
    """
    type, orientation = split_sle_class(box.cls)
    half_w, half_h = box.w / 2, box.h / 2
    if orientation == "down_diagonal":
        ends = (box.cx - half_w, box.cy - half_h, box.cx + half_w, box.cy + half_h)
    elif orientation == "up_diagonal":
        ends = (box.cx - half_w, box.cy + half_h, box.cx + half_w, box.cy - half_h)
    elif orientation == "horizontal":
        ends = (box.cx - half_w, box.cy, box.cx + half_w, box.cy)
    else:
        ends = (box.cx, box.cy - half_h, box.cx, box.cy + half_h)
    return SegmentLabel(type, *ends)


# ---------------------------------------------------------------------------------------
# Recategorisation: the endpoints move, the class follows through segment_to_box.


def transform_segment(seg: SegmentLabel, matrix: np.ndarray) -> SegmentLabel:
    """Map both endpoints through a 2×3 affine or 3×3 projective matrix.

    A 3×3 matrix is applied in homogeneous coordinates (straight lines stay straight);
    an endpoint mapped to or behind the line at infinity is an error.
    """
    m = np.asarray(matrix, dtype=float)
    if m.shape not in ((2, 3), (3, 3)):
        raise ValueError(f"transform matrix must be 2x3 or 3x3, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("transform matrix must be finite")
    homogeneous = np.array([[seg.x1, seg.y1, 1.0], [seg.x2, seg.y2, 1.0]])
    mapped = homogeneous @ m.T
    if m.shape == (3, 3):
        scale = mapped[:, 2]
        if np.any(scale <= 0):
            raise ValueError("projective transform sends a segment endpoint to infinity")
        mapped = mapped[:, :2] / scale[:, None]
    return SegmentLabel(seg.type, mapped[0, 0], mapped[0, 1], mapped[1, 0], mapped[1, 1])


def hflip(seg: SegmentLabel, width: float) -> SegmentLabel:
    """The segment on the image mirrored left-right (``np.fliplr``): x → W − x."""
    return SegmentLabel(seg.type, width - seg.x1, seg.y1, width - seg.x2, seg.y2)


def vflip(seg: SegmentLabel, height: float) -> SegmentLabel:
    """The segment on the image mirrored top-bottom (``np.flipud``): y → H − y."""
    return SegmentLabel(seg.type, seg.x1, height - seg.y1, seg.x2, height - seg.y2)


def rot90(seg: SegmentLabel, k: int, width: float, height: float) -> SegmentLabel:
    """The segment on the image turned by k quarter turns as ``np.rot90(image, k)`` does.

    Positive k turns counter-clockwise as displayed. ``width``/``height`` are the image's
    size before the turn; after an odd k the image is ``height`` wide and ``width`` high.
    One quarter turn maps (x, y) → (y, W − x).
    """
    k = int(k) % 4
    if k == 0:
        return seg
    if k == 1:
        return SegmentLabel(seg.type, seg.y1, width - seg.x1, seg.y2, width - seg.x2)
    if k == 2:
        return SegmentLabel(
            seg.type, width - seg.x1, height - seg.y1, width - seg.x2, height - seg.y2
        )
    return SegmentLabel(seg.type, height - seg.y1, seg.x1, height - seg.y2, seg.x2)


def rotation_matrix(
    angle_deg: float, center: tuple[float, float], scale: float = 1.0
) -> np.ndarray:
    """2×3 matrix rotating by ``angle_deg`` about ``center`` (counter-clockwise as displayed).

    The same convention as ``cv2.getRotationMatrix2D``; see ``cv2_affine_to_label_affine``
    for the half-pixel difference between OpenCV's pixel indices and label coordinates.
    """
    a = scale * math.cos(math.radians(angle_deg))
    b = scale * math.sin(math.radians(angle_deg))
    cx, cy = center
    return np.array([[a, b, (1 - a) * cx - b * cy], [-b, a, b * cx + (1 - a) * cy]])


def rotate(seg: SegmentLabel, angle_deg: float, center: tuple[float, float]) -> SegmentLabel:
    """The segment rotated by ``angle_deg`` about ``center`` (counter-clockwise as displayed).

    To follow an image rotated about its centre with OpenCV, give OpenCV the centre
    ((W − 1)/2, (H − 1)/2) in pixel indices and this function (W/2, H/2).
    """
    return transform_segment(seg, rotation_matrix(angle_deg, center))


def cv2_affine_to_label_affine(matrix: np.ndarray) -> np.ndarray:
    """The 2×3 map of label coordinates matching an OpenCV ``warpAffine`` matrix.

    OpenCV places pixel centres at integer coordinates, labels at half-integers (pixel i
    covers [i, i+1)), so the label map is T(+½) · M · T(−½).
    """
    m = np.asarray(matrix, dtype=float)
    if m.shape != (2, 3):
        raise ValueError(f"an OpenCV affine matrix is 2x3, got shape {m.shape}")
    out = m.copy()
    out[:, 2] = m[:, 2] - 0.5 * (m[:, 0] + m[:, 1]) + 0.5
    return out


def clip_segment(seg: SegmentLabel, width: float, height: float) -> SegmentLabel | None:
    """The part of a segment inside the image rectangle [0, W] × [0, H] (Liang–Barsky).

    ``None`` when no part of positive length lies inside. Endpoints already inside are
    kept bit for bit; clipped ones are pinned onto the border.
    """
    if not (width > 0 and height > 0):
        raise ValueError(f"image size must be positive, got {width}x{height}")
    dx = seg.x2 - seg.x1
    dy = seg.y2 - seg.y1
    t_enter, t_leave = 0.0, 1.0
    # Each border as p·t ≤ q: left, right, top, bottom.
    for p, q in ((-dx, seg.x1), (dx, width - seg.x1), (-dy, seg.y1), (dy, height - seg.y1)):
        if p == 0:
            if q < 0:
                return None  # parallel to this border and outside it
            continue
        t = q / p
        if p < 0:
            t_enter = max(t_enter, t)
        else:
            t_leave = min(t_leave, t)
    if t_enter >= t_leave:
        return None

    def point_at(t: float, x: float, y: float) -> tuple[float, float]:
        # At t = 0 or 1 the endpoint itself is used, so an inside endpoint stays bit for bit;
        # clamping removes rounding that would leave a clipped point a hair outside.
        if t not in (0.0, 1.0):
            x, y = seg.x1 + t * dx, seg.y1 + t * dy
        return min(max(x, 0.0), width), min(max(y, 0.0), height)

    x1, y1 = point_at(t_enter, seg.x1, seg.y1)
    x2, y2 = point_at(t_leave, seg.x2, seg.y2)
    if x1 == x2 and y1 == y2:
        return None
    return SegmentLabel(seg.type, x1, y1, x2, y2)


# ---------------------------------------------------------------------------------------
# Curved seams: a polyline becomes straight segments.


def polyline_segments(type: str, points: np.ndarray, max_deviation_px: float) -> list[SegmentLabel]:
    """A curved seam of type ``type`` as straight ``SegmentLabel``s (``simplify_polyline``)."""
    return [SegmentLabel(type, *ends) for ends in simplify_polyline(points, max_deviation_px)]


def segment_boxes(
    segments: list[SegmentLabel], matrix: np.ndarray, imgsz: int, lambda_thres: float
) -> np.ndarray:
    """(N, 5) rows ``cls, cx, cy, w, h`` in input pixels: each segment moved by ``matrix``,
    clipped to the ``imgsz`` square and classed by Algorithm 1 (those it drops left out)."""
    rows = []
    for seg in segments:
        moved = clip_segment(transform_segment(seg, matrix), imgsz, imgsz)
        box = None if moved is None else segment_to_box(moved, lambda_thres)
        if box is not None:
            rows.append([box.cls, box.cx, box.cy, box.w, box.h])
    return np.array(rows, dtype=np.float64).reshape(-1, 5)
