"""``sis-robot eval``: N trials of each configuration on one cell, and their report.

A configuration is a policy the service serves, named as its trials are stored: ``sis``
(SIS-Full), ``sis-no-seams`` (Ab-SI), ``sis-init`` (Ab-MI), ``sis-ucb`` (exploring DMIM),
``random`` (a random candidate pair), ``mask-random`` and ``mask-farthest`` (pairs on the
garment mask), and any seam policy with ``+gt-seams`` (the same policy on the simulated
cell's ground-truth seams: the perception upper bound). A configuration without
``+gt-seams`` uses the service's detector and stops with an error when it has none, so
that a label always says what ran.

Trial ``i`` of every configuration uses the Randomize seed ``seed + i`` on a cell built
afresh from the config file, so on the simulated cell every configuration's trial ``i``
starts from the same crumpled garment. Trials are ordered index by index (trial 0 of each
configuration, then trial 1...), the order in which ``sis`` learns from its own trials.

The output folder holds ``plan.json`` (what is evaluated), one result file per finished
trial (``trials/CONFIG/NNNN.json``, written atomically once the trial's writes were
delivered), ``matrix-before.json`` (the decision matrices at the first start) and the
report (``robot_client.eval_report``). Running the same command again continues where an
interrupted run stopped: finished trials are kept, the rest run with the same seeds; a
larger ``--trials`` adds trials. ``--workers K`` runs K trials at a time in K processes,
``--ray ADDRESS`` runs them as Ray tasks of a cluster (the optional extra ``ray``); either
way every result lands in the same service and the same folder.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from sis_contract.files import atomic_write_text

log = logging.getLogger(__name__)

SEAM_POLICIES = ("sis", "sis-no-seams", "sis-init", "sis-ucb", "random")
MASK_POLICIES = ("mask-random", "mask-farthest")
GT_SEAMS_SUFFIX = "+gt-seams"
LABELS = {
    "sis": "SIS-Full",
    "sis-no-seams": "Ab-SI",
    "sis-init": "Ab-MI",
    "sis-ucb": "SIS-UCB (exploring DMIM)",
    "random": "random candidate pair",
    "mask-random": "random pair on the mask",
    "mask-farthest": "farthest pair on the mask contour",
}
# the decision-matrix policies: their trials teach U (service.dmim.policies)
TEACHING_POLICIES = ("sis", "sis-no-seams", "sis-init", "sis-ucb")
PLAN_FORMAT = "sis-eval"


class EvalError(RuntimeError):
    """The evaluation cannot start or go on; the message says what to change."""


class PlanError(EvalError):
    """The output folder holds another evaluation, or no readable plan."""


@dataclass(frozen=True)
class Configuration:
    name: str  # the stored trials' policy label
    policy: str  # the policy sent to POST /v1/grasp
    oracle: bool  # ground-truth seams instead of the detector

    @property
    def label(self) -> str:
        text = LABELS[self.policy]
        return f"{text}, ground-truth seams" if self.oracle else text


def parse_configs(text: str) -> list[Configuration]:
    """``sis,sis-init+gt-seams,...`` as configurations; a clear ``ValueError`` otherwise."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError("--configs names no configuration")
    out: list[Configuration] = []
    for name in names:
        policy, oracle = name, False
        if name.endswith(GT_SEAMS_SUFFIX):
            policy, oracle = name[: -len(GT_SEAMS_SUFFIX)], True
        if policy in MASK_POLICIES and oracle:
            raise ValueError(f"{name!r}: the mask baselines use no seams, name {policy!r}")
        if policy not in SEAM_POLICIES + MASK_POLICIES:
            raise ValueError(
                f"unknown configuration {name!r}; use {', '.join(SEAM_POLICIES + MASK_POLICIES)}"
                f", or a seam policy with {GT_SEAMS_SUFFIX}"
            )
        if any(c.name == name for c in out):
            raise ValueError(f"configuration {name!r} is named twice")
        out.append(Configuration(name, policy, oracle))
    return out


def default_reference(configs: Iterable[Configuration]) -> str:
    """SIS-Full: ``sis`` if evaluated, else ``sis+gt-seams``; else the first configuration."""
    names = [c.name for c in configs]
    for name in ("sis", "sis" + GT_SEAMS_SUFFIX):
        if name in names:
            return name
    return names[0]


def trial_seed(seed: int, index: int) -> int:
    """The Randomize seed of trial ``index`` (the same for every configuration)."""
    return seed + index


