"""Box-detector SFEM latency: p50/p95 of SLE, SCD1, SCD2 and of the whole POST /v1/grasp, torch vs onnxruntime.

    .venv/bin/python bench/box_detector_latency.py [--sizes 640,1280] [--runs 20] [--threads 2]

Models have the default detector configuration (the 1.6 M-parameter C2f/SPPF + FPN +
CenterNet of docs/perception.md) with random weights and a score threshold of 0, so that
decoding always returns the full top-k (100) — the slowest case. Each model is exported
at each input size. A detector's figure is one ``Detector.detect`` call on a 1280 × 1280
camera image: letterbox, network, decoding back to image pixels (SCD2 on a seam-map).
torch runs eager on the CPU (channels_last), onnxruntime with ``--threads`` intra-op
threads; torch gets the same thread count. The whole /v1/grasp is the served path
(onnxruntime) through ``service.api.app.create_app`` with a PNG upload, timed in-process
with the ASGI test client. OMP_WAIT_POLICY=PASSIVE is set before torch loads: spinning
OpenMP threads on shared cores otherwise swing timings tenfold. Prints a table; nothing
is asserted.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from service.sfem.inference import Detector
from service.sfem.network import DetectorConfig, SeamDetector, parameter_count
from service.sfem.seam_map import draw_seam_map
from service.sfem.train import save_model_folder

MODELS = (("sle", 16), ("scd1", 3), ("scd2", 3))


def camera_image(size: int) -> np.ndarray:
    """A smooth synthetic 'garment on a table' picture with a few stitch-like lines."""
    yy, xx = np.mgrid[0:size, 0:size] / size
    image = np.stack([120 + 60 * xx, 110 + 50 * yy, 100 + 40 * xx * yy], axis=-1)
    garment = (xx - 0.5) ** 2 + (yy - 0.5) ** 2 < 0.1
    image[garment] = (200, 60, 60)
    return image.astype(np.uint8)


def percentiles(samples: list[float]) -> tuple[float, float, float]:
    """p50, p95 and the minimum (the least disturbed run on shared cores)."""
    q = statistics.quantiles(samples, n=20, method="inclusive")
    return statistics.median(samples), q[18], min(samples)


def time_calls(fn, runs: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1000)
    return out


def build_models(root: Path, sizes: list[int]) -> None:
    for size in tqdm(sizes, desc="exporting models", unit="size"):
        for task, num_classes in MODELS:
            torch.manual_seed(0)
            model = SeamDetector(DetectorConfig(num_classes=num_classes))
            save_model_folder(model, root / f"{task}-{size}", task, size, 8.0, score_threshold=0.0)


def bench_detectors(root: Path, sizes: list[int], runs: int, threads: int, image: np.ndarray):
    seam_map = draw_seam_map(image, [])
    rows = []
    for size in sizes:
        for task, _ in MODELS:
            picture = seam_map if task == "scd2" else image
            for backend in ("torch", "onnx"):
                detector = Detector(root / f"{task}-{size}", backend=backend, threads=threads)
                figures = percentiles(time_calls(lambda d=detector, p=picture: d.detect(p), runs))
                rows.append((f"{task} {backend}", size, *figures))
                print(f"{task:5s} {backend:5s} {size:5d}  p50 {figures[0]:8.1f} ms")
    return rows


def bench_grasp(root: Path, sizes: list[int], runs: int, threads: int, image: np.ndarray):
    try:
        from fastapi.testclient import TestClient

        from service.api.app import create_app
        from service.settings import Settings
    except ImportError as exc:
        print(f"/v1/grasp: not available ({exc})")
        return []
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    png = buffer.getvalue()
    rows = []
    for size in sizes:
        with tempfile.TemporaryDirectory() as data_dir:
            settings = Settings(
                data_dir=Path(data_dir),
                models_dir=root,
                sle_model=f"sle-{size}",
                scd1_model=f"scd1-{size}",
                scd2_model=f"scd2-{size}",
                onnx_threads=threads,
            )
            stages: dict[str, list[float]] = {}
            with TestClient(create_app(settings)) as client:

                def post(stages: dict[str, list[float]] = stages) -> None:
                    files = {"image": ("camera.png", png, "image/png")}
                    response = client.post("/v1/grasp", files=files)
                    if response.status_code != 200:
                        raise RuntimeError(
                            f"/v1/grasp answered {response.status_code}: {response.text}"
                        )
                    for stage, ms in response.json().get("timing_ms", {}).items():
                        stages.setdefault(stage, []).append(ms)

                p50, p95, fastest = percentiles(time_calls(post, runs))
        rows.append(("/v1/grasp onnx", size, p50, p95, fastest))
        breakdown = ", ".join(f"{k} {statistics.median(v):.1f}" for k, v in stages.items())
        print(f"/v1/grasp onnx {size:5d}  p50 {p50:8.1f} ms  p95 {p95:8.1f} ms  ({breakdown})")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="640,1280", help="model input sizes")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--image", type=int, default=1280, help="camera image side in pixels")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    torch.set_num_threads(args.threads)
    params = parameter_count(SeamDetector(DetectorConfig(num_classes=16)))
    print(f"SLE parameters: {params / 1e6:.2f} M; threads {args.threads}; runs {args.runs}")
    print(f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}; camera image {args.image}²")
    # Shared cores: the load before and after says how far the figures can be trusted.
    print("load average (1, 5, 15 min): {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    image = camera_image(args.image)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        build_models(root, sizes)
        rows = bench_detectors(root, sizes, args.runs, args.threads, image)
        rows += bench_grasp(root, sizes, args.runs, args.threads, image)
    print("\nload average (1, 5, 15 min): {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    print("what                 size    p50 ms    p95 ms    min ms")
    for name, size, p50, p95, fastest in rows:
        print(f"{name:20s} {size:5d} {p50:9.1f} {p95:9.1f} {fastest:9.1f}")


if __name__ == "__main__":
    main()
