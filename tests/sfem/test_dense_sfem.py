"""The dense SFEM: targets, decoding, training, export, resume and the served pipeline."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from service.sfem.dense import (
    DenseConfig,
    DenseModelCard,
    DenseSeamNet,
    focal_loss,
    is_dense_folder,
)
from service.sfem.dense_config import DenseTrainConfig
from service.sfem.dense_decode import (
    decode_crossings,
    decode_seams,
    garment_gate_map,
    gate_by_garment,
    ridge_offsets,
    split_by_type,
    trace_skeleton,
)
from service.sfem.dense_infer import DenseDetector
from service.sfem.dense_targets import (
    crossing_targets,
    garment_of,
    garment_target,
    seam_targets,
    split_by_garment,
)
from service.sfem.dense_train import cosine_with_warmup, train_dense
from service.sfem.geometry import SegmentLabel
from service.sfem.loading import load_detector
from service.sfem.pipeline import SeamPipeline
from service.sfem.vocabulary import SEAM_TYPES

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import write_tiny_dataset

torch.set_num_threads(1)
IDENTITY = np.eye(3)


# --- targets -----------------------------------------------------------------------------------


def test_seam_target_draws_each_type_on_its_own_map_at_the_stride():
    segs = [SegmentLabel("dotted", 8, 20, 56, 20), SegmentLabel("neckline", 30, 4, 30, 60)]
    maps = seam_targets(segs, IDENTITY, 64, 4, 4.0)
    assert maps.shape == (4, 16, 16)
    dotted, neckline = SEAM_TYPES.index("dotted"), SEAM_TYPES.index("neckline")
    # y = 20 px is cell row 20/4 − 0.5 = 4.5: rows 4 and 5 carry the line, from x 8 to 56
    rows = np.flatnonzero(maps[dotted].any(axis=1))
    assert set(rows) <= {4, 5} and rows.size >= 1
    cols = np.flatnonzero(maps[dotted].any(axis=0))  # x 8..56 px: cells 1.5..13.5
    assert cols.min() in (1, 2) and cols.max() in (13, 14)
    assert np.flatnonzero(maps[neckline].any(axis=0)).tolist() in ([6, 7], [7], [6])
    assert maps[SEAM_TYPES.index("solid")].sum() == 0


def test_seam_target_follows_the_geometric_map():
    seg = [SegmentLabel("solid", 0, 8, 32, 8)]
    shift = np.array([[1, 0, 16], [0, 1, 16], [0, 0, 1]], float)
    a = seam_targets(seg, IDENTITY, 64, 4, 4.0)[0]
    b = seam_targets(seg, shift, 64, 4, 4.0)[0]
    assert np.array_equal(np.roll(np.roll(a, 4, 0), 4, 1)[4:, 4:], b[4:, 4:])


def test_crossing_target_is_one_at_the_nearest_cell_only():
    crossings = np.array([[1, 30.0, 18.0, 8, 8]])
    heat = crossing_targets(crossings, IDENTITY, 64, 4, 6.0)
    assert heat.shape == (3, 16, 16)
    assert np.argwhere(heat[1] == 1).tolist() == [[4, 7]]  # (18/4 − .5, 30/4 − .5) rounded
    assert heat[0].max() == 0 and heat[2].max() == 0
    assert 0 < heat[1, 4, 8] < 1


def test_learning_rate_schedule_warms_up_then_falls_to_two_percent():
    factor = cosine_with_warmup(10, 110)
    assert factor(0) == pytest.approx(0.1) and factor(9) == pytest.approx(1.0)
    assert factor(10) == pytest.approx(1.0) and factor(60) == pytest.approx(0.51)
    assert factor(110) == pytest.approx(0.02) and factor(500) == pytest.approx(0.02)


def test_focal_loss_prefers_the_right_heatmap():
    target = torch.zeros(1, 2, 4, 4)
    target[0, 1, 2, 2] = 1.0
    target[0, 1, 2, 3] = 0.5
    right = torch.full_like(target, -8.0)
    right[0, 1, 2, 2] = 8.0
    wrong = torch.full_like(target, -8.0)
    wrong[0, 0, 0, 0] = 8.0
    assert focal_loss(right, target) < 1e-3 < focal_loss(wrong, target)


# --- decoding -----------------------------------------------------------------------------------


def test_trace_skeleton_walks_an_l_shape_as_one_or_two_paths_covering_every_pixel():
    sk = np.zeros((20, 20), bool)
    sk[5, 3:15] = True
    sk[5:17, 14] = True
    paths = trace_skeleton(sk)
    covered = {(int(x), int(y)) for p in paths for x, y in p}
    assert covered == {(x, y) for y, x in zip(*np.nonzero(sk), strict=True)}


def test_trace_skeleton_cuts_a_loop_with_no_ends():
    sk = np.zeros((12, 12), bool)
    cv2.rectangle(sk.view(np.uint8), (2, 2), (9, 9), 1, 1)
    paths = trace_skeleton(sk)
    assert len(paths) == 1 and len(paths[0]) == sk.sum() + 1  # closed: first point repeated


def test_decode_seams_recovers_a_bent_seam_as_two_straight_segments_of_its_type():
    prob = np.zeros((4, 40, 40))
    canvas = np.zeros((40, 40), np.uint8)
    cv2.line(canvas, (4, 30), (20, 30), 1, 2)
    cv2.line(canvas, (20, 30), (20, 6), 1, 2)
    prob[SEAM_TYPES.index("inward")] = canvas * 0.9
    prob[SEAM_TYPES.index("solid")] = canvas * 0.3  # lower: the argmax gives the pixel to inward
    found = decode_seams(prob, SEAM_TYPES, 4, 0.5, max_deviation_px=4.0, min_length_px=8.0)
    assert {s.type for s, _ in found} == {"inward"}
    assert 1 <= len(found) <= 3
    ends = np.array([[s.x1, s.y1, s.x2, s.y2] for s, _ in found]).reshape(-1, 2)
    # the corner (20.5·4, 30.5·4) and both far ends are among the endpoints, within 2 cells
    for target in ((4.5 * 4, 30.5 * 4), (20.5 * 4, 30.5 * 4), (20.5 * 4, 6.5 * 4)):
        assert np.min(np.hypot(*(ends - target).T)) <= 8
    assert all(abs(score - 0.9) < 1e-6 for _, score in found)


def test_a_seam_whose_cells_change_type_for_a_cell_stays_one_segment():
    """One straight seam, solid but for two cells that the argmax gives to dotted: the
    per-type masks would cut it in three; one skeleton of all seam cells keeps it whole."""
    prob = np.zeros((4, 40, 40))
    prob[SEAM_TYPES.index("solid"), 20, 4:36] = 0.9
    prob[SEAM_TYPES.index("dotted"), 20, 18:20] = 0.95
    found = decode_seams(prob, SEAM_TYPES, 4, 0.5, max_deviation_px=4.0, min_length_px=8.0)
    assert [s.type for s, _ in found] == ["solid"]
    ((seg, _),) = found
    assert abs(seg.x2 - seg.x1) >= 30 * 4 and seg.y1 == seg.y2 == 20.5 * 4


def test_a_seam_that_turns_from_one_type_to_another_is_cut_where_it_turns():
    prob = np.zeros((4, 40, 40))
    prob[SEAM_TYPES.index("solid"), 30, 4:21] = 0.9  # along the hem...
    prob[SEAM_TYPES.index("dotted"), 6:30, 20] = 0.9  # ...then up a side seam of another type
    found = decode_seams(prob, SEAM_TYPES, 4, 0.5, max_deviation_px=4.0, min_length_px=8.0)
    assert sorted(s.type for s, _ in found) == ["dotted", "solid"]
    solid = next(s for s, _ in found if s.type == "solid")
    dotted = next(s for s, _ in found if s.type == "dotted")
    corner = np.array([20.5 * 4, 30.5 * 4])
    for seg in (solid, dotted):  # the two pieces meet at the corner
        ends = np.array([[seg.x1, seg.y1], [seg.x2, seg.y2]])
        assert np.min(np.hypot(*(ends - corner).T)) <= 8


def test_a_seam_two_cells_wide_is_decoded_on_its_middle_line():
    """The skeleton of a two-cell band keeps one of its rows; the ridge offsets move the
    segment to the band's middle, half a cell from either row."""
    prob = np.zeros((4, 40, 40))
    prob[SEAM_TYPES.index("solid"), 20:22, 4:36] = 0.9
    found = decode_seams(prob, SEAM_TYPES, 4, 0.5, max_deviation_px=3.0, min_length_px=8.0)
    ((seg, _),) = found
    middle = 21.0 * 4  # between the centres of rows 20 and 21: (20.5 + 21.5) / 2 · 4
    assert abs(seg.y1 - middle) < 0.5 and abs(seg.y2 - middle) < 0.5
    # a ridge that is not symmetric: the row with the higher probability draws the line
    prob[SEAM_TYPES.index("solid"), 21, 4:36] = 0.6
    ((seg, _),) = decode_seams(prob, SEAM_TYPES, 4, 0.5, 3.0, 8.0)
    assert 20.5 * 4 < seg.y1 < middle and 20.5 * 4 < seg.y2 < middle


