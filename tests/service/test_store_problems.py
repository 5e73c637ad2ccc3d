"""The API layer answers each kind of store error with its status and title; the store's
errors themselves say only what went wrong."""

from __future__ import annotations

import pytest

from service.api.problems import store_problem
from service.db.store import Conflict, NotFound, StoreError, Unprocessable


@pytest.mark.parametrize(
    ("error", "status", "title", "kind"),
    [
        (NotFound("unknown trial 't'"), 404, "Not found", "not-found"),
        (Conflict("trial 't' is closed"), 409, "Conflict", "conflict"),
        (Unprocessable("cannot pad"), 422, "Unprocessable content", "unprocessable-content"),
        (StoreError("something else"), 400, "Bad request", "bad-request"),
    ],
)
def test_each_store_error_answers_its_status(error, status, title, kind) -> None:
    problem = store_problem(error)
    assert (problem.status, problem.title, problem.kind) == (status, title, kind)
    assert problem.detail == str(error)


def test_a_subclass_answers_as_the_kind_it_extends() -> None:
    class AlreadyClosed(Conflict):
        pass

    assert store_problem(AlreadyClosed("closed")).status == 409


@pytest.mark.parametrize("error", [StoreError, NotFound, Conflict, Unprocessable])
def test_store_errors_carry_no_http_status(error) -> None:
    assert not hasattr(error("x"), "status")
    assert not hasattr(error("x"), "title")
