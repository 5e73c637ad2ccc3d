"""Scripted demonstrations on the simulated cell: the paper's U_init protocol (Sec. V-B-2).

For each CSST (k, l) and each of its M demonstrations:

1. a cell built afresh from the config file is Randomized (Sec. V-A-2: until ncov is
   below the threshold) and Randomized again until a pair of that CSST is visible in the
   simulator's ground truth (``SimCell.ground_truth``: the seams and crossings of the
   current view), at most ``max_randomize`` times; a CSST never seen is reported, not
   demonstrated;
2. step 1 grasps the furthest visible pair of that CSST (segment midpoints, crossing
   centres; the paper's "most distant candidate pair");
3. the remaining steps are chosen by a demonstrator who sees the same ground truth and
   grasps as the paper's demonstrators were told to: the first visible CSST in the order
   same-type crossings first (shoulder–shoulder, bottom_hem–bottom_hem,
   neck_point–neck_point), then every other CSST row by row in the matrix's type order,
   and its furthest pair; this is the service's default order for untried CSSTs
   (``service.dmim.select``);
4. the trial is stored as a ``source=human`` trial (policy ``demonstration``) of the
   cell; it stops once the garment is flattened, and the service pads it to T steps.

Every pair a demonstrator grasps is one the cell can execute (its reach,
``robot_client.reach``, the rule ``POST /v1/grasp`` keeps to): "furthest" is the furthest
executable pair, and a CSST whose pairs the cell cannot execute is not visible to it. The
pair's two points are placed on the cloth by the service, as every policy's are: they
are posted alone as the candidates of ``POST /v1/grasp`` (the ground-truth path of
``sis+gt-seams``), which moves each the gripper's half-width inside the garment; a pair
the service cannot place is passed over for the next furthest (``placed_pair``).

Under the first-step attribution each demonstration counts once, for its step-1 CSST,
with R the mean ncov over its T steps (eq. 5-6): the matrix of these trials is U_init.
Demonstration (k, l, i) uses the Randomize seed ``seed + 1000·c + i`` (c: the CSST's
place in the matrix), so a repeated command repeats the same demonstrations.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_client.reach import cell_reach
from sis_contract.reach import CellReach

log = logging.getLogger(__name__)

DM_TYPES = ("shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline")
CROSSING_TYPES = DM_TYPES[:3]
SEGMENT_TO_DM = {"solid": "solid", "dotted": "dotted", "inward": "dotted", "neckline": "neckline"}
CSSTS: tuple[tuple[str, str], ...] = tuple(
    (DM_TYPES[i], DM_TYPES[j]) for i in range(len(DM_TYPES)) for j in range(i, len(DM_TYPES))
)
DEMONSTRATOR_ORDER = tuple((t, t) for t in CROSSING_TYPES) + tuple(
    c for c in CSSTS if not (c[0] == c[1] and c[0] in CROSSING_TYPES)
)
POLICY = "demonstration"
PLACE_TRIES = 5  # pairs of a CSST, most distant first, offered to the service to place


def csst_name(csst: tuple[str, str]) -> str:
    return f"{csst[0]}-{csst[1]}"


def parse_cssts(text: str | None) -> list[tuple[str, str]]:
    """``shoulder-shoulder,solid-dotted`` (either order) as CSSTs; None: all 21."""
    if not text:
        return list(CSSTS)
    out = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        found = [c for c in CSSTS if part in (csst_name(c), f"{c[1]}-{c[0]}")]
        if not found:
            raise ValueError(
                f"unknown CSST {part!r}; write TYPE-TYPE with types {', '.join(DM_TYPES)}"
            )
        out.append(found[0])
    return out


@dataclass(frozen=True)
class Point:
    dm_type: str
    x: float
    y: float
    # the ground-truth item it stands for, in the grasp API's shapes: ("segments" or
    # "crossings", the item); None for a point the service placed
    item: tuple[str, tuple[tuple[str, object], ...]] | None = None


def ground_truth_points(ground_truth: dict) -> list[Point]:
    """Grasp candidates of the ground truth: segment midpoints and crossing centres."""
    from robot_client.episode import api_candidates

    api = api_candidates(ground_truth)
    points = [
        Point(
            SEGMENT_TO_DM[s["type"]],
            (float(s["x1"]) + float(s["x2"])) / 2,
            (float(s["y1"]) + float(s["y2"])) / 2,
            ("segments", tuple(a.items())),
        )
        for s, a in zip(ground_truth.get("segments", []), api["segments"], strict=True)
        if s.get("type") in SEGMENT_TO_DM
    ]
    points += [
        Point(c["type"], float(c["x"]), float(c["y"]), ("crossings", tuple(a.items())))
        for c, a in zip(ground_truth.get("crossings", []), api["crossings"], strict=True)
        if c.get("type") in CROSSING_TYPES
    ]
    return points


def ranked_pairs(
    points: list[Point], csst: tuple[str, str], reach: CellReach | None = None
) -> list[tuple[Point, Point]]:
    """The pairs of that CSST (two distinct points; given ``reach``, those the cell can
    execute), most distant first; each ordered left to right by (x, y)."""
    a = [p for p in points if p.dm_type == csst[0]]
    b = [p for p in points if p.dm_type == csst[1]]
    scored: list[tuple[float, int, tuple[Point, Point]]] = []
    for i, p in enumerate(a):
        for j, q in enumerate(b):
            if csst[0] == csst[1] and j <= i:
                continue
            if reach is not None and not reach.executable([(p.x, p.y)], [(q.x, q.y)])[0, 0]:
                continue
            d = (p.x - q.x) ** 2 + (p.y - q.y) ** 2
            scored.append((-d, len(scored), (p, q) if (p.x, p.y) <= (q.x, q.y) else (q, p)))
    scored.sort(key=lambda t: (t[0], t[1]))
    return [pair for _, _, pair in scored]


def furthest_pair(
    points: list[Point], csst: tuple[str, str], reach: CellReach | None = None
) -> tuple[Point, Point] | None:
    """The most distant pair of that CSST (``ranked_pairs``); None when not visible."""
    pairs = ranked_pairs(points, csst, reach)
    return pairs[0] if pairs else None


Placer = Callable[[tuple[Point, Point]], "tuple[Point, Point] | None"]


def demonstrator_choice(
    points: list[Point], reach: CellReach | None = None, place: Placer | None = None
) -> tuple[tuple[str, str], Point, Point] | None:
    """The demonstrator's grasp after step 1 (module docstring, 3.); given ``place``
    (``placed_pair``), the first of the CSST's pairs, most distant first, that it places."""
    for csst in DEMONSTRATOR_ORDER:
        pair = first_placed(ranked_pairs(points, csst, reach), place)
        if pair is not None:
            return csst, pair[0], pair[1]
    return None