def write_json_atomic(path: Path, data: object) -> None:
    """``data`` as sorted, indented JSON through the contract's atomic write (synced)."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def result_path(out: Path, config: str, index: int) -> Path:
    return out / "trials" / config / f"{index:04d}.json"


# --- the plan ------------------------------------------------------------------------
PLAN_KEYS = ("cell", "service", "configs", "steps", "seed")


def open_plan(out: Path, wanted: dict) -> dict:
    """The folder's plan: written at the first start; on a later start it must agree."""
    path = out / "plan.json"
    if not path.exists():
        plan = {"format": PLAN_FORMAT, "version": 1, **wanted, "garment_id": None}
        write_json_atomic(path, plan)
        return plan
    try:
        plan = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise PlanError(f"cannot read {path}: {exc}") from exc
    if not isinstance(plan, dict) or plan.get("format") != PLAN_FORMAT:
        raise PlanError(f"{path} is not an evaluation plan (format {PLAN_FORMAT!r})")
    for key in PLAN_KEYS:
        if plan.get(key) != wanted[key]:
            raise PlanError(
                f"{out} holds an evaluation with {key} = {plan.get(key)!r}, not "
                f"{wanted[key]!r}: use the same options to continue it, or another --out"
            )
    return plan


def finished(out: Path, configs: Iterable[str], trials: int) -> dict[tuple[str, int], dict]:
    """The result files present for the first ``trials`` trials of each configuration."""
    done = {}
    for config in configs:
        for index in range(trials):
            path = result_path(out, config, index)
            if path.exists():
                try:
                    done[(config, index)] = json.loads(path.read_text())
                except ValueError:  # cannot happen with atomic writes; rerun it then
                    log.warning("unreadable result %s: the trial runs again", path)
    return done


# --- one trial -----------------------------------------------------------------------
def run_task(task: dict) -> dict:
    """One trial of one configuration on a freshly built cell; its result record.

    Runs in the calling process, a worker process or a Ray worker: everything it needs
    is in ``task`` (plain data). Returns once the trial's writes are delivered.
    """
    from robot_client.config import build_cell, load_cell_config
    from robot_client.episode import EpisodeRunner
    from robot_client.outbox import Outbox
    from robot_client.service_client import ServiceClient

    config = load_cell_config(Path(task["cell"]))
    params = config.primitives.model_copy(
        update={"trial": config.primitives.trial.model_copy(update={"max_steps": task["steps"]})}
    )
    folder = task.get("outbox_dir") or tempfile.mkdtemp(prefix="sis-eval-outbox-")
    Path(folder).mkdir(parents=True, exist_ok=True)
    outbox = Outbox(Path(folder) / f"worker-{os.getpid()}.sqlite3")
    client = ServiceClient(task["service"], api_key=task.get("api_key"), timeout_s=task["timeout"])
    try:
        cell = build_cell(config)
        runner = EpisodeRunner(
            cell,
            client,
            outbox,
            policy=task["policy"],
            garment_id=task["garment_id"],
            params=params,
            seed=task["seed"],
            service_wait_s=task["service_wait"],
        )
        runner.fallback_to_ground_truth = False
        runner.compare_ground_truth = cell.ground_truth is not None
        if task["oracle"]:
            if cell.ground_truth is None:
                raise EvalError(f"{task['config']}: ground-truth seams need a simulated cell")
            runner.use_ground_truth = True
        with cell:
            result = runner.run_trial()
        runner._wait_for("delivering the outbox", lambda: None)
    finally:
        client.close()
        outbox.close()
    if result.trial_id is not None and result.policy != task["config"]:
        raise EvalError(f"{task['config']}: the trial ran as {result.policy!r}")
    return {
        "config": task["config"],
        "index": task["index"],
        "seed": task["seed"],
        "trial_id": result.trial_id,
        "policy": result.policy,
        "skipped": result.skipped,
        "initial_ncov": result.initial_ncov,
        "randomize_tries": result.randomize_tries,
        "final_ncov": result.final_ncov,
        "outcomes": [s.outcome for s in result.steps],
        "flattened_early": result.flattened_early,
        "steps": [step_record(s) for s in result.steps],
    }


def step_record(step) -> dict:
    """What a trial's result file keeps of a step: its outcome and why, the pair chosen
    and, where the cell knows its seams, the pair ground-truth seams would have given."""
    extra = step.extra or {}
    return {
        "index": step.index,
        "outcome": step.outcome,
        "detail": extra.get("detail") or extra.get("reason"),
        "csst": list(step.csst) if step.csst else None,
        "left": None if step.left is None else [round(step.left.x, 1), round(step.left.y, 1)],
        "right": None if step.right is None else [round(step.right.x, 1), round(step.right.y, 1)],
        "ncov": step.ncov,
        "gt_pair": extra.get("gt_pair"),
    }


# --- running many --------------------------------------------------------------------
def run_serial(
    tasks: list[dict], on_result: Callable[[dict], None], fn: Callable[[dict], dict] | None = None
) -> None:
    """The trials one after the other in this process (``fn``: ``run_task``)."""
    fn = fn or run_task
    for task in tasks:
        on_result(fn(task))


