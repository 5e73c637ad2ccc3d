"""evaluate_pipeline: the served SFEM's metrics on a dataset, checked on known answers."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pytest

from service.sfem.dataset import load_dataset
from service.sfem.dense_eval import evaluate_pipeline, grid_iou, outline_segments
from service.sfem.pipeline import SeamResult
from service.sfem.runtime import Letterbox

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import write_tiny_dataset


class OraclePipeline:
    """Answers each image with its own labels (or nothing), as the served pipeline would."""

    served: ClassVar[dict] = {"sle": {"precision": "float"}, "scd1": None, "scd2": None}

    def __init__(
        self,
        data: Path,
        empty: bool = False,
        scd2_types: set[str] | None = None,
        seam_types: set[str] | None = None,
    ):
        self.labels = {item.image_path.name: item.labels for item in load_dataset(data)}
        self.empty = empty
        self.crossings_per_type = 2
        self.scd2_types = scd2_types  # SCD2 alone finds the labelled crossings of these types
        self.seam_types = seam_types  # the SLE finds the labelled segments of these types
        self.models = {
            "sle": SimpleNamespace(card=SimpleNamespace(imgsz=64, lambda_thres=8.0), folder="o"),
            "scd1": None,
            "scd2": SimpleNamespace(folder="scd2") if scd2_types is not None else None,
        }
        self.images = iter(sorted(self.labels))
        self.current = None

    def model(self, name: str):
        return self.models[name]

    def detect(self, image, crossings_only: bool = False):
        if crossings_only:  # SCD2 alone, on the image detect() was last called with
            crossings = [
                {**c.model_dump(), "confidence": 0.9}
                for c in self.current.crossings
                if c.type in self.scd2_types
            ]
            return SeamResult([], crossings, image)
        labels = self.current = self.labels[next(self.images)]
        if self.empty:
            return SeamResult([], [], image)
        segments = [
            {**s.model_dump(), "orientation": "horizontal", "confidence": 0.9}
            for s in labels.segments
            if self.seam_types is None or s.type in self.seam_types
        ]
        crossings = [{**c.model_dump(), "confidence": 0.9} for c in labels.crossings]
        return SeamResult(segments, crossings, image)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_tiny_dataset(
        tmp_path_factory.mktemp("eval") / "d", count=4, size=(64, 64), masks=True
    )


def test_the_labels_themselves_score_perfectly(data):
    report = evaluate_pipeline(OraclePipeline(data), data, progress=False)
    assert report.images == 4
    assert report.seam_line_iou == pytest.approx(1.0)
    assert report.crossing_precision == pytest.approx(1.0)
    assert report.crossing_recall == pytest.approx(1.0)
    assert report.map50 is not None and report.map50 > 0.99
    assert report.outline_baseline_iou is not None and 0 <= report.outline_baseline_iou < 1
    assert report.line_thickness_px == pytest.approx(1.0)  # 20 px at 1280 → 1 px at 64
    assert report.garment_iou is None  # no garment head


def test_crossings_and_seams_are_scored_per_type_and_scd2_alone(data):
    labelled = {c.type for item in load_dataset(data) for c in item.labels.crossings}
    seams = {s.type for item in load_dataset(data) for s in item.labels.segments}
    assert "shoulder" in labelled and len(seams) >= 2
    kept_seam = sorted(seams)[0]
    report = evaluate_pipeline(
        OraclePipeline(data, scd2_types={"shoulder"}, seam_types={kept_seam}),
        data,
        progress=False,
    )
    scd2 = {c.type: c for c in report.scd2_by_type}
    assert scd2["shoulder"].recall == pytest.approx(1.0)
    assert scd2["shoulder"].precision == pytest.approx(1.0)
    for t in set(scd2) - labelled:  # types with no label: nothing to recall
        assert scd2[t].ground_truth == 0 and scd2[t].recall is None
    assert report.scd2_recall == pytest.approx(1.0)
    assert report.scd2_precision == pytest.approx(1.0)
    assert report.scd2_per_image == pytest.approx(
        sum(c.ground_truth for c in report.scd2_by_type if c.type == "shoulder") / 4
    )
    # the merged crossings are still all found
    assert all(c.recall == pytest.approx(1.0) for c in report.crossing_by_type if c.ground_truth)
    by_seam = {t.type: t for t in report.seam_by_type}
    assert by_seam[kept_seam].seam_line_iou == pytest.approx(1.0)
    for t in seams - {kept_seam}:
        assert by_seam[t].seam_line_iou == pytest.approx(0.0) and by_seam[t].images > 0
    assert report.measured_on  # the CPU is named


def test_an_scd2_that_finds_nothing_recalls_nothing(data):
    report = evaluate_pipeline(OraclePipeline(data, scd2_types=set()), data, progress=False)
    assert report.scd2_recall == pytest.approx(0.0) and report.scd2_precision is None
    assert report.scd2_per_image == 0
    assert {c.type: c.recall for c in report.scd2_by_type}["shoulder"] == pytest.approx(0.0)
    assert report.crossing_recall == pytest.approx(1.0)  # SCD1's and the merged are unchanged


def test_without_scd2_its_figures_are_absent(data):
    report = evaluate_pipeline(OraclePipeline(data), data, progress=False)
    assert report.scd2_recall is None and report.scd2_by_type == []
    assert report.scd2_per_image is None


def test_a_pipeline_that_finds_nothing_scores_zero(data):
    report = evaluate_pipeline(OraclePipeline(data, empty=True), data, progress=False)
    assert report.seam_line_iou == pytest.approx(0.0)
    assert report.crossing_recall == pytest.approx(0.0)
    assert report.crossing_precision is None  # nothing predicted: undefined, not 0 or 1


def test_an_empty_dataset_is_refused(tmp_path):
    from service.sfem.dataset import DatasetInfo, write_dataset_info

    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    write_dataset_info(tmp_path, DatasetInfo(name="none", created_by="tests", images=0))
    with pytest.raises(ValueError, match="no images"):
        evaluate_pipeline(OraclePipeline(tmp_path), tmp_path, progress=False)


def test_outline_segments_follow_a_square_mask():
    mask = np.zeros((64, 64), bool)
    mask[16:48, 16:48] = True
    segs = outline_segments(mask, 1.0)
    assert len(segs) == 4
    xs = sorted({round(v) for s in segs for v in (s.x1, s.x2)})
    assert xs[0] in (16, 17) and xs[-1] in (47, 48)


def test_grid_iou_moves_the_mask_onto_the_output_grid():
    mask = np.zeros((32, 64), bool)  # letterboxed into 64²: scale 1, padded 16 rows on top
    mask[:, :32] = True
    analysed = SimpleNamespace(letterbox=Letterbox.fit(64, 32, 64), stride=4)
    predicted = np.zeros((16, 16), bool)
    predicted[4:12, :8] = True  # rows 16..48 px, columns 0..32 px
    assert grid_iou(predicted, mask, analysed) == pytest.approx(1.0)
    predicted[:, 8:] = True
    assert grid_iou(predicted, mask, analysed) == pytest.approx(
        64 / 192
    )  # the 8 x 8 target in 192 cells


def test_evaluate_sfem_records_its_figures_in_the_cards(data, tmp_path, capsys):
    import warnings

    from test_dense_sfem import tiny

    from service.cli import main
    from service.sfem.dense import DenseModelCard
    from service.sfem.dense_train import train_dense

    folders = {}
    for task in ("sle+scd1", "scd2"):
        config = tiny(data, tmp_path / task, task=task, epochs=1, val_metric_images=2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            train_dense(config)
        folders[task] = tmp_path / task
    args = ["evaluate-sfem", "--data", str(data), "--sle", str(folders["sle+scd1"])]
    args += ["--scd2", str(folders["scd2"]), "--out", str(tmp_path / "r.json"), "--record"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "seam-line IoU" in out and "sle model.onnx" in out  # no 8-bit copy: float
    for folder in folders.values():
        figures = DenseModelCard.load(folder).metrics["evaluation"][data.name]
        assert figures["images"] == 4 and figures["paper_real"]["seam_line_iou"] == 0.734
        assert figures["garment_iou"] is not None or folder == folders["scd2"]
        assert figures["precision"] == "float"  # the setting asked for, recorded


def test_evaluate_sfem_serves_the_float_networks_unless_told_int8(
    data, tmp_path, capsys, monkeypatch
):
    import warnings

    from PIL import Image
    from test_dense_sfem import tiny

    from service.cli import main
    from service.sfem.dense_train import train_dense
    from service.sfem.quantize import quantize_folder

    for task in ("sle+scd1", "scd2"):
        config = tiny(data, tmp_path / task, task=task, epochs=1, val_metric_images=2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            train_dense(config)
    images = [np.asarray(Image.open(p).convert("RGB")) for p in sorted((data / "images").iterdir())]
    quantize_folder(tmp_path / "sle+scd1", images[:2], str(data))
    args = ["evaluate-sfem", "--data", str(data), "--sle", str(tmp_path / "sle+scd1")]
    args += ["--scd2", str(tmp_path / "scd2")]
    assert main(args) == 0
    assert "sle model.onnx" in capsys.readouterr().out
    monkeypatch.setenv("SIS_SFEM_PRECISION", "int8")
    assert main(args) == 0
    assert "sle model-int8.onnx" in capsys.readouterr().out


def test_evaluate_sfem_on_a_missing_folder_says_so(tmp_path, capsys):
    from service.cli import main

    args = ["evaluate-sfem", "--data", str(tmp_path / "nowhere"), "--sle", str(tmp_path)]
    assert main([*args, "--scd2", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err
