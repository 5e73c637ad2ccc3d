"""The padding of a trial flattened early (paper, Sec. V-B-2).

A trial whose garment is flat before its last step stops there; so that every trial has
T steps in the means of eq. (6) and in the per-step statistics, it is padded up to T
(``max_steps``) with its last step's ncov (and IoU). A padded step is an ``ok`` step with
no CSST and no grasp points: it enters the means and teaches no CSST of its own.

``pad_flattened`` says which steps to add; the store persists them as it is told.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


class PaddingError(ValueError):
    """The trial cannot be padded: it has no step, or its last step has no ncov."""


@dataclass(frozen=True)
class MeasuredStep:
    """What the padding reads of a recorded step."""

    index: int
    ncov: float | None
    iou: float | None


@dataclass(frozen=True)
class PadStep:
    """A step to add after an early flattening."""

    index: int
    ncov: float
    iou: float | None
    outcome: str = "ok"


def pad_flattened(steps: Sequence[MeasuredStep], max_steps: int) -> tuple[PadStep, ...]:
    """The steps after the last recorded one up to ``max_steps``, each with the last
    step's ncov and IoU; none when the trial already has ``max_steps`` steps.

    Raises ``PaddingError`` for a trial with no step, or whose last step has no ncov."""
    if not steps:
        raise PaddingError("a trial with no step cannot have flattened early")
    last = max(steps, key=lambda s: s.index)
    if last.ncov is None:
        raise PaddingError("cannot pad after a step with no ncov")
    return tuple(
        PadStep(index=index, ncov=last.ncov, iou=last.iou)
        for index in range(last.index + 1, max_steps + 1)
    )