def first_placed(
    pairs: list[tuple[Point, Point]], place: Placer | None, tries: int = PLACE_TRIES
) -> tuple[Point, Point] | None:
    """The first pair ``place`` places, of the ``tries`` most distant (no ``place``: the
    first pair as it is)."""
    if place is None:
        return pairs[0] if pairs else None
    for pair in pairs[:tries]:
        placed = place(pair)
        if placed is not None:
            return placed
    return None


def placed_pair(
    client, image: np.ndarray, cell: str, garment_id: str | None, pair: tuple[Point, Point]
) -> tuple[Point, Point] | None:
    """The pair as ``POST /v1/grasp`` places it on the image's cloth, the two points
    posted alone as its candidates (they make the one CSST present); None when the service
    finds no executable placement of them (``no-candidate-pair``)."""
    from robot_client.service_client import NO_CANDIDATE_PAIR_PROBLEM, ServiceRejected

    given: dict[str, list[dict]] = {"segments": [], "crossings": []}
    for p in pair:
        if p.item is None:
            raise ValueError("a placed pair needs the ground-truth items of its points")
        given[p.item[0]].append(dict(p.item[1]))
    try:
        answer = client.grasp(image, "sis", cell, garment_id, candidates=given)
    except ServiceRejected as exc:
        if exc.problem_type != NO_CANDIDATE_PAIR_PROBLEM:
            raise
        return None
    types = {p.dm_type for p in pair}
    if set(answer.csst) != types:
        raise RuntimeError(f"POST /v1/grasp placed the pair as {answer.csst}, not {sorted(types)}")
    left = Point(answer.csst[0], answer.left.x, answer.left.y)
    right = Point(answer.csst[1], answer.right.x, answer.right.y)
    return left, right


def demonstration_seed(seed: int, csst: tuple[str, str], index: int) -> int:
    return seed + 1000 * CSSTS.index(csst) + index


