"""Trials and their steps: creating, recording, closing, and the values the statistics read.

Closing a trial is the one write that changes the decision matrix: in one transaction the
trial is marked closed, padded if it flattened early (``service.dmim.padding``), and its
contributions go into the matrix (``service.db.matrix_store.add_version``) under the
matrix's lock. Every function that writes calls ``service.db.transaction.begin_write``
first.
"""

from __future__ import annotations

import json
import math
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from service.db.errors import Conflict, NotFound, Unprocessable
from service.db.matrix_store import add_version, lock_matrix
from service.db.models import Garment, Step, Trial
from service.db.records import stored_csst, trial_record
from service.db.transaction import begin_write, dialect_name
from service.dmim import matrix as dm
from service.dmim import padding
from service.dmim.policies import MASK_POLICIES
from service.dmim.types import Csst


@dataclass(frozen=True)
class TrialInput:
    source: str
    policy: str
    cell: str
    max_steps: int
    garment_id: str | None = None
    id: str | None = None


@dataclass(frozen=True)
class StepInput:
    index: int
    csst: Csst | None
    left: tuple[float, float] | None
    right: tuple[float, float] | None
    ncov: float | None
    iou: float | None
    outcome: str
    extra: dict | None = None


def create_trial(session: Session, body: TrialInput) -> tuple[Trial, bool]:
    """Create a trial; with a client-chosen id the same body again returns it (created=False)."""
    begin_write(session)
    if body.garment_id is not None and session.get(Garment, body.garment_id) is None:
        raise NotFound(f"unknown garment {body.garment_id!r}")
    if body.id is not None:
        existing = session.get(Trial, body.id)
        if existing is not None:
            same = (
                existing.source,
                existing.policy,
                existing.cell,
                existing.max_steps,
                existing.garment_id,
            ) == (body.source, body.policy, body.cell, body.max_steps, body.garment_id)
            if not same:
                raise Conflict(f"trial {body.id!r} exists with a different body")
            return existing, False
    trial = Trial(
        id=body.id or uuid.uuid4().hex,
        source=body.source,
        policy=body.policy,
        cell=body.cell,
        garment_id=body.garment_id,
        max_steps=body.max_steps,
        status="open",
        counted=False,
        created_at=datetime.now(UTC),
    )
    session.add(trial)
    session.flush()
    return trial, True


def get_trial(session: Session, trial_id: str, for_update: bool = False) -> Trial:
    query = select(Trial).where(Trial.id == trial_id).options(selectinload(Trial.steps))
    if for_update and dialect_name(session) == "postgresql":
        query = query.with_for_update()
    trial = session.scalars(query).one_or_none()
    if trial is None:
        raise NotFound(f"unknown trial {trial_id!r}")
    return trial


def list_trials(
    session: Session,
    source: str | None = None,
    policy: str | None = None,
    cell: str | None = None,
    status: str | None = None,
    limit: int = 100,
    offset: int = 0,
) -> list[Trial]:
    query = select(Trial).options(selectinload(Trial.steps))
    for column, value in (
        (Trial.source, source),
        (Trial.policy, policy),
        (Trial.cell, cell),
        (Trial.status, status),
    ):
        if value is not None:
            query = query.where(column == value)
    query = query.order_by(Trial.created_at.desc(), Trial.id).limit(limit).offset(offset)
    return list(session.scalars(query))


def _step_key(step: Step) -> tuple:
    csst = stored_csst(step.csst_k, step.csst_l)
    left = (step.left_x, step.left_y) if step.left_x is not None else None
    right = (step.right_x, step.right_y) if step.right_x is not None else None
    extra = json.loads(step.extra) if step.extra else None
    return (csst, left, right, step.ncov, step.iou, step.outcome, extra)


def _input_key(body: StepInput) -> tuple:
    left = (float(body.left[0]), float(body.left[1])) if body.left is not None else None
    right = (float(body.right[0]), float(body.right[1])) if body.right is not None else None
    return (body.csst, left, right, body.ncov, body.iou, body.outcome, body.extra or None)


