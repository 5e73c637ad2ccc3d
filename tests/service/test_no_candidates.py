"""``no_candidates``: a step whose perception found no candidate pair. /v1/grasp answers
422 no-candidate-pair; the step is stored with that outcome (not a grasp failure), and
like a failure its trial is kept and not counted in U. SQLite and PostgreSQL."""

from __future__ import annotations

import pytest
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from service.db import migrate
from tests.service.helpers import run_trial


def test_grasp_with_no_pair_is_a_422_problem(client):
    one = {"type": "shoulder", "x": 10.0, "y": 10.0}
    for policy in ("sis", "sis-init", "sis-no-seams", "random"):
        r = client.post("/v1/grasp", json={"candidates": {"crossings": [one]}, "policy": policy})
        assert r.status_code == 422, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["title"] == "No candidate pair"
        assert body["type"].endswith("/no-candidate-pair")


def test_a_pair_closer_than_the_arms_can_grasp_is_no_candidate_pair(client):
    # two detections of one shoulder, 40 px apart: not a pair for any policy
    close = [{"type": "shoulder", "x": 300.0, "y": 200.0}, {"type": "shoulder", "x": 330, "y": 226}]
    for policy in ("sis", "sis-init", "sis-no-seams", "sis-ucb", "random"):
        body = {"candidates": {"crossings": close}, "policy": policy, "seed": 3}
        r = client.post("/v1/grasp", json=body)
        assert r.status_code == 422, r.text
        assert r.json()["type"].endswith("/no-candidate-pair")
        assert "px apart" in r.json()["detail"]
    # with a bottom hem far away, the pair is one shoulder and the hem
    far = [*close, {"type": "bottom_hem", "x": 320.0, "y": 500.0}]
    r = client.post("/v1/grasp", json={"candidates": {"crossings": far}, "policy": "sis"})
    assert r.status_code == 200, r.text
    assert r.json()["csst"] == ["shoulder", "bottom_hem"]


def test_a_no_candidates_step_is_kept_and_not_counted(client):
    run_trial(client, [0.5], policy="sis")
    before = client.get("/v1/decision-matrix").json()["entries"]
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis", "cell": "cell-a"})
    trial_id = r.json()["id"]
    step = {"index": 1, "ncov": 0.3, "outcome": "no_candidates", "extra": {"reason": "x"}}
    assert client.post(f"/v1/trials/{trial_id}/steps", json=step).status_code == 201
    assert client.post(f"/v1/trials/{trial_id}/steps", json=step).status_code == 200
    closed = client.post(f"/v1/trials/{trial_id}/close", json={"flattened_early": False})
    assert closed.status_code == 200, closed.text
    assert closed.json()["counted"] is False and closed.json()["in_matrix"] is False
    trial = client.get(f"/v1/trials/{trial_id}").json()
    assert [(s["outcome"], s["csst"]) for s in trial["steps"]] == [("no_candidates", None)]
    for recompute in ("false", "true"):
        after = client.get("/v1/decision-matrix", params={"recompute": recompute}).json()
        assert after["entries"] == before
    # after an ok step too: the trial is not counted
    closed = run_trial(client, [0.9, 0.9], policy="sis", outcomes=["ok", "no_candidates"])
    assert closed["counted"] is False
    assert client.get("/v1/decision-matrix").json()["entries"] == before
    assert client.get("/v1/stats/steps", params={"policy": "sis"}).json()[0]["n"] == 1


def test_an_unknown_outcome_is_refused(client):
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis", "cell": "c"})
    step = {"index": 1, "ncov": 0.3, "outcome": "nothing_seen"}
    r = client.post(f"/v1/trials/{r.json()['id']}/steps", json=step)
    assert r.status_code == 422 and "no_candidates" in r.text


def test_downgrade_refuses_while_no_candidates_steps_exist(client, backend):
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis", "cell": "c"})
    trial_id = r.json()["id"]
    step = {"index": 1, "ncov": 0.3, "outcome": "no_candidates"}
    assert client.post(f"/v1/trials/{trial_id}/steps", json=step).status_code == 201
    engine = backend.engine()
    with pytest.raises(RuntimeError, match="no_candidates"):
        migrate.downgrade(engine, "0002")
    assert migrate.current_revision(engine) == migrate.head_revision()
    with engine.begin() as conn:
        conn.execute(text("DELETE FROM steps"))
    migrate.downgrade(engine, "0002")
    with engine.begin() as conn, pytest.raises(IntegrityError):
        conn.execute(
            text(
                'INSERT INTO steps (trial_id, "index", outcome, padded, created_at) '
                "VALUES (:t, 1, 'no_candidates', false, CURRENT_TIMESTAMP)"
            ),
            {"t": trial_id},
        )
    migrate.upgrade(engine)
    engine.dispose()
