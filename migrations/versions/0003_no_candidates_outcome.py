"""Step outcome ``no_candidates``: the perception found no candidate pair to grasp.

Such a step was recorded as a ``grasp_failure`` before; it is its own outcome now (not
a failure of the cell), and like every outcome other than ``ok`` its trial is kept and
not counted. Downgrading refuses while such steps exist, rather than relabel them.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

OLD = "outcome IN ('ok', 'grasp_failure', 'motion_failure', 'release_failure')"
NEW = "outcome IN ('ok', 'grasp_failure', 'motion_failure', 'release_failure', 'no_candidates')"


def _replace(condition: str) -> None:
    with op.batch_alter_table("steps", recreate="auto") as batch:
        batch.drop_constraint("ck_steps_outcome", type_="check")
        batch.create_check_constraint("ck_steps_outcome", condition)


def upgrade() -> None:
    _replace(NEW)


def downgrade() -> None:
    count = op.get_bind().scalar(
        sa.text("SELECT COUNT(*) FROM steps WHERE outcome = 'no_candidates'")
    )
    if count:
        raise RuntimeError(
            f"{count} step(s) have the outcome no_candidates, which revision 0002 cannot hold; "
            "export the trials (sis db export-trials) and delete them first"
        )
    _replace(OLD)
