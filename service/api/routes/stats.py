"""Per-step statistics and policy comparison (API.md, "Statistics"; paper, Table II)."""

from __future__ import annotations

from fastapi import APIRouter, Query

from service.api.deps import ReadRole, SessionDep, transactional
from service.api.schemas import CompareStep, Source, StepStats
from service.db import store
from service.dmim.stats import mean_ci95, welch_greater

router = APIRouter(prefix="/v1/stats", tags=["statistics"])


@router.get("/steps", response_model=list[StepStats], dependencies=[ReadRole])
@transactional
def steps(
    session: SessionDep,
    policy: str | None = None,
    cell: str | None = None,
    source: Source | None = None,
) -> list[StepStats]:
    out = []
    for index, (ncovs, ious) in sorted(store.step_values(session, policy, cell, source).items()):
        n, i = mean_ci95(ncovs), mean_ci95(ious)
        out.append(
            StepStats(
                step=index,
                n=n.n,
                ncov_mean=n.mean,
                ncov_ci95=n.ci95,
                iou_mean=i.mean,
                iou_ci95=i.ci95,
                iou_n=i.n,
            )
        )
    return out


@router.get("/compare", response_model=list[CompareStep], dependencies=[ReadRole])
@transactional
def compare(
    session: SessionDep,
    a: str = Query(min_length=1, description="Policy a (H1: a beats b)"),
    b: str = Query(min_length=1),
    cell: str | None = None,
) -> list[CompareStep]:
    values_a = store.step_values(session, a, cell)
    values_b = store.step_values(session, b, cell)
    out = []
    for index in sorted(set(values_a) | set(values_b)):
        na, ia = values_a.get(index, ([], []))
        nb, ib = values_b.get(index, ([], []))
        out.append(
            CompareStep(
                step=index,
                p_ncov=welch_greater(na, nb),
                p_iou=welch_greater(ia, ib),
                n_a=len(na),
                n_b=len(nb),
                ncov_mean_a=mean_ci95(na).mean,
                ncov_mean_b=mean_ci95(nb).mean,
            )
        )
    return out
