"""Files under the data folder: atomic writes, and whether the folder can take a write.

Images, masks and manifests are written to a temporary file and renamed, so a reader
never sees half a file. A write the file system refuses (disk full, read-only, permission
denied) removes its temporary file and is a 503 problem: the request stored nothing and
may be retried once the folder is fixed.
"""

from __future__ import annotations

import contextlib
import shutil
import uuid
from pathlib import Path

from service.api.problems import STORAGE_ERRNOS, storage_problem
from sis_contract.files import atomic_write_bytes


def write_atomic(path: Path, data: bytes, what: str = "a file") -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename
    (``sis_contract.files.atomic_write_bytes``); a full or read-only data folder is the
    storage problem (503), not a traceback."""
    try:
        atomic_write_bytes(path, data, durable=False)
    except OSError as exc:
        if exc.errno in STORAGE_ERRNOS:
            raise storage_problem(exc, what) from None
        raise


def data_dir_state(data_dir: Path, min_free_bytes: int) -> dict:
    """``writable`` (a file can be created and removed), ``free_bytes``, and ``error`` if not."""
    state: dict = {"path": str(data_dir), "writable": False, "free_bytes": None}
    probe = data_dir / f".readyz-{uuid.uuid4().hex}"
    try:
        probe.write_bytes(b"ok")
        probe.unlink()
        state["free_bytes"] = shutil.disk_usage(data_dir).free
    except OSError as exc:
        with contextlib.suppress(OSError):
            probe.unlink(missing_ok=True)
        state["error"] = f"{type(exc).__name__}: {exc.strerror or exc}"
        return state
    if state["free_bytes"] < min_free_bytes:
        state["error"] = (
            f"{state['free_bytes']} bytes free, below SIS_MIN_FREE_BYTES={min_free_bytes}"
        )
        return state
    state["writable"] = True
    return state
