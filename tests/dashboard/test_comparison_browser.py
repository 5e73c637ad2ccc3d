"""The dashboard answers "which policy wins": per-step Welch p-values and a winner marker,
95 % bands inside [0, 1], the CSST the matrix picks now, a colour scale that separates
close scores, and a page that fits 800 px."""

from __future__ import annotations

import re

import pytest

from tests.dashboard.conftest import ROBOT_KEY, open_page
from tests.dashboard.fill import post_trial

pytestmark = pytest.mark.browser

SIS_NCOVS = [[0.52, 0.80, 0.93], [0.55, 0.84, 0.95], [0.50, 0.78, 0.92], [0.56, 0.82, 0.96]]
RANDOM_NCOVS = [[0.50, 0.55, 0.60], [0.40, 0.62, 0.70], [0.53, 0.50, 0.58], [0.47, 0.60, 0.65]]


@pytest.fixture(scope="module")
def compared(shared_live):
    """Four sis and four random trials: sis covers more from step 2, and the matrix's
    scores of U (sis only: a baseline does not teach the matrix) lie 0.04 apart."""
    with shared_live.client(ROBOT_KEY) as robot:
        for seed, ncovs in enumerate(SIS_NCOVS):
            csst = ("shoulder", "shoulder") if seed % 2 else ("shoulder", "bottom_hem")
            post_trial(robot, cssts=[csst] * 3, ncovs=ncovs, policy="sis", seed=seed, images=False)
        for seed, ncovs in enumerate(RANDOM_NCOVS):
            post_trial(
                robot, cssts=[("solid", "dotted")] * 3, ncovs=ncovs, policy="random",
                seed=10 + seed, images=False,
            )  # fmt: skip
        yield shared_live, robot


def test_each_step_shows_welchs_p_value_and_the_winner(browser, compared):
    live, robot = compared
    page, console = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#compare-table tr[data-step='3']")
    assert page.input_value("#compare-a") == "sis" and page.input_value("#compare-b") == "random"
    ab = robot.get("/v1/stats/compare", params={"a": "sis", "b": "random"}).json()
    ba = robot.get("/v1/stats/compare", params={"a": "random", "b": "sis"}).json()
    for forward, backward in zip(ab, ba, strict=True):
        row = page.locator(f"#compare-table tr[data-step='{forward['step']}']")
        cells = row.locator("td").all_text_contents()
        assert cells[3] == ("< 0.001" if forward["p_ncov"] < 0.001 else f"{forward['p_ncov']:.3f}")
        assert cells[4] == (
            "< 0.001" if backward["p_ncov"] < 0.001 else f"{backward['p_ncov']:.3f}"
        )
        winner = row.locator("td.winner").get_attribute("data-winner")
        assert winner == ("sis" if forward["p_ncov"] < 0.05 else "")
    # step 1 is a tie, steps 2 and 3 go to sis
    assert ab[0]["p_ncov"] > 0.05 and ab[1]["p_ncov"] < 0.05 and ab[2]["p_ncov"] < 0.05
    assert "sis covers more at steps 2, 3" in page.locator("#compare-summary").text_content()
    stars = page.eval_on_selector_all(
        "#chart-ncov .win-star", "s => s.map(x => [x.dataset.step, x.dataset.policy])"
    )
    assert stars == [["2", "sis"], ["3", "sis"]]
    # swapping the pair swaps the columns: random never wins
    page.select_option("#compare-a", "random")
    page.select_option("#compare-b", "sis")
    page.wait_for_function(
        "() => document.querySelector('#compare-table th:nth-child(4)').textContent"
        " === 'p(random > sis)'"
    )
    assert page.eval_on_selector_all(
        "#compare-table td.winner", "c => c.map(x => x.dataset.winner)"
    ) == ["", "sis", "sis"]
    assert console.errors == []


def polygon_ys(points: str) -> list[float]:
    return [float(p.split(",")[1]) for p in points.split()]


def test_the_bands_stay_within_0_and_1(browser, live, robot):
    """Two human trials far apart: their t-interval runs from below 0 to above 1."""
    for seed, ncovs in enumerate(([0.05, 0.1], [0.99, 0.97])):
        post_trial(
            robot, cssts=[("neck_point", "neckline")] * 2, ncovs=ncovs, ious=ncovs,
            source="human", policy="human", seed=20 + seed, images=False,
        )  # fmt: skip
    human = robot.get("/v1/stats/steps", params={"policy": "human"}).json()
    assert human[0]["ncov_ci95"][1] > 1.5 and human[0]["ncov_ci95"][0] < -0.5  # unclipped
    page, _ = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#chart-ncov polygon[data-policy='human']")
    for chart in ("#chart-ncov", "#chart-iou"):
        root = page.locator(f"{chart} svg")
        y0, y1 = float(root.get_attribute("data-y0")), float(root.get_attribute("data-y1"))
        polygons = root.locator("polygon")
        assert polygons.count() >= 1
        for i in range(polygons.count()):
            ys = polygon_ys(polygons.nth(i).get_attribute("points"))
            assert all(y1 - 1e-6 <= y <= y0 + 1e-6 for y in ys), (chart, ys, y0, y1)
        # the axis tops at 1: no tick above it
        ticks = [
            float(t)
            for t in root.locator("text").all_text_contents()
            if re.fullmatch(r"\d\.\d\d", t)
        ]
        assert max(ticks) == 1.0
    # the human band at step 1 touches both ends of the range
    ys = polygon_ys(
        page.locator("#chart-ncov polygon[data-policy='human']").get_attribute("points")
    )
    y0 = float(page.locator("#chart-ncov svg").get_attribute("data-y0"))
    y1 = float(page.locator("#chart-ncov svg").get_attribute("data-y1"))
    assert min(ys) == pytest.approx(y1) and max(ys) == pytest.approx(y0)


