"""The built wheel: installed outside the repository, the service starts from it.

The wheel is built from a copy of the sources (nothing is written into the tree) and
installed without its dependencies into a fresh virtual environment in a scratch folder.
That environment sees the test venv's installed distributions through a plain path line
in a ``.pth`` file, so nothing is downloaded; a path line runs none of the editable
install's hooks there, so ``service`` is the wheel's copy, which the test checks. ``sis
serve`` then runs from a scratch working folder against a scratch SQLite file, with the
train and sim extras' packages (torch, onnx, moderngl) made unimportable, and ``/readyz``
must report the migrations applied and the shipped models loaded from the wheel.
The robot extra's install set is worked out from the wheel's own metadata.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import zipfile
from email.parser import Parser
from pathlib import Path

import httpx
import pytest

from tests.packaging.distributions import install_set

REPO = Path(__file__).resolve().parents[2]
SOURCES = ("pyproject.toml", "README.md", "service", "robot_client", "sis_contract")
DATA = {"migrations": "service/migrations", "models": "service/models"}
PACKAGES = ("service", "robot_client", "sis_contract")
# made unimportable for `sis serve`: the service extra must be enough to serve
HIDDEN = ("torch", "onnx", "onnxscript", "moderngl", "robot_client")
HIDE = """import sys


class Hide:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {hidden!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (hidden)", name=name)
        return None


sys.meta_path.insert(0, Hide())
"""
NOT_ON_THE_ROBOT = {"torch", "onnxruntime", "fastapi", "sqlalchemy", "uvicorn", "alembic"}
NOT_ON_THE_ROBOT |= {"onnx", "moderngl", "starlette", "psycopg"}

pytestmark = pytest.mark.slow


def run(*command: object, **kwargs) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(
        [str(c) for c in command], capture_output=True, text=True, timeout=600, **kwargs
    )
    assert result.returncode == 0, f"{command} failed:\n{result.stdout}\n{result.stderr}"
    return result


def tree_files(root: Path) -> dict[str, Path]:
    """Relative path → file of a folder, caches left out."""
    return {
        str(p.relative_to(root)): p
        for p in sorted(root.rglob("*"))
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"
    }


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A snapshot of the files the wheel is built from (the tree may change meanwhile)."""
    root = tmp_path_factory.mktemp("source")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in (*SOURCES, *DATA):
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, root / name, ignore=ignore)
        else:
            shutil.copy2(path, root / name)
    return root


@pytest.fixture(scope="module")
def wheel(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    pip = (sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-index")
    run(*pip, "--no-build-isolation", "--wheel-dir", out, source)
    (built,) = out.glob("sis-*.whl")
    return built


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv outside the repository with the wheel installed, deps from the test venv."""
    root = tmp_path_factory.mktemp("venv")
    run(sys.executable, "-m", "venv", "--without-pip", root)
    python = root / "bin" / "python"
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site_packages(root) / "test-venv-packages.pth").write_text("".join(f"{p}\n" for p in paths))
    pip = (python, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index")
    run(*pip, "--ignore-installed", wheel, cwd=root)
    return root


def site_packages(venv: Path) -> Path:
    (found,) = (venv / "lib").glob("python3.*/site-packages")
    return found


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SIS_")}
    env.pop("PYTHONPATH", None)
    return {**env, **extra}


def test_the_wheel_holds_every_module_the_migrations_and_the_models(source, wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for package in PACKAGES:
        expected = {f"{package}/{rel}" for rel in tree_files(source / package)}
        assert expected - names == set(), f"files of {package} missing from the wheel"
    with zipfile.ZipFile(wheel) as z:
        for folder, target in DATA.items():
            assert tree_files(source / folder), f"{folder}/ was not copied"
            for rel, path in tree_files(source / folder).items():
                inside = f"{target}/{rel}"
                assert inside in names, f"{inside} is missing from the wheel"
                digest = hashlib.sha256(z.read(inside)).hexdigest()
                assert digest == hashlib.sha256(path.read_bytes()).hexdigest(), inside


def test_the_installed_code_is_the_wheels_not_the_repositorys(venv, tmp_path):
    probe = (
        "import json, importlib.resources as r, service, robot_client, sis_contract\n"
        "from service.resources import migrations_dir, models_dir\n"
        "print(json.dumps({'service': service.__file__, 'robot_client': robot_client.__file__,"
        " 'sis_contract': sis_contract.__file__, 'migrations': str(migrations_dir()),"
        " 'models': str(models_dir())}))"
    )
    found = json.loads(
        run(venv / "bin" / "python", "-c", probe, cwd=tmp_path, env=clean_env()).stdout
    )
    for name, where in found.items():
        assert Path(where).is_relative_to(venv), f"{name} resolved to {where}"
        assert not Path(where).is_relative_to(REPO), f"{name} resolved to the repository"
    assert (venv / "bin" / "sis").is_file() and (venv / "bin" / "sis-robot").is_file()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sis_serve_from_the_wheel_is_ready_with_the_shipped_models(venv, tmp_path):
    work = tmp_path / "cwd"
    work.mkdir()
    blocker = tmp_path / "hide"
    blocker.mkdir()
    # sitecustomize runs at start-up: a finder ahead of all others refuses the hidden names
    (blocker / "sitecustomize.py").write_text(HIDE.format(hidden=HIDDEN))
    port = free_port()
    database = tmp_path / "db" / "sis.sqlite3"
    database.parent.mkdir()
    log = tmp_path / "serve.log"
    env = clean_env(
        PYTHONPATH=str(blocker),
        SIS_DATA_DIR=str(tmp_path / "data"),
        SIS_DATABASE_URL=f"sqlite:///{database}",
        OMP_NUM_THREADS="1",
    )
    with log.open("w") as sink:
        server = subprocess.Popen(
            [venv / "bin" / "sis", "serve", "--port", str(port), "--log-level", "warning"],
            cwd=work,
            env=env,
            stdout=sink,
            stderr=subprocess.STDOUT,
        )
    try:
        body = None
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and server.poll() is None:
            try:
                response = httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=5)
            except httpx.TransportError:
                time.sleep(0.5)
                continue
            body = response.json()
            break
        assert body is not None, f"sis serve did not answer:\n{log.read_text()}"
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert body["status"] == "ready", body
    assert body["database"]["revision"] == body["database"]["head"] is not None
    assert body["detector"] is True
    models = site_packages(venv) / "service" / "models"
    assert body["models"] == {
        "sle": str(models / "sle_scd1"),
        "scd1": str(models / "sle_scd1"),
        "scd2": str(models / "scd2"),
    }
    assert database.is_file() and not (work / "var").exists()
    assert "Traceback" not in log.read_text()


def test_the_robot_extra_installs_no_torch(wheel):
    with zipfile.ZipFile(wheel) as z:
        (name,) = [n for n in z.namelist() if n.endswith(".dist-info/METADATA")]
        metadata = Parser().parsestr(z.read(name).decode())
    requires = metadata.get_all("Requires-Dist") or []
    assert {"robot", "sim", "service", "train"} <= set(metadata.get_all("Provides-Extra") or [])
    robot = install_set(requires, ["robot"])
    assert {"pydantic", "numpy", "httpx", "tenacity", "pymodbus"} <= set(robot)
    assert not set(robot) & NOT_ON_THE_ROBOT, sorted(robot)
    assert "torch" in install_set(requires, ["train"])
