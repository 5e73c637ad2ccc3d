"""Stored trials as ``service.dmim.matrix`` records, what the matrix is computed from."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db.models import Step, Trial
from service.dmim import matrix as dm
from service.dmim.types import Csst


def stored_csst(k: str | None, l: str | None) -> Csst | None:
    """The CSST held in a step's two columns; None for a step without one (the two are
    written together)."""
    if k is None or l is None:
        return None
    return (k, l)


def trial_record(trial: Trial) -> dm.TrialRecord:
    return dm.TrialRecord(
        id=trial.id,
        source=trial.source,
        cell=trial.cell,
        policy=trial.policy,
        closed=trial.status == "closed",
        steps=tuple(
            dm.StepRecord(
                index=s.index,
                csst=stored_csst(s.csst_k, s.csst_l),
                ncov=s.ncov,
                outcome=s.outcome,
                padded=s.padded,
            )
            for s in sorted(trial.steps, key=lambda s: s.index)
        ),
    )


def all_trial_records(session: Session) -> list[dm.TrialRecord]:
    """Every trial with its steps, read in one ordered pass (no ORM objects: 10^5 trials fit)."""
    query = (
        select(
            Trial.id,
            Trial.source,
            Trial.cell,
            Trial.status,
            Trial.policy,
            Step.index,
            Step.csst_k,
            Step.csst_l,
            Step.ncov,
            Step.outcome,
            Step.padded,
        )
        .outerjoin(Step, Step.trial_id == Trial.id)
        .order_by(Trial.id, Step.index)
    )
    records: list[dm.TrialRecord] = []
    current: tuple[str, str, str, str, str] | None = None
    steps: list[dm.StepRecord] = []

    def flush() -> None:
        if current is not None:
            trial_id, source, cell, status, policy = current
            records.append(
                dm.TrialRecord(trial_id, source, cell, status == "closed", tuple(steps), policy)
            )

    # a trial without steps comes back as one row whose step columns are NULL (the outer join)
    for row in session.execute(query):
        trial_id, source, cell, status, policy, index, k, l, ncov, outcome, padded = row
        if current is None or trial_id != current[0]:
            flush()
            current, steps = (trial_id, source, cell, status, policy), []
        if index is not None:
            steps.append(dm.StepRecord(index, stored_csst(k, l), ncov, outcome, padded))
    flush()
    return records
