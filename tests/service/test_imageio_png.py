"""decode_rgb's PNG path: OpenCV decodes complete 8-bit RGB PNGs, PIL everything else, and
the pixels are PIL's in every case."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image, PngImagePlugin

from service.imageio import ImageError, _rgb_png_pixels, decode_rgb

RNG = np.random.default_rng(3)
PIXELS = RNG.integers(0, 256, (70, 90, 3), dtype=np.uint8)


def png(image: Image.Image, **options) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", **options)
    return buffer.getvalue()


def with_chunk(data: bytes, kind: bytes, body: bytes) -> bytes:
    """The PNG with one more chunk right after IHDR (8 + 25 bytes)."""
    chunk = struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    return data[:33] + chunk + data[33:]


def pil_rgb(data: bytes) -> np.ndarray:
    image = Image.open(io.BytesIO(data))
    image.load()
    return np.asarray(image.convert("RGB"))


def text_info() -> PngImagePlugin.PngInfo:
    info = PngImagePlugin.PngInfo()
    info.add_text("comment", "x" * 3000, zip=True)
    return info


RGB = Image.fromarray(PIXELS)
OPENCV_CASES = {
    **{f"level {level}": png(RGB, compress_level=level) for level in range(10)},
    "optimized": png(RGB, optimize=True),
    "iCCP": png(RGB, icc_profile=b"\0" * 200),
    "tRNS": png(RGB, transparency=(1, 2, 3)),
    "zTXt": png(RGB, pnginfo=text_info()),
    "gAMA": with_chunk(png(RGB), b"gAMA", struct.pack(">I", 100000)),
    "sRGB": with_chunk(png(RGB), b"sRGB", b"\0"),
}
PIL_CASES = {
    "palette": png(RGB.convert("P")),
    "RGBA": png(RGB.convert("RGBA")),
    "animated": png(RGB, save_all=True, append_images=[Image.fromarray(255 - PIXELS)]),
    "16-bit": png(Image.fromarray((PIXELS.astype(np.uint16) * 257)[..., 0])),
}


@pytest.mark.parametrize("name", sorted(OPENCV_CASES))
def test_an_rgb_png_is_decoded_by_opencv_to_pils_pixels(name):
    data = OPENCV_CASES[name]
    assert _rgb_png_pixels(data, 90, 70) is not None
    got = decode_rgb(data, 10**6)
    assert got.shape == (70, 90, 3) and got.dtype == np.uint8
    assert np.array_equal(got, PIXELS)
    assert np.array_equal(got, pil_rgb(data))


def test_other_pngs_take_pils_path_with_pils_pixels():
    assert _rgb_png_pixels(PIL_CASES["palette"], 90, 70) is None
    assert _rgb_png_pixels(PIL_CASES["RGBA"], 90, 70) is None
    for name in ("palette", "RGBA", "animated"):
        assert np.array_equal(decode_rgb(PIL_CASES[name], 10**6), pil_rgb(PIL_CASES[name])), name
    with pytest.raises(ImageError, match=r"grayscale|more than 8 bits"):
        decode_rgb(PIL_CASES["16-bit"], 10**6)


def test_a_truncated_or_corrupt_png_is_still_refused():
    data = png(RGB, compress_level=0)
    truncated = data[: len(data) // 2]
    assert _rgb_png_pixels(truncated, 90, 70) is None
    with pytest.raises(ImageError, match="corrupt or truncated"):
        decode_rgb(truncated, 10**6)
    corrupt = bytearray(data)
    corrupt[200] ^= 0xFF  # inside IDAT: OpenCV's libpng refuses the checksum, PIL decides
    assert _rgb_png_pixels(bytes(corrupt), 90, 70) is None
    with pytest.raises(ImageError, match="corrupt"):
        decode_rgb(bytes(corrupt), 10**6)
