"""sis-trials files: export a store's closed trials, import them elsewhere, same matrix."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from sqlalchemy.orm import Session

from service.db import migrate, store
from service.db.trials_file import (
    TrialsFileError,
    export_trials,
    import_trials,
    read_trials_file,
    write_trials_file,
)
from tests.service.helpers import run_trial


def matrix(client, **params):
    return client.get("/v1/decision-matrix", params=params).json()["entries"]


def test_export_then_import_gives_the_same_matrix(client, backend, tmp_path):
    run_trial(client, [0.5, 0.9], source="human", policy="human", flattened_early=True)
    run_trial(
        client, [0.3, 0.4], cssts=[("solid", "dotted"), ("shoulder", "shoulder")], source="robot"
    )
    run_trial(client, [0.6], outcomes=["grasp_failure"])
    engine = backend.engine()
    with Session(engine) as session:
        content = export_trials(session)
    engine.dispose()
    assert len(content.trials) == 3
    assert all(not s.index > len(t.steps) for t in content.trials for s in t.steps)
    path = tmp_path / "trials.json"
    write_trials_file(path, content)

    target = tmp_path / "target.sqlite3"
    from service.db.engine import make_engine

    other = make_engine(f"sqlite:///{target}")
    migrate.upgrade(other)
    with Session(other) as session:
        assert import_trials(session, read_trials_file(path)) == (3, 0)
        session.commit()
        for attribution in ("first_step", "every_step"):
            for sources in (None, ["human"]):
                got = [
                    (e.csst, e.trials, round(e.score, 12))
                    for e in store.matrix_entries(session, attribution, sources)
                ]
                want = [
                    ((e["k"], e["l"]), e["trials"], round(e["score"], 12))
                    for e in matrix(
                        client, attribution=attribution, **({"sources": "human"} if sources else {})
                    )
                ]
                assert got == want
        assert len(store.matrix_history(session)) == 3
        assert import_trials(session, read_trials_file(path)) == (
            0,
            3,
        )  # a second import adds nothing
        session.commit()
        assert len(store.matrix_history(session)) == 3
    other.dispose()


def test_bad_files_are_refused_with_their_place(tmp_path):
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"format": "sis-trials", "version": 1, "trials": [{"id": "x"}]}))
    with pytest.raises(TrialsFileError, match=r"trials\[0\]\.id"):
        read_trials_file(path)
    path.write_text("{")
    with pytest.raises(TrialsFileError):
        read_trials_file(path)
    with pytest.raises(TrialsFileError, match="no such file"):
        read_trials_file(tmp_path / "missing.json")


def test_cli_import_is_all_or_nothing(tmp_path):
    good = {
        "id": "trial-good-1",
        "source": "human",
        "policy": "human",
        "cell": "c",
        "max_steps": 5,
        "flattened_early": False,
        "steps": [
            {
                "index": 1,
                "csst": ["shoulder", "shoulder"],
                "left": [1, 2],
                "right": [3, 4],
                "ncov": 0.7,
            }
        ],
    }
    bad = {**good, "id": "trial-bad-01", "steps": [{**good["steps"][0], "index": 3}]}  # a gap
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"format": "sis-trials", "version": 1, "trials": [good, bad]}))
    run = [sys.executable, "-m", "service.cli", "db"]
    result = subprocess.run(
        [*run, "import-trials", str(path), "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert (
        result.returncode == 1
        and "trial-bad-01" in result.stderr
        and "nothing was imported" in result.stderr
    )
    out = tmp_path / "out.json"
    subprocess.run(
        [*run, "export-trials", str(out), "--data-dir", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    assert json.loads(out.read_text())["trials"] == []
    path.write_text(json.dumps({"format": "sis-trials", "version": 1, "trials": [good]}))
    result = subprocess.run(
        [*run, "import-trials", str(path), "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0 and "imported 1" in result.stdout
