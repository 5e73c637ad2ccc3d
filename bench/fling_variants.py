"""One variant of the simulated Grasp&Fling's physics against fixed start states.

The calibration's instrument (docs/sim.md, "Calibrating the fling"): start states are made
once per seed with the cell's default world (Randomize, at most ``--max-repeats`` drops,
the seed's generator) and kept in ``--states`` (an .npz, reused by every later variant,
so that all variants start from exactly the same vertex positions); a variant is a set of
``--set GROUP.NAME=VALUE`` overrides (``bench/grasp_choice.py``'s: ``engine.*`` for
``PbdParams``, ``fling.*`` for ``FlingParams``, ``world.*`` for ``SimWorldConfig``) applied
to a fresh world, which then runs each grasp choice of ``bench/grasp_choice.py`` from each
start state for ``--steps`` Grasp&Flings. Prints one JSON line: the settings, ncov per
choice, seed and step, the means and the CPU seconds spent.

    nice -n 15 .venv/bin/python bench/fling_variants.py --seeds 100 101 102 103 104 105 \\
        --edge-length 0.07 --choices shoulders,one_sleeve --set fling.lift_height_m=0.55
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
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


def start_states(
    kind: str,
    edge: float,
    seeds: list[int],
    path: Path,
    max_repeats: int,
    log,
    settings: dict | None = None,
) -> dict[str, np.ndarray]:
    """The Randomize state of every seed, from ``path`` where it is there, else made (by the
    default world with ``settings`` over it) and added."""
    states = dict(np.load(path)) if path.exists() else {}
    missing = [s for s in seeds if str(s) not in states]
    if missing:
        world = grasp_choice.make_world(kind, edge, settings=settings)
        for seed in missing:
            world.reset_flat()
            result = SimCell.around(world).crumple(
                RandomizeParams(max_repeats=max_repeats), rng=np.random.default_rng(seed)
            )
            states[str(seed)] = world.positions
            np.savez(path, **states)
            print(
                f"start state {seed}: ncov {result.ncov:.3f} after {result.repeats} drops",
                file=log,
                flush=True,
            )
    return states


def run_variant(
    kind: str,
    edge: float,
    seeds: list[int],
    choices: list[str],
    settings: dict,
    states: dict[str, np.ndarray],
    steps: int = 1,
) -> dict:
    world = grasp_choice.make_world(kind, edge, settings=settings)
    out: dict[str, list[list[float]]] = {c: [] for c in choices}
    cpu = time.process_time()
    for seed in seeds:
        for k, choice in enumerate(choices):
            grasp_choice._restore(world, states[str(seed)])
            rng = np.random.default_rng([seed, k])
            world.rng = np.random.default_rng([seed, k, 1])
            values = []
            for _ in range(steps):
                grasp_choice._fling(world, choice, rng)
                values.append(round(world.ncov(), 3))
            out[choice].append(values)
    means = {
        c: [round(float(np.mean([v[i] for v in out[c]])), 3) for i in range(steps)] for c in choices
    }
    return {
        "garment": kind,
        "edge": edge,
        "seeds": seeds,
        "settings": settings,
        "ncov": out,
        "means": means,
        "cpu_s": round(time.process_time() - cpu, 1),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--edge-length", type=float, default=0.07)
    parser.add_argument("--choices", default="shoulders,one_sleeve")
    parser.add_argument("--steps", type=int, default=1)
    parser.add_argument("--max-repeats", type=int, default=3, help="Randomize drops at most")
    parser.add_argument("--states", type=Path, default=None, help="start-state cache (.npz)")
    parser.add_argument("--set", action="append", default=[], metavar="GROUP.NAME=VALUE")
    parser.add_argument(
        "--state-set",
        action="append",
        default=[],
        metavar="GROUP.NAME=VALUE",
        help="overrides for the world that makes missing start states",
    )
    args = parser.parse_args(argv)
    choices = [c for c in args.choices.split(",") if c]
    unknown = set(choices) - set(grasp_choice.CHOICES)
    if unknown:
        parser.error(f"unknown choices in --choices: {', '.join(sorted(unknown))}")
    if args.steps < 1 or args.max_repeats < 1:
        parser.error("--steps and --max-repeats must be at least 1")
    try:
        settings = grasp_choice.parse_settings(args.set)
        state_settings = grasp_choice.parse_settings(args.state_set)
    except ValueError as err:
        parser.error(str(err))
    path = args.states or Path(f"/tmp/fling-states-{args.garment}-{args.edge_length}.npz")
    states = start_states(
        args.garment,
        args.edge_length,
        args.seeds,
        path,
        args.max_repeats,
        sys.stderr,
        state_settings,
    )
    print(
        json.dumps(
            run_variant(
                args.garment, args.edge_length, args.seeds, choices, settings, states, args.steps
            )
        )
    )


if __name__ == "__main__":
    main()
