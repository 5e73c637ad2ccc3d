"""Policies, sources and step outcomes: the names both sides send and store.

A DMIM policy selects by the decision matrix and its complete robot trials teach U:
``sis`` (SIS-Full), ``sis-init`` (Ab-MI, selecting by U_init), ``sis-no-seams`` (Ab-SI,
crossings only) and ``sis-ucb`` (an upper confidence bound on u_kl). Every other policy
is a baseline, whose trials are stored and compared and never change U: ``random`` (a
random candidate pair), the mask baselines ``mask-random`` and ``mask-farthest`` (a pair
on the garment mask, no seams), and any policy ending in ``+gt-seams`` (a trial decided
on the simulator's ground-truth seams). Human demonstrations teach U whatever their
``policy`` label says.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, get_args

Policy = Literal[
    "sis", "sis-init", "sis-no-seams", "sis-ucb", "random", "mask-random", "mask-farthest"
]
SERVED_POLICIES: tuple[str, ...] = get_args(Policy)
"""The policies ``POST /v1/grasp`` serves, in the order its error message lists them."""
DMIM_POLICIES: frozenset[str] = frozenset({"sis", "sis-init", "sis-no-seams", "sis-ucb"})
MASK_POLICIES: tuple[str, ...] = ("mask-random", "mask-farthest")
"""The baselines that choose on the garment mask (no seams, so their steps carry no CSST)."""
BASELINE_POLICIES: frozenset[str] = frozenset({"random", *MASK_POLICIES})
SEEDED_POLICIES: tuple[str, ...] = ("random", "mask-random")
"""The policies whose choice is random: a grasp request may carry a seed."""
GT_SEAMS_SUFFIX = "+gt-seams"
"""Appended to the policy of a trial decided on ground-truth seams (a baseline)."""
DEMONSTRATION_POLICY = "human"
"""The policy label of a human demonstration's trial (the dashboard's demonstration page
records its trials with it)."""

Source = Literal["human", "robot"]
SOURCES: tuple[str, ...] = get_args(Source)

Attribution = Literal["first_step", "every_step"]
ATTRIBUTIONS: tuple[str, ...] = get_args(Attribution)

# A step's outcome: the cell's primitive's, or ``no_candidates`` when the perception found
# no candidate pair (``/v1/grasp``'s no-candidate-pair), so nothing was grasped; like the
# failures, a trial with such a step is kept and not counted.
Outcome = Literal["ok", "grasp_failure", "motion_failure", "release_failure", "no_candidates"]
OUTCOMES: tuple[str, ...] = get_args(Outcome)
# The outcomes a primitive of the cell can end with.
CellOutcome = Literal["ok", "grasp_failure", "motion_failure", "release_failure"]


COUNTED_RULE = "counted: closed, every step ok"
"""The one definition of a counted trial, as the summaries print it: ``sis demo`` and
``sis-robot run``'s summary, ``sis-robot eval``'s report, ``GET /v1/stats/*`` and the
dashboard all count by :func:`is_counted`."""


def is_counted(closed: bool, outcomes: Sequence[str], first_csst: object, policy: str) -> bool:
    """``COUNTED_RULE``: the trial is closed, has a step and every step is ``ok`` (an ``ok``
    step always has its ncov), and its first step has a CSST unless a mask baseline chose
    it (those choose without seams)."""
    return (
        closed
        and len(outcomes) > 0
        and all(o == "ok" for o in outcomes)
        and (first_csst is not None or policy in MASK_POLICIES)
    )
