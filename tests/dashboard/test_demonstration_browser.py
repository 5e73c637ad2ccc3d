"""The demonstration page in a real headless Chromium: a person records a source=human trial.

Without a detector the page says so (POST /v1/seams answers 503) and the person picks the
seam type of each clicked point; with one (a stand-in pipeline with known crossings) a
click near a candidate takes its type and the step's seam-map is stored with it.
"""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from service.settings import Settings
from service.sfem.inference import SeamResult
from tests.dashboard.conftest import ROBOT_KEY, VIEWER_KEY, open_page
from tests.dashboard.fill import shirt_scene
from tests.dashboard.live import LiveService

pytestmark = pytest.mark.browser

W, H = 320, 240


def scene_file(tmp_path, seed: int, spread: float = 0.6):
    scene = shirt_scene(seed, spread=spread, width=W, height=H, colour=(40, 60, 120))
    path = tmp_path / f"scene-{seed}-{spread}.png"
    path.write_bytes(scene.image_png)
    return scene, path


def click_image(page, x: float, y: float) -> None:
    """Click the stage at image pixel (x, y)."""
    box = page.locator("#stage-svg").bounding_box()
    page.mouse.click(box["x"] + x * box["width"] / W, box["y"] + y * box["height"] / H)


def load_image(page, path) -> None:
    """Choose an image and wait until the detector has answered (the stage is redrawn then)."""
    page.set_input_files("#image-file", str(path))
    page.wait_for_selector("#stage-svg image")
    page.wait_for_function(
        "() => !document.getElementById('detector-status').textContent.startsWith('Looking')"
    )


def wait_message(page, text: str) -> str:
    page.wait_for_function(
        "t => document.getElementById('demo-message').textContent.includes(t)", arg=text
    )
    return page.locator("#demo-message").text_content()


def only_expected_errors(errors: list[str]) -> list[str]:
    """Console errors other than the browser's own line for the detector's 503."""
    return [e for e in errors if not ("status of 503" in e and "/v1/seams" in e)]


def test_a_demonstration_recorded_in_the_page_shows_up_in_get_trials(
    browser, live, robot, tmp_path
):
    page, console = open_page(browser, live, "/dashboard/demonstration")
    _, first = scene_file(tmp_path, 1)
    load_image(page, first)
    status = page.locator("#detector-status")
    page.wait_for_function(
        "() => document.getElementById('detector-status').textContent.includes('no seam detector')"
    )
    said = status.text_content()
    assert "This service has no seam detector installed" in said
    assert "choose each one's seam type from its list" in said
    assert "/v1/" not in said and "candidates" not in said  # the operator's words, not the API's
    assert page.input_value("#cell") == "sim"  # SIS_DEFAULT_CELL's default, sis demo's cell

    # step 1: B clicked left of A, so the API's left is B
    click_image(page, 250.0, 60.0)
    click_image(page, 70.0, 180.0)
    page.select_option("#point-a-type", "bottom_hem")
    page.select_option("#point-b-type", "shoulder")
    assert page.locator("#csst").text_content() == "CSST: shoulder × bottom hem"
    page.fill("#ncov", "0.62")
    page.fill("#iou", "0.5")
    page.click("#record")
    wait_message(page, "Step 1 recorded")
    assert page.locator("#record").text_content() == "Record step 2"

    # step 2 on a flatter shirt; it is flat, so the trial closes early
    _, second = scene_file(tmp_path, 2, spread=0.95)
    load_image(page, second)
    click_image(page, 60.0, 120.0)
    click_image(page, 260.0, 120.0)
    page.select_option("#point-a-type", "solid")
    page.select_option("#point-b-type", "solid")
    page.fill("#ncov", "0.93")
    page.click("#record")
    wait_message(page, "Step 2 recorded")
    page.check("#flattened")
    page.click("#close-trial")
    message = wait_message(page, "closed")
    assert "counted in U_init" in message

    trials = robot.get("/v1/trials", params={"source": "human"}).json()
    assert len(trials) == 1
    trial = trials[0]
    assert (trial["policy"], trial["status"], trial["flattened_early"]) == ("human", "closed", True)
    assert trial["counted"] is True
    steps = trial["steps"]
    assert [s["index"] for s in steps] == [1, 2, 3, 4, 5]
    assert [s["padded"] for s in steps] == [False, False, True, True, True]
    one, two = steps[0], steps[1]
    assert one["csst"] == ["shoulder", "bottom_hem"]
    assert one["left"] == pytest.approx({"x": 70.0, "y": 180.0}, abs=1.0)
    assert one["right"] == pytest.approx({"x": 250.0, "y": 60.0}, abs=1.0)
    assert (one["ncov"], one["iou"], one["outcome"]) == (0.62, 0.5, "ok")
    assert one["extra"]["point_types"] == ["shoulder", "bottom_hem"]
    assert (two["csst"], two["ncov"], two["iou"]) == (["solid", "solid"], 0.93, None)
    # the camera images came along, as sent
    for index, path in ((1, first), (2, second)):
        stored = robot.get(f"/v1/trials/{trial['id']}/steps/{index}/images/image")
        assert stored.status_code == 200
        assert stored.content == path.read_bytes()
    # and the demonstration is in U_init
    u_init = robot.get("/v1/decision-matrix", params={"sources": "human"}).json()
    assert [(e["k"], e["l"], e["trials"]) for e in u_init["entries"]] == [
        ("shoulder", "bottom_hem", 1)
    ]
    assert only_expected_errors(console.errors) == []


