"""The errors the store raises; the message says what went wrong (the API layer,
``service.api.problems``, answers each kind with its status)."""

from __future__ import annotations


class StoreError(Exception):
    """Base of the errors the store raises; the message says what went wrong (the API
    layer, ``service.api.problems``, answers each kind with its status)."""


class NotFound(StoreError):
    """A trial, step or garment the request names does not exist."""


class Conflict(StoreError):
    """The request disagrees with what is stored (a different body under the same id, a
    closed trial, a step out of order)."""


class Unprocessable(StoreError):
    """The request is well formed but cannot be applied (an index out of range, a trial
    that cannot be padded)."""
