"""The folders that ship inside the service package: the Alembic migrations and the models.

In the repository they are the top-level folders ``migrations/`` and ``models/``;
``pyproject.toml`` maps them into the package as ``service.migrations`` and
``service.models``, so an editable install finds the repository's folders and an installed
wheel its own copies, both through ``importlib.resources``. Either way the result is a real
directory on disk (Alembic needs a path for its script location, onnxruntime a file).
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

MIGRATIONS_PACKAGE = "service.migrations"
MODELS_PACKAGE = "service.models"

REINSTALL = (
    "reinstall sis (pip install 'sis[service]'; in the repository pip install -e '.[service]')"
)


class ShippedFilesError(FileNotFoundError):
    """A folder that ships with the service is not installed, or not as a folder on disk."""


def shipped_dir(package: str, marker: str) -> Path:
    """The folder of ``package``, checked to hold ``marker``; a clear error otherwise."""
    try:
        root = importlib.resources.files(package)
    except ModuleNotFoundError as exc:
        if exc.name is None or not (package + ".").startswith(exc.name + "."):
            raise
        raise ShippedFilesError(f"{package} is not installed: {REINSTALL}") from exc
    if not isinstance(root, Path):
        raise ShippedFilesError(
            f"{package} is not a folder on disk ({root}): install sis unpacked, not as a zip"
        )
    if not (root / marker).is_file():
        raise ShippedFilesError(f"{package} in {root} has no {marker}: {REINSTALL}")
    return root


def migrations_dir() -> Path:
    """The Alembic script folder (``migrations/`` in the repository)."""
    return shipped_dir(MIGRATIONS_PACKAGE, "env.py")


def models_dir() -> Path:
    """The shipped model folders (``models/`` in the repository)."""
    return shipped_dir(MODELS_PACKAGE, "README.md")
