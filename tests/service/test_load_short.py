"""A short form of bench/load.py: eight robots at once on one app (SQLite and PostgreSQL),
each running trials with grasps, steps, step images and a close sent twice at once, while
/healthz is asked in a loop. No 5xx, /healthz always answers, and the audit holds: every
acknowledged step stored once, every trial counted once, the running matrix equal to its
recomputation."""

from __future__ import annotations

import io
import random
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from PIL import Image
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models import MatrixVersion
from tests.service.test_races import same_entries

ROBOTS = 8
TRIALS_PER_ROBOT = 3


def _png() -> bytes:
    buffer = io.BytesIO()
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)).save(buffer, "PNG")
    return buffer.getvalue()


def _robot(client, n: int, png: bytes, statuses: list, acknowledged: dict) -> None:
    rng = random.Random(n)
    for t in range(TRIALS_PER_ROBOT):
        trial_id = f"short-{n}-{t}-load"
        r = client.post("/v1/trials", json={"id": trial_id, "source": "robot", "policy": "sis"})
        statuses.append(r.status_code)
        for index in range(1, rng.randint(1, 5) + 1):
            candidates = {
                "segments": [
                    # 80 px apart: a pair must be 64 px apart (DMIM)
                    {
                        "type": rng.choice(["solid", "dotted"]),
                        "x1": 80 * i,
                        "y1": 0,
                        "x2": 80 * i,
                        "y2": 9,
                    }
                    for i in range(rng.randint(2, 8))
                ],
                "crossings": [{"type": "shoulder", "x": rng.uniform(0, 500), "y": 3.0}],
            }
            g = client.post("/v1/grasp", json={"candidates": candidates})
            statuses.append(g.status_code)
            d = g.json()
            step = {
                "index": index,
                "csst": d["csst"],
                "left": d["left"],
                "right": d["right"],
                "ncov": round(0.1 * index + 0.01 * n, 4),
            }
            s = client.post(f"/v1/trials/{trial_id}/steps", json=step)
            statuses.append(s.status_code)
            if s.status_code == 201:
                acknowledged[(trial_id, index)] = step["ncov"]
            if index == 1:
                i = client.post(
                    f"/v1/trials/{trial_id}/steps/1/images",
                    files={"image": ("s.png", png, "image/png")},
                )
                statuses.append(i.status_code)
        url = f"/v1/trials/{trial_id}/close"
        with ThreadPoolExecutor(2) as pool:
            futures = [
                pool.submit(client.post, url, json={"flattened_early": False}) for _ in range(2)
            ]
            closes = [f.result() for f in futures]
        statuses.extend(c.status_code for c in closes)


@pytest.mark.slow
def test_eight_robots_at_once(client, backend):
    png = _png()
    statuses: list[int] = []
    acknowledged: dict = {}
    health: list[int] = []
    done = threading.Event()

    def probe():
        while not done.is_set():
            health.append(client.get("/healthz").status_code)
            done.wait(0.05)

    prober = threading.Thread(target=probe)
    prober.start()
    with ThreadPoolExecutor(ROBOTS) as pool:
        list(pool.map(lambda n: _robot(client, n, png, statuses, acknowledged), range(ROBOTS)))
    done.set()
    prober.join()

    assert statuses and all(s < 500 for s in statuses), sorted(set(statuses))
    assert set(statuses) <= {200, 201}
    assert health and set(health) == {200}
    stored = {}
    for n in range(ROBOTS):
        for t in range(TRIALS_PER_ROBOT):
            trial = client.get(f"/v1/trials/short-{n}-{t}-load").json()
            assert trial["status"] == "closed"
            for s in trial["steps"]:
                assert (trial["id"], s["index"]) not in stored
                stored[(trial["id"], s["index"])] = s["ncov"]
    assert stored == acknowledged
    engine = backend.engine()
    with Session(engine) as session:
        per_trial = session.execute(
            select(MatrixVersion.trial_id, func.count()).group_by(MatrixVersion.trial_id)
        ).all()
    engine.dispose()
    assert len(per_trial) == ROBOTS * TRIALS_PER_ROBOT and {c for _, c in per_trial} == {1}
    for attribution in ("first_step", "every_step"):
        running = client.get(f"/v1/decision-matrix?attribution={attribution}").json()
        full = client.get(f"/v1/decision-matrix?attribution={attribution}&recompute=true").json()
        assert same_entries(running["entries"], full["entries"]), attribution
