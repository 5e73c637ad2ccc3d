"""Migration 0002 on a store written under 0001: the sums gain their policy, a baseline
trial's contribution leaves U, and the history replays to the rebuilt sums."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import pytest
from sqlalchemy import text
from sqlalchemy.orm import Session

from service.db import migrate, store


def _old_trial(conn, trial_id: str, policy: str, ncovs: list[float], version: int) -> None:
    now = datetime.now(UTC)
    conn.execute(
        text(
            "INSERT INTO trials (id, source, policy, cell, max_steps, status, flattened_early, "
            "counted, matrix_version, created_at, closed_at) VALUES (:id, 'robot', :p, 'a', "
            ":m, 'closed', false, true, :v, :now, :now)"
        ),
        {"id": trial_id, "p": policy, "m": len(ncovs), "v": version, "now": now},
    )
    for index, ncov in enumerate(ncovs, start=1):
        conn.execute(
            text(
                'INSERT INTO steps (trial_id, "index", csst_k, csst_l, ncov, outcome, padded, '
                "created_at) VALUES (:t, :i, 'shoulder', 'shoulder', :n, 'ok', false, :now)"
            ),
            {"t": trial_id, "i": index, "n": ncov, "now": now},
        )
    r = sum(ncovs) / len(ncovs)
    old = [
        {"attribution": "first_step", "source": "robot", "cell": "a", "k": "shoulder",
         "l": "shoulder", "r": r}
    ]  # fmt: skip
    conn.execute(
        text(
            "INSERT INTO matrix_versions (version, created_at, trial_id, contributions) "
            "VALUES (:v, :now, :t, :c)"
        ),
        {"v": version, "now": now, "t": trial_id, "c": json.dumps(old)},
    )


def test_upgrade_takes_baseline_trials_out_of_u(backend):
    engine = backend.engine()
    migrate.upgrade(engine, "0001")
    with engine.begin() as conn:
        _old_trial(conn, "t-sis", "sis", [0.4, 0.6], 1)
        _old_trial(conn, "t-random", "random", [1.0, 1.0], 2)
        # the 0001 service summed both trials
        conn.execute(
            text(
                "INSERT INTO matrix_sums (attribution, source, cell, k, l, sum_r, n) "
                "VALUES ('first_step', 'robot', 'a', 'shoulder', 'shoulder', 1.5, 2)"
            )
        )
    migrate.upgrade(engine)
    with Session(engine) as session:
        for attribution in ("first_step", "every_step"):
            kept = store.matrix_entries(session, attribution)
            assert kept == store.recomputed_entries(session, attribution)
            # every_step: each of t-sis's two steps counts; t-random's none
            assert [e.trials for e in kept] == [1 if attribution == "first_step" else 2]
        (entry,) = store.matrix_entries(session)
        assert entry.score == pytest.approx(0.5) and entry.trials == 1
        history = store.matrix_history(session)
        assert [v.trial_id for v in history] == ["t-sis", "t-random"]
        assert history[0].entries == history[1].entries == [entry]
        assert store.matrix_entries(session, policies=["sis-no-seams"], sources=["robot"]) == []
    migrate.downgrade(engine, "0001")
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT attribution, n FROM matrix_sums ORDER BY 1")).all()
    assert [tuple(r) for r in rows] == [("every_step", 2), ("first_step", 1)]
    engine.dispose()
