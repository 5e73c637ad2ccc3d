"""The dashboard in a real headless Chromium against the live service.

The service is filled through its API (human demonstrations, robot trials, a failure);
the tests then read what the page shows and compare it with the API's own answers.
"""

from __future__ import annotations

from types import SimpleNamespace
from urllib.parse import parse_qs, urlsplit

import pytest

from tests.dashboard.conftest import ROBOT_KEY, VIEWER_KEY, open_page
from tests.dashboard.fill import post_trial

pytestmark = pytest.mark.browser

HUMAN = [("shoulder", "shoulder"), ("bottom_hem", "bottom_hem"), ("shoulder", "neck_point")]


def fill_service(robot) -> list[str]:
    """Three human demonstrations, three robot trials (one failed), with images."""
    ids = []
    for seed, csst in enumerate(HUMAN):
        ids.append(
            post_trial(
                robot,
                cssts=[csst, csst, csst],
                ncovs=[0.5 + 0.1 * seed, 0.7, 0.9],
                ious=[0.4, 0.6, 0.8],
                source="human",
                policy="human",
                seed=seed,
            )
        )
    ids.append(post_trial(robot, cssts=[("shoulder", "shoulder")] * 2, ncovs=[0.6, 0.95], seed=10))
    ids.append(
        post_trial(
            robot,
            cssts=[("shoulder", "dotted"), ("bottom_hem", "bottom_hem")],
            ncovs=[0.4, 0.8],
            outcomes=["ok", "grasp_failure"],
            seed=11,
        )
    )
    ids.append(post_trial(robot, cssts=[("neck_point", "solid")] * 2, ncovs=[0.55, 0.65], seed=12))
    return ids


@pytest.fixture(scope="module")
def shared(shared_live):
    """The module's read-only service, filled once: its live, robot (client) and ids (trials)."""
    with shared_live.client(ROBOT_KEY) as robot:
        yield SimpleNamespace(live=shared_live, robot=robot, ids=fill_service(robot))


@pytest.fixture
def filled(live, robot) -> list[str]:
    """The test's own service, filled the same way, for tests that add to it or stop it."""
    return fill_service(robot)


def heatmap_cells(page, heatmap_id: str) -> dict[tuple[str, str], tuple[str, str]]:
    """(k, l) -> (score text, M text) of every upper-triangle cell of one heatmap."""
    rows = page.eval_on_selector_all(
        f"#{heatmap_id} td[data-k]",
        "cells => cells.map(c => [c.dataset.k, c.dataset.l,"
        " c.querySelector('.score').textContent, c.querySelector('.count').textContent])",
    )
    return {(k, l): (score, count) for k, l, score, count in rows}


def expected_cells(entries: list[dict]) -> dict[tuple[str, str], tuple[str, str]]:
    types = ["shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline"]
    cells = {(k, l): ("—", "M 0") for i, k in enumerate(types) for l in types[i:]}
    for e in entries:
        cells[(e["k"], e["l"])] = (f"{e['score']:.3f}", f"M {e['trials']}")
    return cells


def wait_for_version(page, version: int) -> None:
    page.wait_for_function(
        "v => document.getElementById('version-label').textContent.startsWith(`version ${v} of ${v}`)",
        arg=version,
    )


def test_the_dashboard_loads_with_no_console_error_and_only_local_requests(browser, shared):
    live, filled = shared.live, shared.ids
    page, console = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    page.wait_for_selector("#trials svg[data-kind=thumbnail] image")
    page.wait_for_timeout(2500)  # a poll or two more
    assert console.errors == []
    assert console.requests, "the page made no request"
    # the service's own URLs, and blob: URLs of the images it served
    local = (live.url + "/", "blob:" + live.url + "/")
    assert all(url.startswith(local) for url in console.requests), console.requests


def test_the_heatmaps_show_the_numbers_of_get_decision_matrix(browser, shared):
    live, robot, filled = shared.live, shared.robot, shared.ids
    page, _ = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    everything = robot.get("/v1/decision-matrix").json()
    human = robot.get("/v1/decision-matrix", params={"sources": "human"}).json()
    assert everything["entries"] and human["entries"]
    assert heatmap_cells(page, "heatmap-all") == expected_cells(everything["entries"])
    assert heatmap_cells(page, "heatmap-init") == expected_cells(human["entries"])
    # U and U_init differ where robot trials were counted
    assert heatmap_cells(page, "heatmap-all") != heatmap_cells(page, "heatmap-init")


