"""The words of the SFEM and the DMIM: seam types, orientations, crossings, matrix types.

The seam line segment extractor (SLE) detects 16 oriented seam segment categories
s_{i,j} (paper, Sec. IV-A and Fig. 3 (a)): four seam types j, each split into four
orientation subclasses i. The class index used on disk and by the detector is
``type_index * 4 + orientation_index``, both 0-based in the orders below (docs/DATASET.md);
the paper numbers the orientations 1..4 in the same order.

The decision matrix has six types, in this order: the three seam crossings (shoulder,
bottom hem, neck point) and three seam-line types (solid, dotted, neckline). The SLE's
``inward`` seams count as ``dotted``, as in the paper (Sec. IV-B-1). A CSST (combination
of seam segment types) is an unordered pair of these types; it is kept canonical with the
earlier type first, i.e. as the (row, column) of the upper triangle.
"""

from __future__ import annotations

import operator
from typing import Literal, get_args

SegmentType = Literal["solid", "dotted", "inward", "neckline"]
Orientation = Literal["down_diagonal", "up_diagonal", "horizontal", "vertical"]
CrossingType = Literal["shoulder", "bottom_hem", "neck_point"]
# A decision-matrix type, or ``inward`` (which counts as ``dotted``).
DmType = Literal["shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline", "inward"]

SEAM_TYPES: tuple[str, ...] = get_args(SegmentType)
ORIENTATIONS: tuple[str, ...] = get_args(Orientation)
CROSSING_TYPES: tuple[str, ...] = get_args(CrossingType)
NUM_SLE_CLASSES = len(SEAM_TYPES) * len(ORIENTATIONS)

DM_TYPES: tuple[str, ...] = ("shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline")
DM_INDEX: dict[str, int] = {name: i for i, name in enumerate(DM_TYPES)}
SEGMENT_TO_DM: dict[str, str] = {
    "solid": "solid",
    "dotted": "dotted",
    "inward": "dotted",
    "neckline": "neckline",
}

Csst = tuple[str, str]


class UnknownTypeError(ValueError):
    """A name that is not a decision-matrix type (nor ``inward``)."""


def sle_class(type: str, orientation: str) -> int:
    """The SLE class index of seam type ``type`` with orientation ``orientation``."""
    if type not in SEAM_TYPES:
        raise ValueError(f"unknown seam type {type!r}; expected one of {', '.join(SEAM_TYPES)}")
    if orientation not in ORIENTATIONS:
        raise ValueError(
            f"unknown orientation {orientation!r}; expected one of {', '.join(ORIENTATIONS)}"
        )
    return SEAM_TYPES.index(type) * len(ORIENTATIONS) + ORIENTATIONS.index(orientation)


def split_sle_class(cls: int) -> tuple[str, str]:
    """The (seam type, orientation) of an SLE class index."""
    # operator.index accepts numpy integers from a detector's output but not floats.
    try:
        index = operator.index(cls)
    except TypeError:
        index = None
    if index is None or isinstance(cls, bool) or not 0 <= index < NUM_SLE_CLASSES:
        raise ValueError(f"SLE class must be an integer in 0..{NUM_SLE_CLASSES - 1}, got {cls!r}")
    type_index, orientation_index = divmod(index, len(ORIENTATIONS))
    return SEAM_TYPES[type_index], ORIENTATIONS[orientation_index]


def sle_class_name(cls: int) -> str:
    """A readable name of an SLE class, e.g. ``solid_up_diagonal`` for class 1."""
    type, orientation = split_sle_class(cls)
    return f"{type}_{orientation}"


def dm_type(name: str) -> str:
    """The decision-matrix type of a name; ``inward`` maps to ``dotted``."""
    if name in DM_INDEX:
        return name
    if name in SEGMENT_TO_DM:
        return SEGMENT_TO_DM[name]
    raise UnknownTypeError(f"unknown seam type {name!r}; expected one of {', '.join(DM_TYPES)}")


def canonical_csst(a: str, b: str) -> Csst:
    """The unordered pair (a, b) with the type of lower matrix index first."""
    ka, kb = dm_type(a), dm_type(b)
    return (ka, kb) if DM_INDEX[ka] <= DM_INDEX[kb] else (kb, ka)


def all_cssts() -> list[Csst]:
    """The 21 cells of the upper triangle, row by row."""
    return [
        (DM_TYPES[i], DM_TYPES[j]) for i in range(len(DM_TYPES)) for j in range(i, len(DM_TYPES))
    ]