def test_ridge_offsets_are_zero_on_a_symmetric_ridge_and_point_to_the_heavier_side():
    peak = np.zeros((9, 9))
    peak[4, :] = 1.0
    dx, dy = ridge_offsets(peak)
    assert np.allclose(dy[4], 0.0) and np.allclose(dx[4, 1:-1], 0.0)
    assert np.all(dy[3] > 0) and np.all(dy[5] < 0)  # both neighbours pulled onto the row
    assert np.all(np.isfinite(ridge_offsets(np.zeros((5, 5)))))  # no probability: no NaN


def test_split_by_type_absorbs_short_runs_and_joins_the_pieces():
    path = np.stack([np.arange(10.0), np.zeros(10)], axis=1)
    runs = split_by_type(path, np.array([0, 0, 0, 1, 0, 0, 2, 2, 2, 2]), min_run=3)
    assert [t for t, _ in runs] == [0, 2]
    (_, first), (_, second) = runs
    assert first[:, 0].tolist() == [0, 1, 2, 3, 4, 5, 6]  # shares point 6 with the next run
    assert second[:, 0].tolist() == [6, 7, 8, 9]
    assert [t for t, _ in split_by_type(path, np.full(10, 3), 3)] == [3]
    short = split_by_type(path[:2], np.array([1, 2]), 3)  # all runs short: one remains
    assert len(short) == 1 and len(short[0][1]) == 2