def fake_pipeline(scene):
    """A stand-in detector that finds the scene's two shoulders and one solid seam."""
    (sx1, sy1), (sx2, sy2) = scene.points["shoulder"]
    px, py = scene.points["solid"][0]
    solid = {"type": "solid", "orientation": "vertical", "confidence": 0.9}

    def detect(image, crossings_only=False):
        return SeamResult(
            segments=[solid | {"x1": px, "y1": py - 20, "x2": px, "y2": py + 20}],
            crossings=[
                {"type": "shoulder", "x": sx1, "y": sy1, "w": 12, "h": 12, "confidence": 0.8},
                {"type": "shoulder", "x": sx2, "y": sy2, "w": 12, "h": 12, "confidence": 0.8},
            ],
            seam_map=np.full((image.shape[0], image.shape[1], 3), (255, 0, 0), np.uint8),
        )

    return SimpleNamespace(detect=detect, loaded={"sle": "fake", "scd1": "fake", "scd2": "fake"})


def test_with_a_detector_a_click_takes_the_candidates_type_and_the_seam_map_is_stored(
    browser, live, robot, tmp_path
):
    scene, path = scene_file(tmp_path, 3)
    live.app.state.pipeline = fake_pipeline(scene)
    page, console = open_page(browser, live, "/dashboard/demonstration")
    load_image(page, path)
    page.wait_for_function(
        "() => document.getElementById('detector-status').textContent.includes('2 crossings')"
    )
    assert page.locator("#stage-svg .candidates rect").count() == 2
    assert page.locator("#stage-svg .candidates line").count() == 1
    (sx, sy) = scene.points["shoulder"][0]
    (px, py) = scene.points["solid"][0]
    click_image(page, sx + 3, sy - 2)  # near the first shoulder: snapped onto it
    click_image(page, px + 4, py + 5)  # near the solid seam: onto the segment
    assert page.locator("#point-a-type").input_value() == "shoulder"
    assert page.locator("#point-b-type").input_value() == "solid"
    page.fill("#ncov", "0.7")
    page.click("#record")
    wait_message(page, "Step 1 recorded")

    trial = robot.get("/v1/trials", params={"source": "human"}).json()[0]
    step = trial["steps"][0]
    assert step["csst"] == ["shoulder", "solid"]
    points = sorted([(sx, sy), (px, py + 5)])
    assert step["left"] == pytest.approx({"x": points[0][0], "y": points[0][1]}, abs=0.5)
    assert step["right"] == pytest.approx({"x": points[1][0], "y": points[1][1]}, abs=0.5)
    seam_map = robot.get(f"/v1/trials/{trial['id']}/steps/1/images/seam_map")
    assert seam_map.status_code == 200
    pixels = np.asarray(Image.open(io.BytesIO(seam_map.content)).convert("RGB"))
    assert pixels.shape == (H, W, 3) and (pixels == (255, 0, 0)).all()
    assert console.errors == []


