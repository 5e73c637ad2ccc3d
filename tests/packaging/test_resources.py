"""The migrations and models that ship with the service, found through importlib.resources."""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path

import pytest

from service import resources
from service.cli import main
from service.db import migrate
from service.resources import ShippedFilesError, migrations_dir, models_dir, shipped_dir
from service.settings import Settings

REPO = Path(__file__).resolve().parents[2]


def test_the_editable_install_finds_the_repository_folders():
    assert migrations_dir() == REPO / "migrations"
    assert models_dir() == REPO / "models"


def test_the_migrations_folder_holds_alembic_and_every_revision():
    folder = migrations_dir()
    assert (folder / "env.py").is_file() and (folder / "alembic.ini").is_file()
    revisions = sorted(p.name for p in (folder / "versions").glob("*.py"))
    assert revisions == sorted(p.name for p in (REPO / "migrations" / "versions").glob("*.py"))
    assert migrate.alembic_config().get_main_option("script_location") == str(folder)
    assert migrate.head_revision() is not None


def test_the_models_folder_holds_the_shipped_detectors():
    for name in ("sle_scd1", "scd2"):
        assert (models_dir() / name / "card.json").is_file()
        assert (models_dir() / name / "model.onnx").is_file()


def test_the_settings_default_to_the_shipped_models(monkeypatch, tmp_path):
    monkeypatch.delenv("SIS_MODELS_DIR", raising=False)
    monkeypatch.chdir(tmp_path)  # no .env, and a working folder that is not the repository
    assert Settings().models_dir == models_dir()
    assert Settings().model_path("scd2") == models_dir() / "scd2"


def test_a_package_that_is_not_installed_names_itself_and_the_reinstall():
    with pytest.raises(ShippedFilesError, match=r"service\.no_such_folder is not installed") as err:
        shipped_dir("service.no_such_folder", "env.py")
    assert "pip install" in str(err.value)
    assert isinstance(err.value, FileNotFoundError)


def test_a_folder_without_its_marker_file_is_an_incomplete_install():
    with pytest.raises(ShippedFilesError, match=r"has no no-such-file\.txt"):
        shipped_dir("service.migrations", "no-such-file.txt")


def test_a_package_inside_a_zip_is_refused(tmp_path, monkeypatch):
    archive = tmp_path / "zipped.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("zipped_sis_data/__init__.py", "")
        z.writestr("zipped_sis_data/env.py", "")
    monkeypatch.syspath_prepend(str(archive))
    monkeypatch.delitem(sys.modules, "zipped_sis_data", raising=False)
    with pytest.raises(ShippedFilesError, match="not a folder on disk"):
        shipped_dir("zipped_sis_data", "env.py")


def test_a_missing_import_inside_the_package_is_not_taken_for_a_missing_package(
    tmp_path, monkeypatch
):
    package = tmp_path / "broken_sis_data"
    package.mkdir()
    (package / "__init__.py").write_text("import no_such_module_anywhere\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="no_such_module_anywhere"):
        shipped_dir("broken_sis_data", "__init__.py")


def test_the_command_line_says_what_is_missing_without_a_traceback(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(resources, "MIGRATIONS_PACKAGE", "service.no_migrations_here")
    url = f"sqlite:///{tmp_path / 'sis.sqlite3'}"
    assert main(["db", "upgrade", "--database-url", url]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sis: service.no_migrations_here is not installed")
    assert "Traceback" not in err
