"""The installable parts: every package in the wheel, and each extra carrying what its side imports.

The robot PC installs ``sis[robot]``; these checks keep torch, the web and database
frameworks and the simulator's OpenGL out of it, and keep every package of the tree in the
configured package list (a package missing there would be missing from the wheel).
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.packaging.distributions import install_set, pyproject_requires

REPO = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
OWN = {"service", "robot_client", "sis_contract"}
# what the robot PC must not install
NOT_ON_THE_ROBOT = {
    "torch",
    "onnx",
    "onnxscript",
    "onnxruntime",
    "fastapi",
    "starlette",
    "uvicorn",
    "sqlalchemy",
    "alembic",
    "psycopg",
    "moderngl",
}


@functools.cache
def extra(*names: str) -> frozenset[str]:
    """The distributions an install of ``sis[names]`` brings in."""
    return frozenset(install_set(pyproject_requires(PROJECT), names))


@functools.cache
def module_owners() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


def extra_names(name: str) -> set[str]:
    """The distributions an extra names itself (for extras not installed here)."""
    return {canonicalize_name(Requirement(r).name) for r in PROJECT["optional-dependencies"][name]}


def test_every_package_of_the_tree_is_in_the_package_list():
    mapped = SETUPTOOLS["package-dir"]
    in_tree = {
        ".".join(init.parent.relative_to(REPO).parts)
        for root in sorted(OWN)
        for init in (REPO / root).rglob("__init__.py")
        if "__pycache__" not in init.parts
    }
    assert set(SETUPTOOLS["packages"]) == in_tree | set(mapped)
    assert mapped == {"service.migrations": "migrations", "service.models": "models"}
    for folder in mapped.values():
        assert (REPO / folder / "__init__.py").is_file()


def test_the_core_install_is_the_contract_only():
    assert {Requirement(r).name for r in PROJECT["dependencies"]} == {"pydantic", "numpy"}


@pytest.mark.parametrize("name", ["robot", "sim"])
def test_the_robot_side_installs_no_torch_and_no_service_framework(name):
    installed = set(extra(name))
    assert "pydantic" in installed and "httpx" in installed
    assert not installed & NOT_ON_THE_ROBOT - ({"moderngl"} if name == "sim" else set())


def test_the_service_serves_without_torch_and_training_brings_it():
    service, train = set(extra("service")), set(extra("train"))
    assert {"fastapi", "sqlalchemy", "alembic", "onnxruntime"} <= service
    assert not service & {"torch", "onnx", "onnxscript", "moderngl"}
    assert {"torch", "onnx", "onnxscript"} <= train and service <= train


def test_the_test_extra_holds_every_part():
    assert set(extra("service", "sim", "train")) <= set(extra("test"))


def third_party_imports(files: list[Path]) -> dict[str, set[str]]:
    """Top-level module → the files importing it, stdlib and the project's own left out."""
    found: dict[str, set[str]] = {}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in OWN:
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def distributions_of(module: str) -> set[str]:
    owners = module_owners().get(module)
    return {canonicalize_name(d) for d in owners} if owners else {canonicalize_name(module)}


def python_files(folder: str, leave_out: str | None = None) -> list[Path]:
    files = sorted((REPO / folder).rglob("*.py"))
    return [f for f in files if leave_out is None or (REPO / leave_out) not in f.parents]


@pytest.mark.parametrize(
    ("folder", "leave_out", "allowed"),
    [
        ("sis_contract", None, lambda: set(extra())),
        # the report's plots, Ray and the Basler camera are optional extras imported lazily
        (
            "robot_client",
            "robot_client/sim",
            lambda: (
                set(extra("robot"))
                | extra_names("report")
                | extra_names("ray")
                | extra_names("basler")
            ),
        ),
        ("robot_client/sim", None, lambda: set(extra("sim"))),
        ("service", None, lambda: set(extra("train")) | extra_names("sam")),
        ("migrations", None, lambda: set(extra("service"))),
    ],
)
def test_each_part_imports_only_what_its_extra_installs(folder, leave_out, allowed):
    permitted = allowed()
    missing = {
        module: sorted(files)
        for module, files in third_party_imports(python_files(folder, leave_out)).items()
        if not distributions_of(module) & permitted
    }
    assert not missing, f"{folder} imports modules its extra does not install: {missing}"