def run_processes(
    tasks: list[dict],
    workers: int,
    on_result: Callable[[dict], None],
    fn: Callable[[dict], dict] | None = None,
) -> None:
    """``workers`` processes (spawned: no state shared with this one), one trial each;
    ``fn`` (default ``run_task``) must be importable by name in the workers."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        pending = {pool.submit(fn or run_task, t) for t in tasks}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    on_result(future.result())
        except BaseException:
            for future in pending:
                future.cancel()
            raise


def run_ray(
    tasks: list[dict],
    address: str,
    on_result: Callable[[dict], None],
    fn: Callable[[dict], dict] | None = None,
) -> None:
    """Each trial a Ray task of one CPU on the cluster at ``address`` (``fn``: ``run_task``;
    the cluster's nodes need this package and the cell config at the same path)."""
    try:
        import ray
    except ImportError as exc:
        raise EvalError("--ray needs Ray: pip install 'sis[ray]'") from exc
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1, max_retries=0)(fn or run_task)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_result(ray.get(ref))
    except BaseException:
        for ref in pending:
            ray.cancel(ref)
        raise


# --- the matrices --------------------------------------------------------------------
def fetch_matrices(client, configs: Iterable[Configuration]) -> dict:
    """U (every teaching trial), U_init (demonstrations) and U of each teaching policy."""
    out = {"U": client.decision_matrix(), "U_init": client.decision_matrix(sources="human")}
    for c in configs:
        if c.policy in TEACHING_POLICIES and not c.oracle:
            out[f"U[{c.policy}]"] = client.decision_matrix(policies=c.policy)
    return out


def prepare(cell_path: Path, client, plan: dict, out: Path) -> str:
    """Post the cell's background and reach and register its garment once; the garment's
    id. A run that resumes against a service that does not know the plan's garment (a new
    store: the earlier trials imported with ``sis db import-trials``) posts the background
    and the reach again and registers the garment anew, and the plan keeps the new id."""
    known = plan.get("garment_id")
    if known and known in client.garment_ids():
        return known
    from robot_client.config import build_cell, load_cell_config
    from robot_client.episode import EpisodeRunner
    from robot_client.outbox import Outbox

    if known:
        log.warning(
            "the service does not know the plan's garment %s (a new store?): posting the "
            "cell's background and reach and registering its garment again",
            known,
        )
    config = load_cell_config(cell_path)
    cell = build_cell(config)
    with Outbox(out / "outbox" / "prepare.sqlite3") as outbox:
        runner = EpisodeRunner(cell, client, outbox, params=config.primitives)
        runner.ensure_background()
        runner.ensure_reach()
        garment_id = runner.ensure_garment()
    plan["garment_id"] = garment_id
    write_json_atomic(out / "plan.json", plan)
    return garment_id


def deliver_leftovers(out: Path, client) -> None:
    """Writes that a stopped run left in its worker outboxes go to the service first."""
    from robot_client.outbox import Outbox

    for path in sorted((out / "outbox").glob("*.sqlite3")):
        with Outbox(path) as outbox:
            if len(outbox):
                result = outbox.flush(client)
                if not result.complete:
                    raise EvalError(
                        f"{len(outbox)} writes of a stopped run wait in {path}: "
                        f"{result.error or 'the service refused them'}"
                    )


# --- the report ----------------------------------------------------------------------
def write_report(
    out: Path,
    client,
    configs: list[Configuration],
    trials: int,
    reference: str,
    command: str,
    about: dict,
) -> dict:
    """Fetch every finished trial from the service; write ``summary.json``, ``report.md``,
    ``ncov.png``, ``iou.png`` (when matplotlib is installed) and ``matrix-after.json``."""
    from robot_client import eval_report

    done = finished(out, [c.name for c in configs], trials)
    by_config: dict[str, list[dict]] = {}
    ids: dict[str, list[str]] = {}
    for c in configs:
        records = [done[(c.name, i)] for i in range(trials) if (c.name, i) in done]
        ids[c.name] = [r["trial_id"] for r in records if r["trial_id"]]
        # the initial ncov (after Randomize) is the robot's: what a trial failed at step 1 keeps
        by_config[c.name] = [
            {**client.get_trial(r["trial_id"]), "initial_ncov": r["initial_ncov"]}
            for r in records
            if r["trial_id"]
        ]
    summary = eval_report.evaluation_summary(
        by_config, max_steps=about["steps"], reference=reference
    )
    summary["trial_ids"] = ids
    summary["skipped"] = {
        c.name: sum(
            1 for i in range(trials) if (c.name, i) in done and done[(c.name, i)]["skipped"]
        )
        for c in configs
    }
    labels = {c.name: c.label for c in configs}
    plots: list[str] = []
    try:
        for metric in eval_report.METRICS:
            eval_report.plot_steps(summary, metric, out / f"{metric}.png", labels)
            plots.append(f"{metric}.png")
    except ImportError:
        log.warning("no plots: matplotlib is not installed (pip install 'sis[report]')")
    after = fetch_matrices(client, configs)
    write_json_atomic(out / "matrix-after.json", after)
    before_path = out / "matrix-before.json"
    before = json.loads(before_path.read_text()) if before_path.exists() else None
    text = eval_report.render_evaluation(
        summary,
        command=command,
        labels=labels,
        about=about,
        matrices_before=before,
        matrices_after=after,
        plots=plots,
    )
    write_json_atomic(out / "summary.json", summary)
    atomic_write_text(out / "report.md", text)
    return summary
