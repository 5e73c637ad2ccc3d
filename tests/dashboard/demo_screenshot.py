"""Screenshot of the dashboard of a running service (``sis demo``), once N trials are closed.

    .venv/bin/python -m tests.dashboard.demo_screenshot http://127.0.0.1:8000 \\
        docs/images/dashboard-sis-demo.png --closed 10

Waits until ``GET /v1/trials`` lists at least ``--closed`` closed trials, then opens
``/dashboard`` in Chromium (``live.launch_chromium``) at 1440×1000 and saves a full-page
PNG; prints the trials it saw, per policy, counted or not.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import httpx

from tests.dashboard.live import launch_chromium


def trials(url: str) -> list[dict]:
    r = httpx.get(f"{url}/v1/trials", params={"limit": 200}, timeout=30)
    r.raise_for_status()
    body = r.json()
    return body if isinstance(body, list) else body["items"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url", help="the service, e.g. http://127.0.0.1:8000")
    parser.add_argument("out", type=Path, help="the PNG to write")
    parser.add_argument("--closed", type=int, default=10, help="closed trials to wait for")
    parser.add_argument("--timeout-s", type=float, default=7200.0, help="give up after this")
    args = parser.parse_args(argv)
    deadline = time.monotonic() + args.timeout_s
    while True:
        seen = trials(args.url)
        closed = [t for t in seen if t["status"] == "closed"]
        if len(closed) >= args.closed:
            break
        if time.monotonic() > deadline:
            print(f"only {len(closed)} closed trials after {args.timeout_s:.0f} s", file=sys.stderr)
            return 1
        time.sleep(10)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_context(viewport={"width": 1440, "height": 1000}).new_page()
        page.goto(args.url + "/dashboard")
        page.wait_for_function(
            "() => document.getElementById('version-label').textContent.includes(' of ')"
        )
        page.wait_for_selector("#compare-table tr")
        page.wait_for_timeout(4000)  # thumbnails
        args.out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=args.out, full_page=True)
        browser.close()
    closed = [t for t in trials(args.url) if t["status"] == "closed"]
    by_policy = Counter((t["policy"], bool(t.get("counted"))) for t in closed)
    print(f"{len(closed)} closed trials; {args.out}")
    for (policy, counted), n in sorted(by_policy.items()):
        print(f"  {policy}: {n} {'counted' if counted else 'not counted'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
