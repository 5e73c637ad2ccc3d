"""The whole evaluation on the simulated cell (a coarse mesh, a small image) against the
real service on loopback: every configuration the service serves, 2 trials each, in two
worker processes; the report's numbers are checked against the trials the service
stores. The Ray path runs one trial on a local Ray started here."""

from __future__ import annotations

import json
import math

import httpx
import pytest
from scipy import stats

from robot_client.cli import main
from tests.robot_client.test_episode import LoopbackService

# The coarsest mesh the cell takes, a quick (unvalidated) integrator and a fixed fling
# recipe: these tests check the tooling, not the fling's physics (which is calibrated
# elsewhere); Randomize from the flat shirt until ncov < 0.6.
COARSE_CELL = """
format = "sis-cell"
version = 1
name = "sim-eval"
backend = "sim"
outbox = "outbox.sqlite3"

[sim.options]
edge_length_m = 0.2
imgsz = 128
seed = 3

[sim.options.engine]
dt = 0.005
iterations = 2

[primitives.randomize]
ncov_threshold = 0.75
max_repeats = 4

[primitives.fling]
lift_height_m = 0.55
fling_height_m = 0.70
lay_down_backward_m = 0.45
"""

CONFIGS = [
    "sis+gt-seams",
    "sis-no-seams+gt-seams",
    "sis-init+gt-seams",
    "sis-ucb+gt-seams",
    "random+gt-seams",
    "mask-random",
    "mask-farthest",
]


@pytest.fixture
def service(tmp_path):
    svc = LoopbackService(tmp_path / "service")
    svc.start()
    yield svc
    svc.stop()


def values(trials, metric, steps):
    out = [[] for _ in range(steps)]
    for t in trials:
        if t["counted"]:
            for s in t["steps"]:
                out[s["index"] - 1].append(s[metric])
    return out


@pytest.mark.slow
def test_the_whole_evaluation_on_the_simulated_cell(service, tmp_path):
    cell = tmp_path / "cell.toml"
    cell.write_text(COARSE_CELL)
    out = tmp_path / "eval"
    args = ["eval", "--cell", str(cell), "--service", service.url, "--configs", ",".join(CONFIGS),
            "--trials", "2", "--steps", "2", "--out", str(out), "--workers", "2"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reference"] == "sis+gt-seams"
    # some trials were counted, so that the numbers below are compared, not vacuous
    assert sum(row["counted"] for row in summary["configs"].values()) > 0
    for config in CONFIGS:
        records = [
            json.loads((out / "trials" / config / f"{i:04d}.json").read_text()) for i in (0, 1)
        ]
        assert [r["seed"] for r in records] == [0, 1]
        # a trial whose Randomize never crumpled the coarse shirt enough is skipped: no trial
        assert all(r["trial_id"] or r["skipped"] for r in records)
        records = [r for r in records if r["trial_id"]]
        stored = [httpx.get(f"{service.url}/v1/trials/{r['trial_id']}").json() for r in records]
        assert [t["policy"] for t in stored] == [config] * len(records)
        assert {t["cell"] for t in stored} == {"sim-eval"}
        assert summary["trial_ids"][config] == [t["id"] for t in stored]
        for metric in ("ncov", "iou"):
            for step, xs in enumerate(values(stored, metric, 2), start=1):
                row = summary["configs"][config][metric][step - 1]
                assert row["n"] == len(xs)
                if xs:
                    assert row["mean"] == pytest.approx(sum(xs) / len(xs))
                if len(xs) >= 2 and len(set(xs)) > 1:
                    half = stats.t.ppf(0.975, len(xs) - 1) * stats.sem(xs)
                    assert row["ci95"] == pytest.approx([row["mean"] - half, row["mean"] + half])
        if config.startswith("mask-"):  # the mask baselines' steps carry no CSST
            assert all(s["csst"] is None for t in stored for s in t["steps"])
    reference = [httpx.get(f"{service.url}/v1/trials/{t}").json()
                 for t in summary["trial_ids"]["sis+gt-seams"]]  # fmt: skip
    for config in CONFIGS[1:]:
        other = [httpx.get(f"{service.url}/v1/trials/{t}").json()
                 for t in summary["trial_ids"][config]]  # fmt: skip
        for step, (a, b) in enumerate(
            zip(values(reference, "ncov", 2), values(other, "ncov", 2), strict=True), start=1
        ):
            p = summary["welch"][config]["ncov"][step - 1]
            if len(a) < 2 or len(b) < 2:
                assert p is None
            else:
                expected = stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue
                assert p is None if math.isnan(expected) else p == pytest.approx(expected)
    # every configuration's trial i started from the same Randomize: the same initial ncov
    initial = {c: [json.loads((out / "trials" / c / f"{i:04d}.json").read_text())["initial_ncov"]
                   for i in (0, 1)] for c in CONFIGS}  # fmt: skip
    assert all(v == pytest.approx(initial[CONFIGS[0]], abs=1e-6) for v in initial.values())
    # the matrix: the DMIM configurations on ground-truth seams are baselines too
    before = json.loads((out / "matrix-before.json").read_text())
    after = json.loads((out / "matrix-after.json").read_text())
    assert before["U"]["entries"] == after["U"]["entries"] == []
    report = (out / "report.md").read_text()
    assert "--workers 2" in report and "## Where sis+gt-seams does not beat" in report
    for name in ("ncov.png", "iou.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_the_ray_path_lands_in_the_same_service(service, tmp_path):
    import ray  # in the test extra: a missing Ray is a failure here, not a skip

    cell = tmp_path / "cell.toml"
    cell.write_text(COARSE_CELL)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        address = ray.get_runtime_context().gcs_address
        out = tmp_path / "eval"
        args = ["eval", "--cell", str(cell), "--service", service.url, "--configs",
                "mask-farthest", "--trials", "1", "--steps", "1", "--out", str(out),
                "--ray", address]  # fmt: skip
        assert main(args) == 0
    finally:
        ray.shutdown()
    record = json.loads((out / "trials" / "mask-farthest" / "0000.json").read_text())
    trial = httpx.get(f"{service.url}/v1/trials/{record['trial_id']}").json()
    assert trial["policy"] == "mask-farthest" and trial["status"] == "closed"
    assert len(trial["steps"]) == 1
