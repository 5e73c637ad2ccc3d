"""Loading a model folder by its card: ``card.json``'s ``format`` names the detector that
serves it.

One format is served, ``sis-dense-detector`` (``cards.DenseModelCard``, served by
``dense_infer.DenseDetector``). A folder of the retired box formulation (``sis-detector``)
is refused with the report that holds its last figures; any other is refused by name.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from service.sfem.dense_infer import DenseDetector, Precision
from service.sfem.pipeline import SeamDetector
from service.sfem.runtime import CPU_PROVIDER, ModelLoadError

RETIRED = {
    "sis-detector": "the box formulation is retired "
    "(reports/2026-12-22-box-detector-retired/README.md): retrain with sis train-sfem",
}

Loader = Callable[[Path, int, Precision, tuple[str, ...]], SeamDetector]


def _dense(
    folder: Path, threads: int, precision: Precision, providers: tuple[str, ...]
) -> SeamDetector:
    return DenseDetector(
        folder, backend="onnx", threads=threads, precision=precision, providers=providers
    )


LOADERS: dict[str, Loader] = {"sis-dense-detector": _dense}


def card_format(folder: Path) -> str:
    """The ``format`` of ``folder/card.json``; a missing or unreadable card is a load error."""
    path = Path(folder) / "card.json"
    if not Path(folder).is_dir():
        raise ModelLoadError(f"model folder not found: {folder}")
    try:
        card = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise ModelLoadError(f"no card.json in {folder}") from None
    except (OSError, ValueError) as exc:
        raise ModelLoadError(f"invalid model card in {folder}: {exc}") from exc
    fmt = card.get("format") if isinstance(card, dict) else None
    if not isinstance(fmt, str):
        raise ModelLoadError(f"invalid model card in {folder}: no 'format'")
    return fmt


def load_detector(
    folder: Path,
    threads: int = 2,
    precision: Precision = "float",
    providers: tuple[str, ...] = (CPU_PROVIDER,),
) -> SeamDetector:
    """The detector of ``folder``'s card format on onnxruntime's ``providers``; a folder's
    8-bit network is served at precision int8 when its card names one."""
    fmt = card_format(folder)
    if fmt in RETIRED:
        raise ModelLoadError(f"{folder}: card format {fmt!r}: {RETIRED[fmt]}")
    loader = LOADERS.get(fmt)
    if loader is None:
        known = ", ".join(sorted(LOADERS))
        raise ModelLoadError(f"{folder}: unknown card format {fmt!r}; expected {known}")
    return loader(Path(folder), threads, precision, providers)
