"""The decision-matrix prior (settings.matrix_prior): a sis-trials file of demonstrations
imported at start into a store that holds none yet, and only then. On SQLite and
PostgreSQL."""

from __future__ import annotations

import json

import pytest
from sqlalchemy.orm import Session

from service.db.engine import make_engine
from service.db.trials_file import export_trials, write_trials_file
from tests.service.helpers import run_trial


def ship_prior(make_client, tmp_path, folder) -> list:
    """Demonstrations recorded in a store of their own, exported as ``folder/trials.json``."""
    url = f"sqlite:///{tmp_path / 'recorded.sqlite3'}"
    source = make_client(matrix_prior="", database_url=url, database_schema=None)
    run_trial(source, [0.6, 0.9], source="human", policy="demonstration", cell="sim")
    run_trial(source, [0.4, 0.5], source="human", policy="demonstration", cell="sim",
              csst=("solid", "dotted"))  # fmt: skip
    entries = source.get("/v1/decision-matrix", params={"sources": "human"}).json()["entries"]
    engine = make_engine(url)
    with Session(engine) as session:
        content = export_trials(session, source="human", cell="sim")
    engine.dispose()
    folder.mkdir(parents=True)
    write_trials_file(folder / "trials.json", content)
    return entries


def test_a_fresh_store_starts_with_the_prior_and_a_restart_adds_nothing(make_client, tmp_path):
    shipped = ship_prior(make_client, tmp_path, tmp_path / "models" / "decision_matrix")
    fresh = make_client(models_dir=tmp_path / "models", matrix_prior="decision_matrix")
    u_init = fresh.get("/v1/decision-matrix", params={"sources": "human"}).json()["entries"]
    assert u_init == shipped and len(u_init) == 2
    trials = fresh.get("/v1/trials", params={"source": "human", "limit": 500}).json()
    assert len(trials) == 2 and {t["cell"] for t in trials} == {"sim"}
    again = make_client(models_dir=tmp_path / "models", matrix_prior="decision_matrix")
    assert len(again.get("/v1/trials", params={"source": "human"}).json()) == 2


def test_a_store_with_demonstrations_of_its_own_keeps_them_alone(make_client, tmp_path):
    ship_prior(make_client, tmp_path, tmp_path / "prior")
    own = make_client(matrix_prior="")
    run_trial(own, [0.2], source="human", policy="demonstration", cell="lab")
    restarted = make_client(matrix_prior=str(tmp_path / "prior"))
    trials = restarted.get("/v1/trials", params={"source": "human"}).json()
    assert [t["cell"] for t in trials] == ["lab"]


def test_no_prior_folder_or_an_empty_setting_imports_nothing(make_client, tmp_path):
    for prior in ("", str(tmp_path / "absent")):
        client = make_client(matrix_prior=prior)
        assert client.get("/v1/trials").json() == []


def test_an_unreadable_prior_stops_the_start_with_its_path(backend, tmp_path):
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.db.trials_file import TrialsFileError

    folder = tmp_path / "broken"
    folder.mkdir()
    (folder / "trials.json").write_text(json.dumps({"format": "sis-trials", "trials": "x"}))
    app = create_app(backend.settings(matrix_prior=str(folder)))
    with pytest.raises(TrialsFileError, match=r"trials\.json"), TestClient(app):
        pass


def test_the_shipped_prior_matches_its_card_and_is_what_a_fresh_store_starts_with(make_client):
    import hashlib
    from pathlib import Path

    models = Path(__file__).resolve().parents[2] / "models"
    folder = models / "decision_matrix"
    card = json.loads((folder / "card.json").read_text())
    digest = hashlib.sha256((folder / "trials.json").read_bytes()).hexdigest()
    assert card["files_sha256"] == {"trials.json": digest}
    fresh = make_client(models_dir=models, matrix_prior="decision_matrix")
    trials = fresh.get("/v1/trials", params={"source": "human", "limit": 500}).json()
    assert (
        len(trials) == card["demonstrations_run"] == sum(r["demonstrations"] for r in card["cssts"])
    )
    entries = fresh.get("/v1/decision-matrix", params={"sources": "human", "cell": "sim"}).json()
    by_csst = {(e["k"], e["l"]): e for e in entries["entries"]}
    for row in card["cssts"]:
        key = (row["k"], row["l"])
        if row["trials"] == 0:
            assert key not in by_csst
            continue
        assert by_csst[key]["trials"] == row["trials"]
        assert by_csst[key]["score"] == pytest.approx(row["score"])
    assert sum(e["trials"] for e in by_csst.values()) == card["trials_counted"]
