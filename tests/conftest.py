"""Shared fixtures: the service on each database backend.

Every test that uses ``client`` (or ``backend``) runs twice: on a fresh SQLite file and
on the local PostgreSQL server (``SIS_TEST_POSTGRES_URL``, default the machine's
``test`` database), each run isolated in a schema of its own that is dropped afterwards.
PostgreSQL being unreachable is a failure, not a skip.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.db.engine import drop_schema, make_engine
from service.settings import Settings

# The services the suite starts load no detector and import no decision-matrix prior
# unless a test names one; the shipped models are loaded and checked by
# tests/sfem/test_shipped_models.py, the prior's import by tests/service/test_matrix_prior.py.
for _setting in ("SIS_SLE_MODEL", "SIS_SCD1_MODEL", "SIS_SCD2_MODEL", "SIS_MATRIX_PRIOR"):
    os.environ.setdefault(_setting, "")

POSTGRES_URL = os.environ.get("SIS_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")


@dataclass
class Backend:
    name: str
    url: str
    schema: str | None
    data_dir: Path

    def settings(self, **overrides) -> Settings:
        values = {
            "data_dir": self.data_dir,
            "database_url": self.url,
            "database_schema": self.schema,
        }
        values.update(overrides)
        return Settings(**values)

    def engine(self):
        return make_engine(self.url, schema=self.schema)


def _postgres_reachable() -> None:
    host, port = "127.0.0.1", 5432
    try:
        socket.create_connection((host, port), timeout=3).close()
    except OSError as exc:
        pytest.fail(
            f"PostgreSQL is not reachable at {host}:{port} ({exc}); the PostgreSQL tests need it"
        )


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def backend(request, tmp_path) -> Iterator[Backend]:
    if request.param == "sqlite":
        yield Backend("sqlite", f"sqlite:///{tmp_path / 'sis.sqlite3'}", None, tmp_path)
        return
    _postgres_reachable()
    schema = f"sis_test_{uuid.uuid4().hex[:12]}"
    try:
        yield Backend("postgresql", POSTGRES_URL, schema, tmp_path)
    finally:
        drop_schema(POSTGRES_URL, schema)


@pytest.fixture
def make_client(backend):
    """A factory of clients over the backend, with optional settings overrides."""
    clients = []

    def make(**overrides) -> TestClient:
        client = TestClient(
            create_app(backend.settings(**overrides)), raise_server_exceptions=False
        )
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client) -> TestClient:
    return make_client()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
