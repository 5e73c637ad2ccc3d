"""The garment mesh shared by the pattern builder, the cloth engine and the renderer.

A garment is a sewn pattern: front and back panels whose vertices are shared along the
sewn seams (sides, shoulders, sleeves), with the neck, hem and cuffs left open. The seams
and crossings are stored on the mesh so that the renderer can draw stitch lines into the
fabric and project the ground truth with a depth test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sis_contract.vocabulary import CROSSING_TYPES, SEAM_TYPES

__all__ = ["CROSSING_TYPES", "SEAM_TYPES", "Crossing", "GarmentMesh", "Seam"]


@dataclass
class Seam:
    """A seam as a polyline over mesh vertices, with its type (paper, Fig. 3)."""

    type: str  # one of SEAM_TYPES
    vertices: np.ndarray  # (K,) int vertex indices along the seam, in order
    panel: int | None = None  # for a seam drawn on one panel only (neckline, pocket): its panel id


@dataclass
class Crossing:
    type: str  # one of CROSSING_TYPES
    vertex: int  # the vertex at the crossing point
    radius_m: float = 0.03  # half-size of the crossing box on the flat garment


@dataclass
class GarmentMesh:
    """Triangle mesh of a garment, flat pattern coordinates kept as the rest state.

    rest_positions (N, 3): the flattened garment lying on the table (z = thickness).
    faces (F, 3): triangles, counter-clockwise seen from above on the front panel.
    face_panel (F,): 0 front, 1 back (further ids for pockets or extra panels).
    uv (N, 2): texture coordinates in metres on the flat pattern (for prints and stitches).
    """

    rest_positions: np.ndarray
    faces: np.ndarray
    face_panel: np.ndarray
    uv: np.ndarray
    seams: list[Seam] = field(default_factory=list)
    crossings: list[Crossing] = field(default_factory=list)
    category: str = "tshirt"
    spec: dict = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return int(self.rest_positions.shape[0])

    def edges(self) -> np.ndarray:
        """Unique undirected edges (E, 2), smaller index first."""
        e = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]], self.faces[:, [2, 0]]])
        e.sort(axis=1)
        return np.unique(e, axis=0)
