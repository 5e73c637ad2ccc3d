"""Overhead cameras: a Basler camera through pypylon, and a file camera.

The paper's observations come from a Basler acA4096-30uc above the table (Sec. V-A).
:class:`BaslerCamera` grabs one frame per ``capture()`` and converts it to RGB; pypylon
is an optional extra (``pip install 'sis[basler]'``) imported only when the camera is
built, so that a robot PC without it still runs the simulated or file-driven cell.
:class:`FileCamera` serves recorded images from a folder (or one file) in name order,
cycling, which replays a real session through the episode loop without the cell.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import BaseModel, ConfigDict, Field

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
BASLER_INSTALL_HINT = (
    "BaslerCamera needs pypylon, which is not installed here: install the basler extra "
    "with  pip install 'sis[basler]'  (it pins pypylon); the file and simulated cameras "
    "need nothing extra"
)


class CameraError(RuntimeError):
    """A camera that cannot be opened or cannot deliver an image."""


class FileCamera:
    """Serves the images of a folder (sorted by name) or a single file, cycling."""

    def __init__(self, path: str | Path, name: str = "camera") -> None:
        self.name = name
        path = Path(path)
        if not path.exists():
            raise CameraError(f"{name}: image path {path} does not exist")
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise CameraError(
                    f"{name}: folder {path} has no images ({', '.join(IMAGE_SUFFIXES)})"
                )
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            files = [path]
        else:
            raise CameraError(f"{name}: {path} is not an image ({', '.join(IMAGE_SUFFIXES)})")
        self.files = files
        self._next = 0
        self.last_path: Path | None = None

    # A folder holds no session: the camera is ready from construction to the end.
    is_connected = True

    def connect(self) -> None:
        """Nothing to open: the images were listed when the camera was built."""

    def close(self) -> None:
        """Nothing to release."""

    def capture(self) -> np.ndarray:
        """The next image as RGB (H, W, 3) uint8; after the last one comes the first."""
        path = self.files[self._next]
        self._next = (self._next + 1) % len(self.files)
        try:
            with Image.open(path) as image:
                rgb = np.asarray(image.convert("RGB"), dtype=np.uint8)
        except (OSError, UnidentifiedImageError) as exc:
            raise CameraError(f"{self.name}: cannot read image {path}: {exc}") from exc
        self.last_path = path
        return rgb


class BaslerCameraConfig(BaseModel):
    """One Basler camera; unknown keys are refused so that a misspelt one is not ignored."""

    model_config = ConfigDict(extra="forbid")
    name: str = "camera"
    serial_number: str | None = Field(None, description="None takes the first camera found")
    exposure_us: float | None = Field(None, gt=0, description="None keeps the camera's setting")
    grab_timeout_ms: int = Field(2000, gt=0)


class BaslerCamera:
    """A Basler camera through pypylon; implements ``Camera``.

    The camera is opened when it is built (so that a wrong serial fails at once);
    ``close`` releases it and ``connect`` opens it again.
    """

    def __init__(self, config: BaslerCameraConfig) -> None:
        self.config = config
        self.name = config.name
        try:
            from pypylon import genicam, pylon
        except ImportError as exc:
            raise CameraError(BASLER_INSTALL_HINT) from exc
        self._pylon = pylon
        self._errors = (genicam.GenericException,)
        which = f"serial {config.serial_number}" if config.serial_number else "any serial"
        try:
            factory = pylon.TlFactory.GetInstance()
            if config.serial_number:
                info = pylon.DeviceInfo()
                info.SetSerialNumber(config.serial_number)
                device = factory.CreateFirstDevice(info)
            else:
                device = factory.CreateFirstDevice()
            self._camera = pylon.InstantCamera(device)
        except self._errors as exc:
            raise CameraError(f"{self.name}: cannot open a Basler camera ({which}): {exc}") from exc
        self._open = False
        self.connect()
        self._converter = pylon.ImageFormatConverter()
        self._converter.OutputPixelFormat = pylon.PixelType_RGB8packed
        self._converter.OutputBitAlignment = pylon.OutputBitAlignment_MsbAligned

    @property
    def is_connected(self) -> bool:
        return self._open

    def connect(self) -> None:
        """Open the camera and set its exposure; a no-op when it is open."""
        if self._open:
            return
        which = f"serial {self.config.serial_number}" if self.config.serial_number else "any serial"
        try:
            self._camera.Open()
            if self.config.exposure_us is not None:
                self._camera.ExposureTime.Value = self.config.exposure_us
        except self._errors as exc:
            raise CameraError(f"{self.name}: cannot open a Basler camera ({which}): {exc}") from exc
        self._open = True

    def capture(self) -> np.ndarray:
        """Grab one frame and return it as RGB (H, W, 3) uint8."""
        if not self._open:
            raise CameraError(f"{self.name}: the camera is closed: call connect() first")
        try:
            result = self._camera.GrabOne(self.config.grab_timeout_ms)
        except self._errors as exc:
            raise CameraError(
                f"{self.name}: no frame within {self.config.grab_timeout_ms} ms: {exc}"
            ) from exc
        try:
            if not result.GrabSucceeded():
                raise CameraError(
                    f"{self.name}: grab failed: {result.GetErrorDescription()} "
                    f"(error 0x{result.GetErrorCode():X})"
                )
            image = self._converter.Convert(result).GetArray()
        except self._errors as exc:
            raise CameraError(f"{self.name}: cannot convert the frame to RGB: {exc}") from exc
        finally:
            result.Release()
        return np.ascontiguousarray(image, dtype=np.uint8)

    def close(self) -> None:
        if self._open:
            self._camera.Close()
            self._open = False

    def __enter__(self) -> BaslerCamera:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
