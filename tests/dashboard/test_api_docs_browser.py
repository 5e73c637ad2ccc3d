"""``/docs`` in a real headless Chromium with the network cut off but for the service.

Every request that leaves the service's origin is refused (as on an offline robot cell)
and recorded; the page must still list the API's operations.
"""

from __future__ import annotations

import pytest

from tests.dashboard.conftest import Console


def offline_page(browser, live):
    """A tab where any request outside the service's origin is aborted and recorded."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    outside: list[str] = []

    def route(route):
        url = route.request.url
        if url.startswith(live.url + "/") or url.startswith("data:") or url.startswith("blob:"):
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.set_default_timeout(20_000)
    return page, Console(page), outside


@pytest.mark.browser
def test_docs_offline_lists_the_operations(browser, shared_live):
    page, console, outside = offline_page(browser, shared_live)
    page.goto(shared_live.url + "/docs")
    page.wait_for_selector(".opblock-summary-path")
    paths = set(page.locator(".opblock-summary-path").all_text_contents())
    spec = page.evaluate("fetch('/openapi.json').then(r => r.json())")
    expected = set(spec["paths"])
    assert {"/v1/grasp", "/v1/seams", "/v1/coverage", "/v1/garments", "/v1/trials"} <= expected
    # Swagger UI breaks long paths with zero-width spaces
    shown = {p.replace("\u200b", "") for p in paths}
    assert shown == expected
    assert outside == []
    assert console.errors == []
    assert all(url.startswith(shared_live.url + "/") for url in console.requests)
    assert not page.locator(".errors-wrapper").count()


def test_the_docs_assets_come_from_the_service(shared_live):
    with shared_live.client() as client:
        html = client.get("/docs").text
        assert "/docs/assets/swagger-ui-bundle.js" in html
        assert "cdn" not in html.lower()
        js = client.get("/docs/assets/swagger-ui-bundle.js")
        assert js.status_code == 200
        assert js.headers["content-type"].startswith("text/javascript")
        assert client.get("/docs/assets/swagger-ui.css").status_code == 200
        missing = client.get("/docs/assets/../settings.py")
        assert missing.status_code == 404
        unknown = client.get("/docs/assets/index.html")
        assert unknown.status_code == 404
        assert unknown.headers["content-type"].startswith("application/problem+json")
        assert client.get("/redoc").status_code == 404
