"""The mask with the cell's empty-table image on simulated looks, against the exact mask.

Each case is one look of the simulated cell (``SimCell`` with that seed: garment colour,
print, table, clutter and objects against the garment, light, arm shadows, lens, JPEG)
on a coarse mesh at 256 px, flat and folded (half as wide, one half lifted 5 cm), with
``SimCell.empty_table_image`` (another frame of the same camera) as the reference.
Seed 1003 is the look that gave IoU 0.79 when a darkening of the table within the shadow
range counted as shadow (light grey shirt with a text print on a pink-white table); 1010
and 1018 are crumpled text prints on grey tables whose cast shadows counted as garment
(0.92 and 0.94 folded); 1001 is a plain shirt on a grey table; 1008 is an all-over print
on a pale yellow shirt on a white table clipped in two or three channels, which read as a
shadow while a clipped channel was taken as free to be anything above the clip (0.92
flat, 0.89 folded; the table's chromaticity from its unclipped pixels now bounds it).
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_client.sim.cell import SimCell
from service.coverage.metrics import iou
from service.coverage.segmentation import segment_garment


def _folded(cell: SimCell) -> np.ndarray:
    positions = cell.world.flat_positions.copy()
    centre = cell.world.config.table_center[0]
    positions[:, 0] = centre + 0.5 * (positions[:, 0] - centre)
    positions[positions[:, 0] > centre, 2] += 0.05
    return positions


@pytest.mark.parametrize("seed", [1001, 1003, 1008, 1010, 1018])
def test_mask_with_the_empty_table_matches_the_renderer(seed: int) -> None:
    cell = SimCell(garment="tshirt", edge_length_m=0.08, imgsz=256, seed=seed)
    background = cell.empty_table_image()
    for state, positions in (("flat", cell.world.flat_positions), ("folded", _folded(cell))):
        render = cell.camera.render(positions)
        value = iou(segment_garment(render.image, background), render.mask)
        assert value >= 0.95, f"look {seed} {state}: IoU {value:.3f} with the empty table"


@pytest.mark.parametrize("seed", [1003, 1012])
def test_another_frame_of_the_empty_table_gives_an_empty_or_tiny_mask(seed: int) -> None:
    # its own sensor noise and JPEG blocks; nothing but the garment may count as a change
    cell = SimCell(garment="tshirt", edge_length_m=0.08, imgsz=256, seed=seed)
    away = cell.world.flat_positions + np.array([1000.0, 1000.0, 0.0])
    frame = cell.camera.render(away).image
    background = cell.empty_table_image()
    assert not np.array_equal(frame, background)
    assert segment_garment(frame, background).sum() < 0.001 * frame.shape[0] * frame.shape[1]
