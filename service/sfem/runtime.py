"""Running an SFEM network: the letterbox into its input, onnxruntime's session and
providers, and a torch checkpoint for CUDA.

Images are letterboxed to the model's square input size (``to_input``). The letterbox is
an exact affine map, ``x_in = s·x + pad_x``, so decoding inverts it exactly. A network
runs on onnxruntime (intra-op threads from ``SIS_ONNX_THREADS``) on the execution
provider ``onnx_providers`` chooses for ``SIS_SFEM_PROVIDER`` (CUDA where onnxruntime-gpu
offers it, else the CPU, saying so in one log line), or on torch from its checkpoint.
This module imports neither torch nor onnxruntime until a model is loaded.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

PAD_VALUE = 114  # the grey of the letterbox padding, as in training
CPU_PROVIDER = "CPUExecutionProvider"
CUDA_PROVIDER = "CUDAExecutionProvider"
Provider = Literal["auto", "cpu", "cuda"]
Backend = Literal["auto", "onnx", "torch"]

log = logging.getLogger(__name__)


class ModelLoadError(RuntimeError):
    """A configured model folder cannot be read."""


class InvalidImage(ValueError):
    """The array given is not an RGB uint8 image the detectors can read."""


# --- letterbox -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Letterbox:
    """The uniform scale and padding that map original pixels into the model input."""

    scale: float
    pad_x: float
    pad_y: float

    @classmethod
    def fit(cls, width: int, height: int, imgsz: int) -> Letterbox:
        scale = imgsz / max(width, height)
        return cls(scale, (imgsz - scale * width) / 2, (imgsz - scale * height) / 2)

    @property
    def matrix(self) -> np.ndarray:
        """3×3 affine matrix, original → input, in continuous pixel coordinates."""
        return np.array(
            [[self.scale, 0, self.pad_x], [0, self.scale, self.pad_y], [0, 0, 1]], dtype=np.float64
        )

    def to_original(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) cx, cy, w, h in input pixels → original pixels."""
        out = np.asarray(boxes, dtype=np.float64).copy()
        out[:, 0] = (out[:, 0] - self.pad_x) / self.scale
        out[:, 1] = (out[:, 1] - self.pad_y) / self.scale
        out[:, 2:4] /= self.scale
        return out


def warp_image(image: np.ndarray, matrix: np.ndarray, size: int) -> np.ndarray:
    """Warp ``image`` into a ``size`` × ``size`` canvas with a continuous-coordinate affine map.

    Labels use continuous coordinates (the image spans [0, W] × [0, H], pixel i covers
    [i, i+1]); cv2 maps pixel *centres*. Shifting by half a pixel on both sides makes the
    image move exactly as the labels do.
    """
    shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    unshift = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])
    m = (unshift @ np.asarray(matrix, dtype=np.float64) @ shift)[:2]
    return cv2.warpAffine(
        image,
        m,
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(PAD_VALUE, PAD_VALUE, PAD_VALUE),
    )


def check_image(image_rgb: Any) -> np.ndarray:
    if not isinstance(image_rgb, np.ndarray):
        raise InvalidImage(f"expected a numpy array, got {type(image_rgb).__name__}")
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise InvalidImage(f"expected an RGB image of shape (H, W, 3), got {image_rgb.shape}")
    if image_rgb.dtype != np.uint8:
        raise InvalidImage(f"expected 8-bit pixels (uint8), got {image_rgb.dtype}")
    if min(image_rgb.shape[:2]) < 1:
        raise InvalidImage(f"empty image {image_rgb.shape}")
    return image_rgb


def to_input(image_rgb: np.ndarray, imgsz: int) -> tuple[np.ndarray, Letterbox]:
    """Letterbox an RGB uint8 image into the (1, 3, imgsz, imgsz) float32 network input."""
    height, width = check_image(image_rgb).shape[:2]
    box = Letterbox.fit(width, height, imgsz)
    canvas = warp_image(image_rgb, box.matrix, imgsz)
    # One pass, straight into a C-contiguous array: the same float32 values as
    # ``canvas.transpose(2, 0, 1).astype(np.float32) / 255.0``.
    x = np.empty((1, 3, imgsz, imgsz), dtype=np.float32)
    np.divide(canvas.transpose(2, 0, 1), np.float32(255.0), out=x[0], dtype=np.float32)
    return x, box


# --- onnxruntime and torch -----------------------------------------------------------------------


def cuda_available() -> bool:
    try:
        import torch
    except ImportError:
        return False
    return torch.cuda.is_available()


def onnx_providers(choice: Provider) -> tuple[str, ...]:
    """onnxruntime's execution providers for ``SIS_SFEM_PROVIDER``: ``cpu``; ``cuda`` or
    ``auto``, CUDA (then the CPU for what CUDA does not run) when the installed onnxruntime
    offers it (``sis[gpu]``: onnxruntime-gpu), else the CPU with one log line saying why."""
    if choice not in ("auto", "cpu", "cuda"):
        raise ValueError(f"unknown provider {choice!r}; expected auto, cpu or cuda")
    if choice == "cpu":
        return (CPU_PROVIDER,)
    import onnxruntime as ort

    if CUDA_PROVIDER in ort.get_available_providers():
        # CUDA and cuDNN from the gpu extra's nvidia-* wheels, which the loader does not search
        ort.preload_dlls()
        return (CUDA_PROVIDER, CPU_PROVIDER)
    log.log(
        logging.WARNING if choice == "cuda" else logging.INFO,
        "SIS_SFEM_PROVIDER=%s: onnxruntime %s offers no CUDA (install sis[gpu] for "
        "onnxruntime-gpu); serving the seam detectors on the CPU",
        choice,
        ort.__version__,
    )
    return (CPU_PROVIDER,)


def onnx_session(path: Path, threads: int, providers: tuple[str, ...] = (CPU_PROVIDER,)):
    """An onnxruntime session of ``path`` on ``providers`` and its input name; a bad file is
    a load error. A CUDA that onnxruntime offers but cannot start (no driver, no cuDNN)
    leaves the session on the CPU, with one log line."""
    import onnxruntime as ort

    if not path.is_file():
        raise ModelLoadError(f"ONNX model not found: {path}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    # No busy-waiting between runs: on a shared CPU the spinning threads take time slices
    # from the other models and the HTTP server (the same reason as OMP_WAIT_POLICY=PASSIVE
    # for torch).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(str(path), options, providers=list(providers))
    except Exception as exc:  # onnxruntime raises its own untyped errors on bad files
        raise ModelLoadError(f"cannot load ONNX model {path}: {exc}") from exc
    if session.get_providers()[0] != providers[0]:
        log.warning(
            "%s: onnxruntime could not start %s; serving it on %s",
            path,
            providers[0],
            session.get_providers()[0],
        )
    return session, session.get_inputs()[0].name


def load_torch_checkpoint(path: Path, version: int, what: str, build: Callable[[], Any]):
    """The torch model of a checkpoint file (``build()`` makes the network its ``model``
    state fills), in eval mode on CUDA when there is one, and that device; a missing,
    truncated or foreign file is a ``ModelLoadError`` naming it."""
    import torch

    if not path.is_file():
        raise ModelLoadError(f"checkpoint not found: {path}")
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
        if state.get("version") != version:
            raise ValueError(f"not a version {version} {what} checkpoint")
        model = build()
        model.load_state_dict(state["model"])
    except Exception as exc:  # a truncated or foreign file: report which one
        raise ModelLoadError(f"cannot load checkpoint {path}: {exc}") from exc
    return model.to(device).eval(), device
