"""Grasp points placed on the cloth: ``service.sfem.garment``."""

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from service.settings import Settings
from service.sfem.garment import PLACE_INSET_CELLS, GarmentMap, garment_regions

REACH_CELLS = Settings.model_fields["grasp_reach_cells"].default  # the served reach


def _map(mask: np.ndarray, scale: float = 0.5, pad=(0.0, 0.0), stride: int = 4) -> GarmentMap:
    h, w = mask.shape
    width = round((w * stride - 2 * pad[0]) / scale)
    height = round((h * stride - 2 * pad[1]) / scale)
    return GarmentMap(mask, scale, pad[0], pad[1], stride, width, height)


def _square(size=32, lo=8, hi=24) -> np.ndarray:
    mask = np.zeros((size, size), bool)
    mask[lo:hi, lo:hi] = True
    return mask


def test_a_point_deep_on_the_cloth_stays_where_it_is():
    garment = _map(_square())
    x, y = garment.point_of(16, 16)
    assert garment.place(x + 1.3, y - 0.7) == (x + 1.3, y - 0.7, 0.0)


def test_a_point_off_the_cloth_moves_to_the_nearest_cell_with_cloth_around_it():
    mask = _square()
    garment = _map(mask)
    inside = distance_transform_edt(mask)
    x0, y0 = garment.point_of(16, 2)  # six cells left of the garment, level with its middle
    x, y, moved = garment.place(x0, y0)
    row, col = garment.cell_of(x, y)
    assert inside[row, col] >= PLACE_INSET_CELLS
    assert row == 16 and col == 9  # straight across, one cell in from the edge
    assert moved == pytest.approx(np.hypot(x - x0, y - y0))
    assert moved == pytest.approx(7 * 4 / 0.5)  # seven cells of 8 image px


def test_a_point_on_the_edge_moves_in_by_a_cell():
    garment = _map(_square())
    x0, y0 = garment.point_of(8, 16)  # on the top row of the garment
    x, y, moved = garment.place(x0, y0)
    assert garment.cell_of(x, y) == (9, 16) and moved == pytest.approx(8.0)


def test_a_garment_too_thin_for_the_inset_still_gets_the_point():
    mask = np.zeros((20, 20), bool)
    mask[10, 3:17] = True  # one cell wide: no cell has two cells of cloth around it
    garment = _map(mask)
    x, y, moved = garment.place(*garment.point_of(2, 10))
    assert garment.contains(x, y) and moved > 0


def test_an_empty_map_leaves_the_point_alone():
    garment = _map(np.zeros((16, 16), bool))
    assert garment.place(10.0, 12.0) == (10.0, 12.0, 0.0)


def test_the_point_never_lands_in_the_letterbox_padding():
    mask = np.zeros((32, 32), bool)
    mask[:4, 10:20] = True  # garment probability in the grey band above the image
    mask[4:6, 10:20] = True  # and a thin strip on the image itself
    garment = _map(mask, pad=(0.0, 16.0))  # 16 input px = 4 rows of padding top and bottom
    x, y, _ = garment.place(*garment.point_of(20, 15))
    assert 0 <= y <= garment.height - 1 and 0 <= x <= garment.width - 1
    assert garment.cell_of(x, y)[0] >= 4


def test_cells_and_points_round_trip_through_the_letterbox():
    garment = _map(_square(), scale=0.8, pad=(3.0, 11.0))
    for row, col in ((0, 0), (8, 20), (31, 31)):
        assert garment.cell_of(*garment.point_of(row, col)) == (row, col)


def test_regions_keep_the_largest_and_the_sizeable_parts_next_to_it():
    prob = np.zeros((60, 60))
    prob[5:25, 5:25] = 0.9  # the garment, 400 cells
    prob[27:36, 10:19] = 0.9  # a sleeve parted from it by a fold, 81 cells, 3 cells away
    prob[2:4, 35:38] = 0.9  # a speck, 6 cells
    prob[26:27, 22:24] = 0.9  # a speck next to the garment, 2 cells
    prob[45:58, 40:58] = 0.9  # the floor beyond the table's edge, 234 cells, far off
    regions = garment_regions(prob, 0.5)
    assert regions[10, 10] and regions[30, 14]
    assert not regions[3, 36] and not regions[26, 22] and not regions[50, 50]
    # The same sleeve one cell farther is a region of its own, no longer joined.
    prob[27:36, 10:19] = 0.0
    prob[28:37, 10:19] = 0.9
    assert not garment_regions(prob, 0.5)[30, 14]


