"""Grasps on crumpled cloth: the vertical approach against the approach along the camera's ray.

For each Randomize seed this builds the simulated cell of ``--cell``, crumples the garment
with the sim's Randomize (``SimCell.crumple``, seeded), captures it, and draws ``--pairs``
grasp pairs of pixels on the garment's true mask, each pixel ``--inside-mm`` to
``--max-inside-mm`` inside its outline (the service places its points, crossings and
contour points among them, a gripper's half-width inside) and the two at least
``--min-gap-m`` apart on the table. Each pair is approached twice from the same state, with
the same grasp noise: vertically onto the pixels' table points (a calibration without the
camera's pose), and along the camera's rays until contact (the cell's calibration, which has
it). Each gripper's grip is recorded, then the world is put back as it was.

Prints one JSON line per approach: grasps made, grasps that held nothing, the grasps whose
pixel sees cloth higher than ``--raised-mm`` above the table (folds) and those of them that
held nothing, and how far (on the table, mm) each gripper closed from the cloth its pixel
sees (the render's point there); then one line with the grasp points' distance between the
two approaches on the grasps whose pixel sees cloth lower than ``--raised-mm``, and how
many pixels see cloth above the hover point (the descent touches at once there).

    .venv/bin/python bench/fold_grasps.py --cell robot_client/configs/sim-cell.toml \\
        --seeds 300000-300029 --pairs 8
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

REPO = Path(__file__).resolve().parents[1]
sys.path.append(str(REPO))

SIDES = ("left", "right")


def seeds(text: str) -> list[int]:
    """``a-b`` (inclusive) or ``a,b,c``."""
    if "-" in text:
        a, b = (int(v) for v in text.split("-", 1))
        if b < a:
            raise argparse.ArgumentTypeError(f"seed range {text!r} runs backwards")
        return list(range(a, b + 1))
    return [int(v) for v in text.split(",")]


def seen_points(render) -> np.ndarray:
    """Table-frame point (H, W, 3) of what each pixel of ``render`` sees."""
    camera = render.camera
    rays = camera.pixel_rays(render.imgsz)
    along = rays @ camera.rotation()[2]
    return np.asarray(camera.eye) + rays * (render.depth / along)[..., None]


def draw_pairs(sim, render, rng, n: int, band_px: tuple[float, float], min_gap_m: float) -> list:
    """``n`` pixel pairs on the mask, between ``band_px`` pixels inside its outline, the two
    ``min_gap_m`` apart on the table."""
    inside = distance_transform_edt(np.pad(render.mask, 1))[1:-1, 1:-1]
    rows, cols = np.nonzero((inside >= band_px[0]) & (inside <= band_px[1]))
    if len(rows) < 2:
        return []
    pixels = np.column_stack([cols, rows]).astype(float)
    table = sim.cell.calibration.pixels_to_table(pixels)
    pairs = []
    for _ in range(50 * n):
        if len(pairs) == n:
            break
        i, j = rng.choice(len(pixels), 2, replace=False)
        if np.linalg.norm(table[i] - table[j]) >= min_gap_m:
            pairs.append((pixels[i], pixels[j]))
    return pairs


def grasp_once(sim, state, calibration, left_px, right_px, noise_seed: int) -> dict:
    """Approach and close both grippers at a pixel pair from ``state`` (positions and
    velocities, let settle again: every run starts from the same state), then put it back."""
    cell, world = sim.cell, sim.world
    engine = world.engine
    x0, v0 = state
    engine.set_state(x0, v0)
    world.settle()
    homes = {s: world.grippers[s].position.copy() for s in SIDES}
    grippers = {"left": sim.left_gripper, "right": sim.right_gripper}
    kept = cell.calibration
    cell.calibration = calibration
    try:
        a, b = (calibration.pixel_to_table(*px) for px in (left_px, right_px))
        if a[0] > b[0]:  # the left arm takes the point with the smaller table x
            left_px, right_px = right_px, left_px
        left_t, right_t = cell.table_points(left_px, right_px)
        camera = cell.camera_centre()
        if camera is None:
            cell._approach(left_t, right_t)
        else:
            cell._approach_along_rays(camera, left_t, right_t)
        out = {}
        for k, (side, px) in enumerate(zip(SIDES, (left_px, right_px), strict=True)):
            grippers[side].rng = np.random.default_rng([noise_seed, k])
            held = grippers[side].grip()
            at = world.grippers[side].position.tolist()
            out[side] = {"held": bool(held), "at": at, "px": px}
        return out
    finally:
        cell.calibration = kept
        for side in SIDES:
            world.release(side, np.random.default_rng(0))
            grippers[side].rng = None
            world.grippers[side].position = homes[side]
        engine.set_state(x0, v0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cell", type=Path, default=REPO / "robot_client/configs/sim-cell.toml")
    parser.add_argument("--seeds", type=seeds, default=seeds("300000-300029"))
    parser.add_argument("--pairs", type=int, default=8, help="grasp pairs per seed")
    parser.add_argument("--inside-mm", type=float, default=15.0)
    parser.add_argument(
        "--max-inside-mm",
        type=float,
        default=25.0,
        help="how far inside the mask a pixel may lie (the service's points lie near the "
        "outline: crossings and contour points moved a half-width in); 0: no limit",
    )
    parser.add_argument("--min-gap-m", type=float, default=0.15)
    parser.add_argument("--raised-mm", type=float, default=35.0)
    args = parser.parse_args(argv)

    from robot_client.config import SimBackend, load_cell_config
    from robot_client.sim.cell import SimCell

    config = load_cell_config(args.cell)
    if config.backend != "sim":
        parser.error(f"{args.cell} is not a simulated cell (backend {config.backend!r})")
    started = time.perf_counter()
    tally = {
        name: {
            "grasps": 0,
            "held_nothing": 0,
            "raised_grasps": 0,
            "raised_held_nothing": 0,
        }
        for name in ("vertical", "ray")
    }
    flat_shift_mm: list[float] = []
    above_hover = 0  # pixels seeing cloth above the hover point: contact at once
    off_seen_mm: dict[str, list[float]] = {"vertical": [], "ray": []}
    for seed in args.seeds:
        sim = SimCell(**(config.sim or SimBackend()).options)
        sim.cell.connect()
        sim.crumple(rng=np.random.default_rng(seed))
        render = sim.camera.capture_render()
        seen = seen_points(render)
        state = (sim.world.positions.copy(), sim.world.engine.velocities.copy())
        ray_calibration = sim.cell.calibration
        vertical_calibration = ray_calibration.model_copy(update={"camera_pose": None})
        px_per_mm = sim.config.imgsz / sim.config.camera_view_width_m / 1000
        band_px = (
            args.inside_mm * px_per_mm,
            args.max_inside_mm * px_per_mm if args.max_inside_mm > 0 else np.inf,
        )
        rng = np.random.default_rng([seed, 1])
        for k, (a, b) in enumerate(
            draw_pairs(sim, render, rng, args.pairs, band_px, args.min_gap_m)
        ):
            runs = {
                name: grasp_once(sim, state, calibration, a, b, noise_seed=seed * 1000 + k)
                for name, calibration in (
                    ("vertical", vertical_calibration),
                    ("ray", ray_calibration),
                )
            }
            for side in SIDES:
                px = runs["ray"][side]["px"]
                point = seen[int(px[1]), int(px[0])]
                raised = float(point[2]) > args.raised_mm / 1000
                above_hover += float(point[2]) > sim.cell.approach.clearance_m
                for name, run in runs.items():
                    t = tally[name]
                    off = np.linalg.norm(np.subtract(run[side]["at"][:2], point[:2])) * 1000
                    off_seen_mm[name].append(float(off))
                    t["grasps"] += 1
                    t["held_nothing"] += not run[side]["held"]
                    t["raised_grasps"] += raised
                    t["raised_held_nothing"] += raised and not run[side]["held"]
                if not raised:
                    shift = np.subtract(
                        runs["ray"][side]["at"][:2], runs["vertical"][side]["at"][:2]
                    )
                    flat_shift_mm.append(float(np.linalg.norm(shift)) * 1000)
    for name, t in tally.items():
        off = np.asarray(off_seen_mm[name])
        spread = {
            "median": round(float(np.median(off)), 1) if len(off) else None,
            "p90": round(float(np.percentile(off, 90)), 1) if len(off) else None,
            "max": round(float(off.max()), 1) if len(off) else None,
        }
        print(json.dumps({"approach": name, **t, "closed_from_seen_cloth_mm": spread}))
    shifts = np.asarray(flat_shift_mm)
    print(
        json.dumps(
            {
                "low_cloth_grasps": len(shifts),
                "ray_minus_vertical_mm": {
                    "median": round(float(np.median(shifts)), 2) if len(shifts) else None,
                    "max": round(float(shifts.max()), 2) if len(shifts) else None,
                },
                "grasps_seeing_cloth_above_the_hover": above_hover,
                "seeds": len(args.seeds),
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
