"""Replicas started at the same instant on an empty PostgreSQL schema all come up: the
schema's creation and the migrations run under an advisory lock, one replica after the
other (the compose file starts two replicas exactly so)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid

import pytest

from service.db.engine import drop_schema
from tests.conftest import POSTGRES_URL, _postgres_reachable

ROUNDS = 10
REPLICAS = 2

# A replica: imports the service once, then per line "SCHEMA START_AT DATA_DIR" waits for
# START_AT and starts the app (schema, migrations, models) as `sis serve` does, then asks
# /readyz; one JSON line back per round.
WORKER = r"""
import json, sys, time, traceback
from fastapi.testclient import TestClient
from service.api.app import create_app
from service.settings import Settings

print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    schema, start_at, data_dir = line.split()
    while time.time() < float(start_at):
        time.sleep(0.0005)
    try:
        app = create_app(Settings(database_url=sys.argv[1], database_schema=schema, data_dir=data_dir))
        with TestClient(app) as client:
            r = client.get("/readyz")
            out = {"status": r.status_code, "revision": r.json()["database"]["revision"]}
    except Exception as exc:
        out = {"status": None, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()[-2000:]}
    print(json.dumps(out), flush=True)
"""


@pytest.mark.postgres
@pytest.mark.slow
def test_replicas_started_together_on_an_empty_schema_all_come_up(tmp_path):
    _postgres_reachable()
    workers = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, POSTGRES_URL],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(REPLICAS)
    ]
    schemas = []
    try:
        for w in workers:
            assert json.loads(w.stdout.readline()) == {"ready": True}
        results = []
        for n in range(ROUNDS):
            schema = f"sis_replica_{uuid.uuid4().hex[:10]}"
            schemas.append(schema)
            start_at = time.time() + 1.0
            for i, w in enumerate(workers):
                data_dir = tmp_path / f"r{n}-{i}"
                w.stdin.write(f"{schema} {start_at} {data_dir}\n")
                w.stdin.flush()
            results.append([json.loads(w.stdout.readline()) for w in workers])
        head = {r[0].get("revision") for r in results}
        assert len(head) == 1 and None not in head
        assert all(r["status"] == 200 for round_ in results for r in round_), results
    finally:
        for w in workers:
            w.stdin.close()
            w.wait(timeout=60)
        for schema in schemas:
            drop_schema(POSTGRES_URL, schema)
