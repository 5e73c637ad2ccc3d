"""The decision matrix and its history (API.md, "Decision matrix")."""

from __future__ import annotations

from fastapi import APIRouter, Query

from service.api.deps import ReadRole, SessionDep, transactional
from service.api.problems import Problem
from service.api.schemas import (
    Attribution,
    DecisionMatrixOut,
    HistoryOut,
    HistoryVersionOut,
    MatrixEntryOut,
)
from service.db import store
from service.dmim.matrix import MatrixEntry
from service.dmim.policies import NotADmimPolicy, check_dmim_policies
from service.dmim.types import DM_TYPES, SOURCES

router = APIRouter(prefix="/v1/decision-matrix", tags=["decision matrix"])


def parse_sources(sources: str | None) -> list[str]:
    if sources is None or sources.strip() == "":
        return list(SOURCES)
    names = [s.strip() for s in sources.split(",") if s.strip()]
    unknown = [s for s in names if s not in SOURCES]
    if unknown:
        raise Problem(
            422,
            "Invalid request",
            f"unknown source(s) {', '.join(unknown)}; use human, robot",
            "invalid-request",
        )
    return names


POLICIES_DESCRIPTION = (
    "Comma-separated DMIM policies (sis, sis-init, sis-no-seams, sis-ucb) whose robot trials "
    "enter; human demonstrations are chosen by sources. Baseline trials (random, mask-random, "
    "mask-farthest, +gt-seams) never "
    "enter U, so naming one is a 422"
)


def parse_policies(policies: str | None) -> list[str] | None:
    if policies is None or policies.strip() == "":
        return None
    names = [p.strip() for p in policies.split(",") if p.strip()]
    try:
        return check_dmim_policies(names)
    except NotADmimPolicy as exc:
        raise Problem(422, "Invalid request", str(exc), "invalid-request") from None


def entries_out(entries: list[MatrixEntry]) -> list[MatrixEntryOut]:
    return [
        MatrixEntryOut(k=e.csst[0], l=e.csst[1], score=e.score, trials=e.trials) for e in entries
    ]


@router.get("", response_model=DecisionMatrixOut, dependencies=[ReadRole])
@transactional
def decision_matrix(
    session: SessionDep,
    sources: str | None = Query(
        None, description="Comma-separated: human,robot (human only = U_init)"
    ),
    cell: str | None = None,
    attribution: Attribution = "first_step",
    recompute: bool = Query(
        False, description="Recompute from every stored step instead of the running sums"
    ),
    policies: str | None = Query(None, description=POLICIES_DESCRIPTION),
) -> DecisionMatrixOut:
    names = parse_sources(sources)
    wanted = parse_policies(policies)
    compute = store.recomputed_entries if recompute else store.matrix_entries
    entries = compute(session, attribution, names, cell, wanted)
    return DecisionMatrixOut(
        version=store.matrix_version(session),
        types=list(DM_TYPES),
        attribution=attribution,
        sources=names,
        policies=wanted,
        cell=cell,
        entries=entries_out(entries),
    )


@router.get("/history", response_model=HistoryOut, dependencies=[ReadRole])
@transactional
def history(
    session: SessionDep,
    sources: str | None = None,
    cell: str | None = None,
    attribution: Attribution = "first_step",
    policies: str | None = Query(None, description=POLICIES_DESCRIPTION),
) -> HistoryOut:
    names = parse_sources(sources)
    wanted = parse_policies(policies)
    versions = store.matrix_history(session, attribution, names, cell, wanted)
    return HistoryOut(
        types=list(DM_TYPES),
        attribution=attribution,
        sources=names,
        policies=wanted,
        versions=[
            HistoryVersionOut(
                version=v.version,
                created_at=v.created_at,
                trial_id=v.trial_id,
                entries=entries_out(v.entries),
            )
            for v in versions
        ],
    )
