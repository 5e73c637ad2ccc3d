"""The padding of a trial flattened early: which steps, with which ncov, IoU and outcome."""

from __future__ import annotations

import pytest

from service.dmim.padding import MeasuredStep, PaddingError, PadStep, pad_flattened


def test_pads_up_to_max_steps_with_the_last_ncov_and_iou() -> None:
    steps = [MeasuredStep(1, 0.4, 0.3), MeasuredStep(2, 0.7, 0.6), MeasuredStep(3, 1.05, 0.9)]
    assert pad_flattened(steps, 5) == (
        PadStep(index=4, ncov=1.05, iou=0.9, outcome="ok"),
        PadStep(index=5, ncov=1.05, iou=0.9, outcome="ok"),
    )


def test_a_trial_at_max_steps_gets_no_pad() -> None:
    steps = [MeasuredStep(1, 0.5, None), MeasuredStep(2, 0.9, None)]
    assert pad_flattened(steps, 2) == ()


def test_the_last_step_is_the_highest_index_whatever_the_order() -> None:
    steps = [MeasuredStep(2, 0.8, None), MeasuredStep(1, 0.2, 0.1)]
    pads = pad_flattened(steps, 4)
    assert [p.index for p in pads] == [3, 4]
    assert {(p.ncov, p.iou) for p in pads} == {(0.8, None)}


def test_an_iou_of_none_is_padded_as_none() -> None:
    (pad,) = pad_flattened([MeasuredStep(1, 0.6, None)], 2)
    assert pad == PadStep(index=2, ncov=0.6, iou=None)


def test_no_step_cannot_be_padded() -> None:
    with pytest.raises(PaddingError, match="no step"):
        pad_flattened([], 5)


def test_a_last_step_without_ncov_cannot_be_padded() -> None:
    with pytest.raises(PaddingError, match="no ncov"):
        pad_flattened([MeasuredStep(1, 0.5, 0.4), MeasuredStep(2, None, None)], 5)
