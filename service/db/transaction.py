"""Write transactions of the store, the same on SQLite and PostgreSQL.

Every function of the store that writes calls ``begin_write`` first. On SQLite that
begins the session's transaction with ``BEGIN IMMEDIATE``
(``service.db.engine.WRITE_OPTION``): the write lock is held from the first read, so a
check-then-write (a close retried while the first is in flight, a step racing its trial's
close) is serialised there as the row locks serialise it on PostgreSQL.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from service.db.engine import WRITE_OPTION


def dialect_name(session: Session) -> str:
    """The name of the dialect the session talks to (``sqlite``, ``postgresql``)."""
    return session.get_bind().dialect.name


def begin_write(session: Session) -> None:
    """Make the session's transaction a write transaction before it reads anything.

    On SQLite a session that has not yet touched the database begins with ``BEGIN
    IMMEDIATE``; one already inside a transaction (the caller read first) keeps it, and
    SQLite takes the write lock at its first write. PostgreSQL needs nothing here: the
    writers lock the rows they check (``with_for_update``, the advisory lock).
    """
    if dialect_name(session) != "sqlite":
        return
    transaction = session.get_transaction()
    if transaction is not None and transaction.connections:
        return
    session.connection(execution_options={WRITE_OPTION: True})
