"""Grasp candidates: what the SFEM offers the DMIM, in the contract's words.

A segment candidate is a seam line segment the SLE found (paper, Sec. IV-A): its seam
type, its orientation subclass when the detector gave one, its two endpoints and a
confidence; its grasp point is its midpoint. A crossing candidate is a seam crossing an
SCD found: its crossing type, the centre of its box (the grasp point), the box's size and
a confidence. Coordinates are the image's pixels (``api.Point``'s frame). The fields are
those of ``api.SegmentIn`` and ``api.CrossingIn``, in their order, so ``as_json`` is the
item ``POST /v1/grasp`` answers with.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from sis_contract.vocabulary import (
    CROSSING_TYPES,
    ORIENTATIONS,
    SEAM_TYPES,
    CrossingType,
    Orientation,
    SegmentType,
    UnknownTypeError,
)


def _check(what: str, name: object, names: tuple[str, ...]) -> None:
    if name not in names:
        raise UnknownTypeError(f"unknown {what} {name!r}; expected one of {', '.join(names)}")


def _finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class SegmentCandidate:
    """A seam line segment offered for grasping: ``type`` one of ``SEAM_TYPES``."""

    type: SegmentType
    orientation: Orientation | None
    x1: float
    y1: float
    x2: float
    y2: float
    confidence: float = 1.0

    def __post_init__(self) -> None:
        _check("seam type", self.type, SEAM_TYPES)
        if self.orientation is not None:
            _check("orientation", self.orientation, ORIENTATIONS)
        _finite(x1=self.x1, y1=self.y1, x2=self.x2, y2=self.y2)

    @property
    def point(self) -> tuple[float, float]:
        """The grasp point: the segment's midpoint."""
        return (float(self.x1) + float(self.x2)) / 2.0, (float(self.y1) + float(self.y2)) / 2.0

    def as_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class CrossingCandidate:
    """A seam crossing offered for grasping: ``type`` one of ``CROSSING_TYPES``."""

    type: CrossingType
    x: float
    y: float
    w: float = 0.0
    h: float = 0.0
    confidence: float = 1.0

    def __post_init__(self) -> None:
        _check("crossing type", self.type, CROSSING_TYPES)
        _finite(x=self.x, y=self.y)

    @property
    def point(self) -> tuple[float, float]:
        """The grasp point: the centre of the crossing's box."""
        return float(self.x), float(self.y)

    def as_json(self) -> dict[str, Any]:
        return asdict(self)
