"""What a dense training run (``dense_train.py``) depends on: ``DenseTrainConfig``, kept in
``last.pt`` so that ``--resume`` and ``sis export`` rebuild the same run."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, model_validator

from service.sfem.cards import DenseConfig
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES


class DenseTrainConfig(BaseModel):
    """Everything a dense training run depends on; kept in ``last.pt`` and the card."""

    task: Literal["sle+scd1", "scd2"] = "sle+scd1"
    data: list[str] = Field(min_length=1, description="DATASET.md folders")
    weights: list[float] | None = Field(
        None, description="Share of the draws from each data folder (relative, one per folder)"
    )
    samples_per_epoch: int | None = Field(
        None, ge=1, description="Training draws an epoch (default: the training images)"
    )
    device: str = Field("auto", description="auto (CUDA when present), cpu, cuda or cuda:N")
    out: str
    imgsz: int = Field(640, ge=64, description="Served input size (multiple of 32)")
    crop: int = Field(384, ge=64, description="Training window (multiple of 32)")
    batch: int = Field(8, ge=1)
    epochs: int = Field(30, ge=1)
    lr: float = Field(2e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    seed: int = 0
    val_fraction: float = Field(0.1, gt=0, lt=1, description="Share of garments held out")
    val_metric_images: int = Field(48, ge=1, description="Validation images decoded per epoch")
    max_minutes: float | None = Field(None, gt=0, description="Stop after this training time")
    threads: int = Field(2, ge=1)
    base_channels: int = Field(16, ge=4)
    stride: Literal[2, 4] = 4
    line_width_px: float = Field(6.0, gt=0, description="Seam target width, input px")
    crossing_sigma_px: float = Field(6.0, gt=0, description="Crossing Gaussian σ, input px")
    lambda_thres: float = Field(8.0, gt=0, description="Algorithm 1's λ at 640 (scaled)")
    seam_map_dir: str | None = Field(None, description="SCD2: SLE seam-maps (default: GT)")
    garment: bool = Field(True, description="SLE+SCD1: a garment head, trained on the masks")
    init: str | None = Field(
        None, description="Start from this model folder's weights (fine-tuning), a new schedule"
    )
    data_command: str = ""
    train_command: str = ""

    @model_validator(mode="after")
    def _one_weight_per_folder(self) -> DenseTrainConfig:
        if self.weights is not None:
            if len(self.weights) != len(self.data):
                raise ValueError(
                    f"{len(self.weights)} weights for {len(self.data)} data folders: give one "
                    "weight per folder"
                )
            if not all(w > 0 for w in self.weights):
                raise ValueError(f"weights must be positive, got {self.weights}")
        return self

    @property
    def dense_config(self) -> DenseConfig:
        return DenseConfig(
            base_channels=self.base_channels,
            stride=self.stride,
            seam_types=len(SEAM_TYPES) if self.task == "sle+scd1" else 0,
            crossing_types=len(CROSSING_TYPES),
            garment=self.garment and self.task == "sle+scd1",
        )

    @property
    def lambda_input(self) -> float:
        """λ in this model's input pixels: 8 at 640, scaled with the input size."""
        return self.lambda_thres * self.imgsz / 640
