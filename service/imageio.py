"""Decoding uploaded images into the arrays the perception code works on.

Uploads are checked before any pixel is decoded: the format must be PNG or JPEG, the
declared size must be within the limits (a decompression bomb is refused from its
header, and so is a text or colour-profile chunk that inflates past PIL's limit), and the
image must be 8-bit colour. Every refusal is an ``ImageError`` with a
message a person can act on; the HTTP layer answers it with a 4xx.

PIL reads the header and makes every check. The pixels of a complete 8-bit RGB PNG are
then decoded by OpenCV (libpng through ``cv2.imdecode``, the same pixels as PIL's, in
about two thirds of its time); any other image, and a PNG that OpenCV does not decode,
by PIL.
"""

from __future__ import annotations

import io
import warnings

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

ACCEPTED_FORMATS = ("PNG", "JPEG")
MIN_SIDE = 16


class ImageError(ValueError):
    """An upload that is not an image the service can use."""

    def __init__(self, detail: str, status: int = 422) -> None:
        super().__init__(detail)
        self.status = status


def decode_rgb(
    data: bytes, max_pixels: int, min_side: int = MIN_SIDE, allow_gray: bool = False
) -> np.ndarray:
    """An (H, W, 3) uint8 RGB array from PNG/JPEG bytes, or ImageError."""
    if not data:
        raise ImageError("the image is empty (0 bytes)")
    try:
        with warnings.catch_warnings():
            # our own limit below decides; PIL's warning would only be noise
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError:
        raise ImageError(
            f"the image's dimensions exceed the limit of {max_pixels} pixels (SIS_MAX_IMAGE_PIXELS)",
            status=413,
        ) from None
    except (UnidentifiedImageError, OSError):
        raise ImageError("the upload is not a PNG or JPEG image", status=415) from None
    except ValueError as exc:  # PIL: a zTXt/iTXt/iCCP chunk that inflates past its limit
        raise _value_error(exc) from None
    if image.format not in ACCEPTED_FORMATS:
        raise ImageError(f"unsupported image format {image.format}; send PNG or JPEG", status=415)
    width, height = image.size
    if width * height > max_pixels:
        raise ImageError(
            f"the image is {width}x{height} = {width * height} pixels; the limit is {max_pixels} (SIS_MAX_IMAGE_PIXELS)",
            status=413,
        )
    if min(width, height) < min_side:
        raise ImageError(
            f"the image is {width}x{height}; each side must be at least {min_side} pixels"
        )
    mode = image.mode
    if mode in ("I;16", "I;16B", "I;16L", "I", "F") or (
        mode.startswith("RGB") and image.info.get("bits", 8) > 8
    ):
        raise ImageError(
            f"the image has {mode} pixels (more than 8 bits per channel); send an 8-bit RGB image"
        )
    if mode in ("L", "LA", "1") and not allow_gray:
        raise ImageError(
            f"the image is grayscale ({mode}); the detectors need an 8-bit RGB colour image"
        )
    if image.format == "PNG" and image.mode == "RGB" and not getattr(image, "is_animated", False):
        pixels = _rgb_png_pixels(data, width, height)
        if pixels is not None:
            return pixels
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image.load()
    except ValueError as exc:
        raise _value_error(exc) from None
    except (OSError, SyntaxError) as exc:
        raise ImageError(f"the image data is corrupt or truncated ({exc})") from None
    if image.mode not in ("RGB", "RGBA", "P", "L", "LA", "1", "CMYK", "YCbCr"):
        raise ImageError(f"unsupported pixel mode {image.mode}; send an 8-bit RGB image")
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _rgb_png_pixels(data: bytes, width: int, height: int) -> np.ndarray | None:
    """The (H, W, 3) pixels of a single-image 8-bit truecolour PNG (IHDR colour type 2, as
    it stands in the file) that ends with its IEND chunk, decoded by OpenCV; None for any
    other PNG, or one OpenCV cannot decode (PIL then decodes it, or says what is wrong)."""
    if data[24:26] != b"\x08\x02" or not data.endswith(_IEND):
        return None  # another depth or colour type, or a truncated file
    pixels = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR_RGB)
    if pixels is None or pixels.shape != (height, width, 3) or pixels.dtype != np.uint8:
        return None
    return pixels


def _value_error(exc: ValueError) -> ImageError:
    if "decompressed data too large" in str(exc).lower():
        return ImageError(
            "a metadata chunk of the image (zTXt, iTXt or iCCP) inflates past the limit",
            status=413,
        )
    return ImageError(f"the image data is corrupt ({exc})")


def encode_png(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()