def test_measure_fills_the_ncov_from_post_coverage_and_the_next_step_uses_that_image(
    browser, live, robot, tmp_path
):
    flat, _ = scene_file(tmp_path, 4, spread=1.0)
    registered = robot.post(
        "/v1/garments",
        data={"name": "blue tee", "category": "A"},
        files={"flat_image": ("flat.png", flat.image_png, "image/png")},
    )
    assert registered.status_code == 201, registered.text
    garment = registered.json()["id"]
    _, before = scene_file(tmp_path, 5, spread=0.5)
    _, after = scene_file(tmp_path, 6, spread=0.8)
    expected = robot.post(
        "/v1/coverage",
        data={"garment_id": garment},
        files={"image": ("after.png", after.read_bytes(), "image/png")},
    ).json()

    page, console = open_page(browser, live, "/dashboard/demonstration")
    page.wait_for_selector(f"#garment option[value='{garment}']", state="attached")
    load_image(page, before)
    click_image(page, 80.0, 100.0)
    click_image(page, 240.0, 100.0)
    page.select_option("#garment", garment)
    assert page.locator("#measure").is_disabled()  # no after-image yet
    page.set_input_files("#after-file", str(after))
    page.click("#measure")
    wait_message(page, "Measured")
    assert float(page.input_value("#ncov")) == pytest.approx(expected["ncov"], abs=1e-4)
    assert float(page.input_value("#iou")) == pytest.approx(expected["iou"], abs=1e-4)
    before_href = page.locator("#stage-svg image").get_attribute("href")
    page.click("#record")
    wait_message(page, "Step 1 recorded")
    page.wait_for_function(
        "h => document.querySelector('#stage-svg image').getAttribute('href') !== h",
        arg=before_href,
    )
    assert page.input_value("#ncov") == ""  # the next step's ncov is still to be measured

    trial = robot.get("/v1/trials", params={"source": "human"}).json()[0]
    assert trial["garment_id"] == garment
    assert trial["steps"][0]["ncov"] == pytest.approx(expected["ncov"], abs=1e-4)
    assert only_expected_errors(console.errors) == []


def test_a_viewer_key_cannot_record_and_is_told_why(browser, live, robot, tmp_path):
    page, _ = open_page(browser, live, "/dashboard/demonstration", key=VIEWER_KEY)
    _, path = scene_file(tmp_path, 7)
    load_image(page, path)
    click_image(page, 80.0, 100.0)
    click_image(page, 240.0, 100.0)
    page.fill("#ncov", "0.5")
    page.click("#record")
    message = wait_message(page, "Not recorded")
    assert "Forbidden" in message and "robot or admin key" in message
    assert robot.get("/v1/trials").json() == []


@pytest.mark.parametrize(
    ("points", "ncov", "reason"),
    [
        (0, "0.5", "click two grasp points"),
        (2, "", "enter or measure the ncov"),
        (2, "2.5", "ncov must be a number between 0 and 1.5"),
    ],
)
def test_incomplete_steps_are_refused_before_any_request(
    browser, live, robot, tmp_path, points, ncov, reason
):
    page, console = open_page(browser, live, "/dashboard/demonstration")
    _, path = scene_file(tmp_path, 8)
    load_image(page, path)
    for x in (80.0, 240.0)[:points]:
        click_image(page, x, 100.0)
    page.fill("#ncov", ncov)
    page.click("#record")
    assert reason in wait_message(page, "Not recorded")
    assert not any("/v1/trials" in url for url in console.requests if "limit=" not in url)
    assert robot.get("/v1/trials").json() == []


def test_a_file_that_is_not_an_image_is_reported(browser, live, tmp_path):
    page, _ = open_page(browser, live, "/dashboard/demonstration")
    bad = tmp_path / "notes.png"
    bad.write_bytes(b"this is not a picture")
    page.set_input_files("#image-file", str(bad))
    assert "is not an image the browser can show" in wait_message(page, "notes.png")


def test_the_cell_field_starts_at_the_configured_cell(browser, tmp_path):
    settings = Settings(data_dir=tmp_path, api_keys=[f"robot:{ROBOT_KEY}"], default_cell="lab-a")
    service = LiveService(settings).start()
    try:
        page, console = open_page(browser, service, "/dashboard/demonstration")
        assert page.input_value("#cell") == "lab-a"
        assert console.errors == []
    finally:
        service.stop()
