"""The garment palette and the colour jitter shared by fabric, prints and thread."""

from __future__ import annotations

import numpy as np

# Shirt colours seen in the real photographs (sRGB in [0, 1]): dark greys, navy, black,
# white and light grey, blues, teal, green, maroon, purple, olive; drawn with jitter.
GARMENT_PALETTE = np.array(
    [
        [0.22, 0.22, 0.25],
        [0.12, 0.12, 0.14],
        [0.16, 0.18, 0.30],
        [0.90, 0.90, 0.88],
        [0.75, 0.75, 0.74],
        [0.10, 0.45, 0.75],
        [0.35, 0.65, 0.85],
        [0.10, 0.30, 0.30],
        [0.15, 0.55, 0.30],
        [0.45, 0.10, 0.12],
        [0.28, 0.20, 0.38],
        [0.35, 0.38, 0.22],
        [0.85, 0.30, 0.20],
        [0.95, 0.80, 0.30],
    ]
)


def jitter_colour(rgb: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """``rgb`` with its brightness scaled within 1 ± 2 ``amount`` and noise of sd ``amount``."""
    return np.clip(
        rgb * rng.uniform(1 - 2 * amount, 1 + 2 * amount) + rng.normal(0, amount, 3), 0.03, 0.97
    )


def contrast_colour(rgb: np.ndarray, rng: np.random.Generator, jitter: float) -> np.ndarray:
    """A palette colour clearly lighter or darker than ``rgb`` (prints, contrasting thread)."""
    brightness = GARMENT_PALETTE.mean(axis=1)
    far = np.flatnonzero(np.abs(brightness - rgb.mean()) > 0.3)
    pick = GARMENT_PALETTE[rng.choice(far)] if len(far) else 1 - rgb
    return jitter_colour(pick, rng, jitter)
