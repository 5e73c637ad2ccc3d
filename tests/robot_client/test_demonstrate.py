"""Scripted demonstrations (robot_client.demonstrate, ``sis-robot demonstrate``): the
pair rules on hand-made ground truth, and the command on the simulated cell against the
real service, then the shipped-prior path: ``sis db export-trials`` into a models folder
and a fresh service that imports it at start."""

from __future__ import annotations

import json

import httpx
import pytest

from robot_client import demonstrate as demo
from robot_client.cli import main
from tests.robot_client.test_episode import LoopbackService
from tests.robot_client.test_eval_sim import COARSE_CELL

GROUND_TRUTH = {
    "segments": [
        {"type": "inward", "x1": 0, "y1": 0, "x2": 10, "y2": 0},
        {"type": "solid", "x1": 50, "y1": 50, "x2": 50, "y2": 70},
        {"type": "solid", "x1": 0, "y1": 90, "x2": 0, "y2": 110},
    ],
    "crossings": [
        {"type": "bottom_hem", "x": 10, "y": 100},
        {"type": "bottom_hem", "x": 90, "y": 100},
        {"type": "neck_point", "x": 40, "y": 5},
        {"type": "zipper", "x": 1, "y": 1},  # not a matrix type: ignored
    ],
}


def test_ground_truth_points_are_midpoints_and_centres_inward_as_dotted():
    points = demo.ground_truth_points(GROUND_TRUTH)
    assert [(p.dm_type, p.x, p.y) for p in points] == [
        ("dotted", 5.0, 0.0), ("solid", 50.0, 60.0), ("solid", 0.0, 100.0),
        ("bottom_hem", 10.0, 100.0), ("bottom_hem", 90.0, 100.0), ("neck_point", 40.0, 5.0),
    ]  # fmt: skip


def test_the_furthest_pair_of_a_csst_and_none_when_it_is_not_visible():
    points = demo.ground_truth_points(GROUND_TRUTH)
    p, q = demo.furthest_pair(points, ("bottom_hem", "solid"))
    assert ((p.x, p.y), (q.x, q.y)) == ((0.0, 100.0), (90.0, 100.0))
    assert demo.furthest_pair(points, ("neck_point", "neck_point")) is None  # one only
    assert demo.furthest_pair(points, ("shoulder", "solid")) is None


def test_the_demonstrator_takes_same_type_crossings_first():
    points = demo.ground_truth_points(GROUND_TRUTH)
    csst, p, q = demo.demonstrator_choice(points)
    assert csst == ("bottom_hem", "bottom_hem") and (p.x, q.x) == (10.0, 90.0)
    assert demo.demonstrator_choice(points[:1]) is None
    assert demo.DEMONSTRATOR_ORDER[:3] == (
        ("shoulder", "shoulder"), ("bottom_hem", "bottom_hem"), ("neck_point", "neck_point"),
    )  # fmt: skip
    assert sorted(demo.DEMONSTRATOR_ORDER) == sorted(demo.CSSTS) and len(demo.CSSTS) == 21


def test_csst_names_and_their_errors():
    assert demo.parse_cssts("shoulder-shoulder, dotted-solid") == [
        ("shoulder", "shoulder"), ("solid", "dotted"),
    ]  # fmt: skip
    assert len(demo.parse_cssts(None)) == 21
    with pytest.raises(ValueError, match="unknown CSST 'collar-solid'"):
        demo.parse_cssts("collar-solid")


