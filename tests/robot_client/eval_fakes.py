"""A stand-in for ``robot_client.evaluation.run_task`` that needs no cell: it writes a
trial straight to the service, its ncovs a function of the configuration and the seed,
so that the evaluation's bookkeeping (plan, resumption, seeds, workers, the report) is
tested in seconds. Importable by name, so that spawned workers can run it too."""

from __future__ import annotations

import httpx

BASE = {"sis": 0.55, "mask-farthest": 0.35, "random": 0.30}


def ncovs(config: str, seed: int, steps: int) -> list[float]:
    base = BASE.get(config.split("+")[0], 0.4)
    return [round(min(1.0, base + 0.08 * t + 0.013 * (seed % 5)), 4) for t in range(steps)]


def fake_task(task: dict) -> dict:
    values = ncovs(task["config"], task["seed"], task["steps"])
    with httpx.Client(base_url=task["service"], timeout=30) as http:
        r = http.post("/v1/trials", json={"source": "robot", "policy": task["config"],
                                          "cell": "fake", "max_steps": task["steps"]})  # fmt: skip
        r.raise_for_status()
        trial_id = r.json()["id"]
        for index, ncov in enumerate(values, start=1):
            step = {"index": index, "csst": ["shoulder", "shoulder"], "ncov": ncov,
                    "iou": ncov / 2, "left": {"x": 1, "y": 2}, "right": {"x": 3, "y": 4}}  # fmt: skip
            http.post(f"/v1/trials/{trial_id}/steps", json=step).raise_for_status()
        http.post(
            f"/v1/trials/{trial_id}/close", json={"flattened_early": False}
        ).raise_for_status()
    return {"config": task["config"], "index": task["index"], "seed": task["seed"],
            "trial_id": trial_id, "policy": task["config"], "skipped": None,
            "initial_ncov": 0.3, "randomize_tries": 0, "final_ncov": values[-1],
            "outcomes": ["ok"] * len(values), "flattened_early": False}  # fmt: skip