def test_moving_the_slider_shows_an_older_versions_numbers(browser, shared):
    live, robot, filled = shared.live, shared.robot, shared.ids
    page, _ = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    history = robot.get("/v1/decision-matrix/history").json()["versions"]
    slider = page.locator("#version-slider")
    slider.focus()
    page.keyboard.press("Home")
    assert page.locator("#version-label").text_content().startswith(f"version 1 of {len(filled)}")
    assert heatmap_cells(page, "heatmap-all") == expected_cells(history[0]["entries"])
    # one step right: the second version, with the cell that trial changed ringed
    page.keyboard.press("ArrowRight")
    assert page.locator("#version-label").text_content().startswith(f"version 2 of {len(filled)}")
    assert heatmap_cells(page, "heatmap-all") == expected_cells(history[1]["entries"])
    ringed = page.eval_on_selector_all(
        "#heatmap-all td.changed", "cells => cells.map(c => [c.dataset.k, c.dataset.l])"
    )
    assert ringed == [list(HUMAN[1])]


def test_play_runs_the_history_to_the_latest_version(browser, shared):
    live, filled = shared.live, shared.ids
    page, _ = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    page.locator("#version-slider").focus()
    page.keyboard.press("Home")
    page.evaluate(
        """() => {
            window.seen = [];
            new MutationObserver(() => window.seen.push(
                document.getElementById('version-label').textContent.split(' ')[1])
            ).observe(document.getElementById('version-label'), {childList: true});
        }"""
    )
    page.click("#play")
    wait_for_version(page, len(filled))
    assert page.locator("#play").text_content().strip() == "▶ Play"
    seen = [int(v) for v in page.evaluate("window.seen")]
    assert seen[: len(filled) - 1] == list(range(2, len(filled) + 1))


def test_a_trial_posted_through_the_api_appears_without_a_reload(browser, live, robot, filled):
    page, console = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    page.evaluate("window.notReloaded = true")
    new_id = "live-trial-0001"
    post_trial(robot, cssts=[("dotted", "neckline")], ncovs=[0.77], seed=20, trial_id=new_id)
    page.wait_for_selector(f'[data-trial-id="{new_id}"] svg[data-kind=thumbnail] image')
    wait_for_version(page, len(filled) + 1)
    assert page.evaluate("window.notReloaded") is True
    cell = heatmap_cells(page, "heatmap-all")[("dotted", "neckline")]
    assert cell == ("0.770", "M 1")
    assert console.errors == []


def test_an_open_trial_shows_its_steps_as_they_come(browser, live, robot, filled):
    page, _ = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    trial = post_trial(robot, cssts=[("shoulder", "solid")], ncovs=[0.5], seed=30, close=False)
    card = page.locator(f'[data-trial-id="{trial}"]')
    card.locator("[data-step='1']").wait_for()
    assert "open" in card.get_attribute("class")
    assert "in progress" in card.text_content()


def test_failures_are_marked_on_the_trial_and_listed(browser, shared):
    live, filled = shared.live, shared.ids
    page, _ = open_page(browser, live, "/dashboard")
    failed_id = filled[4]
    card = page.locator(f'[data-trial-id="{failed_id}"]')
    card.wait_for()
    assert "failed" in card.get_attribute("class").split()
    assert card.locator("[data-step='2'] .badge.failure").text_content() == "grasp failure"
    assert "not counted" in card.text_content()
    assert "1 grasp failure" in page.locator("#failure-summary").text_content()
    assert failed_id[:8] in page.locator("#failure-list").text_content()
    # the filter keeps only that trial
    page.check("#only-failed")
    page.wait_for_function("() => document.querySelectorAll('#trials article').length === 1")
    assert page.locator("#trials article").get_attribute("data-trial-id") == failed_id


def test_each_step_shows_its_whole_image_with_the_pair_and_a_seam_map_overlay(browser, shared):
    live, robot, filled = shared.live, shared.robot, shared.ids
    page, _ = open_page(browser, live, "/dashboard")
    trial = robot.get(f"/v1/trials/{filled[3]}").json()
    step = trial["steps"][0]
    box = page.locator(f'[data-trial-id="{trial["id"]}"] [data-step="1"]')
    thumb = box.locator("svg[data-kind=thumbnail]")
    thumb.locator("image.seam-overlay").wait_for(state="attached")
    # the whole image: its viewBox is the image's, drawn with "meet" (no crop)
    assert thumb.get_attribute("viewBox") == "0 0 320 240"
    assert thumb.get_attribute("preserveAspectRatio") == "xMidYMid meet"
    assert thumb.locator("image.base").get_attribute("href").startswith("blob:")
    left, right = thumb.locator("circle.grasp-L"), thumb.locator("circle.grasp-R")
    assert float(left.get_attribute("cx")) == pytest.approx(step["left"]["x"])
    assert float(left.get_attribute("cy")) == pytest.approx(step["left"]["y"])
    assert float(right.get_attribute("cx")) == pytest.approx(step["right"]["x"])
    assert float(right.get_attribute("cy")) == pytest.approx(step["right"]["y"])
    # no placeholder: the seam-map is an overlay, hidden until toggled
    assert "no seam-map" not in box.text_content()
    overlay = thumb.locator("image.seam-overlay")
    assert not overlay.is_visible()
    page.check("#overlay-all")
    assert overlay.is_visible()
    # the thumbnail drawn is the one the service stores
    natural = page.evaluate(
        """async (href) => {
            const img = new Image(); img.src = href; await img.decode();
            return [img.naturalWidth, img.naturalHeight];
        }""",
        thumb.locator("image.base").get_attribute("href"),
    )
    assert natural == [320, 240]


