"""The dashboard's HTML shells and assets: served offline, from this origin only."""

from __future__ import annotations

import json
import re

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.dashboard.router import STATIC_DIR
from service.settings import Settings
from tests.dashboard import live

TEMPLATES_DIR = STATIC_DIR.parent / "templates"
SVG_NAMESPACE = "http://www.w3.org/2000/svg"


@pytest.fixture
def client(tmp_path):
    """The service on SQLite (the pages read no database); keys configured, none sent:
    the pages are shells and load without a key."""
    settings = Settings(data_dir=tmp_path, api_keys=["robot:robot-key-12345"])
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        yield client


@pytest.mark.parametrize(
    ("path", "script"),
    [("/dashboard", "dashboard.js"), ("/dashboard/demonstration", "demonstration.js")],
)
def test_each_page_is_html_with_a_self_only_content_security_policy(client, path, script):
    r = client.get(path)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    policy = r.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "script-src 'self'" in policy
    assert f'src="/dashboard/static/{script}?v=' in r.text
    for asset in re.findall(r'(?:src|href)="(/dashboard/static/[^"?]+)', r.text):
        assert client.get(asset).status_code == 200, asset


@pytest.mark.parametrize(
    ("name", "media_type"),
    [
        ("dashboard.js", "text/javascript"),
        ("common.js", "text/javascript"),
        ("style.css", "text/css"),
        ("favicon.svg", "image/svg+xml"),
    ],
)
def test_assets_are_served_with_their_media_type(client, name, media_type):
    r = client.get(f"/dashboard/static/{name}")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith(media_type)
    assert r.content == (STATIC_DIR / name).read_bytes()


@pytest.mark.parametrize(
    "name", ["missing.js", "..%2Frouter.py", "__init__.py", ".hidden.js", "router.py"]
)
def test_anything_else_under_static_is_a_404_problem(client, name):
    r = client.get(f"/dashboard/static/{name}")
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/problem+json")


def test_no_asset_or_template_names_another_origin():
    files = [*STATIC_DIR.iterdir(), *TEMPLATES_DIR.iterdir()]
    assert {p.suffix for p in files} >= {".js", ".css", ".html"}
    for path in files:
        text = path.read_text().replace(SVG_NAMESPACE, "")
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, re.I), path.name
        assert "@import" not in text and "@font-face" not in text, path.name


def test_every_module_a_page_imports_is_shipped():
    for script in STATIC_DIR.glob("*.js"):
        for imported in re.findall(r'from "\./([^"]+)"', script.read_text()):
            assert (STATIC_DIR / imported).is_file(), f"{script.name} imports {imported}"


def test_a_missing_chromium_is_an_error_that_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setattr(live.shutil, "which", lambda name: None)
    monkeypatch.setattr(live, "DEBIAN_CHROMIUM", tmp_path / "no-chromium-here")
    with pytest.raises(FileNotFoundError, match="apt-get install chromium"):
        live.chromium_path()


@pytest.mark.browser
def test_the_browser_tests_use_debians_chromium():
    assert live.chromium_path().resolve().is_file()


def test_the_comparison_says_which_trials_it_compares(client):
    from sis_contract.policies import COUNTED_RULE

    text = client.get("/dashboard").text
    analysis = text[text.index('id="compare-analysis"') :].split("</p>")[0]
    assert "counted trials" in analysis and COUNTED_RULE in analysis
    assert "every trial" in analysis


def _vocabulary(html: str) -> dict:
    """The JSON a page embeds for its scripts (``#sis-vocabulary``)."""
    match = re.search(r'<script type="application/json" id="sis-vocabulary">(.*?)</script>', html)
    assert match is not None, "the page embeds no vocabulary"
    return json.loads(match.group(1))


@pytest.mark.parametrize("path", ["/dashboard", "/dashboard/demonstration"])
def test_each_page_carries_the_contracts_policies_and_types(client, path):
    from service.dmim.select import default_order
    from sis_contract.policies import DEMONSTRATION_POLICY, SERVED_POLICIES
    from sis_contract.vocabulary import DM_TYPES

    vocabulary = _vocabulary(client.get(path).text)
    assert vocabulary["policies"] == [DEMONSTRATION_POLICY, *SERVED_POLICIES]
    assert {"sis-ucb", "mask-random", "mask-farthest"} <= set(vocabulary["policies"])
    assert vocabulary["dm_types"] == list(DM_TYPES)
    assert [tuple(c) for c in vocabulary["default_order"]] == default_order()
    assert vocabulary["demonstration_policy"] == DEMONSTRATION_POLICY


def test_no_script_holds_its_own_copy_of_the_policies_or_types():
    for script in STATIC_DIR.glob("*.js"):
        text = script.read_text()
        assert not re.search(r'\[\s*"shoulder",\s*"bottom_hem"', text), script.name
        assert not re.search(r'"sis-init",\s*"sis-no-seams"', text), script.name
