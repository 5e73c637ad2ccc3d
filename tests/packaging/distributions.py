"""What an install of ``sis[EXTRAS]`` brings in, worked out from package metadata alone.

Starting from the ``Requires-Dist`` lines of the ``sis`` distribution (the wheel's
METADATA, or ``pyproject.toml``), every requirement whose marker holds for the requested
extras is followed through the metadata of the distributions installed in the running
environment (the test venv holds every pinned version). The result is the set of
distributions pip installs for those extras, without an index or a download.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Iterable

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

PROJECT = "sis"


def _applies(requirement: Requirement, extras: Iterable[str]) -> bool:
    if requirement.marker is None:
        return True
    environment: dict[str, str] = dict(default_environment())
    return any(
        requirement.marker.evaluate({**environment, "extra": extra}) for extra in (*extras, "")
    )


def install_set(requires: Iterable[str], extras: Iterable[str]) -> dict[str, str]:
    """Canonical name → installed version of every distribution ``sis[extras]`` needs,
    ``sis`` itself left out. A requirement that no installed version satisfies is an error:
    the answer would not be the pinned set."""
    requires = list(requires)
    found: dict[str, str] = {}
    followed: set[tuple[str, frozenset[str]]] = set()
    own_extras: set[str] = set(extras)
    todo: list[tuple[list[str], set[str]]] = [(requires, own_extras.copy())]
    while todo:
        lines, active = todo.pop()
        for line in lines:
            requirement = Requirement(line)
            if not _applies(requirement, active):
                continue
            name = canonicalize_name(requirement.name)
            if name == PROJECT:  # a self-reference such as sis[robot]
                new = set(requirement.extras) - own_extras
                if new:
                    own_extras |= new
                    todo.append((requires, new))
                continue
            try:
                version = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                raise LookupError(f"{requirement} is not installed here") from None
            if not requirement.specifier.contains(version, prereleases=True):
                raise LookupError(f"{requirement} is not satisfied by the installed {version}")
            found[name] = version
            key = (name, frozenset(requirement.extras))
            if key not in followed:
                followed.add(key)
                dist_requires = importlib.metadata.distribution(name).requires or []
                todo.append((dist_requires, set(requirement.extras)))
    return found


def pyproject_requires(project: dict) -> list[str]:
    """The ``Requires-Dist`` lines the ``[project]`` table of ``pyproject.toml`` gives."""
    lines = list(project.get("dependencies", []))
    for extra, requirements in project.get("optional-dependencies", {}).items():
        for line in requirements:
            requirement = Requirement(line)
            marker = f'extra == "{extra}"'
            if requirement.marker is not None:
                marker = f"({requirement.marker}) and {marker}"
            requirement.marker = None
            lines.append(f"{requirement}; {marker}")
    return lines
