"""How far the grasp candidates lie from the cloth a point can be placed on, and what the
rule of reach (``SIS_GRASP_REACH_CELLS``, ``settings.grasp_reach_cells``) drops.

``/v1/grasp`` offers DMIM only the candidates within ``grasp_reach_cells`` grid cells of a cell
``GarmentMap.place`` puts points on (docs/perception.md, *Real photographs*). For each image
this posts ``/v1/grasp`` with the shipped models once per reach in ``--reach`` (and once
without the rule), records each candidate's reach (the candidates on or next to the garment
map, before the rule) and prints, per reach, how many segments and crossings it drops, how
many of those lie on the image's true garment mask or within 5 px of it (a dataset with
``masks/``, as ``sis-sim dataset`` writes), and on how many images the chosen pair differs
from the pair without the rule. Without ``--data``, the real photographs of
``tests/data/real`` (no masks).

    .venv/bin/python bench/grasp_reach.py [--data data/sim-tshirt-test] [--reach 6 8 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))
NEAR_MASK_PX = 5.0


def images(data: Path | None) -> list[tuple[Path, Path | None]]:
    if data is None:
        from real_photos import photos

        return [(p, None) for p in photos()]
    out = []
    for path in sorted((data / "images").glob("*.png")):
        mask = data / "masks" / path.name
        out.append((path, mask if mask.is_file() else None))
    if not out:
        raise SystemExit(f"no images under {data / 'images'}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="a DATASET.md folder")
    parser.add_argument("--reach", type=float, nargs="+", default=[6.0, 8.0, 10.0])
    args = parser.parse_args()

    from fastapi.testclient import TestClient

    import service.grasp.service as grasp
    from service.api.app import create_app
    from service.settings import Settings

    served = Settings().grasp_reach_cells
    on_cloth = grasp.on_cloth
    seen: list[tuple[str, float, float | None]] = []  # (kind, reach, px off the true mask)
    state: dict = {"record": False, "off_mask": None}

    def off_mask(x: float, y: float) -> float | None:
        off = state["off_mask"]
        if off is None:
            return None
        h, w = off.shape
        return float(off[min(h - 1, max(0, round(y))), min(w - 1, max(0, round(x)))])

    def recording(candidates, offered, placed_on=None, reach=float("inf")):
        """``grasp.on_cloth``, noting each candidate's reach on the last run."""
        if state["record"] and placed_on is not None:
            points = [("segment", *s.point) for s in candidates.segments]
            points += [("crossing", *c.point) for c in candidates.crossings]
            seen.extend(
                (kind, placed_on.reach(x, y), off_mask(x, y))
                for kind, x, y in points
                if offered.near(x, y)
            )
        return on_cloth(candidates, offered, placed_on, reach)

    grasp.on_cloth = recording
    items = images(args.data)
    pairs: dict[str, list] = {}
    with (
        tempfile.TemporaryDirectory() as tmp,
        TestClient(create_app(Settings(data_dir=Path(tmp)))) as client,
    ):
        settings = client.app.state.settings  # read by /v1/grasp at each request
        runs = [("none", float("inf")), *((f"{r:g}", r) for r in args.reach)]
        for name, reach in runs:
            client.app.state.settings = settings.model_copy(update={"grasp_reach_cells": reach})
            state["record"] = name == runs[-1][0]
            for path, mask_path in items:
                state["off_mask"] = None
                if state["record"] and mask_path is not None:
                    mask = np.asarray(Image.open(mask_path).convert("L")) > 0
                    state["off_mask"] = cv2.distanceTransform(
                        (~mask).astype(np.uint8), cv2.DIST_L2, 3
                    )
                r = client.post(
                    "/v1/grasp", files={"image": (path.name, path.read_bytes(), "image/png")}
                )
                a = r.json()
                answer = (
                    (a["csst"], a["left"], a["right"]) if r.status_code == 200 else r.status_code
                )
                pairs.setdefault(name, []).append(answer)
    grasp.on_cloth = on_cloth

    print(f"{len(items)} images of {args.data or 'tests/data/real'}; served reach {served:g} cells")
    for kind in ("segment", "crossing"):
        reach = np.array([r for k, r, _ in seen if k == kind])
        if len(reach):
            print(
                f"{kind}s on or next to the garment map: {len(reach)}, reach median "
                f"{np.median(reach):.1f} cells, 90th percentile {np.percentile(reach, 90):.1f}"
            )
    for r in args.reach:
        parts = []
        for kind in ("segment", "crossing"):
            rows = [(d, px) for k, d, px in seen if k == kind]
            dropped = [px for d, px in rows if d > r]
            line = f"{kind}s dropped {len(dropped)}/{len(rows)} ({100 * len(dropped) / max(1, len(rows)):.1f} %)"
            known = [px for px in dropped if px is not None]
            if known:
                line += f", {sum(px <= NEAR_MASK_PX for px in known)} on the true mask or within {NEAR_MASK_PX:g} px"
            parts.append(line)
        changed = sum(a != b for a, b in zip(pairs["none"], pairs[f"{r:g}"], strict=True))
        refused = sum(isinstance(a, int) for a in pairs[f"{r:g}"])
        print(
            f"reach {r:g}: "
            + "; ".join(parts)
            + f"; pair changed on {changed}, no pair on {refused}"
        )


if __name__ == "__main__":
    main()
