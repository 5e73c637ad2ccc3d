"""Versioned files: an atomic write, and a load whose error names the file and the field.

Every file the project writes for another run to read (dataset labels, calibrations,
checkpoint manifests, trials files, outbox entries) is written to a temporary name in
the same folder and renamed, so a reader sees the old content or the whole new one,
never half a file; and it is read back through its pydantic model, so a wrong file is
a one-line error (``path: field.sub[2]: message``), not a traceback.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class FileFormatError(ValueError):
    """A file that cannot be read as its model; ``path`` and ``detail`` say where and why."""

    def __init__(self, path: Path, detail: str) -> None:
        super().__init__(f"{path}: {detail}")
        self.path, self.detail = Path(path), detail


def error_location(loc: Sequence[int | str], top: str = "(top level)") -> str:
    """A pydantic error location as a path: ``labels.segments[2].x1``."""
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc)
    return where.lstrip(".") or top


def describe_validation_error(
    exc: ValidationError, limit: int | None = None, top: str = "(top level)"
) -> str:
    """The errors of ``exc`` as ``where: message`` joined by ``; `` (the first ``limit``)."""
    errors = exc.errors()
    if limit is not None:
        errors = errors[:limit]
    return "; ".join(f"{error_location(e['loc'], top)}: {e['msg']}" for e in errors)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, durable: bool = True) -> None:
    """Write ``data`` so that a reader sees either the old or the whole new content.

    ``durable``: the data reaches the disk before the rename (fsync), so a power cut
    leaves the old or the new file, not an empty one; a cache that can be rebuilt may
    skip it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """``atomic_write_bytes`` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_model(path: str | os.PathLike[str], model: BaseModel, indent: int | None = 1) -> None:
    """``model`` as JSON (with a final newline), written atomically."""
    atomic_write_text(path, model.model_dump_json(indent=indent) + "\n")


def read_model(path: str | os.PathLike[str], model: type[M]) -> M:
    """The JSON file at ``path`` as ``model``; ``FileFormatError`` says what is wrong."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"cannot be read ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(
            path, f"not valid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise FileFormatError(path, describe_validation_error(exc)) from None
