"""Whose trials teach the decision matrix.

U is learnt from human demonstrations and from the robot trials of the policies that
select by the matrix (the DMIM policies): ``sis`` (SIS-Full), ``sis-init`` (Ab-MI: it
selects by U_init, the demonstrations' matrix, and never reads its own trials back) and
``sis-no-seams`` (Ab-SI: SCD2's crossings only), and ``sis-ucb`` (an exploring variant:
an upper confidence bound on u_kl from M_kl, ``service.dmim.select``). Every other robot
policy is a baseline: ``random`` (a random candidate pair), ``mask-random`` and
``mask-farthest`` (a pair on the garment mask with no seams, ``service.dmim.baselines``),
and any policy that ends in ``+gt-seams`` (the
robot client's mark for a trial decided on the simulator's ground-truth seams instead of
the detector's, the perception upper bound). A baseline's trials are stored, enter the
per-step statistics and comparisons, and never change U: their outcomes say how good
the baseline is, not how good a CSST is for the policy that selects from U.

Human demonstrations teach the matrix whatever their ``policy`` label says.

The names and their sets are the contract's (``sis_contract.policies``), imported here
for the DMIM code; this module holds the rules that read them.
"""

from __future__ import annotations

from collections.abc import Iterable

from sis_contract.policies import (
    BASELINE_POLICIES,
    DMIM_POLICIES,
    GT_SEAMS_SUFFIX,
    MASK_POLICIES,
    SERVED_POLICIES,
)

__all__ = [
    "BASELINE_POLICIES",
    "DMIM_POLICIES",
    "GT_SEAMS_SUFFIX",
    "MASK_POLICIES",
    "SERVED_POLICIES",
    "NotADmimPolicy",
    "check_dmim_policies",
    "matrix_sources",
    "teaches_matrix",
    "uses_seam_lines",
]


def matrix_sources(policy: str) -> list[str] | None:
    """The trial sources of the matrix a policy selects by: ``sis-init`` (Ab-MI) reads
    U_init, the demonstrations alone; every other policy the whole U (None: all sources).

    U is one matrix for every cell: the prior recorded on one cell (the simulated one)
    seeds another that has no trial yet, and each cell's trials teach the same U. The
    cell a trial names filters the views of it (``GET /v1/decision-matrix?cell=``)."""
    return ["human"] if policy == "sis-init" else None


def uses_seam_lines(policy: str) -> bool:
    """Whether a policy selects among the seam line segments too; ``sis-no-seams`` (Ab-SI)
    takes SCD2's crossings alone."""
    return policy != "sis-no-seams"


class NotADmimPolicy(ValueError):
    """A policy named where only DMIM policies (those whose trials teach U) make sense."""


def teaches_matrix(source: str, policy: str) -> bool:
    """Whether a trial of this source and policy may count in U (if it is complete)."""
    return source == "human" or policy in DMIM_POLICIES


def check_dmim_policies(names: Iterable[str]) -> list[str]:
    """The names, each a DMIM policy; otherwise ``NotADmimPolicy`` naming the others."""
    names = list(names)
    others = [n for n in names if n not in DMIM_POLICIES]
    if others:
        raise NotADmimPolicy(
            f"{', '.join(others)}: not a policy whose trials teach the decision matrix; "
            f"use {', '.join(sorted(DMIM_POLICIES))} (baseline trials never enter U)"
        )
    return names
