"""Trials and steps: what the decision matrix learns from (API.md, "Trials")."""

from __future__ import annotations

import json

from fastapi import APIRouter, Query, Request, Response, status

from service.api.deps import JsonBody, ReadRole, SessionDep, WriteRole, transactional
from service.api.schemas import (
    Point,
    Source,
    StepCreate,
    StepOut,
    TrialClose,
    TrialClosed,
    TrialCreate,
    TrialCreated,
    TrialOut,
)
from service.db import store
from service.db.models import Step, Trial
from service.dmim.policies import teaches_matrix

router = APIRouter(prefix="/v1/trials", tags=["trials"])


def _point(x: float | None, y: float | None) -> Point | None:
    return None if x is None else Point(x=x, y=y)


def step_out(s: Step) -> StepOut:
    return StepOut(
        index=s.index,
        csst=(s.csst_k, s.csst_l) if s.csst_k is not None else None,
        left=_point(s.left_x, s.left_y),
        right=_point(s.right_x, s.right_y),
        ncov=s.ncov,
        iou=s.iou,
        outcome=s.outcome,
        padded=s.padded,
        extra=json.loads(s.extra) if s.extra else None,
        created_at=s.created_at,
    )


def trial_out(t: Trial) -> TrialOut:
    return TrialOut(
        id=t.id,
        source=t.source,
        policy=t.policy,
        cell=t.cell,
        garment_id=t.garment_id,
        max_steps=t.max_steps,
        status=t.status,
        flattened_early=t.flattened_early,
        counted=t.counted,
        matrix_version=t.matrix_version,
        created_at=t.created_at,
        closed_at=t.closed_at,
        steps=[step_out(s) for s in sorted(t.steps, key=lambda s: s.index)],
    )


@router.post("", status_code=201, response_model=TrialCreated, dependencies=[WriteRole, JsonBody])
@transactional
def create_trial(body: TrialCreate, session: SessionDep, response: Response) -> TrialCreated:
    trial, created = store.create_trial(session, store.TrialInput(**body.model_dump()))
    if not created:
        response.status_code = status.HTTP_200_OK
    return TrialCreated(id=trial.id)


@router.get("", response_model=list[TrialOut], dependencies=[ReadRole])
@transactional
def list_trials(
    session: SessionDep,
    source: Source | None = None,
    policy: str | None = Query(None, max_length=100),
    cell: str | None = Query(None, max_length=100),
    status: str | None = Query(None, pattern="^(open|closed)$"),
    limit: int = Query(100, ge=1, le=500),
    offset: int = Query(0, ge=0, le=2**31 - 1),
) -> list[TrialOut]:
    return [
        trial_out(t)
        for t in store.list_trials(session, source, policy, cell, status, limit, offset)
    ]


@router.get("/{trial_id}", response_model=TrialOut, dependencies=[ReadRole])
@transactional
def get_trial(trial_id: str, session: SessionDep) -> TrialOut:
    return trial_out(store.get_trial(session, trial_id))


@router.post(
    "/{trial_id}/steps", status_code=201, response_model=StepOut, dependencies=[WriteRole, JsonBody]
)
@transactional
def add_step(trial_id: str, body: StepCreate, session: SessionDep, response: Response) -> StepOut:
    step, created = store.add_step(
        session,
        trial_id,
        store.StepInput(
            index=body.index,
            csst=body.canonical(),
            left=(body.left.x, body.left.y) if body.left else None,
            right=(body.right.x, body.right.y) if body.right else None,
            ncov=body.ncov,
            iou=body.iou,
            outcome=body.outcome,
            extra=body.extra,
        ),
    )
    if not created:
        response.status_code = status.HTTP_200_OK
    return step_out(step)


@router.post("/{trial_id}/close", response_model=TrialClosed, dependencies=[WriteRole, JsonBody])
@transactional
def close_trial(
    trial_id: str, body: TrialClose, session: SessionDep, request: Request
) -> TrialClosed:
    trial, newly = store.close_trial(session, trial_id, body.flattened_early)
    if newly:
        request.app.state.metrics.trials_closed.labels(
            trial.source, str(trial.counted).lower()
        ).inc()
    return TrialClosed(
        matrix_version=trial.matrix_version,
        counted=trial.counted,
        in_matrix=trial.counted and teaches_matrix(trial.source, trial.policy),
        already_closed=not newly,
    )