def test_decode_seams_below_the_threshold_finds_nothing():
    prob = np.full((4, 16, 16), 0.2)
    assert decode_seams(prob, SEAM_TYPES, 4, 0.5, 4.0, 8.0) == []


def test_decode_crossings_finds_the_peak_with_sub_cell_position():
    logits = np.full((3, 16, 16), -8.0)
    yy, xx = np.mgrid[0:16, 0:16]
    logits[2] = 6 - ((xx - 9.3) ** 2 + (yy - 4.0) ** 2)  # peak between cells 9 and 10
    rows = decode_crossings(logits, 4, 0.3, 24.0)
    assert rows.shape == (1, 6) and rows[0, 0] == 2
    assert abs(rows[0, 2] - (9.3 + 0.5) * 4) < 1.5 and abs(rows[0, 3] - 4.5 * 4) < 1.0
    assert rows[0, 4] == rows[0, 5] == 24.0


# --- training -------------------------------------------------------------------------------------


def test_split_by_garment_never_puts_one_garment_on_both_sides(tmp_path):
    names = [f"g{g:05d}-{k}-{r}" for g in range(10) for k in range(3) for r in range(2)]

    class S:
        def __init__(self, name):
            self.name = name

    train, val = split_by_garment([S(n) for n in names], 0.1)
    assert {garment_of(s) for s in train}.isdisjoint({garment_of(s) for s in val})
    assert len(val) == 6 and len(train) == 54


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_tiny_dataset(
        tmp_path_factory.mktemp("dense") / "data", count=10, size=(64, 64), masks=True
    )


