"""``evaluation.prepare``: a run's background, reach and garment once, and again when a
run resumes against a service that does not know its plan's garment (a new store)."""

from __future__ import annotations

import json

from robot_client import evaluation as ev
from tests.robot_client.test_eval_sim import COARSE_CELL


class RecordingClient:
    """The calls ``prepare`` makes of the service client, with the garments it knows."""

    def __init__(self, known: set[str]):
        self.known = set(known)
        self.calls: list[str] = []

    def garment_ids(self) -> set[str]:
        self.calls.append("garment_ids")
        return set(self.known)

    def set_background(self, cell, image):
        self.calls.append(f"background {cell}")
        return {}

    def set_reach(self, cell, reach):
        self.calls.append(f"reach {cell}")
        return reach

    def register_garment(self, name, category, image, cell=None):
        self.calls.append(f"garment {name}")
        self.known.add("new-id")
        return "new-id"


def test_a_known_garment_is_kept_and_an_unknown_one_registered_again(tmp_path, caplog):
    cell = tmp_path / "cell.toml"
    cell.write_text(COARSE_CELL)
    out = tmp_path / "out"
    (out / "outbox").mkdir(parents=True)
    known = RecordingClient({"old-id"})
    plan = {"garment_id": "old-id"}
    assert ev.prepare(cell, known, plan, out) == "old-id"
    assert known.calls == ["garment_ids"]
    # a new store: the plan's garment is unknown, so the cell is set up there again
    fresh = RecordingClient(set())
    assert ev.prepare(cell, fresh, plan, out) == "new-id"
    assert fresh.calls == [
        "garment_ids",
        "background sim-eval",
        "reach sim-eval",
        "garment sim-eval-garment",
    ]
    assert plan["garment_id"] == "new-id"
    assert json.loads((out / "plan.json").read_text())["garment_id"] == "new-id"
    assert "does not know the plan's garment old-id" in caplog.text
