"""Destructive ``sis db`` commands say what they would remove and need a yes or --yes.

Without a terminal on stdin (a script, CI) and without ``--yes`` the data stays; a ``yes``
typed at a terminal or ``--yes`` lets the command go on. A downgrade that removes no row
asks nothing.
"""

from __future__ import annotations

import io
import json

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.cli import main
from service.settings import Settings
from tests.dashboard.fill import post_trial

ROBOT = "robot-key-for-db-tests"


class Terminal(io.StringIO):
    """A stdin that is a terminal, with the person's answer typed in."""

    def isatty(self) -> bool:
        return True


class Pipe(io.StringIO):
    def isatty(self) -> bool:
        return False


@pytest.fixture(autouse=True)
def no_terminal(monkeypatch):
    monkeypatch.setattr("sys.stdin", Pipe(""))


def filled_store(data_dir) -> list[str]:
    """A SQLite store under ``data_dir`` with two closed trials and a third one open."""
    settings = Settings(data_dir=data_dir, api_keys=[f"robot:{ROBOT}"])
    with TestClient(create_app(settings), headers={"X-API-Key": ROBOT}) as client:
        return [
            post_trial(client, cssts=[("shoulder", "shoulder")] * 2, ncovs=[0.5, 0.8], seed=1),
            post_trial(client, cssts=[("dotted", "solid")], ncovs=[0.4], seed=2, images=False),
            post_trial(client, cssts=[("neckline", "solid")], ncovs=[0.3], close=False),
        ]


def sis(capsys, *args) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def revision(capsys, data_dir) -> dict:
    code, out, _ = sis(capsys, "db", "current", "--data-dir", str(data_dir))
    assert code == 0
    return json.loads(out)


def exported(capsys, data_dir) -> int:
    path = data_dir / "export.json"
    code, _, err = sis(capsys, "db", "export-trials", str(path), "--data-dir", str(data_dir))
    assert code == 0, err
    return len(json.loads(path.read_text())["trials"])


def test_downgrade_base_without_yes_keeps_the_data_and_says_what_it_would_remove(tmp_path, capsys):
    filled_store(tmp_path)
    code, out, err = sis(capsys, "db", "downgrade", "base", "--data-dir", str(tmp_path))
    assert code == 1
    assert "3 trials (table trials)" in out
    assert "4 trial steps (table steps)" in out
    assert "decision-matrix versions" in out
    assert "nothing changed" in err and "--yes" in err
    current = revision(capsys, tmp_path)
    assert current["current"] == current["head"]
    assert exported(capsys, tmp_path) == 2  # the closed trials, still there


def test_downgrade_with_yes_removes_them(tmp_path, capsys):
    filled_store(tmp_path)
    code, out, err = sis(capsys, "db", "downgrade", "base", "--yes", "--data-dir", str(tmp_path))
    assert code == 0, err
    assert "3 trials" in out
    assert revision(capsys, tmp_path)["current"] is None


@pytest.mark.parametrize(("answer", "removed"), [("no\n", False), ("\n", False), ("yes\n", True)])
def test_downgrade_asks_at_a_terminal(tmp_path, capsys, monkeypatch, answer, removed):
    filled_store(tmp_path)
    monkeypatch.setattr("sys.stdin", Terminal(answer))
    code, out, _ = sis(capsys, "db", "downgrade", "base", "--data-dir", str(tmp_path))
    assert code == (0 if removed else 1)
    assert "3 trials" in out and "Type yes to go on" in out
    assert (revision(capsys, tmp_path)["current"] is None) == removed


def test_downgrade_of_an_empty_store_needs_no_confirmation(tmp_path, capsys):
    assert sis(capsys, "db", "upgrade", "--data-dir", str(tmp_path))[0] == 0
    code, _, err = sis(capsys, "db", "downgrade", "base", "--data-dir", str(tmp_path))
    assert code == 0, err
    assert revision(capsys, tmp_path)["current"] is None


def test_import_into_a_store_with_trials_needs_yes(tmp_path, capsys):
    source, target = tmp_path / "a", tmp_path / "b"
    filled_store(source)
    filled_store(target)
    path = tmp_path / "trials.json"
    assert sis(capsys, "db", "export-trials", str(path), "--data-dir", str(source))[0] == 0
    code, out, err = sis(capsys, "db", "import-trials", str(path), "--data-dir", str(target))
    assert code == 1
    assert "already holds 3 trial(s)" in out and "nothing changed" in err
    assert exported(capsys, target) == 2
    code, out, err = sis(
        capsys, "db", "import-trials", str(path), "--yes", "--data-dir", str(target)
    )
    assert code == 0, err
    assert "imported 2 trial(s)" in out
    assert exported(capsys, target) == 4
