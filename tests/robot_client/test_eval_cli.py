"""``sis-robot eval``'s bookkeeping against the real service on loopback: the plan, a
run interrupted and continued, identical seeds across configurations, worker processes,
the report's numbers against the service's own statistics, and the refusals. The trials
are written by ``tests/robot_client/eval_fakes.py`` (no cell); the whole evaluation on
the simulated cell is ``test_eval_sim.py``."""

from __future__ import annotations

import json

import httpx
import pytest

from robot_client import evaluation as ev
from robot_client.cli import main
from tests.robot_client.eval_fakes import fake_task, ncovs
from tests.robot_client.test_episode import SIM_CELL, LoopbackService

CONFIGS = "sis,mask-farthest,random+gt-seams"


@pytest.fixture
def service(tmp_path):
    svc = LoopbackService(tmp_path / "service")
    svc.start()
    yield svc
    svc.stop()


@pytest.fixture
def cell(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(SIM_CELL)
    return path


@pytest.fixture
def fake(monkeypatch):
    calls = []

    def run(task):
        calls.append((task["config"], task["index"], task["seed"]))
        if fake.fail_at is not None and len(calls) == fake.fail_at:
            raise KeyboardInterrupt  # the operator's Ctrl-C in the middle of a trial
        return fake_task(task)

    fake.calls, fake.fail_at = calls, None
    monkeypatch.setattr(ev, "run_task", run)
    monkeypatch.setattr(ev, "prepare", lambda *a: "garment-fake")
    return fake


def argv(service, cell, out, trials=3, *more):
    return ["eval", "--cell", str(cell), "--service", service.url, "--configs", CONFIGS,
            "--trials", str(trials), "--steps", "2", "--seed", "7", "--out", str(out), *more]  # fmt: skip


def served(service, policy):
    r = httpx.get(f"{service.url}/v1/stats/steps", params={"policy": policy})
    return {s["step"]: s for s in r.json()}


def test_an_interrupted_evaluation_continues_with_the_same_seeds(service, cell, tmp_path, fake):
    out = tmp_path / "eval"
    fake.fail_at = 5
    with pytest.raises(KeyboardInterrupt):
        main(argv(service, cell, out))
    assert len(list((out / "trials").rglob("*.json"))) == 4  # the 5th never finished
    first = list(fake.calls)
    fake.fail_at = None
    assert main(argv(service, cell, out)) == 0
    rerun = fake.calls[len(first) :]
    assert rerun[0] == first[-1]  # the interrupted trial runs again, then the rest
    assert len(rerun) == 9 - 4
    # trial i of every configuration: Randomize seed 7 + i; index by index
    order = first[:-1] + rerun
    assert order == [(c, i, 7 + i) for i in range(3) for c in CONFIGS.split(",")]
    # a larger --trials adds trials; the same --trials adds none
    assert main(argv(service, cell, out, 4)) == 0
    assert len(fake.calls) == len(order) + 1 + 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reference"] == "sis"
    for config in CONFIGS.split(","):
        stats = served(service, config)
        row = summary["configs"][config]
        assert row["trials"] == row["counted"] == 4
        for step in (1, 2):
            mean = row["ncov"][step - 1]
            assert mean["n"] == stats[step]["n"] == 4
            assert mean["mean"] == pytest.approx(stats[step]["ncov_mean"])
            assert mean["ci95"] == pytest.approx(stats[step]["ncov_ci95"])
            assert mean["mean"] == pytest.approx(
                sum(ncovs(config, 7 + i, 2)[step - 1] for i in range(4)) / 4
            )
    compare = httpx.get(f"{service.url}/v1/stats/compare",
                        params={"a": "sis", "b": "mask-farthest"}).json()  # fmt: skip
    for row in compare:
        if row["step"] <= 2:
            assert summary["welch"]["mask-farthest"]["ncov"][row["step"] - 1] == pytest.approx(
                row["p_ncov"]
            )
    assert summary["first_cssts"]["sis"] == {"shoulder–shoulder": 4}
    report = (out / "report.md").read_text()
    assert "sis-robot eval --cell" in report and "--trials 4" in report
    assert "| sis | shoulder–shoulder (4) |" in report
    assert "## Mean IoU per step" in report and "## Right-tailed Welch" in report
    for name in ("ncov.png", "iou.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = json.loads((out / "matrix-before.json").read_text())
    after = json.loads((out / "matrix-after.json").read_text())
    assert before["U"]["entries"] == []  # a fresh store
    # the 4 sis trials taught U; the baselines did not
    assert after["U"]["entries"] == after["U[sis]"]["entries"]
    assert [e["trials"] for e in after["U"]["entries"]] == [4]


def test_where_sis_does_not_win_the_report_says_so(service, cell, tmp_path, fake):
    out = tmp_path / "eval"
    # random+gt-seams as the reference: it is beaten by sis, so it beats nobody
    code = main(argv(service, cell, out, 3, "--reference", "random+gt-seams"))
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    against = {(x["against"], x["metric"], x["step"]) for x in summary["not_beaten"]}
    assert ("sis", "ncov", 1) in against and ("sis", "iou", 2) in against
    report = (out / "report.md").read_text()
    assert "- sis: **not beaten** at ncov step 1" in report


def test_worker_processes_write_the_same_results(service, tmp_path):
    tasks = [
        {"service": service.url, "config": c, "index": i, "seed": 3 + i, "steps": 2}
        for i in range(2)
        for c in ("sis", "random")
    ]
    records = []
    ev.run_processes(tasks, 2, records.append, fn=fake_task)
    assert sorted((r["config"], r["index"], r["seed"]) for r in records) == sorted(
        (t["config"], t["index"], t["seed"]) for t in tasks
    )
    for r in records:
        trial = httpx.get(f"{service.url}/v1/trials/{r['trial_id']}").json()
        assert trial["policy"] == r["config"] and trial["status"] == "closed"


def test_another_evaluation_in_the_folder_is_refused(service, cell, tmp_path, fake, capsys):
    out = tmp_path / "eval"
    assert main(argv(service, cell, out, 1)) == 0
    code = main([*argv(service, cell, out, 1)[:-2], "--out", str(out), "--steps", "3"])
    assert code == 2
    assert "steps = 2, not 3" in capsys.readouterr().err
    (out / "plan.json").write_text("{")
    assert main(argv(service, cell, out, 1)) == 2
    assert "cannot read" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--configs", "sis,greedy"], "unknown configuration 'greedy'"),
        (["--configs", "mask-random+gt-seams"], "the mask baselines use no seams"),
        (["--configs", "sis,sis"], "named twice"),
        (["--trials", "0"], "--trials must be at least 1"),
        (["--workers", "2", "--ray", "auto"], "choose one"),
        (["--reference", "sis-init"], "is not among --configs"),
    ],
)
def test_unusable_options_exit_2(tmp_path, cell, options, message, capsys):
    base = ["eval", "--cell", str(cell), "--service", "http://127.0.0.1:9", "--configs", "sis",
            "--trials", "1", "--out", str(tmp_path / "o")]  # fmt: skip
    assert main([*base, *options]) == 2
    assert message in capsys.readouterr().err


def test_a_missing_cell_config_exits_2(tmp_path, capsys):
    code = main(["eval", "--cell", str(tmp_path / "none.toml"), "--service", "http://127.0.0.1:9",
                 "--configs", "sis", "--trials", "1", "--out", str(tmp_path / "o")])  # fmt: skip
    assert code == 2 and "none.toml" in capsys.readouterr().err