def test_a_square_step_image_is_shown_whole_and_enlarges_with_its_overlay(browser, live, robot):
    trial = post_trial(robot, cssts=[("shoulder", "bottom_hem")], ncovs=[0.6], size=(640, 640))
    page, console = open_page(browser, live, "/dashboard")
    tile = page.locator(f'[data-trial-id="{trial}"] [data-step="1"] button.thumb')
    tile.locator("image.seam-overlay").wait_for(state="attached")
    box = tile.bounding_box()
    assert box["width"] == pytest.approx(box["height"], abs=2)  # the tile is square, as the image
    tile.click()
    dialog = page.locator("#image-dialog")
    dialog.wait_for(state="visible")
    big = dialog.locator("svg[data-kind=image]")
    big.locator("image.base").wait_for(state="attached")
    assert big.get_attribute("viewBox") == "0 0 640 640"
    natural = page.evaluate(
        """async (href) => {
            const img = new Image(); img.src = href; await img.decode();
            return [img.naturalWidth, img.naturalHeight];
        }""",
        big.locator("image.base").get_attribute("href"),
    )
    assert natural == [640, 640]  # the full image, not the thumbnail
    assert big.bounding_box()["width"] > 2 * box["width"]
    overlay = big.locator("image.seam-overlay")
    assert not overlay.is_visible()
    page.check("#dialog-overlay")
    assert overlay.is_visible()
    assert big.locator("circle.grasp-L").count() == 1
    page.click("#image-dialog-close")
    dialog.wait_for(state="hidden")
    assert console.errors == []


def test_per_step_curves_have_one_series_per_policy_with_bands(browser, shared):
    live, robot = shared.live, shared.robot
    page, _ = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#chart-ncov polygon")
    legend = page.locator("#stats-legend").text_content()
    assert "human" in legend and "sis" in legend
    # human: 3 counted trials of 3 steps; its table row shows the API's means
    stats = robot.get("/v1/stats/steps", params={"policy": "human"}).json()
    row = page.locator("#stats-table tr", has_text="human").locator("td").all_text_contents()
    assert row[:2] == ["human", "3"]
    assert row[2:5] == [f"{s['ncov_mean']:.2f}" for s in stats]
    # a band for each policy with at least two trials per step (human, sis)
    assert page.locator("#chart-ncov polygon").count() == 2
    assert page.locator("#chart-iou polygon").count() == 1  # only human posted IoU


def test_the_statistics_are_asked_for_every_policy_the_service_lists(browser, shared):
    from sis_contract.policies import DEMONSTRATION_POLICY, SERVED_POLICIES

    live = shared.live
    page, console = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#chart-ncov polygon")  # drawn once every policy's steps are in
    asked = {
        parse_qs(urlsplit(url).query)["policy"][0]
        for url in console.requests
        if urlsplit(url).path == "/v1/stats/steps"
    }
    assert asked == {DEMONSTRATION_POLICY, *SERVED_POLICIES}


def test_a_viewer_key_sees_the_dashboard(browser, shared):
    live, filled = shared.live, shared.ids
    page, console = open_page(browser, live, "/dashboard", key=VIEWER_KEY)
    wait_for_version(page, len(filled))
    assert page.locator("#heatmap-all td[data-trials='2']").count() == 1
    assert console.errors == []


def test_without_a_key_the_page_asks_for_one_and_then_loads(browser, shared):
    live, filled = shared.live, shared.ids
    page, _ = open_page(browser, live, "/dashboard", key=None)
    dialog = page.locator("#key-dialog")
    dialog.wait_for(state="visible")
    assert "needs an API key" in page.locator("#key-reason").text_content()
    page.fill("#key-input", VIEWER_KEY)
    page.click("#key-save")
    wait_for_version(page, len(filled))
    assert page.evaluate("sessionStorage.getItem('sis-api-key')") == VIEWER_KEY
    assert not dialog.is_visible()


def test_a_wrong_key_says_so(browser, shared):
    live = shared.live
    page, _ = open_page(browser, live, "/dashboard", key="not-a-valid-key")
    page.locator("#key-dialog").wait_for(state="visible")
    assert "not valid" in page.locator("#key-reason").text_content()
    page.click("#key-cancel")
    banner = page.locator("#banner")
    banner.wait_for(state="visible")
    assert "X-API-Key is not valid" in banner.text_content()


def test_a_dead_service_is_reported_on_the_page(browser, live, filled):
    page, _ = open_page(browser, live, "/dashboard")
    wait_for_version(page, len(filled))
    live.stop()
    page.wait_for_function(
        "() => document.getElementById('live').textContent.includes('unreachable')", timeout=20_000
    )
    assert "Service unreachable" in page.locator("#banner").text_content()