def test_the_csst_the_matrix_picks_now_is_marked(browser, compared):
    live, robot = compared
    page, _ = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#heatmap-all td[data-chosen]")
    entries = robot.get("/v1/decision-matrix").json()["entries"]
    best = max(entries, key=lambda e: (e["score"], e["trials"]))
    chosen = page.eval_on_selector_all(
        "#heatmap-all td[data-chosen]", "c => c.map(x => [x.dataset.k, x.dataset.l])"
    )
    assert chosen == [[best["k"], best["l"]]]
    assert page.locator("#heatmap-all td[data-chosen] .chosen-mark").text_content() == "▲"
    # the grasp API picks the same CSST when every type is among the candidates (two of
    # each, far enough apart to be a pair: DMIM's 64 px)
    candidates = {
        "crossings": [
            {"type": t, "x": 100.0 * i, "y": 50.0 * i, "w": 4, "h": 4}
            for i, t in enumerate(["shoulder", "shoulder", "bottom_hem", "bottom_hem", "neck_point", "neck_point"])
        ],
        "segments": [
            {"type": t, "x1": 100 + 100 * i, "y1": 500.0, "x2": 110 + 100 * i, "y2": 510.0}
            for i, t in enumerate(["solid", "solid", "dotted", "dotted", "neckline", "neckline"])
        ],
    }  # fmt: skip
    answer = robot.post("/v1/grasp", json={"candidates": candidates, "policy": "sis"})
    assert answer.status_code == 200, answer.text
    assert answer.json()["csst"] == [best["k"], best["l"]]
    line = page.locator("#next-csst").text_content()
    assert "Picked now" in line and f"{best['score']:.3f}" in line


def rgb(style: str) -> tuple[int, ...]:
    return tuple(int(v) for v in re.findall(r"\d+", style)[:3])


def test_close_scores_get_clearly_different_colours(browser, compared):
    live, robot = compared
    page, _ = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#heatmap-all td[data-score]")
    cells = page.eval_on_selector_all(
        "#heatmap-all td[data-score]",
        "c => c.map(x => [Number(x.dataset.score), getComputedStyle(x).backgroundColor,"
        " x.querySelector('.score').textContent])",
    )
    scores = sorted(cells)
    # the numbers are kept
    assert all(text == f"{score:.3f}" for score, _, text in scores)
    (lo, lo_colour, _), (hi, hi_colour, _) = scores[0], scores[-1]
    assert hi - lo < 0.45
    distance = sum(abs(a - b) for a, b in zip(rgb(lo_colour), rgb(hi_colour), strict=True))
    assert distance > 300  # the ends of the viridis scale, not two shades of one colour
    # the scale spans the scores of the whole history, shown on the legend's ticks
    history = robot.get("/v1/decision-matrix/history").json()["versions"]
    every = [e["score"] for v in history for e in v["entries"]]
    low, high = min(every), max(every)
    if high - low < 0.05:  # the narrowest span the scale takes
        low = max(0.0, (low + high) / 2 - 0.025)
        high = low + 0.05
    ticks = page.locator("#colour-legend .colour-ticks span").all_text_contents()
    assert ticks[0] == f"{low:.2f}" and ticks[-1] == f"{high:.2f}"


def test_the_page_fits_800_px(browser, live, robot):
    """Five-step trials with their images, two policies, as a lab's page has them."""
    for seed in range(4):
        post_trial(
            robot, cssts=[("shoulder", "bottom_hem")] * 5,
            ncovs=[0.3, 0.45, 0.6, 0.7, 0.8 - 0.1 * (seed % 2)],
            policy="sis" if seed % 2 else "random", seed=seed, size=(480, 360),
        )  # fmt: skip
    context = browser.new_context(viewport={"width": 800, "height": 1000})
    context.add_init_script(f"sessionStorage.setItem('sis-api-key', {ROBOT_KEY!r});")
    page = context.new_page()
    page.goto(live.url + "/dashboard")
    page.wait_for_selector("#compare-table tr[data-step='5']")
    page.wait_for_selector("#heatmap-all td[data-chosen]")
    page.wait_for_function(
        "() => document.querySelectorAll('#trials svg[data-kind=thumbnail]').length === 20"
    )
    assert page.evaluate("document.documentElement.scrollWidth") <= 800
    for selector in (
        "header.topbar",
        "#heatmap-all table",
        "#heatmap-init table",
        "#chart-ncov svg",
        "#compare-table",
        "#trials",
    ):
        box = page.locator(selector).bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= 800, (selector, box)
    context.close()


def test_policy_colours_are_the_documented_ones(browser, compared):
    live, _ = compared
    page, _ = open_page(browser, live, "/dashboard")
    page.wait_for_selector("#stats-legend .swatch")
    legend = page.eval_on_selector_all(
        "#stats-legend > span",
        "s => s.map(x => [x.textContent, getComputedStyle(x.querySelector('.swatch')).backgroundColor])",
    )
    documented = {"sis": (24, 100, 171), "random": (92, 103, 125)}
    assert {name: rgb(colour) for name, colour in legend} == documented
