"""Which grasp pair flattens the simulated garment: ncov after Grasp&Fling per grasp choice.

For every seed the garment is randomized once (Randomize until ncov < 0.4, the paper's
start state); every grasp choice then starts from that same state. Each choice picks two
grasp points from the ground truth of the current state, the world runs a Grasp&Fling,
and the true ncov after it is recorded; ``step3`` repeats the choice from the state it
left, three Grasp&Flings in all.

Choices:
- ``shoulders``: the top layer at the table positions of the two shoulder crossings, as a
  gripper pinching from above grasps them (``SimWorld.grasp``);
- ``shoulder_vertices``: the two shoulder crossing vertices themselves, through any
  fabric over them (``SimWorld.grasp_vertex``);
- ``bottom_hem``: the top layer at the two bottom-hem corners;
- ``random``: the top layer at two points drawn uniformly from the garment's area seen
  from above (``SimWorld.random_garment_point``);
- ``contour_farthest``: the top layer at the two most distant points of the garment's
  outline seen from above (the convex hull's diameter);
- ``one_sleeve``: the top layer at the two corners of one cuff (a tank top, without
  sleeves, at the two ends of one armhole edge).

Prints, per choice, mean ncov, its 95 % interval (Student t) and Welch's right-tailed
p-value of ``shoulders`` against it (scipy.stats.ttest_ind, equal_var=False,
alternative="greater"); ``--json`` prints one object instead:
``{"garment", "seeds": [...], "choices": {NAME: {"step1": [...], "step3": [...]}}}``.

    nice -n 15 .venv/bin/python bench/grasp_choice.py --garment tshirt --seeds 0 1 2 [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from scipy import stats
from scipy.spatial import ConvexHull

from robot_client.sim.garments import GarmentSpec
from robot_client.sim.world import SimWorld, SimWorldConfig, cuff_corners

CHOICES = (
    "shoulders",
    "shoulder_vertices",
    "bottom_hem",
    "random",
    "contour_farthest",
    "one_sleeve",
)
DEFAULT_STEP3 = ("shoulders", "random")


def _crossing_vertices(world: SimWorld, kind: str) -> list[int]:
    return [c.vertex for c in world.mesh.crossings if c.type == kind]


def _farthest_on_outline(world: SimWorld) -> tuple[np.ndarray, np.ndarray]:
    xy = world.positions[:, :2]
    hull = xy[ConvexHull(xy).vertices]
    d = np.linalg.norm(hull[:, None] - hull[None], axis=2)
    i, j = np.unravel_index(int(d.argmax()), d.shape)
    return hull[i], hull[j]


def _fling(world: SimWorld, choice: str, rng: np.random.Generator) -> str:
    """One Grasp&Fling with the pair of ``choice`` on the current state; its outcome."""
    x = world.positions
    if choice == "shoulder_vertices":
        a, b = _crossing_vertices(world, "shoulder")
        return world.grasp_and_fling(None, None, vertices=(a, b)).outcome
    if choice == "shoulders":
        a, b = (x[v, :2] for v in _crossing_vertices(world, "shoulder"))
    elif choice == "bottom_hem":
        a, b = (x[v, :2] for v in _crossing_vertices(world, "bottom_hem"))
    elif choice == "one_sleeve":
        a, b = (x[v, :2] for v in cuff_corners(world.mesh))
    elif choice == "random":
        a, b = world.random_garment_point(rng), world.random_garment_point(rng)
    elif choice == "contour_farthest":
        a, b = _farthest_on_outline(world)
    else:
        raise ValueError(f"unknown grasp choice {choice!r}; one of {', '.join(CHOICES)}")
    return world.grasp_and_fling(a, b).outcome


def _start_state(world: SimWorld, seed: int) -> np.ndarray:
    world.reset_flat()
    world.randomize(rng=np.random.default_rng(seed))
    return world.positions


def _restore(world: SimWorld, positions: np.ndarray) -> None:
    for side in ("left", "right"):
        world.release(side)
    world.engine.set_state(positions)


# The simulated cell as it was before its start states had variety (commit 0e44a20):
# Randomize from one height and point, no turn, clean releases and exact grasps.
BEFORE = SimWorldConfig(
    randomize_height_spread_m=0.0,
    randomize_release_spread_m=0.0,
    randomize_twist=False,
    release_noise_m_s=0.0,
    grasp_noise_m=0.0,
)


def run(
    kind: str, seeds: list[int], step3: tuple[str, ...], edge: float, log, physics: str = "current"
) -> dict:
    config = BEFORE if physics == "before" else None
    spec = GarmentSpec.for_kind(kind, edge_length_m=edge)
    world = SimWorld.from_spec(spec, seed=0, config=config)
    result = {name: {"step1": [], "step3": []} for name in CHOICES}
    for seed in seeds:
        start = time.perf_counter()
        state = _start_state(world, seed)
        start_ncov = world.ncov()
        line = [f"seed {seed}: start {start_ncov:.2f}"]
        for k, name in enumerate(CHOICES):
            _restore(world, state)
            rng = np.random.default_rng([seed, k])
            world.rng = np.random.default_rng([seed, k, 1])  # the grasps' and releases' noise
            outcomes = [_fling(world, name, rng)]
            result[name]["step1"].append(world.ncov())
            if name in step3:
                for _ in range(2):
                    outcomes.append(_fling(world, name, rng))
                result[name]["step3"].append(world.ncov())
            failed = sum(o != "ok" for o in outcomes)
            line.append(
                f"{name} {result[name]['step1'][-1]:.2f}"
                + (f"/{result[name]['step3'][-1]:.2f}" if name in step3 else "")
                + (f" ({failed} grasp failures)" if failed else "")
            )
        line.append(f"[{time.perf_counter() - start:.0f} s]")
        print(", ".join(line), file=log, flush=True)
    return {"garment": kind, "seeds": list(seeds), "choices": result}


def _interval(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, float)
    mean = float(a.mean())
    if len(a) < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, len(a) - 1) * a.std(ddof=1) / math.sqrt(len(a)))
    return mean, mean - half, mean + half


def table(data: dict) -> str:
    rows = [
        f"{data['garment']}, {len(data['seeds'])} seeds",
        "| grasp pair | after step 1 (95 % CI) | p (step 1) | after step 3 (95 % CI) | p (step 3) |",
        "| --- | --- | --- | --- | --- |",
    ]
    ref = data["choices"]["shoulders"]
    for name, values in data["choices"].items():
        cells = [name]
        for step in ("step1", "step3"):
            v = values[step]
            if not v:
                cells += ["–", "–"]
                continue
            mean, lo, hi = _interval(v)
            cells.append(f"{mean:.2f} ({lo:.2f}–{hi:.2f})")
            if name == "shoulders" or not ref[step]:
                cells.append("–")
            else:
                p = stats.ttest_ind(ref[step], v, equal_var=False, alternative="greater").pvalue
                cells.append(f"{p:.3g}")
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="tshirt", help="garment kind")
    parser.add_argument("--seeds", type=int, nargs="+", required=True, help="Randomize seeds")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--step3",
        default=",".join(DEFAULT_STEP3),
        help="choices also run to step 3 (comma-separated, or 'all')",
    )
    parser.add_argument("--edge-length", type=float, default=0.04, help="mesh edge length, m")
    parser.add_argument(
        "--physics",
        choices=("current", "before"),
        default="current",
        help="'before': the cell without start-state variety or grasp and release noise",
    )
    args = parser.parse_args(argv)
    step3 = CHOICES if args.step3 == "all" else tuple(s for s in args.step3.split(",") if s)
    unknown = set(step3) - set(CHOICES)
    if unknown:
        parser.error(f"unknown choices in --step3: {', '.join(sorted(unknown))}")
    data = run(args.garment, args.seeds, step3, args.edge_length, sys.stderr, args.physics)
    if args.json:
        print(json.dumps(data))
        print(table(data), file=sys.stderr)
    else:
        print(table(data))


if __name__ == "__main__":
    main()
