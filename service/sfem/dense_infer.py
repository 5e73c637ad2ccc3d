"""Serving a dense SFEM model folder (``dense.py``): onnxruntime on the CPU, torch on CUDA.

A folder holds ``model.onnx``, ``checkpoint.pt`` and ``card.json`` (``DenseModelCard``),
and once quantized (``quantize.py``) ``model-int8.onnx``, which onnxruntime serves unless
the precision asked for is ``float``.
``DenseDetector.analyse`` letterboxes an RGB image to the card's input size, runs the
network once and decodes both heads (``dense_decode``): the SLE head's segments, classed
into the 16 oriented categories by Algorithm 1, and the crossing head's crossings, all in
the original image's pixels. A model with a garment head keeps only what lies on the
garment (``dense_decode.gate_by_garment``); ``DenseOutput.on_garment`` answers the same
question for other detectors' points (SCD2's crossings). Neither torch nor onnxruntime is imported until a folder is
loaded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from service.sfem.cards import DenseModelCard
from service.sfem.cpu import cpu_description
from service.sfem.dense_decode import (
    Decoding,
    Detection,
    decode_all,
    decode_maps,
    detections_from_rows,
)
from service.sfem.garment import GarmentMap, garment_regions
from service.sfem.geometry import SegmentLabel, segment_to_box
from service.sfem.probe import ProbeError, probe_difference
from service.sfem.runtime import (
    CPU_PROVIDER,
    Backend,
    Letterbox,
    ModelLoadError,
    cuda_available,
    load_torch_checkpoint,
    onnx_session,
    to_input,
)
from service.sfem.vocabulary import split_sle_class

log = logging.getLogger(__name__)

Precision = Literal["int8", "float"]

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
    gate: np.ndarray | None = None  # (h, w) bool: on (or next to) the garment; None: no head
    stride: int = 4
    garment_prob: np.ndarray | None = None  # (h, w) the garment head's probabilities
    garment_threshold: float = 0.5
    garment_regions: np.ndarray | None = None  # garment_prob's regions at garment_threshold

    def _on_grid(self, mask: np.ndarray) -> GarmentMap:
        box = self.letterbox
        side = mask.shape[1] * self.stride  # the square model input
        width = round((side - 2 * box.pad_x) / box.scale)
        height = round((side - 2 * box.pad_y) / box.scale)
        return GarmentMap(
            mask, box.scale, box.pad_x, box.pad_y, self.stride, width, height, self.garment_prob
        )

    @property
    def garment(self) -> GarmentMap | None:
        """The garment regions (not widened) in the image's pixels; None without a head."""
        if self.garment_prob is None:
            return None
        regions = self.garment_regions
        if regions is None:
            regions = garment_regions(self.garment_prob, self.garment_threshold)
        return self._on_grid(regions)

    def on_garment(self, x: float, y: float) -> bool:
        """Whether the original-image point (x, y) lies on the gate (always, without one)."""
        return True if self.gate is None else self._on_grid(self.gate).contains(x, y)