def quiet_train(config: DenseTrainConfig, resume: bool = False) -> DenseModelCard:
    """A toy run; it may well predict nothing, which ``train_dense`` rightly warns about."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "the trained model predicts nothing", UserWarning)
        return train_dense(config, resume=resume)


def tiny(data: Path, out: Path, **kw) -> DenseTrainConfig:
    fields = {
        "data": [str(data)],
        "out": str(out),
        "imgsz": 64,
        "crop": 64,
        "batch": 4,
        "epochs": 3,
        "lr": 5e-3,
        "base_channels": 4,
        "val_fraction": 0.5,
        "val_metric_images": 4,
        "threads": 1,
        "lambda_thres": 8.0,
        **kw,
    }
    return DenseTrainConfig(**fields)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("sfem")
    card = quiet_train(tiny(data, out, epochs=4))
    return out, card


def test_training_lowers_the_loss_and_leaves_a_servable_folder(trained):
    out, card = trained
    curve = card.metrics["curve"]
    assert len(curve) == 4
    assert curve[-1]["train_loss"] < curve[0]["train_loss"]
    assert is_dense_folder(out) and (out / "model.onnx").is_file() and (out / "last.pt").is_file()
    assert card.onnx_max_abs_diff is not None and card.onnx_max_abs_diff <= 1e-3
    assert set(card.files_sha256) == {"model.onnx", "checkpoint.pt"}
    assert card.best_epoch is not None and 1 <= card.best_epoch <= 4
    log = json.loads((out / "train_log.json").read_text())
    assert [e["epoch"] for e in log] == [1, 2, 3, 4]


def test_onnx_and_torch_backends_agree(trained, data):
    out, _ = trained
    image = np.asarray(cv2.imread(str(next((data / "images").glob("*.png")))))[..., ::-1].copy()
    onnx = DenseDetector(out, backend="onnx", threads=1)
    torch_ = DenseDetector(out, backend="torch")
    a, b = onnx.maps(image), torch_.maps(image)
    assert onnx.has_garment and a[2] is not None and a[2].shape == (1, 16, 16)
    for x, y in zip(a[:3], b[:3], strict=True):
        assert np.abs(x - y).max() < 1e-3


# --- the garment head and its gate ------------------------------------------------------------


def test_garment_target_is_the_moved_mask_on_the_output_grid(data):
    from service.sfem.data import read_samples

    sample = read_samples(data)[0]
    mask = cv2.imread(str(sample.mask_path), cv2.IMREAD_GRAYSCALE) > 127
    target = garment_target(sample, IDENTITY, 64, 4)
    assert target.shape == (1, 16, 16) and target.min() >= 0 and target.max() <= 1
    assert np.isclose(target.sum() * 16, mask.sum(), rtol=0.05)  # area kept (16 px a cell)
    shifted = garment_target(sample, np.array([[1, 0, 8], [0, 1, 0], [0, 0, 1]], float), 64, 4)
    assert np.allclose(shifted[0, :, 3:], target[0, :, 1:-2], atol=1e-3)  # 8 px = 2 cells


def test_gate_keeps_what_lies_on_the_garment_and_drops_the_rest():
    logits = np.full((1, 16, 16), -6.0)
    logits[0, 4:12, 4:12] = 6.0  # garment: cells 4..11, i.e. 16..48 px
    gate = garment_gate_map(logits, 0.5)
    assert gate[2, 2] and not gate[1, 1]  # widened by GATE_DILATION_CELLS (2)
    on = (SegmentLabel("solid", 20, 20, 40, 20), 0.9)
    off = (SegmentLabel("solid", 0, 60, 30, 60), 0.8)  # a table edge
    half = (SegmentLabel("dotted", 40, 30, 63, 30), 0.7)
    rows = np.array(
        [[0, 0.9, 47.0, 17.0, 8, 8], [1, 0.8, 60.0, 60.0, 8, 8], [2, 0.5, 10.0, 10.0, 8, 8]]
    )
    segs, kept = gate_by_garment([on, off, half], rows, gate, 4)
    assert [s for s, _ in segs] == [on[0], half[0]]  # half: 5 of 7 points within the gate
    assert kept[:, 0].tolist() == [0.0, 2.0]  # the crossing at 10 px is on the widened gate
    assert gate_by_garment([], np.zeros((0, 6)), gate, 4)[1].shape == (0, 6)


def test_gate_keeps_the_garment_and_drops_small_regions_apart_from_it():
    logits = np.full((1, 32, 32), -6.0)
    logits[0, 4:20, 4:20] = 6.0  # the garment: 256 cells
    logits[0, 26:29, 26:29] = 6.0  # a box at the table's edge: 9 cells, under a fifth
    logits[0, 4:12, 22:30] = 6.0  # a sleeve cut off by a fold: 64 cells, kept
    gate = garment_gate_map(logits, 0.5)
    assert gate[10, 10] and gate[8, 27]
    assert not gate[27, 27]


def test_training_the_garment_head_needs_masks(tmp_path):
    bare = write_tiny_dataset(tmp_path / "bare", count=4, size=(64, 64))
    with pytest.raises(ValueError, match=r"garment head needs the garment masks.*--no-garment"):
        train_dense(tiny(bare, tmp_path / "out"))
    card = quiet_train(tiny(bare, tmp_path / "out2", epochs=1, garment=False))
    assert card.config.garment is False
    detector = DenseDetector(tmp_path / "out2", threads=1)
    assert not detector.has_garment
    assert detector.maps(np.zeros((64, 64, 3), np.uint8))[2] is None
    assert detector.analyse(np.zeros((64, 64, 3), np.uint8)).on_garment(0, 0)


def test_pipeline_drops_scd2_crossings_off_the_garment(trained):
    from service.sfem.dense_decode import Detection
    from service.sfem.dense_infer import DenseOutput
    from service.sfem.runtime import Letterbox

    out, _ = trained
    sle = load_detector(out)
    gate = np.zeros((16, 16), bool)
    gate[:8, :8] = True  # the top-left quarter of the 64 px input is garment

    def analyse(image):
        return DenseOutput([], [], None, Letterbox(1.0, 0, 0), gate, 4)

    sle.analyse = analyse

    class FakeSCD2:
        folder, task = Path("scd2"), "scd2"

        def detect(self, seam_map, alone=False):
            return [Detection(0, 0.9, 10.0, 10.0, 8, 8), Detection(1, 0.9, 50.0, 50.0, 8, 8)]

    result = SeamPipeline(sle=sle, scd1=sle, scd2=FakeSCD2()).detect(
        np.zeros((64, 64, 3), np.uint8)
    )
    assert [(c["x"], c["y"]) for c in result.crossings] == [(10.0, 10.0)]


def test_resume_continues_from_last_epoch(data, tmp_path):
    quiet_train(tiny(data, tmp_path, epochs=1))
    card = quiet_train(tiny(data, tmp_path, epochs=2), resume=True)
    assert [e["epoch"] for e in card.metrics["curve"]] == [1, 2]


def test_resume_refuses_another_network(data, tmp_path):
    quiet_train(tiny(data, tmp_path, epochs=1))
    with pytest.raises(ValueError, match="base_channels"):
        train_dense(tiny(data, tmp_path, epochs=2, base_channels=8), resume=True)


def test_init_starts_from_a_trained_folder_and_records_it(trained, data, tmp_path):
    base, base_card = trained
    # lr≈0: the fine-tuned weights stay those of the base, so the start is visibly the base.
    card = quiet_train(tiny(data, tmp_path, epochs=1, lr=1e-12, init=str(base)))
    assert card.init_from is not None
    assert card.init_from["folder"] == str(base)
    assert card.init_from["checkpoint_sha256"] == base_card.files_sha256["checkpoint.pt"]
    assert card.init_from["epochs"] == base_card.epochs
    before = torch.load(base / "checkpoint.pt", weights_only=True)["model"]
    after = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["model"]
    key = next(k for k, v in before.items() if v.dtype.is_floating_point and v.numel() > 8)
    assert torch.allclose(before[key], after[key], atol=1e-6)
    fresh = quiet_train(tiny(data, tmp_path / "fresh", epochs=1, lr=1e-12))
    assert fresh.init_from is None


def test_init_refuses_another_network_or_a_missing_folder(trained, data, tmp_path):
    base, _ = trained
    with pytest.raises(ValueError, match="differs"):
        train_dense(tiny(data, tmp_path / "a", epochs=1, base_channels=8, init=str(base)))
    with pytest.raises(FileNotFoundError, match="trained model folder"):
        train_dense(tiny(data, tmp_path / "b", epochs=1, init=str(tmp_path / "none")))


def test_scd2_can_start_from_the_sle_scd1_network_without_its_seam_and_garment_heads(
    trained, data, tmp_path
):
    base, base_card = trained
    card = quiet_train(tiny(data, tmp_path, task="scd2", epochs=1, lr=1e-12, init=str(base)))
    assert card.init_from is not None
    assert card.init_from["task"] == "sle+scd1"
    assert card.init_from["weights"] == "encoder-decoder and crossing head"
    assert card.init_from["checkpoint_sha256"] == base_card.files_sha256["checkpoint.pt"]
    before = torch.load(base / "checkpoint.pt", weights_only=True)["model"]
    after = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["model"]
    assert not any(k.startswith(("sle_head", "garment_head")) for k in after)
    for key in ("stem.conv.weight", "scd_head.0.conv.weight"):
        assert torch.allclose(before[key], after[key], atol=1e-6), key
    # An SLE+SCD1 run cannot start from an SCD2 folder, nor SCD2 from another width.
    with pytest.raises(ValueError, match="is a scd2 model"):
        train_dense(tiny(data, tmp_path / "a", epochs=1, init=str(tmp_path)))
    with pytest.raises(ValueError, match="differs"):
        train_dense(
            tiny(data, tmp_path / "b", task="scd2", epochs=1, base_channels=8, init=str(base))
        )


def test_a_model_that_predicts_nothing_is_reported(data, tmp_path):
    # one step at a tiny learning rate: the heads stay at their prior, below every threshold
    with pytest.warns(UserWarning, match="predicts nothing"):
        train_dense(tiny(data, tmp_path, epochs=1, lr=1e-9))


def test_a_time_budget_stops_training_with_the_best_folder_kept(data, tmp_path):
    card = quiet_train(tiny(data, tmp_path, epochs=50, max_minutes=1e-6))
    assert card.metrics["epochs_run"] == 1  # the budget is checked before each epoch


# --- the served pipeline ------------------------------------------------------------------------------


def test_pipeline_runs_a_shared_sle_scd1_network_once(trained, data, tmp_path):
    out, _ = trained
    scd2_out = tmp_path / "scd2"
    quiet_train(tiny(data, scd2_out, task="scd2", epochs=1))
    sle = load_detector(out)
    assert isinstance(sle, DenseDetector) and sle.task == "sle+scd1"
    calls = []
    original = sle.analyse

    def counting(image):
        calls.append(1)
        return original(image)

    sle.analyse = counting
    pipeline = SeamPipeline(sle=sle, scd1=sle, scd2=load_detector(scd2_out))
    image = (np.random.default_rng(0).random((48, 80, 3)) * 255).astype(np.uint8)
    result = pipeline.detect(image)
    assert len(calls) == 1  # SLE and SCD1 from one forward pass
    assert result.seam_map.shape == image.shape
    for s in result.segments:
        assert set(s) == {"type", "orientation", "x1", "y1", "x2", "y2", "confidence"}
    assert "scd2" in result.timing_ms


def test_a_dense_scd2_cannot_serve_as_the_sle(trained, data, tmp_path):
    scd2_out = tmp_path / "scd2"
    quiet_train(tiny(data, scd2_out, task="scd2", epochs=1))
    from service.sfem.runtime import ModelLoadError

    with pytest.raises(ModelLoadError, match="scd2 model"):
        SeamPipeline(sle=load_detector(scd2_out))


def test_a_corrupt_card_is_a_load_error(tmp_path):
    from service.sfem.runtime import ModelLoadError

    (tmp_path / "card.json").write_text('{"format": "sis-dense-detector", "task": 3}')
    with pytest.raises(ModelLoadError, match="invalid model card"):
        DenseDetector(tmp_path)


def test_network_outputs_keep_their_places_without_a_seam_head():
    model = DenseSeamNet(DenseConfig(base_channels=4, seam_types=0)).eval()
    seams, crossings = model(torch.zeros(1, 3, 64, 64))
    assert seams.shape == (1, 0, 16, 16) and crossings.shape == (1, 3, 16, 16)
    with pytest.raises(ValueError, match="needs a seam head"):
        DenseConfig(seam_types=0, crossing_types=0)


def test_card_round_trips(tmp_path):
    card = DenseModelCard(
        task="scd2",
        seam_types=[],
        crossing_types=["shoulder", "bottom_hem", "neck_point"],
        config=DenseConfig(seam_types=0),
        imgsz=320,
        lambda_thres=4.0,
    )
    card.save(tmp_path)
    assert DenseModelCard.load(tmp_path) == card


def test_export_rewrites_the_served_folder_with_thresholds_chosen_on_validation(trained, tmp_path):
    import shutil

    from service.cli import main
    from service.sfem.dense_validation import CROSSING_THRESHOLDS, SEAM_THRESHOLDS

    out, _ = trained
    folder = tmp_path / "copy"
    shutil.copytree(out, folder)
    assert main(["export", str(folder)]) == 0
    card = DenseModelCard.load(folder)
    assert card.seam_threshold in SEAM_THRESHOLDS
    assert card.crossing_threshold in CROSSING_THRESHOLDS
    assert set(card.metrics["threshold_sweep"]["seam"]) == {str(t) for t in SEAM_THRESHOLDS}
    import hashlib

    for name, digest in card.files_sha256.items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest


def test_export_refuses_a_folder_without_last_pt(tmp_path, capsys):
    from service.cli import main

    assert main(["export", str(tmp_path)]) == 2
    assert "last.pt not found" in capsys.readouterr().err


def test_train_sfem_from_the_command_line_serves_a_folder_and_says_how_to_quantize(
    data, tmp_path, capsys
):
    from service.cli import main

    out = tmp_path / "cli"
    argv = ["train-sfem", "sle+scd1", "--data", str(data), "--out", str(out), "--imgsz", "64"]
    argv += ["--crop", "64", "--epochs", "1", "--base-channels", "4", "--threads", "1"]
    argv += ["--val-fraction", "0.5", "--batch", "4"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "the trained model predicts nothing", UserWarning)
        assert main(argv) == 0
    printed = capsys.readouterr().out
    assert f"served folder {out}" in printed
    assert f"sis quantize {out} --calib" in printed
    assert is_dense_folder(out) and DenseModelCard.load(out).int8_file is None
