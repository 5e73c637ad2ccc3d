"""The graspable part of a ``POST /v1/grasp`` image (``service.dmim.placement``), from the
request's cell: its empty-table background for the segmentation and its registered reach."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from service.coverage.segmentation import segment_garment
from service.dmim.placement import GraspField, inset_px
from service.settings import Settings
from sis_contract.reach import CellReach


def segmentation(image: np.ndarray, background: np.ndarray | None) -> np.ndarray:
    """The garment mask of ``image``, against ``background`` when it is of this camera; an
    image the segmentation cannot read is its ``CoverageInputError``."""
    if background is not None and background.shape != image.shape:
        background = None  # not this camera's background (another resolution): the image alone
    return segment_garment(image, background)


def grasp_fields(
    settings: Settings,
    image: np.ndarray,
    background: np.ndarray | None,
    reach: CellReach | None,
    garments: tuple = (),
) -> Iterator[GraspField]:
    """Where a gripper can close on the cloth of ``image``: the gripper's half-width inside
    the segmentation and inside each garment map of ``garments`` (``GarmentMap``s, in the
    order ``placement_maps`` tries them; none: the segmentation alone), within ``reach``
    when the cell registered one. One field per map, in their order, each built when the
    caller asks for it (the segmentation once, at the first)."""
    mask = segmentation(image, background)
    inset = inset_px(mask, settings.grasp_inset_mm, settings.grasp_inset_px, reach)
    if not garments:
        yield GraspField.build(mask, inset, None, reach)
    for garment in garments:
        yield GraspField.build(mask, inset, garment.inside_px(), reach)
