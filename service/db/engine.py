"""Database engines: SQLite with WAL, a busy timeout and foreign keys; PostgreSQL on a schema.

The same code runs on both; only the connection setup differs.

SQLite transactions are begun by SQLAlchemy, not by pysqlite (SQLAlchemy's documented
recipe: the driver's own transaction handling off, ``BEGIN`` emitted on the ``begin``
event). A connection whose execution options carry ``WRITE_OPTION`` begins with ``BEGIN
IMMEDIATE``: it takes SQLite's write lock before its first read, so a read-check-write
(closing a trial, adding a step) is serialised against every other writer, as
PostgreSQL's row and advisory locks do there. Reads begin with a plain ``BEGIN`` and go on
concurrently in WAL mode.

The pool is sized from the settings (``pool_size`` + ``max_overflow`` connections, a wait
of at most ``pool_timeout`` seconds); a request that waits longer gets
``sqlalchemy.exc.TimeoutError``, which the HTTP layer answers with a 503.

A PostgreSQL schema
(``SIS_DATABASE_SCHEMA``) isolates one deployment, or one test run, from another on the
same server: it is created if missing and put first on the search path of every
connection, so that the unqualified table names of the models and migrations land there.
"""

from __future__ import annotations

import re
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url

_SCHEMA_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,62}$")
WRITE_OPTION = "sis_write"
# advisory lock id of schema creation and migrations ("SISM"), held for one transaction
SCHEMA_LOCK_KEY = 0x5349534D


class DatabaseConfigError(ValueError):
    """The database URL or schema cannot be used."""


def make_engine(
    url: str,
    schema: str | None = None,
    busy_timeout_ms: int = 5000,
    pool_size: int = 5,
    max_overflow: int = 10,
    pool_timeout: float = 30.0,
) -> Engine:
    parsed = make_url(url)
    backend = parsed.get_backend_name()
    pool = {"pool_size": pool_size, "max_overflow": max_overflow, "pool_timeout": pool_timeout}
    if backend == "sqlite":
        if schema:
            raise DatabaseConfigError("a database schema is a PostgreSQL setting; SQLite has none")
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        memory = not parsed.database or parsed.database == ":memory:"
        engine = create_engine(
            parsed,
            connect_args={"timeout": busy_timeout_ms / 1000.0, "check_same_thread": False},
            **({} if memory else pool),
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection, _record) -> None:
            dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN (below)
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn) -> None:
            write = conn.get_execution_options().get(WRITE_OPTION, False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

        return engine

    if backend == "postgresql":
        if parsed.drivername == "postgresql":
            parsed = parsed.set(drivername="postgresql+psycopg")
        engine = create_engine(parsed, pool_pre_ping=True, **pool)
        if schema:
            if not _SCHEMA_NAME.match(schema):
                raise DatabaseConfigError(f"invalid schema name {schema!r}")
            with engine.begin() as conn:
                # replicas starting at once: CREATE SCHEMA IF NOT EXISTS alone can still
                # collide on the catalogue's unique index
                conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": SCHEMA_LOCK_KEY})
                conn.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{schema}"'))

            @event.listens_for(engine, "connect")
            def _search_path(dbapi_connection, _record) -> None:
                cursor = dbapi_connection.cursor()
                cursor.execute(f'SET search_path TO "{schema}"')
                cursor.close()
                dbapi_connection.commit()

            engine.dispose()  # connections opened before the listener lack the search path
        return engine

    raise DatabaseConfigError(
        f"unsupported database {backend!r}: use a sqlite:/// or postgresql:// URL"
    )


def drop_schema(url: str, schema: str) -> None:
    """Remove a PostgreSQL schema and everything in it (test isolation, teardown)."""
    if not _SCHEMA_NAME.match(schema):
        raise DatabaseConfigError(f"invalid schema name {schema!r}")
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
    engine.dispose()