def test_demonstrate_refuses_unusable_options(tmp_path, capsys):
    real = tmp_path / "real.toml"
    real.write_text('backend = "denso"\n')
    base = ["demonstrate", "--service", "http://127.0.0.1:9", "--out", str(tmp_path / "o")]
    assert main([*base, "--cell", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err
    sim = tmp_path / "sim.toml"
    sim.write_text(COARSE_CELL)
    assert main([*base, "--cell", str(sim), "--per-csst", "0"]) == 2
    assert "--per-csst must be at least 1" in capsys.readouterr().err
    assert main([*base, "--cell", str(sim), "--cssts", "collar-solid"]) == 2
    assert "unknown CSST" in capsys.readouterr().err
    assert main([*base, "--cell", str(sim), "--workers", "0"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err


@pytest.mark.slow
def test_demonstrations_on_the_simulated_cell_become_the_prior_of_a_fresh_store(tmp_path):
    service = LoopbackService(tmp_path / "service")
    service.start()
    cell = tmp_path / "cell.toml"
    cell.write_text(COARSE_CELL.replace('name = "sim-eval"', 'name = "sim"'))
    out = tmp_path / "demo"
    # seed 5: a start whose two hem corners the coarse cell can reach (on others, e.g. 4
    # and 6, a corner lies where the right arm's approach leaves its workspace, the step
    # is a motion failure and the demonstration, ended early, is not counted in U_init)
    try:
        code = main(["demonstrate", "--cell", str(cell), "--service", service.url,
                     "--per-csst", "1", "--steps", "2", "--cssts", "bottom_hem-bottom_hem",
                     "--out", str(out), "--seed", "5", "--workers", "2"])  # fmt: skip
        assert code == 0
        card = json.loads((out / "card.json").read_text())
        trials = httpx.get(f"{service.url}/v1/trials", params={"source": "human"}).json()
        u_init = httpx.get(f"{service.url}/v1/decision-matrix", params={"sources": "human"}).json()[
            "entries"
        ]
    finally:
        service.stop()
    assert card["seed"] == 5 and "--per-csst 1" in card["command"]
    [row] = card["cssts"]
    assert (row["k"], row["l"]) == ("bottom_hem", "bottom_hem")
    if row["unseen"]:  # the pair never showed within the Randomize limit: nothing stored
        assert trials == [] and row["demonstrations"] == 0
        pytest.fail("the coarse cell never showed two bottom hems; pick a seed that does")
    [trial] = trials
    assert trial["cell"] == "sim" and trial["policy"] == "demonstration"
    assert trial["steps"][0]["csst"] == ["bottom_hem", "bottom_hem"]
    assert len(trial["steps"]) == 2  # padded to T once flattened early
    # the demonstration taught U_init; the card has its score and count
    [entry] = u_init
    assert (entry["k"], entry["l"], entry["trials"]) == ("bottom_hem", "bottom_hem", 1)
    assert row["score"] == pytest.approx(entry["score"]) and row["trials"] == 1
    # the shipped-prior path: export, then a fresh store imports it at start
    from service.cli import main as sis_main

    prior = tmp_path / "models" / "decision_matrix"
    prior.mkdir(parents=True)
    url = f"sqlite:///{tmp_path / 'service' / 'sis.sqlite3'}"
    assert sis_main(["db", "export-trials", str(prior / "trials.json"), "--source", "human",
                     "--cell", "sim", "--database-url", url]) == 0  # fmt: skip
    fresh = LoopbackService(tmp_path / "fresh", matrix_prior="decision_matrix")
    fresh.settings = fresh.settings.model_copy(update={"models_dir": tmp_path / "models"})
    fresh.start()
    try:
        imported = httpx.get(f"{fresh.url}/v1/decision-matrix", params={"sources": "human"}).json()[
            "entries"
        ]
    finally:
        fresh.stop()
    assert imported == u_init


def test_the_demonstrator_keeps_to_the_cells_reach():
    from sis_contract.reach import CellReach

    points = demo.ground_truth_points(GROUND_TRUTH)
    # one table metre per 100 px, y against the image's: the right arm reaches no further
    # than x 0.8 m (80 px), so the hem at (90, 100) is out of reach
    reach = CellReach(
        image_to_table=[[0.01, 0, 0], [0, -0.01, 2.0], [0, 0, 1]],
        left_region=[(-1, -1), (2, -1), (2, 3), (-1, 3)],
        right_region=[(-1, -1), (0.8, -1), (0.8, 3), (-1, 3)],
        min_separation_m=0.05,
        fling_direction=(0, 1),
        fling_width_m=0.5,
        fling_depth_m=5.0,
    )
    p, q = demo.furthest_pair(points, ("bottom_hem", "solid"), reach)
    assert (q.x, q.y) != (90.0, 100.0) and max(p.x, q.x) <= 80
    csst, p, q = demo.demonstrator_choice(points, reach)
    assert csst != ("bottom_hem", "bottom_hem")  # its only pair reaches the hem at 90 px


class PlacingService:
    """A stand-in for ``POST /v1/grasp`` with given candidates: refuses the pairs whose
    points it is told to, places the others 5 px to the right, and records what it got."""

    def __init__(self, refuse_x: set[float]):
        self.refuse_x = refuse_x
        self.posted: list[dict] = []

    def grasp(self, image, policy, cell, garment_id, candidates=None):
        from robot_client.service_client import GraspDecision, ServiceRejected

        self.posted.append(candidates)
        points = [((s["x1"] + s["x2"]) / 2, (s["y1"] + s["y2"]) / 2, s["type"])
                  for s in candidates["segments"]]  # fmt: skip
        points += [(c["x"], c["y"], c["type"]) for c in candidates["crossings"]]
        if any(x in self.refuse_x for x, _, _ in points):
            raise ServiceRejected(
                "no candidate pair", 422, {"type": "https://sis.invalid/problems/no-candidate-pair"}
            )
        (lx, ly, lt), (rx, ry, rt) = sorted(points)
        dm = {"inward": "dotted"}
        return GraspDecision(
            left={"x": lx + 5, "y": ly}, right={"x": rx + 5, "y": ry},
            csst=sorted([dm.get(lt, lt), dm.get(rt, rt)]), score=None, trials=0,
            policy=policy, matrix_version=0, candidates={}, timing_ms={},
        )  # fmt: skip


def test_the_service_places_the_pair_and_a_refused_pair_gives_way_to_the_next():
    points = demo.ground_truth_points(GROUND_TRUTH)
    service = PlacingService(refuse_x={90.0})

    def place(pair):
        return demo.placed_pair(service, None, "sim", None, pair)

    # bottom_hem-bottom_hem's one pair is refused, neck_point-neck_point is not visible:
    # bottom_hem-neck_point, whose most distant pair is refused too, its next is taken
    csst, p, q = demo.demonstrator_choice(points, None, place)
    assert csst == ("bottom_hem", "neck_point")
    assert {(p.x, p.y), (q.x, q.y)} == {(15.0, 100.0), (45.0, 5.0)}
    assert all(len(c["segments"]) + len(c["crossings"]) == 2 for c in service.posted)
    assert service.posted[0]["crossings"] == [
        {"type": "bottom_hem", "x": 10, "y": 100},
        {"type": "bottom_hem", "x": 90, "y": 100},
    ]
    # of a CSST's pairs, the most distant placed one: bottom_hem-solid without (90, 100)
    pair = demo.first_placed(demo.ranked_pairs(points, ("bottom_hem", "solid")), place)
    assert pair is not None and {(pair[0].x, pair[0].y), (pair[1].x, pair[1].y)} == {
        (15.0, 100.0),
        (55.0, 60.0),
    }
    assert demo.first_placed(demo.ranked_pairs(points, ("bottom_hem", "bottom_hem")), place) is None


def test_a_service_error_other_than_no_pair_is_not_taken_for_an_unplaceable_pair():
    from robot_client.service_client import ServiceRejected

    class Refusing:
        def grasp(self, *args, **kwargs):
            raise ServiceRejected("bad request", 422, {"type": "x/invalid-request"})

    pair = demo.furthest_pair(demo.ground_truth_points(GROUND_TRUTH), ("shoulder", "solid"))
    assert pair is None
    pair = demo.furthest_pair(demo.ground_truth_points(GROUND_TRUTH), ("bottom_hem", "solid"))
    with pytest.raises(ServiceRejected, match="bad request"):
        demo.placed_pair(Refusing(), None, "sim", None, pair)