def add_step(session: Session, trial_id: str, body: StepInput) -> tuple[Step, bool]:
    """Record a step; the same index and body again is a no-op (created=False), a different body 409."""
    begin_write(session)
    trial = get_trial(session, trial_id, for_update=True)
    if not 1 <= body.index <= trial.max_steps:
        raise Unprocessable(
            f"step index {body.index} out of range 1..{trial.max_steps} for trial {trial_id!r}"
        )
    existing = next((s for s in trial.steps if s.index == body.index), None)
    if existing is not None:
        if existing.padded:
            raise Conflict(f"step {body.index} was padded when the trial closed")
        if _step_key(existing) != _input_key(body):
            raise Conflict(f"step {body.index} of trial {trial_id!r} exists with a different body")
        return existing, False
    if trial.status != "open":
        raise Conflict(f"trial {trial_id!r} is closed")
    if body.outcome == "ok" and body.csst is None and trial.policy not in MASK_POLICIES:
        raise Unprocessable(
            f"an ok step needs csst (only the mask baselines {', '.join(MASK_POLICIES)} "
            f"choose without seams); trial {trial_id!r} is of policy {trial.policy!r}"
        )
    expected = len(trial.steps) + 1
    if body.index != expected:
        raise Conflict(
            f"step {expected} of trial {trial_id!r} must be posted before step {body.index}"
        )
    step = Step(
        trial_id=trial.id,
        index=body.index,
        csst_k=body.csst[0] if body.csst else None,
        csst_l=body.csst[1] if body.csst else None,
        left_x=body.left[0] if body.left else None,
        left_y=body.left[1] if body.left else None,
        right_x=body.right[0] if body.right else None,
        right_y=body.right[1] if body.right else None,
        ncov=body.ncov,
        iou=body.iou,
        outcome=body.outcome,
        padded=False,
        extra=json.dumps(body.extra, sort_keys=True) if body.extra else None,
        created_at=datetime.now(UTC),
    )
    session.add(step)
    session.flush()
    trial.steps.append(step)
    return step, True


def close_trial(session: Session, trial_id: str, flattened_early: bool) -> tuple[Trial, bool]:
    """Close a trial, pad it if flattened early, update the matrix; returns (trial, newly_closed).

    The padded steps are those ``service.dmim.padding.pad_flattened`` returns; a trial it
    cannot pad is ``Unprocessable``. Closing again with the same ``flattened_early`` returns
    the trial as it is (a retried request loses nothing and adds nothing); with a different
    one it is a conflict.
    """
    begin_write(session)
    lock_matrix(session)
    trial = get_trial(session, trial_id, for_update=True)
    if trial.status == "closed":
        if trial.flattened_early != flattened_early:
            raise Conflict(
                f"trial {trial_id!r} was already closed with flattened_early={trial.flattened_early}"
            )
        return trial, False
    if flattened_early:
        measured = [padding.MeasuredStep(s.index, s.ncov, s.iou) for s in trial.steps]
        try:
            pads = padding.pad_flattened(measured, trial.max_steps)
        except padding.PaddingError as exc:
            raise Unprocessable(str(exc)) from None
        for p in pads:
            pad = Step(
                trial_id=trial.id,
                index=p.index,
                ncov=p.ncov,
                iou=p.iou,
                outcome=p.outcome,
                padded=True,
                created_at=datetime.now(UTC),
            )
            session.add(pad)
            trial.steps.append(pad)
    trial.status = "closed"
    trial.flattened_early = flattened_early
    trial.closed_at = datetime.now(UTC)
    session.flush()
    record = trial_record(trial)
    items = dm.contributions(record)
    trial.counted = record.counted
    trial.matrix_version = add_version(session, trial.id, items)
    return trial, True


def step_values(
    session: Session,
    policy: str | None = None,
    cell: str | None = None,
    source: str | None = None,
) -> dict[int, tuple[list[float], list[float]]]:
    """Per step index: the ncov and IoU values of counted trials (padded steps included)."""
    query = select(Step.index, Step.ncov, Step.iou).join(Trial).where(Trial.counted.is_(True))
    for column, value in ((Trial.policy, policy), (Trial.cell, cell), (Trial.source, source)):
        if value is not None:
            query = query.where(column == value)
    out: dict[int, tuple[list[float], list[float]]] = {}
    for index, ncov, iou in session.execute(query.order_by(Step.index)):
        ncovs, ious = out.setdefault(index, ([], []))
        if ncov is not None and math.isfinite(ncov):
            ncovs.append(ncov)
        if iou is not None and math.isfinite(iou):
            ious.append(iou)
    return out
