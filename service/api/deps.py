"""Dependencies handed to routes: settings, a database session per request, API-key roles.

No database call runs on the event loop. Sync routes take ``SessionDep`` and are wrapped
in ``transactional``, which commits (or rolls back) in the route's own worker thread, so
a connection is never held between two trips through the thread pool (a request holding
one while it queues for a thread could starve the pool). Async routes, which read their
upload on the event loop, do their database work through ``in_session``: one short
transaction in a worker thread.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from typing import Annotated, TypeVar

from fastapi import Depends, Header, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session, sessionmaker

from service.api.problems import Problem
from service.api.security import allows, role_of
from service.settings import Settings


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """One transaction per request: committed when the route returns, rolled back on error."""
    session: Session = request.app.state.sessionmaker()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


T = TypeVar("T")


def transactional(route: Callable[..., T]) -> Callable[..., T]:
    """A sync route whose ``session`` is committed when it returns, rolled back when it raises,
    in the same worker thread; the session's connection goes back to the pool at once."""

    @functools.wraps(route)
    def wrapper(*args, **kwargs):
        session: Session = kwargs["session"]
        try:
            result = route(*args, **kwargs)
            session.commit()
        except BaseException:
            session.rollback()
            raise
        return result

    return wrapper


async def in_session(request: Request, work: Callable[[Session], T]) -> T:
    """Run ``work(session)`` in a worker thread, in one transaction committed before it returns."""
    return await in_transaction(request.app.state.sessionmaker, work)


async def in_transaction(sessions: sessionmaker[Session], work: Callable[[Session], T]) -> T:
    """``in_session`` with the app's sessionmaker given, for the services the routes call."""

    def run() -> T:
        with sessions() as session:
            try:
                result = work(session)
                session.commit()
            except BaseException:
                session.rollback()
                raise
            return result

    return await run_in_threadpool(run)


def require(needed: str):
    """A dependency that lets the request through only with a key of at least ``needed``."""

    def check(
        request: Request, x_api_key: Annotated[str | None, Header(alias="X-API-Key")] = None
    ) -> str:
        keys = request.app.state.api_keys
        if not keys:
            return "admin"
        if x_api_key is None:
            raise Problem(
                401, "Unauthorized", "this endpoint needs an X-API-Key header", "missing-api-key"
            )
        role = role_of(keys, x_api_key)
        if role is None:
            raise Problem(401, "Unauthorized", "the X-API-Key is not valid", "invalid-api-key")
        if not allows(role, needed):
            raise Problem(
                403,
                "Forbidden",
                f"this endpoint needs a {needed} key; yours is a {role} key",
                "forbidden",
            )
        return role

    return check


def require_json(request: Request) -> None:
    """Bodies of JSON endpoints must say so; anything else is a 415, not a parse error."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type != "application/json":
        raise Problem(
            415,
            "Unsupported media type",
            f"this endpoint takes application/json, not {content_type or 'a body without a content type'}",
            "unsupported-media-type",
        )


SessionDep = Annotated[Session, Depends(get_session, scope="function")]
SettingsDep = Annotated[Settings, Depends(get_settings)]
ReadRole = Depends(require("viewer"))
WriteRole = Depends(require("robot"))
JsonBody = Depends(require_json)