class DenseDetector:
    """A dense model folder, ready to analyse RGB images (module docstring)."""

    def __init__(
        self,
        folder: Path,
        backend: Backend = "auto",
        threads: int = 2,
        precision: Precision = "float",
        providers: tuple[str, ...] = (CPU_PROVIDER,),
    ):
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
        if precision not in ("int8", "float"):
            raise ValueError(f"unknown precision {precision!r}; expected int8 or float")
        self.precision = precision
        self.backend = ("torch" if cuda_available() else "onnx") if backend == "auto" else backend
        self.providers = providers
        self.provider = "torch"  # the onnxruntime session's provider, once loaded
        self._run = self._load_torch() if self.backend == "torch" else self._load_onnx(threads)
        self.served = self._probe(threads)

    def _probe(self, threads: int) -> dict:
        """Run the start-up probe (``probe.py``) on the network about to be served; an 8-bit
        network beyond the card's tolerance is replaced by the float one, with a log line.
        Returns what ``/readyz`` shows of this folder."""
        served: dict = {"file": self.onnx_file.name if self.backend == "onnx" else "checkpoint"}
        probe = self.card.probe
        if probe is None:
            served.update(precision=self._precision_served(), probe=None)
            return served
        tolerance = float(probe.get("tolerance", 0.25))
        try:
            diff = probe_difference(self.folder, self.card, self._run)
        except ProbeError as exc:
            raise ModelLoadError(f"start-up probe: {exc}") from exc
        served.update(precision=self._precision_served(), probe=diff, tolerance=tolerance)
        if diff <= tolerance:
            return served
        if self._precision_served() == "int8":
            log.warning(
                "%s: the 8-bit network leaves its float twin on this CPU (probe %.3f > %.3f); "
                "serving the float network (%s)",
                self.folder,
                diff,
                tolerance,
                cpu_description(),
            )
            self.precision = "float"
            self._run = self._load_onnx(threads)
            float_diff = probe_difference(self.folder, self.card, self._run)
            served = {
                "file": self.onnx_file.name,
                "precision": "float",
                "probe": float_diff,
                "tolerance": tolerance,
                "int8_refused": {"file": self.card.int8_file, "probe": diff},
            }
            diff = float_diff
            if diff <= tolerance:
                return served
        raise ModelLoadError(
            f"start-up probe: {self.folder}'s float network gives {diff:.3g} (> {tolerance}) "
            "from its recorded outputs on this CPU: the folder or the runtime is not the one "
            "that recorded it"
        )

    def _precision_served(self) -> str:
        if self.backend == "torch":
            return "float"
        return "int8" if self.onnx_file.name == self.card.int8_file else "float"

    @property
    def task(self) -> str:
        return self.card.task

    @property
    def has_seams(self) -> bool:
        return self.card.config.seam_types > 0

    @property
    def has_crossings(self) -> bool:
        return self.card.config.crossing_types > 0

    @property
    def onnx_file(self) -> Path:
        """The ONNX file served on the CPU: the card's 8-bit copy at precision int8, when it
        names one, else the float network."""
        int8 = self.card.int8_file
        name = int8 if self.precision == "int8" and int8 else self.card.onnx_file
        return self.folder / name

    def _load_onnx(self, threads: int):
        session, name = onnx_session(self.onnx_file, threads, self.providers)
        self.provider = session.get_providers()[0]
        return lambda x: tuple(session.run(None, {name: x}))

    def _load_torch(self):
        import torch

        from service.sfem.dense import DENSE_CHECKPOINT_VERSION, DenseSeamNet

        model, device = load_torch_checkpoint(
            self.folder / self.card.checkpoint_file,
            DENSE_CHECKPOINT_VERSION,
            "dense",
            lambda: DenseSeamNet(self.card.config),
        )

        @torch.inference_mode()
        def run(x: np.ndarray):
            return tuple(t.float().cpu().numpy() for t in model(torch.from_numpy(x).to(device)))

        return run

    @property
    def has_garment(self) -> bool:
        return self.card.config.garment

    def maps(
        self, image_rgb: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, Letterbox]:
        """Raw seam, crossing and garment logits (C, h, w) of one image (garment None
        without its head), and the image's letterbox."""
        x, box = to_input(image_rgb, self.card.imgsz)
        out = self._run(np.ascontiguousarray(x, dtype=np.float32))
        garment = out[2][0] if len(out) > 2 else None
        return out[0][0], out[1][0], garment, box

    def decode_input(
        self, seams: np.ndarray, crossings: np.ndarray, garment: np.ndarray | None = None
    ) -> tuple[list[tuple[SegmentLabel, float]], np.ndarray, np.ndarray | None]:
        """Segments and crossing rows in model-input pixels from the raw maps, gated by the
        garment map when there is one; and the gate (``dense_decode.decode_maps``)."""
        return decode_maps(
            seams if self.has_seams else None,
            crossings if self.has_crossings else None,
            garment,
            Decoding.of(self.card),
        )

    def detect(self, image_rgb: np.ndarray, alone: bool = False) -> list[Detection]:
        """The crossing head's detections in the original image's pixels (an SCD's role);
        ``alone``: at the card's ``alone_crossing_threshold`` (when it has one), for when
        they are the only grasp candidates."""
        if not self.has_crossings:
            raise ValueError(f"{self.folder} has no crossing head")
        decoding = Decoding.of(self.card)
        if alone and self.card.alone_crossing_threshold is not None:
            decoding = replace(decoding, crossing_threshold=self.card.alone_crossing_threshold)
        return self.analyse(image_rgb, decoding).crossings

    def detect_alone(self, image_rgb: np.ndarray) -> tuple[list[Detection], list[Detection]]:
        """The crossing head's detections as the only grasp candidates, in two tiers from
        one pass of the network: at the card's ``alone_crossing_threshold`` (``detect``
        with ``alone``), and at its ``alone_floor_threshold`` (empty without one)."""
        if not self.has_crossings:
            raise ValueError(f"{self.folder} has no crossing head")
        decoding = Decoding.of(self.card)
        if self.card.alone_crossing_threshold is not None:
            decoding = replace(decoding, crossing_threshold=self.card.alone_crossing_threshold)
        maps = self.maps(image_rgb)
        first = self.decoded(maps, decoding).crossings
        floor = self.card.alone_floor_threshold
        if floor is None:
            return first, []
        return first, self.decoded(maps, replace(decoding, crossing_threshold=floor)).crossings

    def analyse(self, image_rgb: np.ndarray, decoding: Decoding | None = None) -> DenseOutput:
        return self.decoded(self.maps(image_rgb), decoding)

    def decoded(
        self,
        maps: tuple[np.ndarray, np.ndarray, np.ndarray | None, Letterbox],
        decoding: Decoding | None = None,
    ) -> DenseOutput:
        """The raw maps of one image (``maps``) decoded into the original image's pixels."""
        seams, crossings, garment, box = maps
        decoded = decode_all(
            seams if self.has_seams else None,
            crossings if self.has_crossings else None,
            garment,
            decoding or Decoding.of(self.card),
        )
        segs, rows, gate = decoded.segments, decoded.rows, decoded.gate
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
            decoded.seam_prob,
            box,
            gate,
            self.card.config.stride,
            decoded.garment_prob,
            self.card.garment_threshold,
            decoded.garment_regions,  # at the card's garment_threshold, as Decoding.of takes it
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