def test_the_sure_map_stays_inside_the_offered_regions():
    """Cloth the head is sure of, in a region that the offered map dropped (the floor far
    from the shirt), is no place for the points either."""
    prob = np.full((60, 60), 0.01)
    prob[5:30, 5:30] = 0.999  # the shirt
    prob[45:58, 40:58] = 0.97  # the floor, far off: dropped at 0.95
    prob[50:53, 45:48] = 0.995  # some of it surer than 0.99, far larger than the shirt's 0.99 map
    prob[5:30, 5:30] = 0.98  # a shirt the head is less sure of...
    prob[10:12, 10:12] = 0.995  # ...but for a few cells
    offered = _prob_map(prob, 0.95)
    assert not offered.contains(*offered.point_of(51, 46))
    assert offered.at(0.99).contains(*offered.point_of(51, 46))  # at() would take the floor
    sure = offered.at(0.99, inside=True)
    assert not sure.contains(*sure.point_of(51, 46))
    assert sure.contains(*sure.point_of(10, 10))
    with pytest.raises(ValueError, match="no probabilities"):
        _map(_square()).at(0.9, inside=True)


def test_a_map_taken_at_a_higher_threshold_keeps_only_the_surer_cloth():
    prob = np.zeros((32, 32))
    prob[8:24, 8:24] = 0.99  # the shirt
    prob[2:8, 20:30] = 0.7  # a dark object against it, taken for cloth with less certainty
    loose = GarmentMap(garment_regions(prob, 0.5), 0.5, 0.0, 0.0, 4, 256, 256, prob)
    sure = loose.at(0.95)
    x, y = loose.point_of(3, 28)
    assert loose.contains(x, y) and not sure.contains(x, y)
    assert sure.contains(*loose.point_of(16, 16))
    with pytest.raises(ValueError, match="no probabilities"):
        _map(_square()).at(0.9)


def test_reach_is_the_distance_in_cells_to_where_a_point_would_be_placed():
    garment = _map(_square())
    assert garment.reach(*garment.point_of(16, 16)) == 0.0  # deep on the cloth
    assert garment.reach(*garment.point_of(8, 16)) == 1.0  # the edge: placed a cell in
    assert garment.reach(*garment.point_of(16, 1)) == 8.0  # seven cells left of the garment
    assert garment.reachable(*garment.point_of(16, 1), REACH_CELLS) and REACH_CELLS == 8.0
    assert not garment.reachable(
        *garment.point_of(16, 0), REACH_CELLS
    )  # nine cells from the placed cell
    empty = _map(np.zeros((16, 16), bool))
    assert empty.reach(10.0, 12.0) == float("inf")
    assert empty.reachable(10.0, 12.0, REACH_CELLS)  # nothing to place on: nothing to judge by


def _shirt_with_cables_at_its_corner() -> np.ndarray:
    """A shirt the head is sure of, and a band of cables two cells wide from its top right
    corner, which it takes for cloth as surely (the aRTF photos' light cables)."""
    prob = np.full((48, 48), 0.01)
    prob[20:44, 4:30] = 0.999  # the shirt
    for i in range(14):  # the cables: up and to the right from the corner
        prob[19 - i : 21 - i, 28 + i : 30 + i] = 0.995
    return prob


def test_seams_on_cables_joined_to_the_shirt_are_not_offered():
    from service.grasp.candidates import offered as typed
    from service.grasp.candidates import on_cloth, placement_maps

    offered = _prob_map(_shirt_with_cables_at_its_corner(), 0.95)
    sure = placement_maps(offered, 0.99)[0]
    on_cables = offered.point_of(7, 41)  # the band's far end, on the sure map
    on_outline = offered.point_of(20, 12)  # the shirt's top edge
    assert sure.contains(*on_cables) and sure.contains(*on_outline)
    assert sure.reach(*on_cables) > REACH_CELLS >= sure.reach(*on_outline)

    def seg(x: float, y: float) -> dict:
        return {"type": "dotted", "x1": x - 3, "y1": y, "x2": x + 3, "y2": y}

    candidates = typed(
        [seg(*on_cables), seg(*on_outline)],
        [
            {"type": "shoulder", "x": on_cables[0], "y": on_cables[1]},
            {"type": "shoulder", "x": on_outline[0], "y": on_outline[1]},
        ],
    )
    kept = on_cloth(candidates, offered, sure, REACH_CELLS)
    assert kept.segments == typed([seg(*on_outline)], []).segments
    assert [c.point for c in kept.crossings] == [on_outline]
    assert on_cloth(candidates, offered) == candidates  # the garment map alone keeps both


def test_near_is_the_gate_two_cells_around_the_map():
    garment = _map(_square(lo=10, hi=20))
    assert garment.near(*garment.point_of(8, 15))  # two cells above the top row
    assert not garment.near(*garment.point_of(7, 15))  # three
    assert garment.near(*garment.point_of(21, 21))  # diagonally, within two cells