class Unseen(RuntimeError):
    """No Randomize within the limit showed a pair of the CSST."""


def demonstrate(task: dict) -> dict:
    """One demonstration (module docstring) on a freshly built cell; its result record."""
    from robot_client.config import build_cell, load_cell_config
    from robot_client.episode import EpisodeRunner, RandomizeFailed
    from robot_client.outbox import Outbox
    from robot_client.service_client import (
        PixelPoint,
        ServiceClient,
        StepRecord,
        TrialClose,
        TrialCreate,
    )

    csst: tuple[str, str] = (task["csst"][0], task["csst"][1])
    config = load_cell_config(Path(task["cell"]))
    trial_params = config.primitives.trial.model_copy(update={"max_steps": task["steps"]})
    params = config.primitives.model_copy(update={"trial": trial_params})
    record = {"csst": list(csst), "index": task["index"], "seed": task["seed"], "trial_id": None}
    client = ServiceClient(task["service"], api_key=task.get("api_key"), timeout_s=task["timeout"])
    outbox_path = Path(task["outbox"])
    if task.get("outbox_per_process"):  # one SQLite outbox per worker process
        outbox_path = outbox_path.with_name(f"{outbox_path.stem}-{os.getpid()}.sqlite3")
    outbox = Outbox(outbox_path)
    try:
        cell = build_cell(config)
        ground_truth = cell.ground_truth
        if ground_truth is None:
            raise ValueError("scripted demonstrations need the simulated cell's ground truth")
        runner = EpisodeRunner(
            cell, client, outbox, garment_id=task["garment_id"], params=params, seed=task["seed"]
        )
        reach = cell_reach(cell)
        with cell:

            def place(pair: tuple[Point, Point]) -> tuple[Point, Point] | None:
                return placed_pair(client, image, cell.name, task["garment_id"], pair)

            def visible() -> tuple[Point, Point] | None:
                points = ground_truth_points(ground_truth())
                return first_placed(ranked_pairs(points, csst, reach), place)

            try:
                image, ncov, _ = runner.randomize()
                pair = visible()
                tries = 0
                while pair is None:
                    if tries >= task["max_randomize"]:
                        raise Unseen(f"not visible after {tries} further Randomize")
                    mask = client.garment_mask(image, cell.name)
                    ys, xs = np.nonzero(mask)
                    pick = int(runner.rng.integers(len(xs)))
                    cell.randomize((float(xs[pick]), float(ys[pick])))
                    tries += 1
                    image, ncov, _ = runner.randomize()  # under the threshold again
                    pair = visible()
            except (Unseen, RandomizeFailed) as exc:
                record["unseen"] = str(exc)
                return record
            record["randomize_until_visible"] = tries
            trial_id = outbox.create_trial(
                TrialCreate(source="human", policy=POLICY, cell=cell.name,
                            garment_id=task["garment_id"], max_steps=task["steps"])
            )  # fmt: skip
            record["trial_id"] = trial_id
            flattened_early = False
            choice: tuple[tuple[str, str], Point, Point] | None = (csst, pair[0], pair[1])
            ncovs: list[float] = []
            for index in range(1, task["steps"] + 1):
                if choice is None:
                    outbox.post_step(
                        trial_id, StepRecord(index=index, ncov=ncov, outcome="no_candidates")
                    )
                    break
                kind, p, q = choice
                outcome = cell.grasp_and_fling((p.x, p.y), (q.x, q.y))
                image = cell.capture()
                coverage, ncov = runner._measure(image)
                ncovs.append(ncov)
                outbox.post_step(
                    trial_id,
                    StepRecord(index=index, csst=kind, left=PixelPoint(x=p.x, y=p.y),
                               right=PixelPoint(x=q.x, y=q.y),
                               ncov=ncov, iou=coverage.iou, outcome=outcome.outcome,
                               extra={"demonstrator": "scripted, ground truth"}),
                )  # fmt: skip
                if not outcome.ok:
                    break
                if ncov >= params.trial.flattened_ncov:
                    flattened_early = index < task["steps"]
                    break
                choice = demonstrator_choice(ground_truth_points(ground_truth()), reach, place)
            outbox.close_trial(trial_id, TrialClose(flattened_early=flattened_early))
            runner._wait_for("delivering the outbox", lambda: None)
            record["ncovs"] = ncovs
            return record
    finally:
        client.close()
        outbox.close()
