"""Which grasp pair flattens the simulated garment: ncov after Grasp&Fling per grasp choice.

For every seed the garment is randomized once (Randomize until ncov < 0.4, the paper's
start state); every grasp choice then starts from that same state. Each choice picks two
grasp points from the ground truth of the current state, the cell's Grasp&Fling
(``robot_client.cell.Cell`` on the simulated devices, ``SimCell.fling``) runs there, and
the true ncov after it is recorded; ``step3`` repeats the choice from the state it
left, three Grasp&Flings in all.

Choices:
- ``shoulders``: the top layer at the table positions of the two shoulder crossings, as a
  gripper pinching from above grasps them (``SimWorld.grasp``);
- ``shoulder_vertices``: the two shoulder crossing vertices themselves, through any
  fabric over them (``SimCell.fling(vertices=...)``, ``SimWorld.grasp_vertex``);
- ``bottom_hem``: the top layer at the two bottom-hem corners;
- ``random``: the top layer at two points drawn uniformly from the garment's area seen
  from above (``SimWorld.random_garment_point``);
- ``contour_farthest``: the top layer at the two most distant points of the garment's
  outline seen from above (the convex hull's diameter);
- ``one_sleeve``: the top layer at the two corners of one cuff (a tank top, without
  sleeves, at the two ends of one armhole edge), moved apart to the grippers' minimum
  separation when they lie closer (``SimCell.graspable``).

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

from robot_client.params import FlingParams, PrimitiveParams, RandomizeParams
from robot_client.sim.cell import SimCell
from robot_client.sim.engine import PbdParams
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
    """One Grasp&Fling of the cell (``SimCell.fling``) with the pair of ``choice`` on the
    current state; its outcome."""
    sim = SimCell.around(world)
    x = world.positions
    if choice == "shoulder_vertices":
        a, b = _crossing_vertices(world, "shoulder")
        return sim.fling(vertices=(a, b)).outcome
    if choice == "shoulders":
        a, b = (x[v, :2] for v in _crossing_vertices(world, "shoulder"))
    elif choice == "bottom_hem":
        a, b = (x[v, :2] for v in _crossing_vertices(world, "bottom_hem"))
    elif choice == "one_sleeve":
        a, b = sim.graspable(*(x[v, :2] for v in cuff_corners(world.mesh)))
    elif choice == "random":
        a, b = world.random_garment_point(rng), world.random_garment_point(rng)
    elif choice == "contour_farthest":
        a, b = _farthest_on_outline(world)
    else:
        raise ValueError(f"unknown grasp choice {choice!r}; one of {', '.join(CHOICES)}")
    return sim.fling(a, b).outcome


def _start_state(world: SimWorld, seed: int, max_repeats: int | None = None) -> np.ndarray:
    world.reset_flat()
    params = world.config.primitives.randomize
    if max_repeats is not None:
        params = params.model_copy(update={"max_repeats": max_repeats})
    SimCell.around(world).crumple(params, rng=np.random.default_rng(seed))
    return world.positions


def _restore(world: SimWorld, positions: np.ndarray) -> None:
    for side in ("left", "right"):
        world.release(side)
    world.engine.set_state(positions)


# The simulated cell as it was at commit 0e44a20, before its start states had variety and
# before the fling was calibrated: Randomize from one height and point, no turn, clean
# releases and exact grasps; lifts at 0.5 m/s, the stretch at 0.55 m, 0.25 m behind the
# table centre, the stroke's top at 0.70 m and a lay-down 0.45 m back in 0.9 s.
BEFORE_FLING = {
    "lift_height_m": 0.55,
    "fling_height_m": 0.70,
    "lay_down_backward_m": 0.45,
    "lay_down_duration_s": 0.9,
}
BEFORE = SimWorldConfig(
    randomize_height_spread_m=0.0,
    randomize_release_spread_m=0.0,
    randomize_twist=False,
    release_noise_m_s=0.0,
    grasp_noise_m=0.0,
    fling_start_back_m=0.25,
    skip_settled_idle=False,
    primitives=PrimitiveParams(
        fling=FlingParams(**BEFORE_FLING), randomize=RandomizeParams(lift_speed_m_s=0.5)
    ),
)


SETTINGS = {
    "engine": PbdParams,
    "fling": FlingParams,
    "randomize": RandomizeParams,
    "world": SimWorldConfig,
}


def parse_settings(items: list[str]) -> dict[str, dict]:
    """``GROUP.NAME=VALUE`` strings into ``{GROUP: {NAME: VALUE}}``, checked against the models.

    ``engine`` is ``PbdParams``, ``fling`` the cell's ``FlingParams``, ``randomize`` its
    ``RandomizeParams`` (whose lift speed is also Grasp&Fling's), ``world``
    ``SimWorldConfig``; a value is read as JSON (a number, ``true``, a list).
    """
    out: dict[str, dict] = {group: {} for group in SETTINGS}
    for item in items:
        key, sep, raw = item.partition("=")
        group, dot, name = key.partition(".")
        if not sep or not dot or group not in SETTINGS:
            raise ValueError(
                f"a setting is GROUP.NAME=VALUE with GROUP one of {', '.join(SETTINGS)}, got {item!r}"
            )
        if name not in SETTINGS[group].model_fields:
            raise ValueError(f"{SETTINGS[group].__name__} has no field {name!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError as err:
            raise ValueError(f"the value of {key} is not JSON: {raw!r}") from err
        out[group][name] = value
    for group, values in out.items():
        SETTINGS[group](**values)  # a value out of range is an error here, not mid-run
    return out


def make_world(kind: str, edge: float, physics: str = "current", settings=None) -> SimWorld:
    """The world of the bench: the cell's defaults, ``BEFORE`` for ``physics="before"``,
    with ``settings`` (``parse_settings``) applied over them."""
    settings = settings or {}
    config = BEFORE if physics == "before" else SimWorldConfig()
    config = config.model_copy(update=settings.get("world", {}))
    fling = config.primitives.fling.model_copy(update=settings.get("fling", {}))
    randomize = config.primitives.randomize.model_copy(update=settings.get("randomize", {}))
    config = config.model_copy(
        update={
            "primitives": config.primitives.model_copy(
                update={"fling": fling, "randomize": randomize}
            )
        }
    )
    config = SimWorldConfig(**config.model_dump())  # validated as a whole
    engine = PbdParams(**settings.get("engine", {}))
    spec = GarmentSpec.for_kind(kind, edge_length_m=edge)
    return SimWorld.from_spec(spec, seed=0, engine_params=engine, config=config)


def run(
    kind: str,
    seeds: list[int],
    step3: tuple[str, ...],
    edge: float,
    log,
    physics: str = "current",
    settings: dict | None = None,
    choices: tuple[str, ...] = CHOICES,
    max_repeats: int | None = None,
) -> dict:
    world = make_world(kind, edge, physics, settings)
    result = {name: {"step1": [], "step3": []} for name in choices}
    for seed in seeds:
        start = time.perf_counter()
        state = _start_state(world, seed, max_repeats)
        start_ncov = world.ncov()
        line = [f"seed {seed}: start {start_ncov:.2f}"]
        for name in choices:
            k = CHOICES.index(name)  # the same draws for a choice whatever else runs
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
    ref = data["choices"].get("shoulders", {"step1": [], "step3": []})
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
        help="'before': the cell of commit 0e44a20 (no start-state variety, no grasp and "
        "release noise, the fling before its calibration)",
    )
    parser.add_argument(
        "--choices",
        default="all",
        help="the grasp choices to run (comma-separated, or 'all')",
    )
    parser.add_argument(
        "--max-repeats",
        type=int,
        default=None,
        help="Randomize drops at most (default: the cell's 10; a coarse mesh seldom "
        "crumples below ncov 0.4)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="GROUP.NAME=VALUE",
        help="override one parameter: engine.* (PbdParams), fling.* (FlingParams), "
        "randomize.* (RandomizeParams), world.* (SimWorldConfig); repeatable",
    )
    args = parser.parse_args(argv)
    choices = CHOICES if args.choices == "all" else tuple(s for s in args.choices.split(",") if s)
    step3 = CHOICES if args.step3 == "all" else tuple(s for s in args.step3.split(",") if s)
    for flag, names in (("--choices", choices), ("--step3", step3)):
        unknown = set(names) - set(CHOICES)
        if unknown:
            parser.error(f"unknown choices in {flag}: {', '.join(sorted(unknown))}")
    if args.max_repeats is not None and args.max_repeats < 1:
        parser.error("--max-repeats must be at least 1")
    try:
        settings = parse_settings(args.set)
    except ValueError as err:
        parser.error(str(err))
    data = run(
        args.garment,
        args.seeds,
        tuple(s for s in step3 if s in choices),
        args.edge_length,
        sys.stderr,
        args.physics,
        settings,
        choices,
        args.max_repeats,
    )
    data["settings"] = settings
    if args.json:
        print(json.dumps(data))
        print(table(data), file=sys.stderr)
    else:
        print(table(data))


if __name__ == "__main__":
    main()
