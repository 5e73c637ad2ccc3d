"""Concurrent writers on one trial (SQLite and PostgreSQL): a close retried while the first is
in flight counts once, and a step racing its trial's close either lands before the close
(and is counted) or is refused with a 409 problem."""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models import MatrixVersion
from tests.service.helpers import step_body

TRIALS = 20
CLOSES = 3


def same_entries(a: list[dict], b: list[dict]) -> bool:
    """The same CSSTs with the same M_kl and u_kl (to rounding: sums against means)."""
    key = lambda e: (e["k"], e["l"])  # noqa: E731
    a, b = sorted(a, key=key), sorted(b, key=key)
    return [(key(e), e["trials"]) for e in a] == [(key(e), e["trials"]) for e in b] and all(
        math.isclose(x["score"], y["score"], rel_tol=1e-9, abs_tol=1e-12)
        for x, y in zip(a, b, strict=True)
    )


def _race_one(client, pool: ThreadPoolExecutor, n: int) -> dict:
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis", "cell": "race"})
    assert r.status_code == 201, r.text
    trial_id = r.json()["id"]
    for i, ncov in enumerate((0.3, 0.45), start=1):
        r = client.post(f"/v1/trials/{trial_id}/steps", json=step_body(i, ncov))
        assert r.status_code == 201, r.text
    barrier = threading.Barrier(CLOSES + 1)
    # vary the step's CSST, so a step that lands (or not) changes the every_step matrix
    csst = ("shoulder", "bottom_hem") if n % 2 else ("neck_point", "solid")

    def close():
        barrier.wait()
        return client.post(f"/v1/trials/{trial_id}/close", json={"flattened_early": True})

    def step():
        barrier.wait()
        return client.post(f"/v1/trials/{trial_id}/steps", json=step_body(3, 0.8, csst))

    futures = [pool.submit(close) for _ in range(CLOSES)] + [pool.submit(step)]
    closes = [f.result() for f in futures[:CLOSES]]
    step_reply = futures[-1].result()
    return {"id": trial_id, "closes": closes, "step": step_reply}


def test_retried_close_and_racing_step_count_once(make_client, backend):
    # the thread pool of the app must be larger than the racers, or the race is serialised
    client = make_client()
    outcomes = []
    with ThreadPoolExecutor(CLOSES + 1) as pool:
        for n in range(TRIALS):
            outcomes.append(_race_one(client, pool, n))

    landed = 0
    for o in outcomes:
        statuses = [r.status_code for r in o["closes"]]
        assert statuses == [200] * CLOSES, [r.text for r in o["closes"]]
        fresh = [r.json()["already_closed"] for r in o["closes"]].count(False)
        assert fresh == 1, [r.json() for r in o["closes"]]
        versions = {r.json()["matrix_version"] for r in o["closes"]}
        assert len(versions) == 1
        assert o["step"].status_code in (201, 409), o["step"].text
        trial = client.get(f"/v1/trials/{o['id']}").json()
        steps = {s["index"]: s for s in trial["steps"]}
        assert sorted(steps) == [1, 2, 3, 4, 5]
        if o["step"].status_code == 201:
            landed += 1
            assert not steps[3]["padded"] and steps[3]["ncov"] == 0.8
            assert all(steps[i]["padded"] and steps[i]["ncov"] == 0.8 for i in (4, 5))
        else:
            assert o["step"].headers["content-type"].startswith("application/problem+json")
            assert steps[3]["padded"] and steps[3]["ncov"] == 0.45

    engine = backend.engine()
    with Session(engine) as session:
        counts = dict(
            session.execute(
                select(MatrixVersion.trial_id, func.count()).group_by(MatrixVersion.trial_id)
            ).all()
        )
    engine.dispose()
    assert {o["id"]: counts.get(o["id"]) for o in outcomes} == {o["id"]: 1 for o in outcomes}

    for attribution in ("first_step", "every_step"):
        running = client.get(f"/v1/decision-matrix?attribution={attribution}").json()
        full = client.get(f"/v1/decision-matrix?attribution={attribution}&recompute=true").json()
        assert same_entries(running["entries"], full["entries"]), attribution
    first = client.get("/v1/decision-matrix").json()["entries"]
    assert sum(e["trials"] for e in first) == TRIALS
    # both outcomes of the step race are legal; print which happened for the record
    print(f"{backend.name}: the racing step landed before the close in {landed}/{TRIALS} trials")
