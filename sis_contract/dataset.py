"""The SFEM dataset format (docs/DATASET.md, version 1): the models of its JSON files.

A dataset is one folder with ``dataset.json``, ``images/NAME.png|jpg``,
``labels/NAME.json`` and optional ``masks/NAME.png``. Segments are stored as straight
endpoints and crossings as centre + size boxes. The simulator writes these files
(``robot_client.sim.dataset``) and the service reads, checks and trains on them
(``service.sfem.dataset``), both through these models.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from sis_contract.files import FileFormatError, read_model
from sis_contract.geometry import SegmentLabel
from sis_contract.vocabulary import CrossingType, SegmentType

DATASET_FORMAT = "sis-seams"
DATASET_VERSION = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveSize = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class DatasetError(FileFormatError):
    """A dataset file that cannot be read; the message names the file and the field."""


class _Strict(BaseModel):
    # A misspelt field name is an error, not a silently ignored key.
    model_config = ConfigDict(extra="forbid")


class DatasetInfo(BaseModel):
    """``dataset.json``. Extra keys are kept: producers may record their provenance."""

    model_config = ConfigDict(extra="allow")

    format: Literal["sis-seams"] = "sis-seams"
    version: Literal[1] = 1
    name: str
    created_by: str
    images: int = Field(ge=0, description="number of labelled images (labels/*.json)")


class SegmentItem(_Strict):
    """A straight seam line segment f^SL in pixels."""

    type: SegmentType
    x1: FiniteFloat
    y1: FiniteFloat
    x2: FiniteFloat
    y2: FiniteFloat

    def to_label(self) -> SegmentLabel:
        return SegmentLabel(self.type, self.x1, self.y1, self.x2, self.y2)

    @classmethod
    def from_label(cls, seg: SegmentLabel) -> SegmentItem:
        return cls.model_validate(
            {"type": seg.type, "x1": seg.x1, "y1": seg.y1, "x2": seg.x2, "y2": seg.y2}
        )


class CrossingItem(_Strict):
    """A seam crossing segment: box centre (x, y) and size (w, h) in pixels."""

    type: CrossingType
    x: FiniteFloat
    y: FiniteFloat
    w: PositiveSize
    h: PositiveSize


def _relative_path(value: str | None) -> str | None:
    if value is None:
        return None
    path = PurePosixPath(value)
    if not value or path.is_absolute() or ".." in path.parts or "\\" in value:
        raise ValueError(f"must be a relative path inside the dataset folder, got {value!r}")
    return value


class ImageLabels(_Strict):
    """``labels/NAME.json``: the labels of one image."""

    image: str = Field(description="path relative to the dataset folder, images/NAME.png|jpg")
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    segments: list[SegmentItem] = Field(default_factory=list)
    crossings: list[CrossingItem] = Field(default_factory=list)
    mask: str | None = Field(None, description="masks/NAME.png or null")
    meta: dict[str, Any] = Field(default_factory=dict)

    @field_validator("image", "mask")
    @classmethod
    def _inside_dataset(cls, value: str | None) -> str | None:
        return _relative_path(value)

    def segment_labels(self) -> list[SegmentLabel]:
        return [item.to_label() for item in self.segments]


def _read(path: Path, model: type[Any]) -> Any:
    try:
        return read_model(path, model)
    except FileFormatError as exc:
        raise DatasetError(exc.path, exc.detail) from None


def read_dataset_info(root: str | os.PathLike[str]) -> DatasetInfo:
    """``ROOT/dataset.json``; ``DatasetError`` names the file and the field."""
    info: DatasetInfo = _read(Path(root) / "dataset.json", DatasetInfo)
    return info


def read_labels(path: str | os.PathLike[str]) -> ImageLabels:
    """One ``labels/NAME.json``; ``DatasetError`` names the file and the field."""
    labels: ImageLabels = _read(Path(path), ImageLabels)
    return labels
