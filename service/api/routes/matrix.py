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
) -> DecisionMatrixOut:
    names = parse_sources(sources)
    compute = store.recomputed_entries if recompute else store.matrix_entries
    entries = compute(session, attribution, names, cell)
    return DecisionMatrixOut(
        version=store.matrix_version(session),
        types=list(DM_TYPES),
        attribution=attribution,
        sources=names,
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
) -> HistoryOut:
    names = parse_sources(sources)
    versions = store.matrix_history(session, attribution, names, cell)
    return HistoryOut(
        types=list(DM_TYPES),
        attribution=attribution,
        sources=names,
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
