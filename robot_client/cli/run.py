"""``sis-robot run``: the episode loop on a cell against the service.

``sis-robot run --cell CONFIG --service URL --trials N`` builds the cell from its config
file, connects it, and runs N trials of the paper's loop (``robot_client.episode``),
printing one JSON line per trial and a summary. Exit 0 when every trial ran, 1 when the
loop had to stop (service gone longer than ``--service-wait``, no detector and no
ground truth, a refused request), 2 for a config that cannot be used.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("run", help="run trials of the episode loop")
    parser.add_argument("--cell", type=Path, required=True, help="cell config (.toml or .json)")
    parser.add_argument("--service", required=True, help="the service's base URL")
    parser.add_argument("--trials", type=int, required=True, help="number of trials")
    parser.add_argument("--api-key", help="X-API-Key for the service's writes")
    parser.add_argument(
        "--policy", default="sis", choices=("sis", "sis-no-seams", "sis-init", "random")
    )
    parser.add_argument("--garment-id", help="the registered garment (needed for ncov)")
    parser.add_argument("--outbox", type=Path, help="outbox file (default: the cell config's)")
    parser.add_argument("--seed", type=int, help="seed of the Randomize grasp choice")
    parser.add_argument(
        "--service-wait",
        type=float,
        default=600.0,
        help="seconds to wait for a service that is gone",
    )
    parser.add_argument("--timeout", type=float, default=30.0, help="per-request timeout, seconds")
    parser.add_argument(
        "--oracle-seams",
        action="store_true",
        help="send the simulated cell's ground-truth seams instead of the image (the "
        "perception upper bound; stored trials' policy gets '+gt-seams')",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from robot_client.config import CellConfigError, build_cell, load_cell_config
    from robot_client.episode import EpisodeError, EpisodeRunner
    from robot_client.outbox import Outbox, OutboxError
    from robot_client.service_client import ServiceClient, ServiceError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request drowns the progress
    if args.trials < 1:
        print("error: --trials must be at least 1", file=sys.stderr)
        return 2
    try:
        config = load_cell_config(args.cell)
        outbox = Outbox(args.outbox or config.outbox)
    except (CellConfigError, OutboxError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        cell = build_cell(config)
    except CellConfigError as exc:
        outbox.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    client = ServiceClient(args.service, api_key=args.api_key, timeout_s=args.timeout)
    runner = EpisodeRunner(
        cell,
        client,
        outbox,
        policy=args.policy,
        garment_id=args.garment_id,
        params=config.primitives,
        seed=args.seed,
        service_wait_s=args.service_wait,
    )
    if args.oracle_seams:
        if cell.ground_truth is None:
            client.close()
            outbox.close()
            print(
                "error: --oracle-seams needs a simulated cell (its ground truth)", file=sys.stderr
            )
            return 2
        runner.use_ground_truth = True
    try:
        with cell:
            results = runner.run(args.trials)
    except (EpisodeError, ServiceError, OutboxError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (OSError, RuntimeError) as exc:
        print(f"error: the cell failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        client.close()
        outbox.close()
    for result in results:
        print(
            json.dumps(
                {
                    "trial_id": result.trial_id,
                    "policy": result.policy,
                    "initial_ncov": result.initial_ncov,
                    "randomize_tries": result.randomize_tries,
                    "steps": [s.model_dump(mode="json", exclude_none=True) for s in result.steps],
                    "flattened_early": result.flattened_early,
                    "skipped": result.skipped,
                }
            )
        )
    ran = [r for r in results if r.skipped is None]
    finals = [r.final_ncov for r in ran if r.final_ncov is not None]
    summary = {
        "trials": len(results),
        "skipped": len(results) - len(ran),
        "mean_final_ncov": sum(finals) / len(finals) if finals else None,
    }
    print(json.dumps({"summary": summary}))
    return 0
