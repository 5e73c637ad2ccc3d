"""Garment mask from the Segment Anything Model, for labs that have its weights.

The paper counts the pixels of a SAM mask (Sec. IV-C). SAM is not a dependency: when
``segmentation = "sam"`` the ``segment_anything`` package is imported at first use, and
the checkpoint is the file the user names in ``sam_checkpoint``; nothing is downloaded.
The mask is the one SAM scores best for a point prompt at the centre of the garment as
the weight-free segmentation sees it (or the image centre where that finds nothing).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from service.coverage.segmentation import check_image, segment_garment

SAM_MODEL_TYPES = ("vit_b", "vit_l", "vit_h")


class SamUnavailableError(RuntimeError):
    """SAM was selected but cannot run: missing package, missing or unreadable checkpoint."""


class SamSegmenter:
    """Loads SAM once from a user-supplied checkpoint and segments images with it."""

    def __init__(self, checkpoint: Path | None, model_type: str = "vit_b") -> None:
        if model_type not in SAM_MODEL_TYPES:
            raise SamUnavailableError(
                f"sam_model_type {model_type!r} is not one of {', '.join(SAM_MODEL_TYPES)}"
            )
        if checkpoint is None:
            raise SamUnavailableError(
                "segmentation='sam' needs sam_checkpoint (SIS_SAM_CHECKPOINT): the path of a "
                "segment-anything checkpoint you supply; it is never downloaded"
            )
        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise SamUnavailableError(f"SAM checkpoint {checkpoint} does not exist")
        try:
            import segment_anything
        except ImportError as exc:
            raise SamUnavailableError(
                "segmentation='sam' needs the segment-anything package "
                "(pip install segment-anything); it is not installed"
            ) from exc
        try:
            model = segment_anything.sam_model_registry[model_type](checkpoint=str(checkpoint))
        except Exception as exc:  # torch.load raises many kinds on a bad file
            raise SamUnavailableError(
                f"cannot load SAM checkpoint {checkpoint} as {model_type}: {exc}"
            ) from exc
        self._predictor = segment_anything.SamPredictor(model)

    def __call__(self, image: np.ndarray, background: np.ndarray | None = None) -> np.ndarray:
        check_image(image)
        prompt = segment_garment(image, background)
        ys, xs = np.nonzero(prompt)
        if ys.size:
            point = [float(np.median(xs)), float(np.median(ys))]
        else:
            point = [image.shape[1] / 2, image.shape[0] / 2]
        self._predictor.set_image(image)
        masks, scores, _ = self._predictor.predict(
            point_coords=np.array([point]), point_labels=np.array([1]), multimask_output=True
        )
        return masks[int(np.argmax(scores))].astype(bool)


Segmenter = Callable[[np.ndarray, np.ndarray | None], np.ndarray]


def _weight_free(image: np.ndarray, background: np.ndarray | None = None) -> np.ndarray:
    """The weight-free segmentation with its default parameters."""
    return segment_garment(image, background)


def make_segmenter(segmentation: str, checkpoint: Path | None, model_type: str) -> Segmenter:
    """The segmenter the settings select: ``"auto"`` (weight-free) or ``"sam"``."""
    if segmentation == "auto":
        return _weight_free
    if segmentation == "sam":
        return SamSegmenter(checkpoint, model_type)
    raise SamUnavailableError(f"segmentation must be 'auto' or 'sam', got {segmentation!r}")
