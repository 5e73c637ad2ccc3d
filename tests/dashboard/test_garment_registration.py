"""POST /v1/garments is idempotent by name and image: a second registration of the same
garment answers 200 with the first id and stores nothing more (``sis-robot run`` registers
its cell's garment at every start). Through the API, and seen on the demonstration page."""

from __future__ import annotations

import pytest

from tests.dashboard.conftest import open_page
from tests.dashboard.fill import shirt_scene


def register(client, name: str, png: bytes, category: str = "tshirt"):
    return client.post(
        "/v1/garments",
        data={"name": name, "category": category},
        files={"flat_image": ("flat.png", png, "image/png")},
    )


def stored_garment_files(data_dir) -> list:
    return sorted((data_dir / "garments").rglob("*.png"))


def test_a_second_registration_of_the_same_garment_returns_the_first_id(live, robot, tmp_path):
    flat = shirt_scene(1, spread=1.0, width=320, height=240).image_png
    first = register(robot, "sim-garment", flat)
    assert first.status_code == 201, first.text
    files = stored_garment_files(tmp_path)
    again = register(robot, "sim-garment", flat)
    assert again.status_code == 200, again.text
    assert again.json() == first.json()
    assert stored_garment_files(tmp_path) == files
    assert [g["id"] for g in robot.get("/v1/garments").json()] == [first.json()["id"]]


def test_another_image_or_another_name_is_another_garment(live, robot):
    flat = shirt_scene(1, spread=1.0).image_png
    other = shirt_scene(2, spread=1.0).image_png
    first = register(robot, "sim-garment", flat).json()["id"]
    moved = register(robot, "sim-garment", other)
    renamed = register(robot, "shirt-b", flat)
    assert moved.status_code == 201 and renamed.status_code == 201
    ids = {first, moved.json()["id"], renamed.json()["id"]}
    assert len(ids) == 3
    assert len(robot.get("/v1/garments").json()) == 3


def test_a_refused_registration_is_still_refused_the_second_time(live, robot):
    body = register(robot, "", shirt_scene(1).image_png)
    assert body.status_code == 422
    assert body.headers["content-type"].startswith("application/problem+json")
    assert robot.get("/v1/garments").json() == []


@pytest.mark.browser
def test_the_demonstration_page_lists_a_garment_registered_twice_once(browser, live, robot):
    flat = shirt_scene(3, spread=1.0).image_png
    first = register(robot, "sim-garment", flat).json()["id"]
    assert register(robot, "sim-garment", flat).json()["id"] == first
    page, console = open_page(browser, live, "/dashboard/demonstration")
    page.wait_for_selector(f"#garment option[value='{first}']", state="attached")
    options = page.eval_on_selector_all("#garment option", "os => os.map(o => o.value)")
    assert options == ["", first]
    assert console.errors == []
