"""CPU seconds of one simulated Grasp&Fling with settle, the cell before and after calibration.

For each seed a one-drop Randomize of the default T-shirt (the calibrated cell, the seed's
generator) gives the start state; the cell of commit 0e44a20 (``bench/grasp_choice.py
--physics before``) and today's cell each run one Grasp&Fling from the top layer at the
two shoulder crossings from that same state. Prints one JSON line per run: CPU seconds
(``time.process_time``, so other work on the machine counts less than in wall time, but
a busy machine's shared cores still slow it), wall seconds, simulated seconds, ncov, and
whether the garment settled. Run it with one BLAS thread:

    OMP_NUM_THREADS=1 nice -n 15 .venv/bin/python bench/fling_cost.py --seeds 0 1
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

from robot_client.params import RandomizeParams
from robot_client.sim.cell import SimCell

_GC = importlib.util.spec_from_file_location(
    "grasp_choice", Path(__file__).with_name("grasp_choice.py")
)
grasp_choice = importlib.util.module_from_spec(_GC)
_GC.loader.exec_module(grasp_choice)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--edge-length", type=float, default=0.04)
    parser.add_argument(
        "--physics",
        nargs="+",
        choices=("before", "current"),
        default=["before", "current"],
        help="which cells to run (the start state always comes from today's)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="GROUP.NAME=VALUE",
        help="override a parameter of the cells run, as in bench/grasp_choice.py "
        "(e.g. engine.collision_margin=1.0)",
    )
    args = parser.parse_args(argv)
    settings = grasp_choice.parse_settings(args.set)
    worlds = {
        physics: grasp_choice.make_world(args.garment, args.edge_length, physics, settings)
        for physics in args.physics
    }
    starts = worlds.get("current") or grasp_choice.make_world(args.garment, args.edge_length)
    for seed in args.seeds:
        starts.reset_flat()
        SimCell.around(starts).crumple(RandomizeParams(max_repeats=1), np.random.default_rng(seed))
        state = starts.positions
        for physics, world in worlds.items():
            grasp_choice._restore(world, state)
            world.rng = np.random.default_rng(seed)
            a, b = (
                world.positions[v, :2] for v in grasp_choice._crossing_vertices(world, "shoulder")
            )
            sim, cpu, wall = world.time_s, time.process_time(), time.perf_counter()
            result = SimCell.around(world).fling(a, b)
            print(
                json.dumps(
                    {
                        "physics": physics,
                        "seed": seed,
                        "cpu_s": round(time.process_time() - cpu, 2),
                        "wall_s": round(time.perf_counter() - wall, 2),
                        "simulated_s": round(world.time_s - sim, 2),
                        "ncov": round(result.ncov, 3),
                        "settled": result.settled,
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
