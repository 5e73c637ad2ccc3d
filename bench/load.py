"""Load on the service: K simulated robots against real `sis serve` processes on 127.0.0.1.

Each robot runs trials as a cell does: create a trial (client-chosen id), then per step
``POST /v1/grasp`` (JSON candidates), ``POST /v1/trials/ID/steps``, and every other step
the step's camera image; it closes the trial with the close sent twice at once (a retried
close). A prober asks ``/healthz`` of every process every 0.2 s. After each run, an audit:
every acknowledged step stored once with its body, every acknowledged close closed and
counted once (one matrix version per trial), the running matrix equal to its
recomputation on both attributions, and ``sis db verify-matrix`` exit 0.

    nice -n 15 .venv/bin/python bench/load.py                      # SQLite, then 2 x PostgreSQL
    nice -n 15 .venv/bin/python bench/load.py --backend sqlite --k 8,16 --seconds 10
    nice -n 15 .venv/bin/python bench/load.py --backend sqlite --kill 5 --k 8

``--kill N`` kills the (one) server with SIGKILL N times during the run and restarts it;
robots retry what was not acknowledged, and the audit runs at the end. Prints figures;
asserts nothing. PostgreSQL is the local server (``SIS_TEST_POSTGRES_URL``, default
postgresql://postgres@127.0.0.1:5432/test), in a fresh schema dropped afterwards.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

POSTGRES_URL = os.environ.get("SIS_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
SEGMENT_TYPES = ("solid", "dotted", "neckline")
CROSSING_TYPES = ("shoulder", "bottom_hem", "neck_point")
REQUEST_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def small_png(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)).save(buffer, "PNG")
    return buffer.getvalue()


# --- servers ---------------------------------------------------------------------------------


@dataclass
class Server:
    port: int
    env: dict
    args: list[str]
    log: Path
    root: Path = ROOT
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(self.port), *self.args],
            env=self.env,
            cwd=self.root,
            stdout=self.log.open("a"),
            stderr=subprocess.STDOUT,
        )

    def wait_ready(self, timeout: float = 300.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: see {self.log}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server on {self.port} not ready after {timeout} s")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def make_servers(backend: str, workdir: Path, root: Path) -> tuple[list[Server], str, str | None]:
    # JSON candidates only: no detector is loaded (the load is on the store and DMIM)
    env = {
        **os.environ,
        "OMP_WAIT_POLICY": "PASSIVE",
        "SIS_SLE_MODEL": "",
        "SIS_SCD1_MODEL": "",
        "SIS_SCD2_MODEL": "",
    }
    if backend == "sqlite":
        data = workdir / "data"
        url = f"sqlite:///{data / 'sis.sqlite3'}"
        servers = [
            Server(free_port(), env, ["--data-dir", str(data)], workdir / "server-0.log", root)
        ]
        return servers, url, None
    schema = f"sis_load_{uuid.uuid4().hex[:10]}"
    servers = [
        Server(
            free_port(),
            env,
            [
                "--data-dir",
                str(workdir / f"data-{i}"),
                "--database-url",
                POSTGRES_URL,
                "--database-schema",
                schema,
            ],
            workdir / f"server-{i}.log",
            root,
        )
        for i in range(2)
    ]
    return servers, POSTGRES_URL, schema


# --- robots ------------------------------------------------------------------------------------


@dataclass
class Record:
    latencies: dict = field(default_factory=lambda: defaultdict(list))
    statuses: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(int)))
    errors: dict = field(default_factory=lambda: defaultdict(int))
    steps: dict = field(default_factory=dict)  # (trial, index) -> body acknowledged
    closed: set = field(default_factory=set)
    health: list = field(default_factory=list)
    health_errors: int = 0


async def call(client, rec: Record, label: str, method: str, url: str, **kwargs):
    """One request; None when no reply came (time-out, refused, reset)."""
    t0 = time.perf_counter()
    try:
        r = await client.request(method, url, timeout=REQUEST_TIMEOUT_S, **kwargs)
    except httpx.TimeoutException:
        rec.errors[f"{label}: time-out"] += 1
        return None
    except httpx.TransportError as exc:
        rec.errors[f"{label}: {type(exc).__name__}"] += 1
        return None
    rec.latencies[label].append(time.perf_counter() - t0)
    rec.statuses[label][r.status_code] += 1
    return r


async def until_answered(client, rec, label, method, url, deadline, retry, **kwargs):
    """Send, and resend after a transport error or a 503 while ``retry`` (the kill runs)."""
    while True:
        r = await call(client, rec, label, method, url, **kwargs)
        if r is not None and not (retry and r.status_code == 503):
            return r
        if not retry or time.monotonic() > deadline + 120:
            return r
        await asyncio.sleep(0.2)


async def robot(n: int, clients: list, rec: Record, deadline: float, retry: bool, png: bytes):
    rng = random.Random(n)
    client = clients[n % len(clients)]
    while time.monotonic() < deadline:
        trial_id = f"load-{n}-{uuid.uuid4().hex[:20]}"
        body = {"id": trial_id, "source": "robot", "policy": "sis", "cell": f"cell-{n % 4}"}
        r = await until_answered(
            client, rec, "POST /v1/trials", "POST", "/v1/trials", deadline, retry, json=body
        )
        if r is None or r.status_code not in (200, 201):
            continue
        steps = rng.randint(1, 5)
        ncov = 0.2
        for index in range(1, steps + 1):
            candidates = {
                "segments": [
                    {
                        "type": rng.choice(SEGMENT_TYPES),
                        "x1": rng.uniform(0, 600),
                        "y1": rng.uniform(0, 400),
                        "x2": rng.uniform(0, 600),
                        "y2": rng.uniform(0, 400),
                    }
                    for _ in range(rng.randint(2, 12))
                ],
                "crossings": [
                    {"type": rng.choice(CROSSING_TYPES), "x": rng.uniform(0, 600), "y": 5.0}
                    for _ in range(rng.randint(0, 6))
                ],
            }
            g = await until_answered(
                client,
                rec,
                "POST /v1/grasp",
                "POST",
                "/v1/grasp",
                deadline,
                retry,
                json={"candidates": candidates},
            )
            if g is None or g.status_code != 200:
                break
            decision = g.json()
            ncov = min(1.0, ncov + rng.uniform(0.0, 0.2))
            step = {
                "index": index,
                "csst": decision["csst"],
                "left": decision["left"],
                "right": decision["right"],
                "ncov": round(ncov, 4),
                "iou": round(ncov * 0.8, 4),
                "extra": {"score": decision["score"], "robot": n},
            }
            s = await until_answered(
                client,
                rec,
                "POST /v1/trials/{id}/steps",
                "POST",
                f"/v1/trials/{trial_id}/steps",
                deadline,
                retry,
                json=step,
            )
            if s is None or s.status_code not in (200, 201):
                break
            rec.steps[(trial_id, index)] = step
            if index % 2 == 1:
                await until_answered(
                    client,
                    rec,
                    "POST /v1/trials/{id}/steps/{i}/images",
                    "POST",
                    f"/v1/trials/{trial_id}/steps/{index}/images",
                    deadline,
                    retry,
                    files={"image": ("step.png", png, "image/png")},
                )
        else:
            flattened = steps < 5 and rng.random() < 0.5
            closes = await asyncio.gather(
                *(
                    until_answered(
                        client,
                        rec,
                        "POST /v1/trials/{id}/close",
                        "POST",
                        f"/v1/trials/{trial_id}/close",
                        deadline,
                        retry,
                        json={"flattened_early": flattened},
                    )
                    for _ in range(2)
                )
            )
            if any(c is not None and c.status_code == 200 for c in closes):
                rec.closed.add(trial_id)
        if rng.random() < 0.1:
            await call(client, rec, "GET /v1/decision-matrix", "GET", "/v1/decision-matrix")


async def prober(clients: list, rec: Record, deadline: float) -> None:
    while time.monotonic() < deadline:
        for client in clients:
            t0 = time.perf_counter()
            try:
                r = await client.get("/healthz", timeout=REQUEST_TIMEOUT_S)
                if r.status_code == 200:
                    rec.health.append(time.perf_counter() - t0)
                else:
                    rec.health_errors += 1
            except httpx.TransportError:
                rec.health_errors += 1
        await asyncio.sleep(0.2)


async def killer(server: Server, kills: int, seconds: float, log: list) -> None:
    for i in range(kills):
        await asyncio.sleep(seconds / (kills + 1))
        server.kill9()
        log.append(time.monotonic())
        server.start()
        await asyncio.to_thread(server.wait_ready)
        print(f"    kill -9 #{i + 1}: restarted", flush=True)


async def run_load(servers, k: int, seconds: float, kills: int) -> tuple[Record, float]:
    rec = Record()
    png = small_png(k)
    # clients made before the clock starts (each builds an SSL context: slow, and it blocks)
    # idle connections closed before the server's keep-alive (5 s) would close them under us
    limits = httpx.Limits(
        max_connections=k + 4, max_keepalive_connections=k + 4, keepalive_expiry=4.0
    )
    clients = [httpx.AsyncClient(base_url=s.url, limits=limits) for s in servers]
    probes = [httpx.AsyncClient(base_url=s.url) for s in servers]
    start = time.monotonic()
    deadline = start + seconds
    tasks = [robot(n, clients, rec, deadline, kills > 0, png) for n in range(k)]
    tasks.append(prober(probes, rec, deadline))
    kill_log: list = []
    if kills:
        tasks.append(killer(servers[0], kills, seconds, kill_log))
    try:
        await asyncio.gather(*tasks)
    finally:
        for c in clients + probes:
            await c.aclose()
    return rec, time.monotonic() - start


# --- audit -----------------------------------------------------------------------------------


def _entries_equal(a: list[dict], b: list[dict]) -> bool:
    key = lambda e: (e["k"], e["l"])  # noqa: E731
    a, b = sorted(a, key=key), sorted(b, key=key)
    return [(key(e), e["trials"]) for e in a] == [(key(e), e["trials"]) for e in b] and all(
        math.isclose(x["score"], y["score"], rel_tol=1e-9, abs_tol=1e-12)
        for x, y in zip(a, b, strict=True)
    )


def audit(rec: Record, url: str, db_url: str, schema: str | None, data_dir: Path | None) -> dict:
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from service.db.engine import make_engine
    from service.db.models import MatrixVersion, Step

    lost = changed = duplicated = not_closed = 0
    by_trial = defaultdict(dict)
    for (trial_id, index), body in rec.steps.items():
        by_trial[trial_id][index] = body
    engine = make_engine(db_url, schema=schema)
    with Session(engine) as session:
        rows = session.execute(
            select(Step.trial_id, Step.index, Step.ncov, func.count())
            .where(Step.padded.is_(False))
            .group_by(Step.trial_id, Step.index, Step.ncov)
        ).all()
        versions = dict(
            session.execute(
                select(MatrixVersion.trial_id, func.count()).group_by(MatrixVersion.trial_id)
            ).all()
        )
    engine.dispose()
    stored = defaultdict(list)
    for trial_id, index, ncov, count in rows:
        stored[(trial_id, index)].append((ncov, count))
    for key, body in rec.steps.items():
        found = stored.get(key, [])
        if not found:
            lost += 1
        elif sum(c for _, c in found) > 1:
            duplicated += 1
        elif found[0][0] != body["ncov"]:
            changed += 1
    closed_twice = sum(1 for t in rec.closed if versions.get(t, 0) > 1)
    not_closed = sum(1 for t in rec.closed if versions.get(t, 0) == 0)
    matrix_ok = True
    with httpx.Client(base_url=url, timeout=120) as client:
        for attribution in ("first_step", "every_step"):
            running = client.get(f"/v1/decision-matrix?attribution={attribution}").json()
            full = client.get(
                f"/v1/decision-matrix?attribution={attribution}&recompute=true"
            ).json()
            matrix_ok &= _entries_equal(running["entries"], full["entries"])
    args = [sys.executable, "-m", "service.cli", "db", "verify-matrix", "--database-url", db_url]
    if schema:
        args += ["--database-schema", schema]
    if data_dir is not None:
        args += ["--data-dir", str(data_dir)]
    verify = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
    return {
        "acknowledged_steps": len(rec.steps),
        "lost": lost,
        "duplicated": duplicated,
        "changed": changed,
        "closed": len(rec.closed),
        "closed_twice": closed_twice,
        "close_lost": not_closed,
        "matrix_equals_recomputation": matrix_ok,
        "verify_matrix_exit": verify.returncode,
        **({"verify_matrix_said": verify.stderr[-600:]} if verify.returncode else {}),
    }


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1000 if values else float("nan")


def report(backend: str, k: int, rec: Record, elapsed: float, result: dict) -> dict:
    total = sum(len(v) for v in rec.latencies.values())
    five = sum(n for st in rec.statuses.values() for code, n in st.items() if code >= 500)
    other4 = {
        label: {c: n for c, n in st.items() if 400 <= c < 500}
        for label, st in rec.statuses.items()
        if any(400 <= c < 500 for c in st)
    }
    slowest = max((max(v) for v in rec.latencies.values() if v), default=0.0)
    print(
        f"\n{backend}  K={k}: {total / elapsed:.0f} req/s over {elapsed:.1f} s, {total} answered, "
        f"5xx {five}, no reply {sum(rec.errors.values())}, slowest {slowest:.2f} s"
    )
    for label in sorted(rec.latencies):
        v = rec.latencies[label]
        print(f"  {label:42s} n={len(v):6d}  p50 {pct(v, 50):7.1f} ms  p99 {pct(v, 99):7.1f} ms")
    print(
        f"  {'GET /healthz':42s} n={len(rec.health):6d}  p50 {pct(rec.health, 50):7.1f} ms  "
        f"p99 {pct(rec.health, 99):7.1f} ms  max {pct(rec.health, 100):7.1f} ms  "
        f"failed {rec.health_errors}"
    )
    if other4:
        print(f"  4xx: {json.dumps(other4)}")
    if rec.errors:
        print(f"  no reply: {dict(rec.errors)}")
    print(f"  audit: {json.dumps(result)}")
    return {
        "backend": backend,
        "k": k,
        "req_per_s": round(total / elapsed, 1),
        "answered": total,
        "5xx": five,
        "no_reply": sum(rec.errors.values()),
        "slowest_s": round(slowest, 3),
        "healthz_max_ms": round(pct(rec.health, 100), 1),
        "healthz_p99_ms": round(pct(rec.health, 99), 1),
        "p50_ms": {label: round(pct(v, 50), 1) for label, v in rec.latencies.items()},
        "p99_ms": {label: round(pct(v, 99), 1) for label, v in rec.latencies.items()},
        "audit": result,
    }


def run_backend(
    backend: str, ks: list[int], seconds: float, kills: int, root: Path = ROOT
) -> list[dict]:
    out = []
    with tempfile.TemporaryDirectory(prefix=f"sis-load-{backend}-") as tmp:
        workdir = Path(tmp)
        servers, db_url, schema = make_servers(backend, workdir, root)
        data_dir = workdir / "data" if backend == "sqlite" else None
        try:
            # one after the other: the first migrates; the test of starting together is elsewhere
            for s in servers:
                s.start()
                s.wait_ready()
            for k in ks:
                print(f"{backend}: K={k} for {seconds:g} s ...", flush=True)
                rec, elapsed = asyncio.run(run_load(servers, k, seconds, kills))
                result = audit(rec, servers[0].url, db_url, schema, data_dir)
                out.append(report(backend, k, rec, elapsed, result))
        finally:
            for s in servers:
                s.stop()
            if schema:
                from service.db.engine import drop_schema

                drop_schema(db_url, schema)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    parser.add_argument("--k", default="8,16,32,64", help="robots per run, comma-separated")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each run")
    parser.add_argument("--kill", type=int, default=0, help="kill -9 the server N times per run")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    parser.add_argument(
        "--service-root",
        type=Path,
        default=ROOT,
        help="run the servers from this source tree (e.g. an older commit's, for a baseline)",
    )
    args = parser.parse_args()
    ks = [int(k) for k in args.k.split(",")]
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    if args.kill and backends != ["sqlite"]:
        parser.error("--kill runs against the one SQLite process: use --backend sqlite")
    results = []
    for backend in backends:
        results += run_backend(backend, ks, args.seconds, args.kill, args.service_root.resolve())
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
