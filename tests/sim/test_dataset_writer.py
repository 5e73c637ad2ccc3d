"""The dataset writer: docs/DATASET.md layout, resumption, atomic label files, refusals.

Scenes come from a cheap source (a coarse garment, flat and folded over lines) so the
writer is tested without the physics; the physics-backed source runs in test_sim_cli.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robot_client.sim.dataset import (
    GarmentReference,
    SimMeta,
    WriterConfig,
    check_dataset,
    write_dataset,
)
from robot_client.sim.world import coverage_area
from sis_contract.dataset import DatasetInfo, ImageLabels
from tests.sim.test_render import coarse_garment, fold_over_y

ROOT = Path(__file__).resolve().parents[2]


class FoldSource:
    """Flat, then folded over two lines: enough to exercise every file the writer makes."""

    states_per_garment = 3

    def garment(self, kind, rng, edge_length_m):
        return coarse_garment(kind, edge=0.07)

    def flat(self, mesh):
        return mesh.rest_positions, coverage_area(mesh, mesh.rest_positions)

    def states(self, mesh, rng):
        for name, y0 in (("flat", None), ("fold_a", 0.1), ("fold_b", -0.05)):
            p = mesh.rest_positions if y0 is None else fold_over_y(mesh.rest_positions, y0)
            yield name, p, coverage_area(mesh, p)


def config(n=4, workers=1, **kw):
    return WriterConfig(
        name="t", n_images=n, garments=["tshirt", "tank"], seed=3, workers=workers, imgsz=128, **kw
    )


def test_writes_the_dataset_format(tmp_path):
    manifest = write_dataset(tmp_path, config(), FoldSource())
    assert manifest.images == 4
    assert (
        DatasetInfo.model_validate_json((tmp_path / "dataset.json").read_bytes()).format
        == "sis-seams"
    )
    labels = sorted((tmp_path / "labels").glob("*.json"))
    assert [p.stem for p in labels] == ["g00000-0", "g00000-1", "g00000-2", "g00001-0"]
    assert check_dataset(tmp_path) == []
    doc = ImageLabels.model_validate(json.loads(labels[1].read_text()))
    meta = SimMeta.model_validate(doc.meta)
    assert meta.state == "fold_a" and meta.category == "tshirt"
    assert 0.3 < meta.coverage.ncov < 0.95  # folded: less than the flat reference
    flat = SimMeta.model_validate(json.loads(labels[0].read_text())["meta"])
    assert flat.coverage.ncov == pytest.approx(1.0)
    assert flat.coverage.mask_px == pytest.approx(flat.coverage.cov_max_px, rel=0.02)
    ref = GarmentReference.model_validate_json(
        (tmp_path / "references" / "g00000.json").read_bytes()
    )
    assert (tmp_path / ref.goal_mask).exists() and ref.cov_max_px > 0
    for key in ("image", "width", "height", "segments", "crossings", "mask", "meta"):
        assert key in json.loads(labels[0].read_text())


def test_resumes_skipping_complete_items_and_redoing_missing_ones(tmp_path):
    write_dataset(tmp_path, config(), FoldSource())
    kept = tmp_path / "labels" / "g00000-0.json"
    stamp = kept.stat().st_mtime_ns
    (tmp_path / "labels" / "g00001-0.json").unlink()
    write_dataset(tmp_path, config(), FoldSource())
    assert kept.stat().st_mtime_ns == stamp  # episode 0 was complete: not rewritten
    assert (tmp_path / "labels" / "g00001-0.json").exists()
    assert check_dataset(tmp_path) == []
    assert not list(tmp_path.rglob("*.tmp"))


def test_two_workers_write_the_same_dataset_as_one(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    write_dataset(one, config(n=6), FoldSource())
    write_dataset(two, config(n=6, workers=2), FoldSource())
    for path in sorted((one / "labels").glob("*.json")):
        assert json.loads(path.read_text()) == json.loads((two / "labels" / path.name).read_text())


def test_check_reports_broken_files(tmp_path):
    write_dataset(tmp_path, config(n=2), FoldSource())
    label = tmp_path / "labels" / "g00000-1.json"
    label.write_text(label.read_text()[:50])  # truncated
    (tmp_path / "images" / "g00000-0.png").unlink()
    problems = check_dataset(tmp_path)
    assert any("g00000-1.json" in p for p in problems)
    assert any("g00000-0.json: image" in p for p in problems)
    (tmp_path / "dataset.json").write_text('{"format": "other", "version": 1}')
    assert "format" in check_dataset(tmp_path)[0]
    (tmp_path / "dataset.json").unlink()
    assert "missing" in check_dataset(tmp_path)[0]


def test_config_refuses_bad_values():
    with pytest.raises(ValueError):
        WriterConfig(n_images=0, garments=["tshirt"])
    with pytest.raises(ValueError):
        WriterConfig(n_images=1, garments=[])


def test_sis_dataset_validate_accepts_the_output(tmp_path):
    write_dataset(tmp_path, config(n=3), FoldSource())
    run = subprocess.run(
        [sys.executable, "-m", "service.cli", "dataset", "validate", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    label = tmp_path / "labels" / "g00000-0.json"
    doc = json.loads(label.read_text())
    doc["segments"].append({"type": "zigzag", "x1": 1, "y1": 1, "x2": 2, "y2": 2})
    label.write_text(json.dumps(doc))
    bad = subprocess.run(
        [sys.executable, "-m", "service.cli", "dataset", "validate", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1
    assert "g00000-0" in bad.stdout + bad.stderr


def test_a_damaged_label_file_is_redone_on_resume(tmp_path):
    write_dataset(tmp_path, config(n=2), FoldSource())
    label = tmp_path / "labels" / "g00000-1.json"
    label.write_text(label.read_text()[:40])
    write_dataset(tmp_path, config(n=2), FoldSource())
    assert ImageLabels.model_validate_json(label.read_bytes()).image == "images/g00000-1.png"
    assert check_dataset(tmp_path) == []


def test_resuming_with_other_settings_is_refused(tmp_path):
    write_dataset(tmp_path, config(n=1), FoldSource())
    with pytest.raises(ValueError, match=r"imgsz: 128 then, 256 now"):
        write_dataset(tmp_path, config(n=1).model_copy(update={"imgsz": 256}), FoldSource())
    # more images, other workers: the same dataset, carried on
    manifest = write_dataset(tmp_path, config(n=2, workers=1), FoldSource())
    assert manifest.images == 2
    (tmp_path / "sis-sim.json").write_text("{}")
    with pytest.raises(ValueError, match="not a sis-sim writer config"):
        write_dataset(tmp_path, config(n=2), FoldSource())
