"""``GET /docs``: Swagger UI served from this server's static files, so it works offline.

The Swagger UI files are vendored in ``static/vendor/swagger-ui`` (see its VERSION note);
FastAPI's default page would load them from a CDN. ReDoc is off: it exists only on a CDN.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse

__all__ = ["SWAGGER_UI_STATIC", "router"]

SWAGGER_UI_STATIC = "/static/vendor/swagger-ui"

router = APIRouter(include_in_schema=False)


@router.get("/docs", response_class=HTMLResponse)
def swagger_ui() -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="Demeanor API",
        swagger_js_url=f"{SWAGGER_UI_STATIC}/swagger-ui-bundle.js",
        swagger_css_url=f"{SWAGGER_UI_STATIC}/swagger-ui.css",
        swagger_favicon_url=f"{SWAGGER_UI_STATIC}/favicon-32x32.png",
    )
