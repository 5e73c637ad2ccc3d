"""Coverage benchmark: latency of the garment mask and metrics, and of POST /v1/coverage.

    .venv/bin/python bench/coverage_mask.py latency [--repeats 10]
    .venv/bin/python bench/coverage_mask.py contact-sheet [--out docs/images/coverage-contact-sheet.png]

``latency`` times, on 2 OpenCV threads, the segmentation with and without the table
reference plus the metrics (cov, ncov, raw and normalised IoU) at 1280×1280 (the
detector's input) and 4096×2168 (the Basler camera), then the same through the app's
``POST /v1/coverage`` (PNG decode, segmentation, metrics, JSON), on a temporary SQLite
data folder. The scene is the tests' synthetic shirt on a textured, unevenly lit table,
resized to each size. Figures are the median and the 90th percentile over the repeats.

``contact-sheet`` segments the real photographs of ``tests/data/real`` (no reference)
and writes each beside its mask overlay, for ``docs/coverage.md``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # shared cores otherwise swing timings

import argparse
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.coverage import (  # noqa: E402
    coverage_px,
    goal_from_flat,
    iou,
    iou_normalized,
    ncov,
    segment_garment,
)
from tests.coverage.scenes import dress, garment_mask, table  # noqa: E402

SIZES = ((1280, 1280), (4096, 2168))
REAL = ROOT / "tests" / "data" / "real"


def scene(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat, observation, background) at ``size`` (width, height)."""
    background = table(texture=0.05, light_gradient=0.2)
    flat = dress(background, garment_mask(), folds=2)
    observed = dress(background, garment_mask(offset=(20, 10), scale=0.85), folds=4, shadow=0.2)

    def grow(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)

    return grow(flat), grow(observed), grow(background)


def timed(label: str, repeats: int, work) -> list[float]:
    work()  # warm-up: first calls allocate and import
    times = []
    for _ in tqdm(range(repeats), desc=label, leave=False):
        start = time.perf_counter()
        work()
        times.append((time.perf_counter() - start) * 1000)
    return times


def report(label: str, times: list[float]) -> None:
    p90 = float(np.percentile(times, 90))
    print(f"  {label:<44} median {statistics.median(times):7.1f} ms   p90 {p90:7.1f} ms")


def png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


def bench_domain(repeats: int) -> None:
    for size in SIZES:
        flat, observed, background = scene(size)
        print(f"{size[0]}×{size[1]}, domain functions")
        for name, reference in (("no reference", None), ("table reference", background)):
            goal, cov_max = goal_from_flat(flat, reference)

            def work(reference=reference, goal=goal, cov_max=cov_max, observed=observed) -> None:
                mask = segment_garment(observed, reference)
                ncov(coverage_px(mask), cov_max)
                iou(mask, goal)
                iou_normalized(mask, goal)

            report(f"segment + metrics, {name}", timed(name, repeats, work))


def bench_api(repeats: int) -> None:
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.api.routes import coverage as coverage_routes
    from service.settings import Settings

    with tempfile.TemporaryDirectory() as folder:
        app = create_app(Settings(data_dir=Path(folder), database_url=None))
        if not any(getattr(r, "path", "") == "/v1/coverage" for r in app.routes):
            app.include_router(coverage_routes.router)
        with TestClient(app) as client:
            for size in SIZES:
                flat, observed, background = scene(size)
                cell = f"bench-{size[0]}"
                files = {"image": ("bg.png", png(background), "image/png")}
                client.post(f"/v1/cells/{cell}/background", files=files).raise_for_status()
                garment = client.post(
                    "/v1/garments",
                    data={"name": "bench", "category": "tshirt", "cell": cell},
                    files={"flat_image": ("flat.png", png(flat), "image/png")},
                )
                garment.raise_for_status()
                garment_id = garment.json()["id"]
                body = png(observed)
                print(f"{size[0]}×{size[1]}, POST /v1/coverage ({len(body) / 1e6:.1f} MB PNG)")
                for name, fields in (
                    ("no reference", {"garment_id": garment_id}),
                    ("table reference", {"garment_id": garment_id, "cell": cell}),
                ):

                    def work(fields=fields, body=body) -> None:
                        files = {"image": ("obs.png", body, "image/png")}
                        r = client.post("/v1/coverage", data=fields, files=files)
                        r.raise_for_status()

                    report(f"request, {name}", timed(name, repeats, work))
                    parts = client.post(
                        "/v1/coverage", data=fields, files={"image": ("o.png", body, "image/png")}
                    ).json()["timing_ms"]
                    print(f"    one request's parts (ms): {parts}")


def contact_sheet(out: Path) -> None:
    photos = [REAL / "sis-cover-table-crop.png", *sorted((REAL / "artf-tshirts").glob("*.png"))]
    tiles = []
    for path in tqdm(photos, desc="segmenting"):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        mask = segment_garment(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        overlay = bgr.copy()
        overlay[mask] = (0.45 * overlay[mask] + 0.55 * np.array([0, 0, 255])).astype(np.uint8)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(overlay, contours, -1, (0, 255, 255), 1)
        pair = np.hstack([bgr, overlay])
        width = 1248 if path.name.startswith("sis") else 416
        pair = cv2.resize(pair, (width, round(width * pair.shape[0] / pair.shape[1])))
        label = f"{path.stem.removeprefix('artf-tshirt-')}  cov {mask.mean():.2f}"
        cv2.putText(pair, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 255), 2)
        tiles.append(pair)
    small = [cv2.resize(t, (416, 117)) for t in tiles[1:]]
    rows = [np.hstack(small[i : i + 3]) for i in range(0, len(small), 3)]
    sheet = np.vstack([tiles[0], *rows])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({sheet.shape[1]}×{sheet.shape[0]})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    latency = sub.add_parser("latency", help="time the domain functions and the route")
    latency.add_argument("--repeats", type=int, default=10)
    sheet = sub.add_parser("contact-sheet", help="masks of the real photographs")
    sheet.add_argument("--out", type=Path, default=ROOT / "docs/images/coverage-contact-sheet.png")
    args = parser.parse_args()
    cv2.setNumThreads(2)
    if args.command == "latency":
        print(f"OpenCV threads: {cv2.getNumThreads()}")
        bench_domain(args.repeats)
        bench_api(args.repeats)
    else:
        contact_sheet(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
