"""The SFEM pipeline (paper, Sec. IV-A, Fig. 2): image → SLE → seam-map → SCD1 + SCD2 → merge.

The pipeline holds three detectors by role (``SeamDetector``: a loaded model folder,
``dense_infer.DenseDetector`` for every shipped card). The SLE analyses the image once:
its segments, and its crossings when the same folder serves as SCD1; the seam-map drawn
from its segments goes to SCD2; both crossing lists are merged per type
(``merge.merge_crossings``). An SLE with a garment head also gates SCD2's crossings.
Which folders to load is the service's business (``service.api.perception``): this
module knows nothing of settings.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, TypeVar, cast

import numpy as np

from service.sfem.cards import DenseModelCard
from service.sfem.dense_decode import Detection
from service.sfem.dense_infer import DenseOutput
from service.sfem.garment import GarmentMap
from service.sfem.merge import merge_crossings
from service.sfem.runtime import ModelLoadError, check_image
from service.sfem.seam_map import draw_seam_map
from service.sfem.vocabulary import CROSSING_TYPES

T = TypeVar("T")


class ModelsNotLoaded(RuntimeError):
    """A detection needs a model that is not configured or not loaded."""


class SeamDetector(Protocol):
    """A loaded model folder in one of the pipeline's roles."""

    folder: Path
    card: DenseModelCard
    provider: str  # the onnxruntime provider it runs on, ``torch`` off onnxruntime

    @property
    def task(self) -> str: ...

    @property
    def served(self) -> dict[str, Any]:
        """Which network file it runs, at which precision, and its start-up probe."""
        ...

    def analyse(self, image_rgb: np.ndarray) -> DenseOutput:
        """Segments, crossings and the garment gate of one image (an SLE's role)."""
        ...

    def detect(self, image_rgb: np.ndarray, alone: bool = False) -> list[Detection]:
        """Crossings in the image's pixels (an SCD's role); ``alone``: as the only candidates."""
        ...

    def detect_alone(self, image_rgb: np.ndarray) -> tuple[list[Detection], list[Detection]]:
        """Crossings as the only candidates, in two tiers: ``detect`` with ``alone``, and
        those at the card's floor threshold (empty without one)."""
        ...


def detections_to_crossings(detections: list[Detection]) -> list[dict[str, Any]]:
    """Decoded crossings → crossing items of the API (type, x, y, w, h, confidence)."""
    return [
        {
            "type": CROSSING_TYPES[d.cls],
            "x": d.cx,
            "y": d.cy,
            "w": d.w,
            "h": d.h,
            "confidence": d.score,
        }
        for d in detections
    ]


@dataclass
class SeamResult:
    """What the SFEM extracts from one image; coordinates in the image's pixels."""

    segments: list[dict[str, Any]]
    crossings: list[dict[str, Any]]
    seam_map: np.ndarray
    timing_ms: dict[str, float] = field(default_factory=dict)
    garment: GarmentMap | None = None  # when the SLE has a garment head
    # crossings only (Ab-SI): SCD2's down to its card's alone_floor_threshold, at most
    # ``fallback_per_type`` a type, offered when ``crossings`` hold no executable pair
    fallback_crossings: list[dict[str, Any]] = field(default_factory=list)


