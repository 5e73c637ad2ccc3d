"""The whole ``POST /v1/grasp`` answers on the real photos, to compare two trees.

Posts each photo of ``tests/data/real/`` (the SIS cell photo and the 30 aRTF photos) with
each policy of ``--policies`` to an in-process service with the shipped models and writes
``{"PHOTO:POLICY": [status, body]}`` to ``--out``, the timing and the request id left out.
Run from two trees (``PYTHONPATH=TREE``) and ``--compare A.json B.json`` prints how many
answers differ, and which.

    PYTHONPATH=. .venv/bin/python bench/grasp_answers.py --out /tmp/after.json
    .venv/bin/python bench/grasp_answers.py --compare /tmp/before.json /tmp/after.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VOLATILE = ("timing_ms", "request_id", "instance")


def answers(policies: list[str]) -> dict[str, list]:
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings

    photos = sorted((REPO / "tests" / "data" / "real").rglob("*.png"))
    out: dict[str, list] = {}
    with (
        tempfile.TemporaryDirectory() as tmp,
        TestClient(create_app(Settings(data_dir=Path(tmp)))) as client,
    ):
        for photo in photos:
            for policy in policies:
                files = {"image": (photo.name, photo.read_bytes(), "image/png")}
                r = client.post("/v1/grasp", data={"policy": policy}, files=files)
                body = r.json()
                for key in VOLATILE:
                    body.pop(key, None)
                out[f"{photo.name}:{policy}"] = [r.status_code, body]
    return out


def compare(a_path: Path, b_path: Path) -> int:
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    if a.keys() != b.keys():
        print(f"the two files answer different requests: {sorted(a.keys() ^ b.keys())[:5]}")
        return 1
    differ = [k for k in a if a[k] != b[k]]
    print(f"{len(differ)} of {len(a)} answers differ")
    for key in differ:
        print(f"  {key}: {a[key][0]} -> {b[key][0]}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="write the answers here (JSON)")
    parser.add_argument("--policies", default="sis,sis-no-seams,mask-farthest")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = parser.parse_args()
    if args.compare:
        return compare(*args.compare)
    if args.out is None:
        parser.error("give --out FILE or --compare A B")
    result = answers([p for p in args.policies.split(",") if p])
    args.out.write_text(json.dumps(result, indent=0, sort_keys=True))
    print(f"{len(result)} answers in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
