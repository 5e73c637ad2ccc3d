"""Does placing the grasp points on sure cloth cost a simulated fling anything?

``/v1/grasp`` moves a chosen point onto the cells where the garment head is at least
``SIS_GRASP_PLACE_THRESHOLD`` sure of cloth (0.99 by default; docs/perception.md). That
takes the pairs off the power strip on the real photos, and moves the points on simulated
images about twice as far from the detected seam feature. This bench measures what that
does to the fling: for each seed, a Randomize of the simulated cell's garment, its camera
frame posted to ``/v1/grasp`` of two services with the shipped models, one per placement
threshold (``--thresholds``), and a Grasp&Fling from each answer out of the same start
state, with the same draws. Prints one line a seed and the mean ncov per threshold, with
the paired t-test's two-sided p of each against the first. ``--scd2 A B ...`` compares SCD2
model folders instead (one service each, the default placement), the first the reference.

    OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python bench/placement_fling.py --seeds 0 1 2 3
    OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python bench/placement_fling.py --seeds 0 1 2 3 \\
        --scd2 models/scd2 /tmp/scd2-other-threshold
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import stats

from robot_client.params import RandomizeParams
from robot_client.sim.cell import SimCell

_GC = importlib.util.spec_from_file_location(
    "grasp_choice", Path(__file__).with_name("grasp_choice.py")
)
grasp_choice = importlib.util.module_from_spec(_GC)
_GC.loader.exec_module(grasp_choice)


def png(image: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.99, 0.95])
    parser.add_argument(
        "--scd2", nargs="+", default=None, help="compare these SCD2 model folders instead"
    )
    args = parser.parse_args(argv)
    variants: dict[str, dict] = (
        {f"scd2 {folder}": {"scd2_model": str(Path(folder).resolve())} for folder in args.scd2}
        if args.scd2
        else {f"place threshold {t}": {"grasp_place_threshold": t} for t in args.thresholds}
    )

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings

    sim = SimCell(garment=args.garment)
    world = sim.world
    results: dict[str, list[float]] = {name: [] for name in variants}
    with ExitStack() as stack:
        clients = {}
        for name, overrides in variants.items():
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            settings = Settings(data_dir=folder, **overrides)
            clients[name] = stack.enter_context(TestClient(create_app(settings)))
        for seed in args.seeds:
            start = time.perf_counter()
            world.reset_flat()
            sim.crumple(RandomizeParams(), np.random.default_rng(seed))
            image = sim.cell.capture()
            state, start_ncov = world.positions, world.ncov()
            line = [f"seed {seed}: start {start_ncov:.2f}"]
            for t, client in clients.items():
                r = client.post(
                    "/v1/grasp", files={"image": ("frame.png", png(image), "image/png")}
                )
                if r.status_code != 200:
                    line.append(f"{t}: HTTP {r.status_code} {r.json().get('detail', '')}")
                    results[t].append(start_ncov)
                    continue
                body = r.json()
                left, right = body["left"], body["right"]
                grasp_choice._restore(world, state)
                world.rng = np.random.default_rng(seed)
                outcome = sim.cell.grasp_and_fling((left["x"], left["y"]), (right["x"], right["y"]))
                ncov = world.ncov()
                results[t].append(ncov)
                moved = body.get("moved_px") or {}
                moved_txt = "/".join(f"{moved.get(s, 0.0):.0f}" for s in ("left", "right"))
                note = "" if outcome.ok else f" ({outcome.outcome})"
                line.append(
                    f"{t}: {body['csst'][0]}-{body['csst'][1]} moved {moved_txt} px "
                    f"ncov {ncov:.2f}{note}"
                )
            print(", ".join(line) + f" [{time.perf_counter() - start:.0f} s]", flush=True)
    first = next(iter(variants))
    print(f"{args.garment}, {len(args.seeds)} seeds, ncov after one Grasp&Fling:")
    for t, values in results.items():
        spread = f" (sd {np.std(values, ddof=1):.3f})" if len(values) > 1 else ""
        text = f"  {t}: mean {np.mean(values):.3f}{spread}"
        if t != first and len(values) > 1:
            p = stats.ttest_rel(results[first], values).pvalue
            text += f", paired p against {first}: {p:.3g}"
        print(text)


if __name__ == "__main__":
    main()
