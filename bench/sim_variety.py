"""Start states with variety, and the service's garment mask against the renderer's.

1. Randomize from the flat garment on ``--seeds`` seeds (``SimWorld.randomize`` with the
   seed's generator, the episode loop's start): how many distinct states, the smallest
   RMS vertex distance between two of them, the ncov spread; and one seed repeated, to
   show that the same seed gives the same state.
2. ``--looks`` looks (half crumpled states from part 1, half flat), each with its own
   sampled appearance and overhead camera as the simulated cell has: the capture and the
   cell's empty-table image (``SimCamera.empty_table``, another frame of the same camera)
   go through the service's segmentation (``service.coverage.segmentation.segment_garment``
   with the background, the path ``POST /v1/coverage`` takes once the cell posted it), and
   the IoU with the renderer's exact mask is printed per look, with the no-reference
   path beside it.

    nice -n 15 .venv/bin/python bench/sim_variety.py --seeds 50 --looks 20 [--max-repeats 10]

Look k samples its appearance with the seed ``--look-seed`` + k (1000 by default); the
crumpled looks take the states of the first ``--looks`` / 2 seeds, so ``--seeds 10`` is
enough for the 20 looks, another ``--look-seed`` a fresh sample of looks. ``--looks-only``
skips part 1 and crumples only the seeds that the crumpled looks take (the same states:
``SimWorld.reset_flat`` makes a state independent of what the world ran before);
``--only 0 18`` runs those looks alone.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robot_client.params import RandomizeParams
from robot_client.sim.cell import SimCell
from service.coverage.metrics import iou
from service.coverage.segmentation import segment_garment


def crumpled_states(
    cell: SimCell, seeds: list[int], max_repeats: int
) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """The state of Randomize with each of ``seeds``, each from the flat garment, and its ncov."""
    params = RandomizeParams(max_repeats=max_repeats)
    states, ncovs = {}, {}
    for seed in seeds:
        cell.world.reset_flat()
        ncovs[seed] = cell.crumple(params, np.random.default_rng(seed)).ncov
        states[seed] = cell.world.positions
    return states, ncovs


def variety(cell: SimCell, seeds: int, max_repeats: int) -> list[np.ndarray]:
    start = time.perf_counter()
    by_seed, by_seed_ncov = crumpled_states(cell, list(range(seeds)), max_repeats)
    seconds = (time.perf_counter() - start) / seeds
    states, ncovs = list(by_seed.values()), list(by_seed_ncov.values())
    flat = np.stack([s.ravel() for s in states])
    distinct = len({s.tobytes() for s in flat})
    d = np.sqrt(((flat[:, None] - flat[None]) ** 2).reshape(seeds, seeds, -1, 3).sum(-1).mean(-1))
    d[np.diag_indices(seeds)] = np.inf
    again, _ = crumpled_states(cell, [0], max_repeats)
    same = np.array_equal(again[0], states[0])
    print(
        f"{seeds} Randomize seeds ({max_repeats} drops at most, {seconds:.1f} s each): "
        f"{distinct} distinct states, smallest RMS vertex distance between two "
        f"{d.min() * 100:.1f} cm; ncov {np.mean(ncovs):.3f} ± {np.std(ncovs):.3f} "
        f"(min {np.min(ncovs):.3f}, max {np.max(ncovs):.3f}); seed 0 again gives the same "
        f"state: {same}"
    )
    return states


def looks(
    cell_options: dict,
    states: dict[int, np.ndarray],
    n: int,
    look_seed: int = 1000,
    only: list[int] | None = None,
) -> None:
    ious, plain = [], []
    for k in range(n) if only is None else only:
        crumpled = k % 2 == 0 and k // 2 in states
        cell = SimCell(**{**cell_options, "seed": look_seed + k})
        positions = states[k // 2] if crumpled else cell.world.flat_positions
        render = cell.camera.render(positions)
        background = cell.empty_table_image()
        mask = segment_garment(render.image, background)
        ious.append(iou(mask, render.mask))
        plain.append(iou(segment_garment(render.image), render.mask))
        print(
            f"look {k:2d} ({'crumpled' if crumpled else 'flat    '}, {cell.camera.appearance.print_kind}, "
            f"table {cell.camera.appearance.table.kind}): IoU with background {ious[-1]:.3f}, "
            f"without {plain[-1]:.3f}",
            flush=True,
        )
    print(
        f"{len(ious)} looks: IoU with the posted background min {min(ious):.3f}, mean {np.mean(ious):.3f}; "
        f"without a reference min {min(plain):.3f}, mean {np.mean(plain):.3f}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--looks", type=int, default=20)
    parser.add_argument("--max-repeats", type=int, default=10)
    parser.add_argument(
        "--look-seed", type=int, default=1000, help="look k samples its appearance from this + k"
    )
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--edge-length", type=float, default=0.04)
    parser.add_argument("--imgsz", type=int, default=640)
    parser.add_argument(
        "--looks-only",
        action="store_true",
        help="skip part 1; crumple only the seeds that the crumpled looks take",
    )
    parser.add_argument("--only", type=int, nargs="+", help="run only these looks k (part 2)")
    args = parser.parse_args(argv)
    options = {"garment": args.garment, "edge_length_m": args.edge_length, "imgsz": args.imgsz}
    chosen = list(range(args.looks)) if args.only is None else args.only
    if args.looks_only:
        needed = sorted({k // 2 for k in chosen if k % 2 == 0 and k // 2 < args.seeds})
        states, _ = crumpled_states(SimCell(**options), needed, args.max_repeats)
    else:
        listed = variety(SimCell(**options), args.seeds, args.max_repeats) if args.seeds else []
        states = dict(enumerate(listed))
    if args.looks:
        looks(options, states, args.looks, args.look_seed, args.only)


if __name__ == "__main__":
    main()
