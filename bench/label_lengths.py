"""Seam-segment labels of the simulated cell, before and after whole-run simplification.

For each scene (a ``tshirt`` randomized, then after one Grasp&Fling, rendered at
``--imgsz``) the visible seams are labelled twice: piecewise as the writer first did
(2 px deviation, 4 px minimum, no bridging or smoothing) and as it does now (each whole
visible run bridged over hidden stretches of ≤ 4 px, smoothed, simplified within 3 px,
6 px minimum; all at 640 and scaled with the image). Prints per seam type the segments per
image, the length percentiles p10/p50/p90 in pixels, and the share Algorithm 1 drops at
the model's input size: λ = 8 at 640 and, at 320, either λ = 8 unscaled or λ = 4 (scaled
with the input, as training now does).

    .venv/bin/python bench/label_lengths.py --scenes 20 [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from robot_client.sim.appearance import sample_appearance
from robot_client.sim.dataset import WorldSource, episode_camera
from robot_client.sim.labels import scene_labels
from robot_client.sim.render import render_scene

SETTINGS = {
    "before": {"max_deviation_px": 2.0, "min_length_px": 4.0, "bridge_px": 0.0, "smooth_px": 0.0},
    "after": {},
}


def dropped(segments, scale: float, lam: float) -> float:
    """Share of segments Algorithm 1 drops: both box sides below λ in input pixels."""
    if not segments:
        return 0.0
    w = np.array([abs(s.x2 - s.x1) for s in segments]) * scale
    h = np.array([abs(s.y2 - s.y1) for s in segments]) * scale
    return float(np.mean((w < lam) & (h < lam)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20, help="episodes (2 renders each)")
    parser.add_argument("--imgsz", type=int, default=640)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    source = WorldSource(shoulder_share=0.5)
    source.states_per_garment = 2
    collected = {k: [] for k in SETTINGS}
    images = 0
    for e in range(args.scenes):
        rng = np.random.default_rng((args.seed, e))
        mesh = source.garment("tshirt", rng, 0.04)
        flat, _ = source.flat(mesh)
        centre = (flat[:, :2].min(axis=0) + flat[:, :2].max(axis=0)) / 2
        look = sample_appearance(mesh, rng, tuple(centre))
        camera = episode_camera(centre, rng)
        for _, positions, _ in source.states(mesh, rng):
            render = render_scene(mesh, positions, camera, look, args.imgsz)
            images += 1
            for name, kw in SETTINGS.items():
                collected[name] += scene_labels(mesh, positions, render, **kw).segments
    s640 = 640 / args.imgsz
    out: dict = {"images": images, "imgsz": args.imgsz}
    for name, segs in collected.items():
        per_type = {}
        for t in sorted({s.type for s in segs}):
            ss = [s for s in segs if s.type == t]
            lengths = np.hypot([s.x2 - s.x1 for s in ss], [s.y2 - s.y1 for s in ss]) * s640
            per_type[t] = {
                "per_image": len(ss) / images,
                "p10_p50_p90_px": [
                    round(float(v), 1) for v in np.percentile(lengths, [10, 50, 90])
                ],
            }
        out[name] = {
            "segments_per_image": len(segs) / images,
            "by_type": per_type,
            "dropped_lambda8_at_640": dropped(segs, s640, 8.0),
            "dropped_lambda8_at_320": dropped(segs, s640 / 2, 8.0),
            "dropped_lambda4_at_320": dropped(segs, s640 / 2, 4.0),
        }
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"{images} images at {args.imgsz}² (lengths in 640-px units)")
    for name in SETTINGS:
        o = out[name]
        print(
            f"\n{name}: {o['segments_per_image']:.1f} segments/image; Algorithm 1 drops "
            f"{o['dropped_lambda8_at_640']:.1%} at 640 (λ 8), {o['dropped_lambda8_at_320']:.1%} "
            f"at 320 with λ 8, {o['dropped_lambda4_at_320']:.1%} at 320 with λ scaled to 4"
        )
        for t, v in o["by_type"].items():
            p = v["p10_p50_p90_px"]
            print(f"  {t:9s} {v['per_image']:5.1f}/image  p10/p50/p90 {p[0]}/{p[1]}/{p[2]} px")


if __name__ == "__main__":
    main()