def test_grasp_candidates_off_the_cloth_are_not_offered_to_dmim():
    from service.grasp.candidates import offered, on_cloth

    garment = _map(_square())
    xi, yi = garment.point_of(16, 16)  # on the shirt
    xo, yo = garment.point_of(2, 2)  # on the table, far from it
    seg = {"type": "solid", "x1": xi - 4, "y1": yi, "x2": xi + 4, "y2": yi}
    off = {"type": "solid", "x1": xo - 4, "y1": yo, "x2": xo + 4, "y2": yo}
    kept = on_cloth(
        offered(
            [seg, off],
            [{"type": "shoulder", "x": xi, "y": yi}, {"type": "shoulder", "x": xo, "y": yo}],
        ),
        garment,
    )
    assert kept.segments == offered([seg], []).segments
    assert [c.point for c in kept.crossings] == [(xi, yi)]


@pytest.mark.parametrize("value", [0.0, 1.0, 1.5, -0.2])
def test_a_grasp_garment_threshold_outside_0_1_is_refused(value, tmp_path):
    from pydantic import ValidationError

    from service.settings import Settings

    with pytest.raises(ValidationError, match="grasp_garment_threshold"):
        Settings(data_dir=tmp_path, grasp_garment_threshold=value)


def _prob_map(prob: np.ndarray, threshold: float) -> GarmentMap:
    """A map of ``prob`` at ``threshold``, 8 image px a cell, as ``DenseOutput`` gives it."""
    h, w = prob.shape
    return GarmentMap(garment_regions(prob, threshold), 0.5, 0.0, 0.0, 4, w * 8, h * 8, prob)


def _shirt_with_a_strip_against_it() -> np.ndarray:
    """A shirt the head is sure of, and a dark object lying against its top edge that it
    takes for cloth with less certainty (0.96 to 0.98, a few cells surer: the real photos'
    power strip)."""
    prob = np.full((40, 40), 0.01)
    prob[12:36, 6:34] = 0.999  # the shirt
    prob[2:12, 20:34] = 0.97  # the strip, touching the shirt's top edge
    prob[4:6, 24:26] = 0.995  # a few surer cells on it
    return prob


def test_clutter_against_the_shirt_is_offered_but_the_points_are_placed_on_the_shirt():
    from service.grasp.candidates import placement_maps

    offered = _prob_map(_shirt_with_a_strip_against_it(), 0.95)
    on_strip = offered.point_of(5, 27)
    assert offered.contains(*on_strip)  # one region with the shirt at the candidates' threshold
    assert offered.place(*on_strip)[2] == 0.0  # which would leave the point on the strip
    sure, fallback = placement_maps(offered, 0.99)
    assert fallback is offered
    x, y, moved = sure.place(*on_strip)
    row, col = sure.cell_of(x, y)
    assert 12 <= row < 36 and 6 <= col < 34  # on the shirt
    assert distance_transform_edt(sure.mask)[row, col] >= PLACE_INSET_CELLS
    assert moved > 0
    assert not sure.contains(*sure.point_of(4, 24))  # the surer cells on the strip: dropped


def test_a_map_with_no_sure_cloth_is_placed_on_as_it_was():
    from service.grasp.candidates import placement_maps

    prob = np.full((32, 32), 0.01)
    prob[8:24, 8:24] = 0.97  # a garment the head barely sees
    offered = _prob_map(prob, 0.95)
    assert placement_maps(offered, 0.99) == (offered,)


@pytest.mark.parametrize("value", [0.0, -2.0])
def test_a_reach_that_is_not_positive_is_refused(value, tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="grasp_reach_cells"):
        Settings(data_dir=tmp_path, grasp_reach_cells=value)
    assert Settings(data_dir=tmp_path, grasp_reach_cells=5).grasp_reach_cells == 5.0


def test_a_place_threshold_under_the_candidates_threshold_is_refused(tmp_path):
    from pydantic import ValidationError

    from service.settings import Settings

    with pytest.raises(ValidationError, match="grasp_place_threshold"):
        Settings(data_dir=tmp_path, grasp_garment_threshold=0.95, grasp_place_threshold=0.9)
    settings = Settings(data_dir=tmp_path)
    assert settings.grasp_place_threshold >= settings.grasp_garment_threshold


def test_the_grasp_fields_follow_the_placement_maps_one_at_a_time():
    from service.grasp.candidates import placement_maps
    from service.grasp.field import grasp_fields
    from service.settings import Settings

    prob = np.full((32, 32), 0.01)
    prob[2:30, 2:30] = 0.97  # the garment
    prob[14:18, 14:18] = 0.999  # the only sure cloth, a patch
    offered = _prob_map(prob, 0.95)
    maps = placement_maps(offered, 0.99)
    image = np.zeros((256, 256, 3), np.uint8)
    image[16:240, 16:240] = 255  # the same garment for the segmentation (8 px a cell)
    background = np.zeros_like(image)
    settings = Settings(grasp_inset_px=8.0)
    fields = grasp_fields(settings, image, background, None, maps)
    sure = next(fields)
    _, cols = np.nonzero(sure.graspable)
    assert sure.graspable.any() and cols.min() >= 14 * 8 and cols.max() < 18 * 8
    wide = next(fields)  # only now built: the offered map's field
    assert wide.graspable.sum() > 10 * sure.graspable.sum()
    assert next(fields, None) is None
