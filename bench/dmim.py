"""DMIM figures: grasp-pair selection latency, and full matrix recomputation vs the incremental update.

    .venv/bin/python bench/dmim.py [--database-url URL] [--sizes 1000,10000,100000]

Selection is timed on 10, 100 and 1000 random candidates against a fully scored matrix.
For each store size N, N closed five-step trials are bulk-written to a fresh database;
then a full recomputation of the matrix from every stored step is timed against the
incremental path (closing one more trial: its contributions added to the running sums,
plus reading u_kl back from the sums). Prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from sqlalchemy import insert
from sqlalchemy.orm import Session
from tqdm import tqdm

from service.db import migrate, store
from service.db.engine import drop_schema, make_engine
from service.db.models import MatrixSum, Step, Trial
from service.dmim import matrix as dm
from service.dmim.matrix import MatrixEntry
from service.dmim.select import Candidate, select_pair
from service.dmim.types import DM_TYPES, all_cssts


def time_selection(n: int, rng: np.random.Generator, repeats: int = 200) -> tuple[float, float]:
    matrix = [MatrixEntry(c, float(rng.uniform(0.3, 0.9)), 10) for c in all_cssts()]
    types = list(DM_TYPES)
    cands = [
        Candidate(types[int(rng.integers(6))], *rng.uniform(0, 1280, 2), "crossing", i)
        for i in range(n)
    ]
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        select_pair(cands, matrix)
        samples.append((time.perf_counter() - t0) * 1000)
    return statistics.median(samples), float(np.percentile(samples, 95))


def fill(engine, n: int, rng: np.random.Generator) -> None:
    cssts = all_cssts()
    now = datetime.now(UTC)
    sums = dm.MatrixSums()
    with Session(engine) as session:
        for start in tqdm(range(0, n, 5000), desc=f"writing {n} trials", leave=False):
            trials, steps = [], []
            for _ in range(min(5000, n - start)):
                tid = uuid.uuid4().hex
                source = "human" if rng.random() < 0.1 else "robot"
                trials.append(
                    dict(
                        id=tid,
                        source=source,
                        policy="sis",
                        cell="bench",
                        max_steps=5,
                        status="closed",
                        flattened_early=False,
                        counted=True,
                        created_at=now,
                        closed_at=now,
                    )
                )
                recs = []
                for index in range(1, 6):
                    k, l = cssts[int(rng.integers(len(cssts)))]
                    ncov = float(rng.uniform(0.2, 1.0))
                    steps.append(
                        dict(
                            trial_id=tid,
                            index=index,
                            csst_k=k,
                            csst_l=l,
                            left_x=0.0,
                            left_y=0.0,
                            right_x=1.0,
                            right_y=1.0,
                            ncov=ncov,
                            outcome="ok",
                            padded=False,
                            created_at=now,
                        )
                    )
                    recs.append(dm.StepRecord(index, (k, l), ncov))
                sums.add_all(
                    dm.contributions(dm.TrialRecord(tid, source, "bench", True, tuple(recs), "sis"))
                )
            session.execute(insert(Trial), trials)
            session.execute(insert(Step), steps)
            session.commit()
        session.execute(
            insert(MatrixSum),
            [
                dict(attribution=a, source=s, cell=c, k=k, l=l, sum_r=v.sum_r, n=v.n)
                for (a, s, c, (k, l)), v in sums.sums.items()
            ],
        )
        session.commit()


def time_store(engine, repeats: int = 5) -> tuple[float, float]:
    full, incremental = [], []
    with Session(engine) as session:
        for _ in range(repeats):
            t0 = time.perf_counter()
            store.recomputed_entries(session, "first_step")
            full.append(time.perf_counter() - t0)
        for _ in range(repeats * 4):
            trial, _ = store.create_trial(session, store.TrialInput("robot", "sis", "bench", 5))
            for index in range(1, 6):
                store.add_step(
                    session,
                    trial.id,
                    store.StepInput(
                        index, ("shoulder", "shoulder"), (0.0, 0.0), (1.0, 1.0), 0.5, None, "ok"
                    ),
                )
            session.commit()
            t0 = time.perf_counter()
            store.close_trial(session, trial.id, False)
            store.matrix_entries(session, "first_step")
            session.commit()
            incremental.append(time.perf_counter() - t0)
    return statistics.median(full) * 1000, statistics.median(incremental) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database-url", help="default: a SQLite file in a temporary folder")
    parser.add_argument("--sizes", default="1000,10000,100000")
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    print("DMIM selection latency (select_pair, 21 scored CSSTs)")
    print(f"{'candidates':>12} {'p50 ms':>10} {'p95 ms':>10}")
    for n in (10, 100, 1000):
        p50, p95 = time_selection(n, rng)
        print(f"{n:>12} {p50:>10.3f} {p95:>10.3f}")

    print(
        "\nDecision matrix: full recomputation vs incremental update (close one trial + read u_kl)"
    )
    print(f"{'trials':>10} {'full ms':>12} {'incremental ms':>15} {'ratio':>8}")
    for n in (int(s) for s in args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            url = args.database_url or f"sqlite:///{Path(tmp) / 'bench.sqlite3'}"
            schema = f"bench_{uuid.uuid4().hex[:8]}" if url.startswith("postgresql") else None
            engine = make_engine(url, schema=schema)
            migrate.upgrade(engine)
            fill(engine, n, rng)
            full_ms, inc_ms = time_store(engine)
            engine.dispose()
            if schema:
                drop_schema(url, schema)
        print(f"{n:>10} {full_ms:>12.1f} {inc_ms:>15.2f} {full_ms / inc_ms:>8.0f}x")


if __name__ == "__main__":
    main()
