"""Screenshots of the dashboard and the demonstration page for docs/dashboard.md.

    .venv/bin/python -m tests.dashboard.screenshots docs/images

fills a fresh service (in a temporary folder) through its API with a few dozen trials
(human demonstrations, then robot trials of three policies, some failed), and writes
``dashboard.png``, ``dashboard-history.png`` (the slider on an early version),
``dashboard-step-enlarged.png`` (a step image enlarged with its seam-map overlay),
``dashboard-800px.png`` (the page in a window 800 px wide), ``api-docs-offline.png``
(``/docs`` with every request outside the service refused) and
``dashboard-demonstration.png`` (a step being recorded, no detector installed). The
step images are drawn shirts (tests/dashboard/fill.py), not camera photographs.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from service.settings import Settings
from tests.dashboard.fill import post_trial, shirt_scene
from tests.dashboard.live import LiveService, launch_chromium

KEY = "robot-key-for-screenshots"
HUMAN_CSSTS = [
    ("shoulder", "shoulder"),
    ("bottom_hem", "bottom_hem"),
    ("shoulder", "bottom_hem"),
    ("shoulder", "neck_point"),
    ("neck_point", "solid"),
    ("solid", "dotted"),
    ("dotted", "neckline"),
    ("shoulder", "solid"),
]
# (policy, trials, final ncov, chance that a trial has a failed step)
ROBOT_POLICIES = [("sis", 14, 0.88, 0.15), ("sis-init", 6, 0.8, 0.2), ("random", 7, 0.62, 0.35)]
FAILURES = ["grasp_failure", "release_failure", "motion_failure"]


def ncov_curve(rng, start: float, end: float, steps: int) -> list[float]:
    base = np.linspace(start, end, steps) + rng.normal(0, 0.04, steps)
    return [round(float(v), 3) for v in np.clip(np.maximum.accumulate(base), 0.05, 1.0)]


def fill(client, rng) -> int:
    plan = [("human", "human", csst) for csst in HUMAN_CSSTS for _ in range(2)]
    cssts = HUMAN_CSSTS[:4]
    for policy, count, _, _ in ROBOT_POLICIES:
        plan += [("robot", policy, None)] * count
    # robots run after the demonstrations, interleaved as a lab would run them
    human, robot = plan[:16], plan[16:]
    rng.shuffle(robot)
    targets = {p: (end, fail) for p, _, end, fail in ROBOT_POLICIES}
    for n, (source, policy, csst) in enumerate(tqdm(human + robot, desc="trials")):
        if source == "human":
            steps = int(rng.integers(2, 4))
            ncovs = ncov_curve(rng, rng.uniform(0.45, 0.7), rng.uniform(0.85, 0.97), steps)
            post_trial(
                client,
                cssts=[csst] * steps,
                ncovs=ncovs,
                ious=[round(v * 0.85, 3) for v in ncovs],
                source=source,
                policy=policy,
                flattened_early=True,
                seed=n,
                size=(480, 360),
            )
            continue
        end, fail = targets[policy]
        steps = 5
        ncovs = ncov_curve(rng, rng.uniform(0.3, 0.5), rng.uniform(end - 0.08, end + 0.06), steps)
        outcomes = ["ok"] * steps
        if rng.random() < fail:
            outcomes[int(rng.integers(0, steps))] = str(rng.choice(FAILURES))
        step_cssts = [cssts[int(rng.integers(0, len(cssts)))] for _ in range(steps)]
        if policy == "random":
            step_cssts = [HUMAN_CSSTS[int(rng.integers(0, len(HUMAN_CSSTS)))] for _ in range(steps)]
        post_trial(
            client,
            cssts=step_cssts,
            ncovs=ncovs,
            ious=[round(v * 0.8, 3) for v in ncovs],
            outcomes=outcomes,
            policy=policy,
            seed=n,
            size=(480, 360),
        )
    return len(plan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="folder for the PNG files")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as data_dir:
        service = LiveService(Settings(data_dir=Path(data_dir), api_keys=[f"robot:{KEY}"]))
        service.start()
        try:
            with service.client(KEY) as client:
                trials = fill(client, np.random.default_rng(7))
            with sync_playwright() as playwright:
                browser = launch_chromium(playwright)
                context = browser.new_context(viewport={"width": 1440, "height": 1000})
                context.add_init_script(f"sessionStorage.setItem('sis-api-key', {KEY!r});")
                page = context.new_page()
                page.goto(service.url + "/dashboard")
                page.wait_for_function(
                    "() => document.getElementById('version-label').textContent.includes(' of ')"
                )
                page.wait_for_selector("#chart-ncov polygon")
                page.wait_for_timeout(2500)  # thumbnails
                page.screenshot(path=args.out / "dashboard.png", full_page=True)
                page.locator("#version-slider").focus()
                page.keyboard.press("Home")
                for _ in range(17):
                    page.keyboard.press("ArrowRight")
                page.locator("#matrix-panel").screenshot(path=args.out / "dashboard-history.png")

                # a step image enlarged, its seam-map laid over it
                page.locator("#trials button.thumb:not([disabled])").first.click()
                page.locator("#image-dialog svg[data-kind=image] image.base").wait_for(
                    state="attached"
                )
                page.check("#dialog-overlay")
                page.wait_for_timeout(500)
                page.screenshot(path=args.out / "dashboard-step-enlarged.png")
                page.click("#image-dialog-close")

                narrow = browser.new_context(viewport={"width": 800, "height": 1100})
                narrow.add_init_script(f"sessionStorage.setItem('sis-api-key', {KEY!r});")
                small = narrow.new_page()
                small.goto(service.url + "/dashboard")
                small.wait_for_selector("#compare-table tr")
                small.wait_for_timeout(2500)
                small.screenshot(path=args.out / "dashboard-800px.png", full_page=True)
                narrow.close()

                offline = browser.new_context(viewport={"width": 1280, "height": 1000})
                outside = []

                def local_only(route, outside=outside):
                    if route.request.url.startswith(service.url + "/"):
                        route.continue_()
                    else:
                        outside.append(route.request.url)
                        route.abort()

                offline.route("**/*", local_only)
                docs = offline.new_page()
                docs.goto(service.url + "/docs")
                docs.wait_for_selector(".opblock-summary-path")
                docs.wait_for_timeout(500)
                docs.screenshot(path=args.out / "api-docs-offline.png")
                offline.close()
                if outside:
                    raise RuntimeError(f"/docs asked for {outside}")

                page.goto(service.url + "/dashboard/demonstration")
                scene = shirt_scene(3, spread=0.55, width=960, height=720, colour=(52, 74, 140))
                image = Path(data_dir) / "camera.png"
                image.write_bytes(scene.image_png)
                page.set_input_files("#image-file", str(image))
                page.wait_for_function(
                    "() => document.getElementById('detector-status').textContent.includes('seam detector')"
                )
                box = page.locator("#stage-svg").bounding_box()
                for x, y in (scene.points["shoulder"][0], scene.points["bottom_hem"][1]):
                    page.mouse.click(
                        box["x"] + x * box["width"] / 960, box["y"] + y * box["height"] / 720
                    )
                page.select_option("#point-a-type", "shoulder")
                page.select_option("#point-b-type", "bottom_hem")
                page.fill("#ncov", "0.71")
                page.screenshot(path=args.out / "dashboard-demonstration.png", full_page=True)
                browser.close()
        finally:
            service.stop()
    print(f"{trials} trials; screenshots in {args.out}")


if __name__ == "__main__":
    main()
