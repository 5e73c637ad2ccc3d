"""Serving a dense SFEM model folder (``dense.py``): onnxruntime on the CPU, torch on CUDA.

A folder holds ``model.onnx``, ``checkpoint.pt`` and ``card.json`` (``DenseModelCard``).
``DenseDetector.analyse`` letterboxes an RGB image to the card's input size, runs the
network once and decodes both heads (``dense_decode``): the SLE head's segments, classed
into the 16 oriented categories by Algorithm 1, and the crossing head's crossings, all in
the original image's pixels. Neither torch nor onnxruntime is imported until a folder is
loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.sfem.dense_decode import decode_crossings, decode_seams, sigmoid
from service.sfem.geometry import SegmentLabel, segment_to_box
from service.sfem.inference import (
    Backend,
    Detection,
    Letterbox,
    ModelLoadError,
    cuda_available,
    detections_from_rows,
    onnx_session,
    to_input,
)
from service.sfem.vocabulary import split_sle_class

SEAMS_OUTPUT = "seams"
CROSSINGS_OUTPUT = "crossings"
INPUT_NAME = "images"


@dataclass
class DenseOutput:
    """One image's decoded maps, in the original image's pixels."""

    segments: list[tuple[SegmentLabel, str, float]]  # (segment, orientation, confidence)
    crossings: list[Detection]
    seam_prob: np.ndarray | None  # (T, h, w) probabilities on the output grid
    letterbox: Letterbox


class DenseDetector:
    """A dense model folder, ready to analyse RGB images (module docstring)."""

    def __init__(self, folder: Path, backend: Backend = "auto", threads: int = 2):
        from service.sfem.dense import DenseModelCard

        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ModelLoadError(f"model folder not found: {self.folder}")
        try:
            self.card = DenseModelCard.load(self.folder)
        except FileNotFoundError as exc:
            raise ModelLoadError(f"no card.json in {self.folder}") from exc
        except ValueError as exc:
            raise ModelLoadError(f"invalid model card in {self.folder}: {exc}") from exc
        if backend not in ("auto", "onnx", "torch"):
            raise ValueError(f"unknown backend {backend!r}; expected auto, onnx or torch")
        self.backend = ("torch" if cuda_available() else "onnx") if backend == "auto" else backend
        self._run = self._load_torch() if self.backend == "torch" else self._load_onnx(threads)

    @property
    def task(self) -> str:
        return self.card.task

    @property
    def has_seams(self) -> bool:
        return self.card.config.seam_types > 0

    @property
    def has_crossings(self) -> bool:
        return self.card.config.crossing_types > 0

    def _load_onnx(self, threads: int):
        session, name = onnx_session(self.folder / self.card.onnx_file, threads)
        return lambda x: tuple(session.run(None, {name: x}))

    def _load_torch(self):
        import torch

        from service.sfem.dense import DENSE_CHECKPOINT_VERSION, DenseSeamNet

        path = self.folder / self.card.checkpoint_file
        if not path.is_file():
            raise ModelLoadError(f"checkpoint not found: {path}")
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        try:
            state = torch.load(path, map_location=device, weights_only=True)
            if state.get("version") != DENSE_CHECKPOINT_VERSION:
                raise ValueError(f"not a version {DENSE_CHECKPOINT_VERSION} dense checkpoint")
            model = DenseSeamNet(self.card.config)
            model.load_state_dict(state["model"])
        except Exception as exc:  # a truncated or foreign file: report which one
            raise ModelLoadError(f"cannot load checkpoint {path}: {exc}") from exc
        model = model.to(device).eval()

        @torch.inference_mode()
        def run(x: np.ndarray):
            seams, crossings = model(torch.from_numpy(x).to(device))
            return seams.float().cpu().numpy(), crossings.float().cpu().numpy()

        return run

    def maps(self, image_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, Letterbox]:
        """Raw seam and crossing logits (C, h, w) of one image, and its letterbox."""
        x, box = to_input(image_rgb, self.card.imgsz)
        seams, crossings = self._run(np.ascontiguousarray(x, dtype=np.float32))
        return seams[0], crossings[0], box

    def decode_input(
        self, seams: np.ndarray, crossings: np.ndarray
    ) -> tuple[list[tuple[SegmentLabel, float]], np.ndarray]:
        """Segments and crossing rows in model-input pixels from the raw maps."""
        card = self.card
        stride = card.config.stride
        segs = (
            decode_seams(
                sigmoid(seams),
                card.seam_types,
                stride,
                card.seam_threshold,
                card.max_deviation_px,
                card.min_segment_px,
            )
            if self.has_seams
            else []
        )
        rows = (
            decode_crossings(crossings, stride, card.crossing_threshold, card.crossing_box_px)
            if self.has_crossings
            else np.zeros((0, 6))
        )
        return segs, rows

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """The crossing head's detections in the original image's pixels (an SCD's role)."""
        if not self.has_crossings:
            raise ValueError(f"{self.folder} has no crossing head")
        return self.analyse(image_rgb).crossings

    def analyse(self, image_rgb: np.ndarray) -> DenseOutput:
        seams, crossings, box = self.maps(image_rgb)
        segs, rows = self.decode_input(seams, crossings)
        found = []
        for seg, score in segs:
            orig = to_original_segment(seg, box)
            ob = segment_to_box(seg, self.card.lambda_thres)
            if ob is None:  # shorter than λ both ways: Algorithm 1 drops it
                continue
            _, orientation = split_sle_class(ob.cls)
            found.append((orig, orientation, score))
        rows = rows.copy()
        if len(rows):
            rows[:, 2:6] = box.to_original(rows[:, 2:6])
        return DenseOutput(
            found,
            detections_from_rows(rows),
            sigmoid(seams) if self.has_seams else None,
            box,
        )


def to_original_segment(seg: SegmentLabel, box: Letterbox) -> SegmentLabel:
    """A segment in model-input pixels → the original image's pixels."""
    return SegmentLabel(
        seg.type,
        (seg.x1 - box.pad_x) / box.scale,
        (seg.y1 - box.pad_y) / box.scale,
        (seg.x2 - box.pad_x) / box.scale,
        (seg.y2 - box.pad_y) / box.scale,
    )


def load_detector(folder: Path, threads: int = 2) -> Any:
    """A box ``Detector`` or a ``DenseDetector``, whichever the folder's card describes."""
    from service.sfem.dense import is_dense_folder
    from service.sfem.inference import Detector

    if is_dense_folder(folder):
        return DenseDetector(folder, threads=threads)
    return Detector(folder, threads=threads)
