"""Decision-matrix sums per policy; only the trials that teach the matrix are summed.

The running sums get a ``policy`` key (``GET /v1/decision-matrix?policies=``), and the
rule of ``service.dmim.policies`` applies to what is already stored: the sums are
rebuilt from the stored steps, and each version's recorded contributions are rewritten
with the policy, a baseline trial's (``random``, ``…+gt-seams``) left empty. Downgrading
sums the rows over the policies again (the baseline trials stay out).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def _records(bind) -> list:
    from service.dmim import matrix as dm

    rows = bind.execute(
        sa.text(
            'SELECT t.id, t.source, t.cell, t.status, t.policy, s."index", s.csst_k, '
            "s.csst_l, s.ncov, s.outcome, s.padded FROM trials t "
            'LEFT JOIN steps s ON s.trial_id = t.id ORDER BY t.id, s."index"'
        )
    )
    by_trial: dict[str, tuple[tuple, list]] = {}
    for row in rows:
        _head, steps = by_trial.setdefault(row[0], ((row[1], row[2], row[3], row[4]), []))
        if row[5] is not None:
            csst = (row[6], row[7]) if row[6] is not None else None
            steps.append(dm.StepRecord(row[5], csst, row[8], row[9], bool(row[10])))
    return [
        dm.TrialRecord(tid, source, cell, status == "closed", tuple(steps), policy)
        for tid, ((source, cell, status, policy), steps) in by_trial.items()
    ]


def upgrade() -> None:
    from service.dmim import matrix as dm

    op.drop_table("matrix_sums")
    sums = op.create_table(
        "matrix_sums",
        sa.Column("attribution", sa.String(20), primary_key=True),
        sa.Column("source", sa.String(10), primary_key=True),
        sa.Column("policy", sa.String(100), primary_key=True),
        sa.Column("cell", sa.String(100), primary_key=True),
        sa.Column("k", sa.String(20), primary_key=True),
        sa.Column("l", sa.String(20), primary_key=True),
        sa.Column("sum_r", sa.Float, nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
    )
    bind = op.get_bind()
    records = _records(bind)
    if not records:
        return
    totals = dm.MatrixSums()
    by_id = {}
    for record in records:
        items = dm.contributions(record)
        totals.add_all(items)
        by_id[record.id] = json.dumps([c.as_json() for c in items])
    op.bulk_insert(
        sums,
        [
            {
                "attribution": a,
                "source": s,
                "policy": p,
                "cell": c,
                "k": k,
                "l": l,
                "sum_r": v.sum_r,
                "n": v.n,
            }
            for (a, s, p, c, (k, l)), v in totals.sums.items()
        ],
    )
    for trial_id, contributions in by_id.items():
        bind.execute(
            sa.text("UPDATE matrix_versions SET contributions = :c WHERE trial_id = :t"),
            {"c": contributions, "t": trial_id},
        )


def downgrade() -> None:
    op.create_table(
        "matrix_sums_0001",
        sa.Column("attribution", sa.String(20), primary_key=True),
        sa.Column("source", sa.String(10), primary_key=True),
        sa.Column("cell", sa.String(100), primary_key=True),
        sa.Column("k", sa.String(20), primary_key=True),
        sa.Column("l", sa.String(20), primary_key=True),
        sa.Column("sum_r", sa.Float, nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
    )
    op.execute(
        "INSERT INTO matrix_sums_0001 (attribution, source, cell, k, l, sum_r, n) "
        "SELECT attribution, source, cell, k, l, SUM(sum_r), SUM(n) FROM matrix_sums "
        "GROUP BY attribution, source, cell, k, l"
    )
    op.drop_table("matrix_sums")
    op.rename_table("matrix_sums_0001", "matrix_sums")
