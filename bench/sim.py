"""Speed of the simulated cell: physics primitives, renders, and the dataset writer.

Prints seconds per Randomize drop (one grasp, lift to 0.78 m, release, settle), per full
Randomize (repeated until ncov < 0.4, as the episode loop runs it), per Grasp&Fling from
both shoulders (lift, stretch, fling, lay-down, settle), per render at 640² and 1280², and
the images per hour of ``sis-sim dataset`` on 2 workers. Run it on an otherwise idle
machine with ``OMP_WAIT_POLICY=PASSIVE``:

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python bench/sim.py [--repeats 3] [--images 12]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from robot_client.params import RandomizeParams
from robot_client.sim.cell import SimCell
from robot_client.sim.garments import GarmentSpec
from robot_client.sim.world import SimWorld


def _timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def _line(name: str, seconds: list[float], extra: str = "") -> None:
    mean = statistics.fmean(seconds)
    spread = statistics.pstdev(seconds) if len(seconds) > 1 else 0.0
    print(f"{name:<34} {mean:7.2f} s  ± {spread:5.2f}  (n={len(seconds)}) {extra}")


def bench_physics(kind: str, edge: float, repeats: int) -> SimWorld:
    world = SimWorld.from_spec(GarmentSpec.for_kind(kind, edge_length_m=edge), seed=0)
    print(
        f"garment {kind}, edge {edge} m: {world.mesh.n_vertices} vertices, "
        f"{len(world.mesh.faces)} faces"
    )
    rng = np.random.default_rng(0)
    drops, drop_ncov, fulls, full_info, flings, fling_ncov = [], [], [], [], [], []
    shoulders = [c.vertex for c in world.mesh.crossings if c.type == "shoulder"]
    sim = SimCell.around(world)  # the real cell's primitives on this world
    for _ in range(repeats):
        world.reset_flat()
        seconds, result = _timed(lambda: sim.crumple(RandomizeParams(max_repeats=1), rng))
        drops.append(seconds)
        drop_ncov.append(result.ncov)
        seconds, result = _timed(lambda: sim.crumple(rng=rng))
        fulls.append(seconds)
        full_info.append(result)
        before = world.ncov()
        seconds, result = _timed(lambda: sim.fling(vertices=(shoulders[0], shoulders[1])))
        flings.append(seconds)
        fling_ncov.append((before, result.ncov))
    _line("randomize, one drop", drops, f"ncov {np.round(drop_ncov, 2).tolist()}")
    _line(
        "randomize until ncov < 0.4",
        fulls,
        "drops "
        + str([r.repeats for r in full_info])
        + f" ncov {[round(r.ncov, 2) for r in full_info]}",
    )
    _line(
        "grasp&fling from the shoulders",
        flings,
        "ncov " + ", ".join(f"{a:.2f}->{b:.2f}" for a, b in fling_ncov),
    )
    return world


def bench_render(world: SimWorld, repeats: int) -> None:
    from robot_client.sim.appearance import sample_appearance
    from robot_client.sim.camera import overhead_camera

    centre = tuple(world.config.table_center.tolist())
    camera = overhead_camera(target_xy=centre)
    appearance = sample_appearance(world.mesh, np.random.default_rng(0), centre)
    from robot_client.sim.render import render_scene

    positions = world.positions
    for imgsz in (640, 1280):
        render_scene(world.mesh, positions, camera, appearance, imgsz)  # warm-up (context)
        seconds = [
            _timed(lambda n=imgsz: render_scene(world.mesh, positions, camera, appearance, n))[0]
            for _ in range(repeats)
        ]
        _line(f"render {imgsz}x{imgsz}", seconds)


def bench_dataset(images: int, kind: str) -> None:
    from robot_client.sim.dataset import WorldSource, WriterConfig, write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        config = WriterConfig(n_images=images, garments=[kind], workers=2, imgsz=640)
        seconds, _ = _timed(lambda: write_dataset(Path(tmp) / "ds", config, WorldSource()))
    print(
        f"{'sis-sim dataset, 2 workers, 640':<34} {images / seconds * 3600:7.0f} images/h "
        f"({images} images in {seconds:.1f} s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="tshirt")
    parser.add_argument("--edge", type=float, default=0.04, help="Mesh edge length, m")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--images", type=int, default=12, help="Images for the writer (0: skip)")
    args = parser.parse_args()
    world = bench_physics(args.kind, args.edge, args.repeats)
    bench_render(world, args.repeats)
    if args.images:
        bench_dataset(args.images, args.kind)


if __name__ == "__main__":
    main()
