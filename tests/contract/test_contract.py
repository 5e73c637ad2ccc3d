"""The contract package: one set of words, one simplification, versioned files, bodies."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from sis_contract import api, files, geometry, policies
from sis_contract.dataset import DatasetError, ImageLabels, read_labels


def test_the_simulator_and_the_service_simplify_seams_with_the_same_function():
    from robot_client.sim import labels
    from service.sfem import geometry as sfem_geometry

    assert labels.rdp_keep is geometry.rdp_keep
    assert sfem_geometry.simplify_polyline is geometry.simplify_polyline
    assert labels.SegmentLabel is sfem_geometry.SegmentLabel is geometry.SegmentLabel


@pytest.mark.parametrize("seed", range(20))
def test_every_vertex_lies_within_the_deviation_of_its_kept_chord(seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, rng.uniform(1, 6), 60))
    radius = rng.uniform(5, 80)
    points = np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1)
    max_dev = float(rng.uniform(0.2, 3.0))
    keep = np.flatnonzero(geometry.rdp_keep(points, max_dev))
    assert keep[0] == 0 and keep[-1] == len(points) - 1
    for a, b in itertools.pairwise(keep):
        inner = points[a + 1 : b]
        if len(inner):
            d = geometry.distance_to_segment(inner, points[a], points[b])
            assert d.max() <= max_dev + 1e-9


def test_a_hairpin_is_not_collapsed_onto_its_line():
    # the turn of a hairpin lies on the line through its ends, 10 px beyond the chord
    points = np.array([[0.0, 0.0], [20.0, 0.0], [10.0, 0.0]])
    assert geometry.rdp_keep(points, 1.0).tolist() == [True, True, True]


def test_a_segment_label_refuses_an_unknown_type_and_a_nan():
    with pytest.raises(ValueError, match="unknown seam type 'hem'"):
        geometry.SegmentLabel("hem", 0, 0, 1, 1)
    with pytest.raises(ValueError, match="x2 must be finite"):
        geometry.SegmentLabel("solid", 0, 0, float("nan"), 1)
    assert geometry.SegmentLabel("solid", np.float32(1), 2, 3, 4).x1 == 1.0


class Card(BaseModel):
    name: str
    size: int


def test_read_model_names_the_file_and_the_field(tmp_path):
    path = tmp_path / "card.json"
    with pytest.raises(files.FileFormatError, match=r"card\.json: file not found"):
        files.read_model(path, Card)
    path.write_text("{not json")
    with pytest.raises(files.FileFormatError, match="not valid JSON at line 1 column 2"):
        files.read_model(path, Card)
    path.write_text(json.dumps({"name": "a", "size": "big"}))
    with pytest.raises(files.FileFormatError, match=r"card.json: size: Input should be a valid"):
        files.read_model(path, Card)
    files.write_model(path, Card(name="a", size=3))
    assert files.read_model(path, Card) == Card(name="a", size=3)


def test_a_label_file_error_names_the_list_item(tmp_path):
    path = tmp_path / "x.json"
    body = {"image": "images/x.png", "width": 4, "height": 4, "segments": [{"type": "hem"}]}
    path.write_text(json.dumps(body))
    with pytest.raises(DatasetError, match=r"x.json: segments\[0\]\.type: Input should be"):
        read_labels(path)
    with pytest.raises(ValidationError, match="relative path inside the dataset"):
        ImageLabels(image="/etc/passwd", width=1, height=1)


def test_a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "f.bin"
    files.atomic_write_bytes(path, b"old")

    def no_rename(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", no_rename)
    with pytest.raises(OSError, match="No space left"):
        files.atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]


def test_the_robots_trial_body_is_the_services_with_an_id_and_source_robot():
    body = api.RobotTrialCreate(policy="sis")
    assert body.source == "robot"
    again = api.TrialCreate.model_validate(body.model_dump())
    assert again.id == body.id and len(body.id) == 32
    assert api.RobotTrialCreate(policy="sis").id != body.id


def test_a_step_the_service_would_refuse_fails_on_the_robot():
    with pytest.raises(ValidationError, match="an ok step needs left, right, ncov"):
        api.StepCreate(index=1)
    with pytest.raises(ValidationError, match="must be a finite number"):
        api.StepCreate(index=1, outcome="grasp_failure", ncov=float("nan"))
    with pytest.raises(ValidationError, match="Input should be 'ok'"):
        api.StepCreate(index=1, outcome="dropped")
    step = api.StepCreate(index=2, outcome="no_candidates")
    assert step.outcome in policies.OUTCOMES
