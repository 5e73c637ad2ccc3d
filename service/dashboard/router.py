"""The dashboard's pages: the decision matrix's evolution, statistics, trials, demonstrations.

``GET /dashboard`` and ``GET /dashboard/demonstration`` are HTML shells rendered from
``templates/``; everything they show comes from the v1 API, fetched by the page's own
scripts in ``static/`` with the ``X-API-Key`` the person enters (kept in the tab's
sessionStorage). The words the scripts show (the decision matrix's types, its default
order, the policies) are the service's own lists, embedded in each page as JSON
(``vocabulary``), so the pages hold no copy of them. Every asset ships in this folder and
the pages' Content-Security-Policy allows nothing but this origin, so the dashboard works
offline and never reaches a CDN.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, HTMLResponse
from jinja2 import Environment, FileSystemLoader, select_autoescape

from service import __version__
from service.api.problems import Problem
from service.dmim.select import default_order
from sis_contract.policies import DEMONSTRATION_POLICY, SERVED_POLICIES
from sis_contract.vocabulary import DM_TYPES

HERE = Path(__file__).parent
STATIC_DIR = HERE / "static"
MEDIA_TYPES = {
    ".js": "text/javascript",
    ".css": "text/css",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".txt": "text/plain",
}
# The pages load scripts, styles and images from here only; blob: and data: carry the
# images fetched through the API with the key header (an <img src> cannot send it).
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; "
    "script-src 'self'; style-src 'self'; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'none'"
)

router = APIRouter(prefix="/dashboard", tags=["dashboard"], include_in_schema=False)
_templates = Environment(
    loader=FileSystemLoader(HERE / "templates"),
    autoescape=select_autoescape(["html"]),
    trim_blocks=True,
    lstrip_blocks=True,
)


def vocabulary() -> dict[str, object]:
    """What the pages' scripts read from ``#sis-vocabulary``: the decision matrix's types in
    its order (``sis_contract.vocabulary.DM_TYPES``), the CSSTs in the order the service
    breaks ties in (``service.dmim.select.default_order``), the policies whose trials the
    dashboard shows (human demonstrations' label, then those ``POST /v1/grasp`` serves)
    and the label a demonstration's trial carries."""
    return {
        "dm_types": list(DM_TYPES),
        "default_order": [list(csst) for csst in default_order()],
        "policies": [DEMONSTRATION_POLICY, *SERVED_POLICIES],
        "demonstration_policy": DEMONSTRATION_POLICY,
    }


def _page(template: str, title: str, **context) -> HTMLResponse:
    html = _templates.get_template(template).render(
        title=title, version=__version__, vocabulary=vocabulary(), **context
    )
    return HTMLResponse(
        html,
        headers={"Content-Security-Policy": CONTENT_SECURITY_POLICY, "Cache-Control": "no-cache"},
    )


@router.get("", response_class=HTMLResponse)
def dashboard() -> HTMLResponse:
    """The decision matrix's evolution, per-step statistics, recent trials and failures."""
    return _page("dashboard.html", "SIS dashboard")


@router.get("/demonstration", response_class=HTMLResponse)
def demonstration(request: Request) -> HTMLResponse:
    """Record a human demonstration step by step: U_init of the paper (Sec. IV-B-2, V-B-2).
    The cell field starts at ``SIS_DEFAULT_CELL``."""
    settings = request.app.state.settings
    return _page("demonstration.html", "SIS demonstration", default_cell=settings.default_cell)


@router.get("/static/{name}")
def static(name: str) -> FileResponse:
    """A file shipped in ``static/`` (flat folder; any other name is a 404)."""
    path = STATIC_DIR / name
    media_type = MEDIA_TYPES.get(path.suffix)
    if "/" in name or name.startswith(".") or media_type is None or not path.is_file():
        raise Problem(404, "Not found", f"no dashboard asset {name!r}", "not-found")
    return FileResponse(path, media_type=media_type, headers={"Cache-Control": "no-cache"})