class SeamPipeline:
    """SLE → seam-map → SCD2, SCD1 on the image, merged (paper, Fig. 2)."""

    # The tasks of the cards each role accepts (``cards.DenseTask``).
    ROLES: ClassVar[dict[str, tuple[str, ...]]] = {
        "sle": ("sle+scd1",),
        "scd1": ("scd2", "sle+scd1"),
        "scd2": ("scd2",),
    }

    def __init__(
        self,
        sle: SeamDetector | None = None,
        scd1: SeamDetector | None = None,
        scd2: SeamDetector | None = None,
        crossings_per_type: int = 2,
        fallback_per_type: int = 4,
    ):
        for name, det in (("sle", sle), ("scd1", scd1), ("scd2", scd2)):
            if det is not None and det.task not in self.ROLES[name]:
                raise ModelLoadError(f"{name} model {det.folder} is a {det.task} model")
        self.models: dict[str, SeamDetector | None] = {"sle": sle, "scd1": scd1, "scd2": scd2}
        self.crossings_per_type = crossings_per_type
        self.fallback_per_type = fallback_per_type

    @property
    def loaded(self) -> dict[str, str | None]:
        """Model name → its folder, or None when not loaded."""
        return {k: (str(d.folder) if d else None) for k, d in self.models.items()}

    @property
    def served(self) -> dict[str, dict | None]:
        """Model name → which network file it runs, at which precision, and its start-up
        probe's difference (``probe.py``; None for a folder without a probe)."""
        return {k: (dict(d.served) if d else None) for k, d in self.models.items()}

    @property
    def providers(self) -> dict[str, str | None]:
        """Model name → the onnxruntime provider it runs on (``torch`` off onnxruntime)."""
        return {k: (d.provider if d else None) for k, d in self.models.items()}

    def require(self, *names: str) -> None:
        missing = [n for n in names if self.models[n] is None]
        if missing:
            settings_names = ", ".join(f"SIS_{n.upper()}_MODEL" for n in missing)
            raise ModelsNotLoaded(
                f"model(s) not loaded: {', '.join(missing)} (set {settings_names})"
            )

    def model(self, name: str) -> SeamDetector:
        """The model of a role; ``ModelsNotLoaded`` when it has none."""
        self.require(name)
        return cast(SeamDetector, self.models[name])

    def detect(self, image_rgb: np.ndarray, crossings_only: bool = False) -> SeamResult:
        """Segments, merged crossings and the seam-map of an RGB uint8 image.

        ``crossings_only`` is the paper's Ab-SI ablation (policy ``sis-no-seams``): the
        SLE still draws the seam-map SCD2 looks at, but only SCD2's crossings are returned
        and no segments; SCD2 then decodes at its card's ``alone_crossing_threshold``, and
        its crossings down to the card's ``alone_floor_threshold`` (at most
        ``fallback_per_type`` a type) are the result's ``fallback_crossings``: the
        candidates offered when those hold no executable pair.
        """
        self.require(*(("sle", "scd2") if crossings_only else ("sle", "scd1", "scd2")))
        check_image(image_rgb)
        timing: dict[str, float] = {}

        def timed(name: str, fn: Callable[..., T], *args: Any) -> T:
            start = time.perf_counter()
            out = fn(*args)
            timing[name] = (time.perf_counter() - start) * 1000
            return out

        sle = self.model("sle")
        # One pass gives the seams and, when SCD1 shares the folder, its crossings.
        analysed = timed("sle", sle.analyse, image_rgb)
        found = analysed.segments
        seam_map = timed("seam_map", draw_seam_map, image_rgb, [s for s, _, _ in found])
        groups = []
        if not crossings_only:
            scd1 = self.models["scd1"]
            if scd1 is sle:
                scd1_found = analysed.crossings
            else:
                scd1_found = timed("scd1", self.model("scd1").detect, image_rgb)
            groups.append(detections_to_crossings(scd1_found))
        fallback: list[Detection] = []
        if crossings_only:
            scd2, fallback = timed("scd2", self.model("scd2").detect_alone, seam_map)
        else:
            scd2 = timed("scd2", self.model("scd2").detect, seam_map)
        if analysed.gate is not None:  # an SLE with a garment head: its gate for SCD2 too
            scd2 = [d for d in scd2 if analysed.on_garment(d.cx, d.cy)]
            fallback = [d for d in fallback if analysed.on_garment(d.cx, d.cy)]
        groups.append(detections_to_crossings(scd2))
        crossings = merge_crossings(*groups, per_type=self.crossings_per_type)
        fallback_crossings = merge_crossings(
            detections_to_crossings(fallback), per_type=self.fallback_per_type
        )
        segments = (
            []
            if crossings_only
            else [
                {
                    "type": seg.type,
                    "orientation": orientation,
                    "x1": seg.x1,
                    "y1": seg.y1,
                    "x2": seg.x2,
                    "y2": seg.y2,
                    "confidence": score,
                }
                for seg, orientation, score in found
            ]
        )
        timing["total"] = sum(timing.values())
        return SeamResult(
            segments, crossings, seam_map, timing, analysed.garment, fallback_crossings
        )
