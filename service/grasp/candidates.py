"""A request's grasp candidates, typed (``sis_contract.candidates``), and those on the cloth.

``offered`` is the one place the SFEM's output (``SeamResult``'s segment and crossing
dicts) or a request's JSON candidates become ``SegmentCandidate``s and
``CrossingCandidate``s; from there DMIM, the garment maps and the response read the typed
candidates.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from sis_contract.candidates import CrossingCandidate, SegmentCandidate


@dataclass(frozen=True)
class Offered:
    """The candidates DMIM chooses among, in the order the detectors (or the request) gave."""

    segments: tuple[SegmentCandidate, ...] = ()
    crossings: tuple[CrossingCandidate, ...] = ()
    # a second tier, chosen among only when these hold no executable pair (the Ab-SI
    # ablation's crossings down to SCD2's floor threshold: ``SeamResult.fallback_crossings``)
    fallback: Offered | None = None

    def as_json(self) -> dict[str, list[dict[str, Any]]]:
        """The response's ``candidates``: the segments and crossings as ``SegmentIn`` and
        ``CrossingIn`` items."""
        return {
            "segments": [s.as_json() for s in self.segments],
            "crossings": [c.as_json() for c in self.crossings],
        }


def offered(
    segments: Iterable[Mapping[str, Any]], crossings: Iterable[Mapping[str, Any]]
) -> Offered:
    """The typed candidates of the SFEM's segment and crossing dicts (the keys of
    ``SegmentIn`` and ``CrossingIn``; ``orientation``, ``w``, ``h`` and ``confidence``
    optional, as in a JSON body). An unknown type or a coordinate that is not finite is a
    ``ValueError`` naming it."""
    return Offered(
        tuple(
            SegmentCandidate(
                s["type"],
                s.get("orientation"),
                float(s["x1"]),
                float(s["y1"]),
                float(s["x2"]),
                float(s["y2"]),
                s.get("confidence", 1.0),
            )
            for s in segments
        ),
        tuple(
            CrossingCandidate(
                c["type"],
                float(c["x"]),
                float(c["y"]),
                c.get("w", 0.0),
                c.get("h", 0.0),
                c.get("confidence", 1.0),
            )
            for c in crossings
        ),
    )


def placement_maps(garment, threshold: float) -> tuple:
    """The garment maps the chosen points are placed on, in the order they are tried
    (``service.choose_placed``): its regions at ``threshold`` (``grasp_place_threshold``)
    inside its own (``GarmentMap.at(threshold, inside=True)``), where the head is sure of
    cloth, then ``garment`` itself, the map the candidates were offered on. Dark clutter
    lying against a shirt (a power strip, its cables, a monitor foot) can reach the
    candidates' threshold and join the shirt's region there while its probability stays
    below the shirt's own: at the surer threshold it parts from the shirt and, a region
    much smaller than the garment, is dropped (``garment_regions``). A map with no cell
    that sure (a garment the head barely sees) leaves ``garment`` alone."""
    sure = garment.at(threshold, inside=True)
    return (sure, garment) if sure.mask.any() else (garment,)


def on_cloth(candidates: Offered, garment, placed_on=None, reach: float = float("inf")) -> Offered:
    """The candidates whose grasp point (``point``: a segment's midpoint, a crossing's
    centre) lies on or next to the garment map and, given the map the points are first
    placed on (``placed_on``, the first of ``placement_maps``), within ``reach`` cells of
    a cell where it places them (``GarmentMap.reachable``; ``settings.grasp_reach_cells``).
    Cables lying against a shirt's corner can reach even the sure threshold in a band
    joined to the shirt: the seams the detector finds on them lie farther from the cloth a
    point would be placed on than the shirt's own outline does."""

    def kept(point: tuple[float, float]) -> bool:
        x, y = point
        return garment.near(x, y) and (placed_on is None or placed_on.reachable(x, y, reach))

    return Offered(
        tuple(s for s in candidates.segments if kept(s.point)),
        tuple(c for c in candidates.crossings if kept(c.point)),
        None
        if candidates.fallback is None
        else on_cloth(candidates.fallback, garment, placed_on, reach),
    )
