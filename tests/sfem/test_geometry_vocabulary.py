"""The SLE class numbering of docs/DATASET.md: type index × 4 + orientation index."""

from __future__ import annotations

import numpy as np
import pytest

from service.sfem.vocabulary import (
    NUM_SLE_CLASSES,
    ORIENTATIONS,
    SEAM_TYPES,
    sle_class,
    sle_class_name,
    split_sle_class,
)


def test_orders_are_the_documented_ones():
    assert SEAM_TYPES == ("solid", "dotted", "inward", "neckline")
    assert ORIENTATIONS == ("down_diagonal", "up_diagonal", "horizontal", "vertical")
    assert NUM_SLE_CLASSES == 16


@pytest.mark.parametrize(
    ("type", "orientation", "cls"),
    [
        ("solid", "down_diagonal", 0),
        ("solid", "vertical", 3),
        ("dotted", "up_diagonal", 5),
        ("inward", "horizontal", 10),
        ("neckline", "down_diagonal", 12),
        ("neckline", "vertical", 15),
    ],
)
def test_class_numbers(type, orientation, cls):
    assert sle_class(type, orientation) == cls
    assert split_sle_class(cls) == (type, orientation)
    assert sle_class_name(cls) == f"{type}_{orientation}"


def test_every_class_round_trips_and_accepts_numpy_integers():
    for cls in range(NUM_SLE_CLASSES):
        assert sle_class(*split_sle_class(cls)) == cls
        assert split_sle_class(np.int64(cls)) == split_sle_class(cls)


def test_bad_names_and_numbers_are_refused():
    with pytest.raises(ValueError, match="unknown seam type 'hem'"):
        sle_class("hem", "vertical")
    with pytest.raises(ValueError, match="unknown orientation 'left'"):
        sle_class("solid", "left")
    for bad in (-1, 16, 2.0, True, "3"):
        with pytest.raises(ValueError, match="SLE class"):
            split_sle_class(bad)
