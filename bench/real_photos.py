"""The shipped detectors on the real photographs: POST /v1/grasp on each, and a contact sheet.

Each photo in ``tests/data/real/`` (the SIS cell photo and the 30 aRTF photos) is posted
to ``/v1/grasp`` of the service with its default (shipped) models. On a copy of each photo
the sheet draws the seam-map (segments coloured by type), the merged crossings (circles:
white shoulder, magenta bottom hem, cyan neck point) and the chosen pair (two filled
yellow discs joined by a line) and, for a model with a garment head, the outline of its
garment gate (thin orange: detections outside it are dropped). A pair counts as "on the shirt" when both points lie
inside the photo's annotated aRTF box (``artf-boxes.json``) and on the garment mask of the
service's own segmentation (``service.coverage``); the SIS photo has no box, so only the
mask. Each point's distance to the box and to the mask (0 inside) is printed too, and the
summary also counts the pairs whose points lie within ``NEAR`` (2 % of the photo's longer
side) of both: a crossing sits on the shirt's outline, where one pixel decides "on".
Prints one line a photo and a summary; writes the sheet, each tile titled with the rule's
verdict. The mask leaves out the light parts of a light shirt, so a pair the rule refuses
is to be looked at on the tile before it is called off the shirt.

    .venv/bin/python bench/real_photos.py [--out docs/images/real-grasp-contact-sheet.png] [--json]
        [--reach CELLS]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "real"
COLOURS = {
    "solid": (255, 0, 0),
    "dotted": (0, 255, 0),
    "inward": (0, 96, 255),
    "neckline": (255, 255, 0),
}
CROSSING_COLOURS = {
    "shoulder": (255, 255, 255),
    "bottom_hem": (255, 0, 255),
    "neck_point": (0, 255, 255),
}


NEAR = 0.02  # of the photo's longer side


def distance_to_box(x: float, y: float, box: list[int] | None) -> float:
    if box is None:
        return 0.0
    dx = max(box[0] - x, 0.0, x - box[2])
    dy = max(box[1] - y, 0.0, y - box[3])
    return float(np.hypot(dx, dy))


def distance_to_mask(x: float, y: float, mask: np.ndarray) -> float:
    if not mask.any():
        return float("inf")
    outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    h, w = mask.shape
    return float(outside[min(h - 1, max(0, round(y))), min(w - 1, max(0, round(x)))])


def photos() -> list[Path]:
    return [DATA / "sis-cover-table-crop.png", *sorted((DATA / "artf-tshirts").glob("*.png"))]


def gate_in_image(detector, image: np.ndarray) -> np.ndarray | None:
    """The SLE's garment gate as an (H, W) bool mask of ``image``; None without a head."""
    analysed = detector.analyse(image)
    if analysed.gate is None:
        return None
    box, size = analysed.letterbox, detector.card.imgsz
    grid = cv2.resize(analysed.gate.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
    h, w = image.shape[:2]
    inverse = cv2.invertAffineTransform(box.matrix[:2])
    return cv2.warpAffine(grid, inverse, (w, h), flags=cv2.INTER_NEAREST) > 0


def draw(
    image: np.ndarray, answer: dict | None, scale: float, gate: np.ndarray | None = None
) -> np.ndarray:
    out = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    if gate is not None:
        small = cv2.resize(gate.astype(np.uint8), (out.shape[1], out.shape[0]), cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(small, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (255, 140, 0), 1, cv2.LINE_AA)
    if answer is None:
        return out
    thick = max(1, round(2 * scale / 2))
    for s in answer["candidates"].get("segments", []):
        p1 = (round(s["x1"] * scale), round(s["y1"] * scale))
        p2 = (round(s["x2"] * scale), round(s["y2"] * scale))
        cv2.line(out, p1, p2, COLOURS[s["type"]], thick, cv2.LINE_AA)
    for c in answer["candidates"].get("crossings", []):
        centre = (round(c["x"] * scale), round(c["y"] * scale))
        cv2.circle(
            out,
            centre,
            max(4, round(6 * scale / 2)),
            CROSSING_COLOURS[c["type"]],
            thick,
            cv2.LINE_AA,
        )
    a = (round(answer["left"]["x"] * scale), round(answer["left"]["y"] * scale))
    b = (round(answer["right"]["x"] * scale), round(answer["right"]["y"] * scale))
    cv2.line(out, a, b, (255, 220, 0), thick, cv2.LINE_AA)
    for p in (a, b):
        cv2.circle(out, p, max(5, round(5 * scale / 2)), (255, 220, 0), -1, cv2.LINE_AA)
        cv2.circle(out, p, max(5, round(5 * scale / 2)), (0, 0, 0), 1, cv2.LINE_AA)
    return out


def label(tile: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, tile.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, tile])


def sheet(tiles: list[np.ndarray], columns: int, width: int) -> np.ndarray:
    resized = []
    for t in tiles:
        h = round(t.shape[0] * width / t.shape[1])
        resized.append(cv2.resize(t, (width, h), interpolation=cv2.INTER_AREA))
    rows = []
    for i in range(0, len(resized), columns):
        row = resized[i : i + columns]
        height = max(t.shape[0] for t in row)
        row = [np.vstack([t, np.full((height - t.shape[0], width, 3), 255, np.uint8)]) for t in row]
        while len(row) < columns:
            row.append(np.full((height, width, 3), 255, np.uint8))
        rows.append(
            np.hstack([np.pad(t, ((3, 3), (3, 3), (0, 0)), constant_values=255) for t in row])
        )
    return np.vstack(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=REPO / "docs/images/real-grasp-contact-sheet.png"
    )
    parser.add_argument("--json", action="store_true", help="print the per-photo results as JSON")
    parser.add_argument(
        "--sle", type=Path, default=None, help="an SLE+SCD1 model folder (default: the shipped one)"
    )
    parser.add_argument(
        "--scd2", type=Path, default=None, help="an SCD2 model folder (default: the shipped one)"
    )
    parser.add_argument(
        "--reach",
        type=float,
        default=None,
        help="the rule of reach in grid cells (default: the service's, SIS_GRASP_REACH_CELLS)",
    )
    args = parser.parse_args()
    for name in ("SIS_SLE_MODEL", "SIS_SCD1_MODEL", "SIS_SCD2_MODEL"):
        os.environ.pop(name, None)  # the shipped defaults, unless a folder is given
    if args.sle is not None:
        os.environ["SIS_SLE_MODEL"] = os.environ["SIS_SCD1_MODEL"] = str(args.sle.resolve())
    if args.scd2 is not None:
        os.environ["SIS_SCD2_MODEL"] = str(args.scd2.resolve())

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.coverage.segmentation import segment_garment
    from service.settings import Settings
    from service.sfem.loading import load_detector

    boxes = json.loads((DATA / "artf-boxes.json").read_text())["boxes"]
    results, tiles = [], []
    shipped = Settings()
    reach = {} if args.reach is None else {"grasp_reach_cells": args.reach}
    sle_path = shipped.model_path(shipped.sle_model)
    sle = load_detector(sle_path) if sle_path is not None else None
    with (
        tempfile.TemporaryDirectory() as tmp,
        TestClient(create_app(Settings(data_dir=Path(tmp), **reach))) as client,
    ):
        ready = client.get("/readyz").json()
        for path in photos():
            image = np.asarray(Image.open(path).convert("RGB"))
            buf = io.BytesIO()
            Image.fromarray(image).save(buf, format="PNG")
            r = client.post("/v1/grasp", files={"image": (path.name, buf.getvalue(), "image/png")})
            answer = r.json() if r.status_code == 200 else None
            mask = segment_garment(image)
            row = {"photo": path.name, "status": r.status_code}
            if answer is None:
                row["detail"] = r.json().get("detail")
                row["on_shirt"] = False
            else:
                pts = [
                    (answer["left"]["x"], answer["left"]["y"]),
                    (answer["right"]["x"], answer["right"]["y"]),
                ]
                h, w = mask.shape
                on_mask = all(
                    mask[min(h - 1, max(0, round(y))), min(w - 1, max(0, round(x)))] for x, y in pts
                )
                box = boxes.get(path.name)
                in_box = box is None or all(
                    box[0] <= x <= box[2] and box[1] <= y <= box[3] for x, y in pts
                )
                near = NEAR * max(h, w)
                far = max(
                    max(distance_to_box(x, y, box), distance_to_mask(x, y, mask)) for x, y in pts
                )
                row.update(
                    farthest_px=round(far, 1),
                    near_shirt=bool(far <= near),
                    csst=answer["csst"],
                    segments=len(answer["candidates"].get("segments", [])),
                    crossings=len(answer["candidates"].get("crossings", [])),
                    on_mask=bool(on_mask),
                    in_box=bool(in_box),
                    on_shirt=bool(on_mask and in_box),
                    ms=round(answer["timing_ms"].get("total", 0.0), 1),
                )
            results.append(row)
            scale = 2.0 if max(image.shape[:2]) < 400 else 0.5
            text = path.stem.replace("artf-tshirt-", "aRTF ")
            verdict = (
                "on shirt by the rule"
                if row["on_shirt"]
                else ("no pair" if answer is None else "off the rule's box or mask")
            )
            gate = gate_in_image(sle, image) if sle is not None else None
            tiles.append(label(draw(image, answer, scale, gate), f"{text}: {verdict}"))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sheet(tiles, 4, 360)).save(args.out)
    if args.json:
        print(json.dumps({"ready": ready, "photos": results}, indent=1))
        return
    print(f"models: {ready.get('models', ready)}")
    for row in results:
        print(json.dumps(row))
    ok = sum(r["on_shirt"] for r in results)
    near = sum(r.get("near_shirt", False) for r in results)
    answered = sum(r["status"] == 200 for r in results)
    print(
        f"{answered}/{len(results)} answered 200; both points on the shirt in {ok}/{len(results)}, "
        f"within {NEAR:.0%} of the photo's side of it in {near}/{len(results)}"
    )
    print(f"contact sheet: {args.out}")


if __name__ == "__main__":
    main()
