"""Whose trials teach the decision matrix (service.dmim.policies): human demonstrations
and the DMIM policies' trials change U; baseline trials (random, mask-random,
mask-farthest, +gt-seams) are stored and compared and never change it. On SQLite and
PostgreSQL."""

from __future__ import annotations

import pytest

from tests.service.helpers import run_trial, step_body

ATTRIBUTIONS = ("first_step", "every_step")


def matrix(client, **params) -> dict:
    r = client.get("/v1/decision-matrix", params=params)
    assert r.status_code == 200, r.text
    body = r.json()
    return {(e["k"], e["l"]): (e["score"], e["trials"]) for e in body["entries"]}


def views(client) -> dict:
    """U under both attributions, from the running sums and recomputed, and its last version."""
    out = {}
    for attribution in ATTRIBUTIONS:
        for recompute in (False, True):
            out[(attribution, recompute)] = matrix(
                client, attribution=attribution, recompute=str(recompute).lower()
            )
        history = client.get("/v1/decision-matrix/history", params={"attribution": attribution})
        assert history.status_code == 200, history.text
        versions = history.json()["versions"]
        out[(attribution, "history")] = (
            {(e["k"], e["l"]): (e["score"], e["trials"]) for e in versions[-1]["entries"]}
            if versions
            else {}
        )
    return out


CSSTS = [("shoulder", "shoulder"), ("solid", "dotted")]


def mask_trial(client, policy: str, ncovs: list[float]) -> dict:
    """A trial of a mask baseline: its ok steps have no CSST (no seams were used)."""
    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": policy}).json()["id"]
    for i, ncov in enumerate(ncovs, start=1):
        body = step_body(i, ncov)
        del body["csst"]
        r = client.post(f"/v1/trials/{trial_id}/steps", json=body)
        assert r.status_code == 201, r.text
    r = client.post(f"/v1/trials/{trial_id}/close", json={"flattened_early": False})
    assert r.status_code == 200, r.text
    return r.json()


def test_only_a_mask_baselines_ok_step_may_lack_its_csst(client):
    for policy in ("sis", "random", "sis+gt-seams"):
        trial_id = client.post("/v1/trials", json={"source": "robot", "policy": policy}).json()[
            "id"
        ]
        body = step_body(1, 0.5)
        del body["csst"]
        r = client.post(f"/v1/trials/{trial_id}/steps", json=body)
        assert r.status_code == 422, r.text
        assert "an ok step needs csst" in r.json()["detail"]
    body = step_body(1, 0.5, outcome="ok")
    del body["csst"], body["left"]
    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": "mask-random"}).json()[
        "id"
    ]
    r = client.post(f"/v1/trials/{trial_id}/steps", json=body)
    assert r.status_code == 422 and "an ok step needs left" in r.text


def test_baseline_trials_never_change_u(client):
    run_trial(client, [0.4, 0.6], source="human", policy="human", cssts=CSSTS)
    run_trial(client, [0.5, 0.7], policy="sis", cssts=CSSTS)
    before = views(client)
    assert before[("first_step", False)] == {("shoulder", "shoulder"): (pytest.approx(0.55), 2)}
    for policy in ("random", "sis+gt-seams", "random+gt-seams", "sis-no-seams+gt-seams",
                   "sis-ucb+gt-seams", "mask-random", "mask-farthest"):  # fmt: skip
        closed = run_trial(client, [0.95, 0.99], policy=policy, cssts=CSSTS)
        assert closed["counted"] is True and closed["in_matrix"] is False
        assert views(client) == before, policy
    for policy in ("mask-random", "mask-farthest"):  # their own steps carry no CSST
        closed = mask_trial(client, policy, [0.97, 0.98])
        assert closed["counted"] is True and closed["in_matrix"] is False
        assert views(client) == before, policy
    # stored and compared all the same
    trials = client.get("/v1/trials", params={"policy": "random"}).json()
    assert len(trials) == 1 and trials[0]["counted"] is True
    stats = client.get("/v1/stats/steps", params={"policy": "sis+gt-seams"}).json()
    assert stats[0]["n"] == 1 and stats[0]["ncov_mean"] == pytest.approx(0.95)
    compare = client.get("/v1/stats/compare", params={"a": "sis", "b": "random"}).json()
    assert compare[0]["n_a"] == 1 and compare[0]["n_b"] == 1


@pytest.mark.parametrize(
    ("source", "policy"),
    [
        ("human", "human"),
        ("human", "random"),
        ("robot", "sis"),
        ("robot", "sis-init"),
        ("robot", "sis-no-seams"),
        ("robot", "sis-ucb"),
    ],
)
def test_demonstrations_and_dmim_trials_change_u(client, source, policy):
    run_trial(client, [0.2], policy="sis")
    before = views(client)
    closed = run_trial(client, [0.8, 1.0], source=source, policy=policy, cssts=CSSTS)
    assert closed["counted"] is True and closed["in_matrix"] is True
    after = views(client)
    for attribution in ATTRIBUTIONS:
        assert after[(attribution, False)] != before[(attribution, False)]
        assert after[(attribution, False)] == after[(attribution, True)]
        assert after[(attribution, False)] == after[(attribution, "history")]
    assert after[("first_step", False)] == {("shoulder", "shoulder"): (pytest.approx(0.55), 2)}


def test_policies_filter(client):
    run_trial(client, [0.9], source="human", policy="human")
    run_trial(client, [0.5], policy="sis")
    run_trial(client, [0.1], policy="sis-no-seams")
    run_trial(client, [1.0], policy="random")
    ss = ("shoulder", "shoulder")
    assert matrix(client) == {ss: (pytest.approx(0.5), 3)}
    # policies picks the robot trials; demonstrations come with sources
    assert matrix(client, policies="sis") == {ss: (pytest.approx(0.7), 2)}
    assert matrix(client, policies="sis", sources="robot") == {ss: (pytest.approx(0.5), 1)}
    assert matrix(client, policies="sis,sis-no-seams", sources="robot") == {
        ss: (pytest.approx(0.3), 2)
    }
    for recompute in ("false", "true"):
        assert matrix(client, policies="sis-no-seams", recompute=recompute) == {
            ss: (pytest.approx(0.5), 2)
        }
    body = client.get("/v1/decision-matrix", params={"policies": "sis"}).json()
    assert body["policies"] == ["sis"]
    history = client.get("/v1/decision-matrix/history", params={"policies": "sis"}).json()
    assert history["policies"] == ["sis"]
    last = history["versions"][-1]["entries"]
    assert [(e["k"], e["l"], e["trials"]) for e in last] == [("shoulder", "shoulder", 2)]


@pytest.mark.parametrize("policies", ["random", "sis,random", "sis+gt-seams", "nope"])
def test_policies_filter_refuses_what_never_enters_u(client, policies):
    for path in ("/v1/decision-matrix", "/v1/decision-matrix/history"):
        r = client.get(path, params={"policies": policies})
        assert r.status_code == 422, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        assert "baseline trials never enter U" in r.json()["detail"]
