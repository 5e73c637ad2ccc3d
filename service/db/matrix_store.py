"""The decision matrix in the store: its running sums, its versions, its recomputation.

The sums change only when a trial closes (``service.db.trials.close_trial``), in the
close's transaction: the trial's contributions (``service.dmim.matrix``) are added to the
running sums per CSST and a new matrix version records them. On PostgreSQL a
transaction-level advisory lock (``lock_matrix``) serialises those writes across
replicas, so the versions form one history.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import func, select, text
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from service.db.models import MatrixSum, MatrixVersion
from service.db.records import all_trial_records
from service.db.transaction import begin_write, dialect_name
from service.dmim import matrix as dm
from service.dmim.types import Csst

_CLOSE_LOCK_KEY = 0x5153  # advisory lock id for matrix writes ("SIS")


def lock_matrix(session: Session) -> None:
    """Serialise the matrix's writers: on PostgreSQL an advisory lock held until the
    transaction ends; SQLite's write lock (``begin_write``) already does it there."""
    if dialect_name(session) == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _CLOSE_LOCK_KEY})


def add_to_sums(session: Session, items: Sequence[dm.Contribution]) -> None:
    """Add each contribution to its running sum (an upsert per CSST)."""
    insert = postgresql.insert if dialect_name(session) == "postgresql" else sqlite.insert
    for c in items:
        stmt = insert(MatrixSum).values(
            attribution=c.attribution,
            source=c.source,
            policy=c.policy,
            cell=c.cell,
            k=c.csst[0],
            l=c.csst[1],
            sum_r=c.r,
            n=1,
        )
        stmt = stmt.on_conflict_do_update(
            index_elements=["attribution", "source", "policy", "cell", "k", "l"],
            set_={"sum_r": MatrixSum.sum_r + c.r, "n": MatrixSum.n + 1},
        )
        session.execute(stmt)


def add_version(session: Session, trial_id: str, items: Sequence[dm.Contribution]) -> int:
    """Add a closed trial's contributions to the running sums and record them as a new
    version; returns the version's number. The caller holds ``lock_matrix``."""
    add_to_sums(session, items)
    version = MatrixVersion(
        trial_id=trial_id,
        created_at=datetime.now(UTC),
        contributions=json.dumps([c.as_json() for c in items]),
    )
    session.add(version)
    session.flush()
    return version.version


def matrix_version(session: Session) -> int:
    return int(
        session.execute(select(func.coalesce(func.max(MatrixVersion.version), 0))).scalar_one()
    )


def _sum_rows(session: Session) -> list[tuple[str, str, str, str, Csst, float, int]]:
    return [
        (r.attribution, r.source, r.policy, r.cell, (r.k, r.l), r.sum_r, r.n)
        for r in session.scalars(select(MatrixSum))
    ]


def matrix_entries(
    session: Session,
    attribution: str = "first_step",
    sources: Iterable[str] | None = None,
    cell: str | None = None,
    policies: Iterable[str] | None = None,
) -> list[dm.MatrixEntry]:
    """u_kl from the running sums (the incremental path)."""
    return dm.entries_from_sums(_sum_rows(session), attribution, sources, cell, policies)


def recomputed_entries(
    session: Session,
    attribution: str = "first_step",
    sources: Iterable[str] | None = None,
    cell: str | None = None,
    policies: Iterable[str] | None = None,
) -> list[dm.MatrixEntry]:
    """u_kl recomputed from every stored step (the reference path)."""
    return dm.recompute(all_trial_records(session), attribution, sources, cell, policies)


def rebuild_sums(session: Session) -> int:
    """Replace the running sums by a full recomputation; returns the number of rows written."""
    begin_write(session)
    lock_matrix(session)
    session.query(MatrixSum).delete()
    sums = dm.MatrixSums()
    for record in all_trial_records(session):
        sums.add_all(dm.contributions(record))
    for (attribution, source, policy, cell, (k, l)), v in sums.sums.items():
        session.add(
            MatrixSum(
                attribution=attribution,
                source=source,
                policy=policy,
                cell=cell,
                k=k,
                l=l,
                sum_r=v.sum_r,
                n=v.n,
            )
        )
    session.flush()
    return len(sums.sums)


@dataclass(frozen=True)
class HistoryVersion:
    version: int
    created_at: datetime
    trial_id: str | None
    entries: list[dm.MatrixEntry]


def matrix_history(
    session: Session,
    attribution: str = "first_step",
    sources: Iterable[str] | None = None,
    cell: str | None = None,
    policies: Iterable[str] | None = None,
) -> list[HistoryVersion]:
    """Every version, oldest first, replaying each version's contributions."""
    wanted = set(sources) if sources is not None else None
    wanted_policies = set(policies) if policies is not None else None
    sums = dm.MatrixSums()
    out: list[HistoryVersion] = []
    for v in session.scalars(select(MatrixVersion).order_by(MatrixVersion.version)):
        for c in json.loads(v.contributions):
            if c["attribution"] != attribution:
                continue
            if wanted is not None and c["source"] not in wanted:
                continue
            if cell is not None and c["cell"] != cell:
                continue
            if (
                wanted_policies is not None
                and c["source"] != "human"
                and c.get("policy", "") not in wanted_policies
            ):
                continue
            sums.add(
                dm.Contribution(
                    c["attribution"],
                    c["source"],
                    c.get("policy", ""),
                    c["cell"],
                    (c["k"], c["l"]),
                    c["r"],
                )
            )
        rows = [(a, s, p, ce, csst, x.sum_r, x.n) for (a, s, p, ce, csst), x in sums.sums.items()]
        out.append(
            HistoryVersion(
                v.version, v.created_at, v.trial_id, dm.entries_from_sums(rows, attribution)
            )
        )
    return out
