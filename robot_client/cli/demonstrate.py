"""``sis-robot demonstrate``: scripted demonstrations on the simulated cell (U_init).

``sis-robot demonstrate --cell CONFIG --service URL --per-csst 10 --steps 5 --out DIR``
runs the paper's demonstration protocol (``robot_client.demonstrate``) for every CSST (or
those of ``--cssts``) under one progress bar, stores the trials as ``source=human`` trials
of the cell, and writes ``DIR/card.json``: the command, the seed, and per CSST the
demonstrations stored, those whose pair never showed, and the resulting u_kl and M_kl.
One result file per demonstration in ``DIR/demonstrations/`` makes the same command
continue an interrupted run; ``--workers K`` runs K demonstrations at a time, each in its
own process with its own cell and outbox. The trials become the shipped prior with
``sis db export-trials DIR/trials.json --source human --cell NAME`` (docs/evaluation.md).
Exit 0 when every demonstration ran, 1 when the loop had to stop, 2 for unusable options.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from robot_client.cli.options import (
    add_cell_and_service,
    command_line,
    configure_logging,
    require_at_least,
)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "demonstrate",
        help="scripted demonstrations on the simulated cell (the U_init prior)",
    )
    add_cell_and_service(
        parser, cell_help="a simulated cell's config", timeout_s=60.0, service_wait=False
    )
    parser.add_argument("--per-csst", type=int, default=10, help="demonstrations per CSST (M)")
    parser.add_argument("--steps", type=int, default=5, help="steps per demonstration (T)")
    parser.add_argument("--out", type=Path, required=True, help="folder for results and card.json")
    parser.add_argument("--seed", type=int, default=0, help="base of the Randomize seeds")
    parser.add_argument("--cssts", help="comma-separated TYPE-TYPE (default: all 21)")
    parser.add_argument(
        "--max-randomize",
        type=int,
        default=20,
        help="further Randomize tries for a pair of the CSST to show before it counts as unseen",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="demonstrations at a time, each in its own process (a cell each)",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    from robot_client import demonstrate as demo
    from robot_client import evaluation as ev
    from robot_client.config import CellConfigError, load_cell_config
    from robot_client.episode import EpisodeError
    from robot_client.outbox import OutboxError
    from robot_client.service_client import ServiceClient, ServiceError

    configure_logging()
    try:
        cssts = demo.parse_cssts(args.cssts)
        require_at_least(
            ("--per-csst", args.per_csst, 1),
            ("--steps", args.steps, 1),
            ("--max-randomize", args.max_randomize, 1),
            ("--workers", args.workers, 1),
        )
        config = load_cell_config(args.cell)
        if config.backend != "sim":
            raise ValueError(
                f"{args.cell}: scripted demonstrations need a simulated cell (backend sim)"
            )
    except (ValueError, CellConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    cell_path = str(args.cell.resolve())
    wanted = {
        "cell": cell_path,
        "service": args.service.rstrip("/"),
        "configs": [demo.POLICY],
        "steps": args.steps,
        "seed": args.seed,
    }
    client = ServiceClient(args.service, api_key=args.api_key, timeout_s=args.timeout)
    records: dict[str, list[dict]] = {demo.csst_name(c): [] for c in cssts}
    try:
        plan = ev.open_plan(out, wanted)
        ev.deliver_leftovers(out, client)
        garment_id = ev.prepare(args.cell, client, plan, out)
        tasks = []
        for csst in cssts:
            for index in range(args.per_csst):
                path = out / "demonstrations" / demo.csst_name(csst) / f"{index:04d}.json"
                if path.exists():
                    records[demo.csst_name(csst)].append(json.loads(path.read_text()))
                    continue
                tasks.append((path, {
                    "cell": cell_path, "service": wanted["service"], "api_key": args.api_key,
                    "timeout": args.timeout, "csst": list(csst), "index": index,
                    "seed": demo.demonstration_seed(args.seed, csst, index), "steps": args.steps,
                    "garment_id": garment_id, "max_randomize": args.max_randomize,
                    "outbox": str((out / "outbox" / "demonstrate.sqlite3").resolve()),
                    "outbox_per_process": args.workers > 1,
                }))  # fmt: skip
        total = len(cssts) * args.per_csst
        with (
            logging_redirect_tqdm(),
            tqdm(
                total=total, initial=total - len(tasks), desc="demonstrations", unit="trial"
            ) as bar,
        ):

            def finished(record: dict) -> None:
                name = demo.csst_name(tuple(record["csst"]))
                path = out / "demonstrations" / name / f"{record['index']:04d}.json"
                ev.write_json_atomic(path, record)
                records[name].append(record)
                bar.update(1)
                bar.set_postfix(csst=name)

            if args.workers == 1:
                ev.run_serial([task for _, task in tasks], finished, demo.demonstrate)
            else:
                ev.run_processes(
                    [task for _, task in tasks], args.workers, finished, demo.demonstrate
                )
        matrix = client.decision_matrix(sources="human", cell=config.name)
    except ev.PlanError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (ev.EvalError, EpisodeError, ServiceError, OutboxError) as exc:
        print(
            f"error: {exc} (finished demonstrations are kept: run the command again)",
            file=sys.stderr,
        )
        return 1
    except (OSError, RuntimeError) as exc:
        print(
            f"error: {type(exc).__name__}: {exc} (finished demonstrations are kept)",
            file=sys.stderr,
        )
        return 1
    finally:
        client.close()
    scores = {(e["k"], e["l"]): e for e in matrix["entries"]}
    card = {
        "what": "U_init: scripted demonstrations on the simulated cell (paper, Sec. V-B-2)",
        "command": command_line(args),
        "export_command": f"sis db export-trials trials.json --source human --cell {config.name}",
        "cell": config.name,
        "seed": args.seed,
        "per_csst": args.per_csst,
        "steps": args.steps,
        "matrix_version": matrix["version"],
        "cssts": [
            {
                "k": c[0],
                "l": c[1],
                "demonstrations": sum(1 for r in records[demo.csst_name(c)] if r.get("trial_id")),
                "unseen": sum(1 for r in records[demo.csst_name(c)] if r.get("unseen")),
                "score": scores[c]["score"] if c in scores else None,
                "trials": scores[c]["trials"] if c in scores else 0,
            }
            for c in cssts
        ],
    }
    ev.write_json_atomic(out / "card.json", card)
    print(f"card: {out / 'card.json'}")
    return 0
