"""The OpenAPI page at ``/docs``, served from the installed package with no CDN.

FastAPI's own ``/docs`` loads Swagger UI from a CDN, a blank page on an offline robot
cell. Here the page is the same Swagger UI (``get_swagger_ui_html``) with its script and
stylesheet taken from the pinned ``swagger-ui-bundle-v2`` package (its
``swagger_ui_path`` folder) and served under ``/docs/assets/``. ``/redoc`` is off: one
page, with every asset local.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse

from service.api.problems import Problem

ASSETS = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "favicon-32x32.png": "image/png",
}


def assets_dir() -> Path:
    from swagger_ui_bundle import swagger_ui_path

    return Path(str(swagger_ui_path))


def install(app: FastAPI) -> None:
    """Add ``GET /docs`` and its assets; create the app with ``docs_url=None``."""
    folder = assets_dir()

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon-32x32.png",
            oauth2_redirect_url="/docs/oauth2-redirect",
        )

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/docs/assets/{name}", include_in_schema=False)
    def swagger_asset(name: str) -> FileResponse:
        media_type = ASSETS.get(name)
        if media_type is None:
            raise Problem(404, "Not found", f"no API-docs asset {name!r}", "not-found")
        return FileResponse(
            folder / name, media_type=media_type, headers={"Cache-Control": "max-age=86400"}
        )
