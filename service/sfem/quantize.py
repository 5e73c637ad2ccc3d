"""An 8-bit copy of a dense model folder's ONNX network, for serving on the CPU.

``quantize_folder`` writes ``model-int8.onnx`` beside ``model.onnx``: onnxruntime's static
quantization (QDQ, activations uint8, weights per output channel in one of ``SCHEMES``),
its activation ranges calibrated on images of the training kind; the convolutions that
write the outputs stay in float, so the logits the service thresholds keep their
resolution. An SLE+SCD1 folder is calibrated on the camera images; an SCD2 folder on the
seam-maps an SLE draws on them, which is what SCD2 is served. The 8-bit network is checked
against the float one on the same images and refused when a thousandth of an output's cells
move by more than ``MAX_PROB_DIFF``: the largest difference of any output probability, its
99.9th percentile and the seam-line IoU of the two decodings (``agreement_iou``) are
recorded in the card's ``int8`` entry with the calibration data, and the file's hash joins
``files_sha256``. The service serves the 8-bit file when the card
names one and ``settings.sfem_precision`` is ``int8``.

The scheme decides whether the 8-bit network answers the same on every x86 CPU. onnxruntime
multiplies uint8 activations by int8 weights with ``VPMADDUBSW`` on AVX2 machines without
VNNI, which adds two products in a saturating 16-bit sum; VNNI's ``VPDPBUSD`` sums in 32
bits. Full-range int8 weights (``s8``) therefore give different numbers on the two kinds of
CPU (onnxruntime's quantization notes warn of it). ``s8-reduced`` keeps the weights in 7
bits, so two products of a uint8 and a 7-bit weight never leave 16 bits and the integer
results are the same on both; ``u8`` (uint8 weights) takes another kernel with no such
sum. The card records the scheme and the CPU's instruction sets the figures were measured on.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from service.sfem.cards import DenseModelCard, file_sha256
from service.sfem.cpu import cpu_description
from service.sfem.dense_decode import Decoding, decode_all, sigmoid
from service.sfem.metrics import seam_line_iou
from service.sfem.probe import record_probe
from service.sfem.runtime import ModelLoadError, onnx_session, to_input

INT8_FILE = "model-int8.onnx"
INPUT_NAME = "images"
# An 8-bit network is refused when, on any output, a thousandth of the cells or more leave
# the float network's probabilities by more than this: the calibration did not cover what
# the network sees. The largest difference alone is the wrong test: a handful of cells on
# a seam's edge, a few among millions, can cross 0.5 in a network whose decoding agrees
# with the float one's as well as any.
MAX_PROB_DIFF = 0.25
PROB_DIFF_QUANTILE = 99.9
# weight scheme -> (weight type name in onnxruntime's QuantType, reduce_range)
SCHEMES: dict[str, tuple[str, bool]] = {
    "s8-reduced": ("QInt8", True),
    "u8": ("QUInt8", False),
    "s8": ("QInt8", False),
}
DEFAULT_SCHEME = "s8-reduced"


SCHEME_WORDS = {"s8-reduced": "7-bit int8", "u8": "uint8", "s8": "int8"}


class QuantizationError(RuntimeError):
    """The 8-bit network could not be made, or it does not follow the float network."""


def output_nodes(model_file: Path) -> list[str]:
    """The names of the nodes that write the graph's outputs (the heads' last convolutions)."""
    import onnx

    model = onnx.load(str(model_file))
    outputs = {o.name for o in model.graph.output}
    return [n.name for n in model.graph.node if outputs.intersection(n.output)]


def calibration_inputs(
    card: DenseModelCard, images: list[np.ndarray], sle: Any | None = None
) -> list[np.ndarray]:
    """The network inputs (1, 3, S, S) float32 of ``images`` as the folder is served them:
    the letterboxed image, or for SCD2 the letterboxed seam-map ``sle`` draws on it."""
    from service.sfem.seam_map import draw_seam_map

    if card.task == "scd2" and sle is None:
        raise QuantizationError("an SCD2 folder is calibrated on seam-maps: give an SLE")
    out = []
    for image in images:
        if card.task == "scd2":
            assert sle is not None
            image = draw_seam_map(image, [s for s, _, _ in sle.analyse(image).segments])
        x, _ = to_input(image, card.imgsz)
        out.append(np.ascontiguousarray(x, dtype=np.float32))
    return out


def _outputs(session_and_name, x: np.ndarray) -> list[np.ndarray]:
    session, name = session_and_name
    return list(session.run(None, {name: x}))


def compare(card: DenseModelCard, float_file: Path, int8_file: Path, inputs: list[np.ndarray]):
    """(largest |Δ probability| over all outputs, the largest over the outputs of its
    ``PROB_DIFF_QUANTILE``th percentile, mean seam-line IoU of the two decodings or None
    without a seam head) of the 8-bit network against the float one."""
    ref = onnx_session(float_file, 2)
    got = onnx_session(int8_file, 2)
    decoding = Decoding.of(card)
    diffs: dict[int, list[np.ndarray]] = {}
    ious = []
    for x in inputs:
        a, b = _outputs(ref, x), _outputs(got, x)
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            if u.size:
                diffs.setdefault(i, []).append(np.abs(sigmoid(u) - sigmoid(v)).ravel())
        if card.config.seam_types:
            garment = a[2][0] if len(a) > 2 else None
            garment_q = b[2][0] if len(b) > 2 else None
            da = decode_all(a[0][0], None, garment, decoding).segments
            db = decode_all(b[0][0], None, garment_q, decoding).segments
            iou = seam_line_iou(
                [s for s, _ in db], [s for s, _ in da], card.imgsz, card.imgsz, card.imgsz / 64
            )
            if iou is not None:
                ious.append(iou)
    flat = [np.concatenate(d) for d in diffs.values()]
    worst = max((float(d.max()) for d in flat), default=0.0)
    quantile = max((float(np.percentile(d, PROB_DIFF_QUANTILE)) for d in flat), default=0.0)
    return worst, quantile, (float(np.mean(ious)) if ious else None)


def quantize_folder(
    folder: Path,
    images: list[np.ndarray],
    data: str,
    data_command: str = "",
    sle: Any | None = None,
    keep_outputs_float: bool = True,
    scheme: str = DEFAULT_SCHEME,
) -> DenseModelCard:
    """Write ``folder/model-int8.onnx`` calibrated on ``images`` (RGB uint8) and record it
    in the folder's card; ``data`` names the images' dataset for the card."""
    from sis_contract.files import atomic_write_bytes

    try:
        from onnxruntime.quantization import (
            CalibrationDataReader,
            CalibrationMethod,
            QuantFormat,
            QuantType,
            quantize_static,
        )
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except ImportError as exc:  # the onnx package is a training extra
        raise QuantizationError(f"onnxruntime's quantization tools need onnx: {exc}") from exc

    if scheme not in SCHEMES:
        raise QuantizationError(
            f"unknown weight scheme {scheme!r}; expected one of {', '.join(SCHEMES)}"
        )
    weight_name, reduce_range = SCHEMES[scheme]
    folder = Path(folder)
    card = DenseModelCard.load(folder)
    float_file = folder / card.onnx_file
    if not float_file.is_file():
        raise QuantizationError(f"{float_file} not found: export the folder first")
    if not images:
        raise QuantizationError("no calibration images")
    inputs = calibration_inputs(card, images, sle)

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it: Iterator[dict[str, np.ndarray]] = iter({INPUT_NAME: x} for x in inputs)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self._it, None)

    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        out = Path(tmp) / INT8_FILE
        quant_pre_process(str(float_file), str(pre))
        exclude = output_nodes(pre) if keep_outputs_float else []
        quantize_static(
            str(pre),
            str(out),
            Reader(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType[weight_name],
            reduce_range=reduce_range,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=exclude,
        )
        try:
            worst, quantile, agreement = compare(card, float_file, out, inputs)
        except ModelLoadError as exc:
            raise QuantizationError(f"the 8-bit network does not load: {exc}") from exc
        if not quantile <= MAX_PROB_DIFF:
            raise QuantizationError(
                f"the 8-bit network's probabilities differ from the float one's by {quantile:.3g} "
                f"or more on a thousandth of an output's cells (> {MAX_PROB_DIFF}) on its own "
                "calibration images"
            )
        atomic_write_bytes(folder / INT8_FILE, out.read_bytes())
    float_session = onnx_session(float_file, 2)
    card.probe = record_probe(
        folder, card, inputs[0], lambda x: _outputs(float_session, x), MAX_PROB_DIFF
    )
    card.int8_file = INT8_FILE
    card.int8 = {
        "method": f"onnxruntime quantize_static: QDQ, {SCHEME_WORDS[scheme]} weights per "
        "channel, uint8 activations, MinMax calibration"
        + ("; the heads' last convolutions kept in float" if exclude else ""),
        "calibration_data": data,
        "calibration_command": data_command,
        "calibration_images": len(images),
        "calibrated_on": "seam-maps drawn by the SLE" if card.task == "scd2" else "images",
        "max_abs_prob_diff": worst,
        "p999_abs_prob_diff": quantile,
        "agreement_iou": agreement,
        "float_sha256": file_sha256(float_file),
        "scheme": scheme,
        "measured_on": cpu_description(),
    }
    card.files_sha256[INT8_FILE] = file_sha256(folder / INT8_FILE)
    card.save(folder)
    return card
