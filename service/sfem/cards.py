"""The model card of the SFEM detectors, and their network config, without torch.

``card.json`` beside every trained model (``DenseModelCard``) says what it detects, how to
feed it and what it measured. The service reads it to serve a folder on onnxruntime, so it
lives here, apart from the network (``dense.py``): serving needs neither torch nor the
training code.
"""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal, Self

from pydantic import BaseModel, Field, model_validator

from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES
from sis_contract.files import atomic_write_text


class _Card(BaseModel):
    """What every detector's ``card.json`` holds: the input, the files, the data, the date."""

    version: Literal[1] = 1
    imgsz: int = Field(gt=0, description="Square letterboxed input size in pixels")
    lambda_thres: float = Field(description="Algorithm 1's threshold in input pixels")
    input: str = "RGB, float32 in [0, 1], NCHW, letterboxed with grey (114) padding"
    onnx_file: str = "model.onnx"
    checkpoint_file: str = "checkpoint.pt"
    seam_map_source: str | None = Field(None, description="SCD2 only: 'ground_truth' or an SLE")
    dataset: str = ""
    train_images: int = 0
    val_images: int = 0
    epochs: int = 0
    onnx_max_abs_diff: float | None = Field(None, description="onnxruntime vs torch at export")
    created_at: datetime = Field(default_factory=lambda: datetime.now(UTC))

    def save(self, folder: Path) -> Path:
        path = Path(folder) / "card.json"
        atomic_write_text(path, self.model_dump_json(indent=2) + "\n")
        return path

    @classmethod
    def load(cls, folder: Path) -> Self:
        path = Path(folder) / "card.json"
        if not path.is_file():
            raise FileNotFoundError(f"model card not found: {path}")
        try:
            return cls.model_validate_json(path.read_bytes())
        except ValueError as exc:
            raise ValueError(f"invalid model card {path}: {exc}") from exc


# Version of the dicts saved in checkpoint.pt / last.pt (torch files, no JSON).
DENSE_CHECKPOINT_VERSION = 1


class DenseConfig(BaseModel):
    """Width and heads of a dense SFEM network; saved in every dense model card."""

    in_channels: int = Field(3, ge=1)
    base_channels: int = Field(16, ge=4, description="Channels at stride 2")
    seam_types: int = Field(len(SEAM_TYPES), ge=0, description="SLE head maps (0: no SLE head)")
    crossing_types: int = Field(len(CROSSING_TYPES), ge=0, description="SCD head maps")
    stride: Literal[2, 4] = Field(4, description="Output stride of the maps")
    head_channels: int = Field(32, ge=4)
    garment: bool = Field(False, description="A garment-probability head (the decoder's gate)")

    @property
    def widths(self) -> tuple[int, int, int, int, int]:
        """Channels at strides 2, 4, 8, 16, 32."""
        c = self.base_channels
        return (c, 2 * c, 4 * c, 6 * c, 8 * c)

    @model_validator(mode="after")
    def _some_head(self) -> DenseConfig:
        if self.seam_types == 0 and self.crossing_types == 0:
            raise ValueError("a dense network needs a seam head, a crossing head or both")
        return self


DenseTask = Literal["sle+scd1", "scd2"]


class DenseModelCard(_Card):
    """``card.json`` of a dense model folder: what it predicts, how to feed it, what it measured."""

    format: Literal["sis-dense-detector"] = "sis-dense-detector"
    task: DenseTask
    seam_types: list[str]
    crossing_types: list[str]
    config: DenseConfig
    seam_threshold: float = Field(0.5, gt=0, lt=1, description="Seam probability of a seam pixel")
    crossing_threshold: float = Field(0.3, gt=0, lt=1, description="Minimum crossing confidence")
    min_segment_px: float = Field(8.0, ge=0, description="Shortest segment kept, input pixels")
    max_deviation_px: float = Field(3.0, gt=0, description="Simplification tolerance, input px")
    crossing_box_px: float = Field(24.0, gt=0, description="Side of a crossing's box, input px")
    garment_threshold: float = Field(
        0.5, gt=0, lt=1, description="Garment probability below which detections are dropped"
    )
    alone_crossing_threshold: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="The crossing threshold when this model's crossings are the only grasp "
        "candidates (SCD2 in the Ab-SI ablation, sis-no-seams); None: crossing_threshold",
    )
    alone_floor_threshold: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="When this model's crossings are the only grasp candidates: the "
        "threshold of a second tier, offered only when those at alone_crossing_threshold "
        "hold no executable pair; None: no second tier",
    )
    data_command: str = ""
    train_command: str = ""
    seed: int = 0
    best_epoch: int | None = None
    train_seconds: float = 0.0
    threads: int = 0
    best_val_score: float | None = None
    files_sha256: dict[str, str] = Field(default_factory=dict)
    int8_file: str | None = Field(
        None, description="The 8-bit copy of onnx_file served on the CPU (sis quantize)"
    )
    int8: dict | None = Field(None, description="How the 8-bit copy was calibrated and checked")
    probe: dict | None = Field(
        None, description="The start-up probe: a network input and the float outputs on it"
    )
    init_from: dict | None = Field(
        None, description="The model this one was fine-tuned from, and how that was trained"
    )
    metrics: dict = Field(default_factory=dict, description="Evaluations, by dataset name")


def file_sha256(path: Path) -> str:
    """The sha256 of a file, read in 1 MiB chunks: what a card's ``files_sha256`` holds."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def is_dense_folder(folder: Path) -> bool:
    """Whether ``folder/card.json`` is a dense model's card."""
    try:
        return json.loads((Path(folder) / "card.json").read_bytes()).get("format") == (
            "sis-dense-detector"
        )
    except (OSError, ValueError, AttributeError):
        return False
