"""Property: over random sets of trials, the incrementally kept decision matrix equals a
full recomputation from the stored steps, and both equal a plain reimplementation of
eq. (5)-(6) written here, for both attributions and for the sources and policies filters.
Only human demonstrations and the DMIM policies' robot trials enter; baselines never do."""

from __future__ import annotations

from collections import defaultdict

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import delete
from sqlalchemy.orm import Session

from service.db import migrate, store
from service.db.models import MatrixSum, MatrixVersion, Step, Trial

TYPES = ["shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline", "inward"]
ORDER = ["shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline"]

step_st = st.fixed_dictionaries(
    {
        "csst": st.tuples(st.sampled_from(TYPES), st.sampled_from(TYPES)),
        "ncov": st.floats(0.0, 1.2, allow_nan=False),
        "outcome": st.sampled_from(
            ["ok"] * 8 + ["grasp_failure", "motion_failure", "release_failure"]
        ),
    }
)
trial_st = st.fixed_dictionaries(
    {
        "source": st.sampled_from(["human", "robot"]),
        "policy": st.sampled_from(["sis", "sis-init", "sis-no-seams", "random", "sis+gt-seams"]),
        "cell": st.sampled_from(["a", "b"]),
        "max_steps": st.integers(1, 5),
        "steps": st.lists(step_st, min_size=0, max_size=5),
        "close": st.sampled_from([True, True, True, False]),
        "flattened_early": st.booleans(),
    }
)


def canon(a: str, b: str) -> tuple[str, str]:
    a = "dotted" if a == "inward" else a
    b = "dotted" if b == "inward" else b
    return (a, b) if ORDER.index(a) <= ORDER.index(b) else (b, a)


def stored_steps(spec: dict) -> list[dict]:
    """The steps as the store will hold them: cut to max_steps, padded if flattened early."""
    steps = spec["steps"][: spec["max_steps"]]
    if spec["close"] and spec["flattened_early"] and steps:
        steps = steps + [
            {"csst": None, "ncov": steps[-1]["ncov"], "outcome": "ok", "padded": True}
        ] * (spec["max_steps"] - len(steps))
    return steps


DMIM = {"sis", "sis-init", "sis-no-seams"}


def plain_matrix(
    specs: list[dict], attribution: str, sources: set[str], policies: set[str] = DMIM
) -> dict:
    """u_kl = 1/M Σ R (eq. 5), R = 1/T Σ ncov (eq. 6), written out with loops."""
    rs = defaultdict(list)
    for spec in specs:
        steps = stored_steps(spec)
        if not spec["close"] or not steps or spec["source"] not in sources:
            continue
        if spec["source"] == "robot" and spec["policy"] not in policies:
            continue
        if any(s["outcome"] != "ok" for s in steps):
            continue
        if attribution == "first_step":
            rs[canon(*steps[0]["csst"])].append(sum(s["ncov"] for s in steps) / len(steps))
        else:
            for i, s in enumerate(steps):
                if s.get("padded"):
                    continue
                tail = steps[i:]
                rs[canon(*s["csst"])].append(sum(t["ncov"] for t in tail) / len(tail))
    return {k: (sum(v) / len(v), len(v)) for k, v in rs.items()}


def as_dict(entries) -> dict:
    return {e.csst: (e.score, e.trials) for e in entries}


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert a[key][1] == b[key][1], key
        assert a[key][0] == pytest.approx(b[key][0], abs=1e-9), key


@pytest.fixture
def engine(backend):
    engine = backend.engine()
    migrate.upgrade(engine)
    yield engine
    engine.dispose()


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(specs=st.lists(trial_st, min_size=0, max_size=12))
def test_incremental_equals_recomputation_and_plain_equations(engine, specs):
    with Session(engine) as session:
        for table in (Step, MatrixVersion, MatrixSum, Trial):
            session.execute(delete(table))
        session.commit()
        for spec in specs:
            trial, _ = store.create_trial(
                session,
                store.TrialInput(
                    source=spec["source"],
                    policy=spec["policy"],
                    cell=spec["cell"],
                    max_steps=spec["max_steps"],
                ),
            )
            for index, s in enumerate(spec["steps"][: spec["max_steps"]], start=1):
                store.add_step(
                    session,
                    trial.id,
                    store.StepInput(
                        index,
                        canon(*s["csst"]),
                        (1.0, 2.0),
                        (3.0, 4.0),
                        s["ncov"],
                        None,
                        s["outcome"],
                    ),
                )
            if spec["close"]:
                if spec["flattened_early"] and not spec["steps"]:
                    continue  # the store refuses this (tested in the API tests)
                store.close_trial(session, trial.id, spec["flattened_early"])
            session.commit()
        for attribution in ("first_step", "every_step"):
            for sources in ({"human", "robot"}, {"human"}, {"robot"}):
                kept = as_dict(store.matrix_entries(session, attribution, sources))
                full = as_dict(store.recomputed_entries(session, attribution, sources))
                plain = plain_matrix(specs, attribution, sources)
                assert_same(kept, full)
                assert_same(kept, plain)
            for policies in ({"sis"}, {"sis-init", "sis-no-seams"}):
                kept = as_dict(store.matrix_entries(session, attribution, None, None, policies))
                full = as_dict(store.recomputed_entries(session, attribution, None, None, policies))
                plain = plain_matrix(specs, attribution, {"human", "robot"}, policies)
                assert_same(kept, full)
                assert_same(kept, plain)
                replayed = store.matrix_history(session, attribution, None, None, policies)
                if replayed:
                    assert_same(as_dict(replayed[-1].entries), plain)
        closed = sum(
            1 for s in specs if s["close"] and not (s["flattened_early"] and not s["steps"])
        )
        history = store.matrix_history(session)
        assert len(history) == closed  # one version per close
        if history:
            assert as_dict(history[-1].entries) == as_dict(store.matrix_entries(session))
