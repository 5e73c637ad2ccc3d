"""Writing a servable model folder: ``checkpoint.pt``, ``model.onnx`` checked against torch
and ``card.json`` with the files' hashes; torch files written atomically."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import torch

from service.sfem.cards import DENSE_CHECKPOINT_VERSION, DenseModelCard, file_sha256
from service.sfem.dense import DenseSeamNet
from sis_contract.files import atomic_write_bytes

ONNX_ATOL = 1e-3
INPUT_NAME = "images"


class ExportMismatch(RuntimeError):
    """onnxruntime's output of an exported model differs from torch's."""


def export_onnx(model: DenseSeamNet, path: Path, imgsz: int, atol: float = ONNX_ATOL) -> float:
    """Export for a (1, C, imgsz, imgsz) input; returns max |onnxruntime − torch| (checked)."""
    import onnxruntime as ort

    model = model.cpu().eval()
    channels = model.config.in_channels
    example = torch.rand(1, channels, imgsz, imgsz, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = [t.numpy() for t in model(example)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            model,
            (example,),
            input_names=[INPUT_NAME],
            output_names=["seams", "crossings", "garment"][: len(expected)],
            dynamo=True,
            verbose=False,
        )
    tmp = path.with_name(f".{path.name}.tmp")
    program.save(str(tmp))
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    got = session.run(None, {INPUT_NAME: example.numpy()})
    diff = max(
        (float(np.abs(g - e).max()) for g, e in zip(got, expected, strict=True) if e.size),
        default=0.0,
    )
    if not diff <= atol:
        tmp.unlink(missing_ok=True)
        raise ExportMismatch(f"{path}: onnxruntime differs from torch by {diff:.3g} (> {atol:g})")
    tmp.replace(path)
    return diff


def cpu_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The model's weights on the CPU: a checkpoint loads alike wherever it was trained."""
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def save_torch(obj: dict, path: Path) -> None:
    """``torch.save`` through the contract's atomic write: a crash leaves the old file."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def export_folder(model: DenseSeamNet, folder: Path, card: DenseModelCard) -> DenseModelCard:
    """Write ``checkpoint.pt``, ``model.onnx`` (checked) and ``card.json`` with file hashes;
    an 8-bit copy of earlier weights (``quantize.py``) is removed, not left stale."""
    folder.mkdir(parents=True, exist_ok=True)
    weights = cpu_state(model)
    model = DenseSeamNet(model.config)  # a CPU copy: the trained model stays on its device
    model.load_state_dict(weights)
    save_torch(
        {
            "version": DENSE_CHECKPOINT_VERSION,
            "model": weights,
            "config": model.config.model_dump(),
        },
        folder / card.checkpoint_file,
    )
    card.onnx_max_abs_diff = export_onnx(model, folder / card.onnx_file, card.imgsz)
    if card.int8_file is not None:  # an 8-bit copy of the old weights: stale now
        (folder / card.int8_file).unlink(missing_ok=True)
    card.int8_file = card.int8 = None
    card.files_sha256 = {
        name: file_sha256(folder / name) for name in (card.onnx_file, card.checkpoint_file)
    }
    card.save(folder)
    return card
