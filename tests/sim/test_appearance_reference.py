"""Sampled looks equal a stored reference: the same random draws, in the same order.

``tests/data/sim/appearance_reference.npz`` holds, for a few seeds that together cover
every print and table kind, each scalar a look draws (colours, light, table extent,
lens, arm shadows, the noise seed drawn last) and the row and column means of its
fabric, wrinkle and table textures at full resolution. One draw more, less or moved
changes the noise seed and the textures after it; a range or a colour changed moves the
scalars or the means.

The reference is rewritten, when a change of the look is intended, by
``.venv/bin/python tests/sim/test_appearance_reference.py``.
"""

from pathlib import Path

import numpy as np
import pytest

from robot_client.sim.appearance import Appearance, sample_appearance
from robot_client.sim.garments import GarmentSpec, build_garment

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "sim" / "appearance_reference.npz"
SEEDS = (0, 1, 2, 7, 10, 14)
CENTRE = (0.03, -0.02)


def _look(seed: int) -> Appearance:
    mesh = build_garment(GarmentSpec.for_kind("tshirt_pocket", edge_length_m=0.08))
    return sample_appearance(mesh, np.random.default_rng(seed), CENTRE)


def _profiles(a: np.ndarray, image_axes: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Means over the columns and over the rows of an image stack (float64)."""
    rows, cols = image_axes
    x = a.astype(np.float64)
    return x.mean(axis=cols), x.mean(axis=rows)


def summary(seed: int) -> dict[str, np.ndarray]:
    """What the reference stores of the look drawn with ``seed``."""
    look = _look(seed)
    lt, lens, table = look.light, look.lens, look.table
    draws = [
        look.garment_rgb,
        look.tex_origin,
        lt.direction,
        [lt.ambient, lt.intensity],
        lt.colour,
        lt.falloff_centre,
        [lt.falloff, lt.shadow_strength, lt.shadow_softness_m],
        table.extent,
        table.floor_rgb,
        [lens.blur_px, lens.noise, lens.exposure, lens.gamma],
        [-1 if lens.jpeg_quality is None else lens.jpeg_quality],
    ]
    for arm in look.arm_shadows:
        draws += [arm.centre, arm.radii, [arm.strength]]
    out = {
        "print_kind": np.array(look.print_kind),
        "table_kind": np.array(table.kind),
        "noise_seed": np.array(look.noise_seed, np.int64),
        "n_arm_shadows": np.array(len(look.arm_shadows), np.int64),
        "draws": np.concatenate([np.asarray(d, np.float64).ravel() for d in draws]),
    }
    for name, a, axes in (
        ("outside", look.outside, (1, 2)),
        ("inside", look.inside, (1, 2)),
        ("wrinkles", look.wrinkles, (0, 1)),
        ("table", table.texture, (0, 1)),
    ):
        out[f"{name}_rows"], out[f"{name}_cols"] = _profiles(a, axes)
    return out


# Texture means: a tolerance for rounding differences between builds of OpenCV, far
# below what one texel painted differently moves them by.
TOLERANCE = {"outside": 0.01, "inside": 0.01, "wrinkles": 1e-5, "table": 1e-5}


@pytest.mark.parametrize("seed", SEEDS)
def test_the_look_of_a_seed_equals_the_reference(seed):
    with np.load(REFERENCE) as ref:
        expected = {k.split("/", 1)[1]: ref[k] for k in ref.files if k.startswith(f"{seed}/")}
    got = summary(seed)
    assert sorted(got) == sorted(expected)
    for key in ("print_kind", "table_kind", "noise_seed", "n_arm_shadows"):
        assert got[key] == expected[key], key
    np.testing.assert_allclose(got["draws"], expected["draws"], rtol=1e-12, atol=1e-12)
    for name, atol in TOLERANCE.items():
        for key in (f"{name}_rows", f"{name}_cols"):
            assert got[key].shape == expected[key].shape, key
            np.testing.assert_allclose(got[key], expected[key], rtol=0, atol=atol, err_msg=key)


def test_the_reference_seeds_cover_every_print_and_table_kind():
    from robot_client.sim.appearance import PRINT_KINDS, TABLE_KINDS

    with np.load(REFERENCE) as ref:
        prints = {str(ref[f"{s}/print_kind"]) for s in SEEDS}
        tables = {str(ref[f"{s}/table_kind"]) for s in SEEDS}
    assert prints == set(PRINT_KINDS)
    assert tables == set(TABLE_KINDS)


if __name__ == "__main__":
    # The means are stored in float32, whose rounding is far below the tolerances.
    arrays = {
        f"{s}/{k}": v.astype(np.float32) if k.endswith(("_rows", "_cols")) else v
        for s in SEEDS
        for k, v in summary(s).items()
    }
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE}")
