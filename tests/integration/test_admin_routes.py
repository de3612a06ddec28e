"""Route inventory: every researcher route refuses a caller without credentials.

Walks the real app's routes, so a route added later under /admin, /api/v1/admin or an export
path is covered without editing this test.
"""

from __future__ import annotations

import re
from typing import Any

from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute

from service.web.auth import LOGIN_PATH, require_researcher

PUBLIC = {("GET", LOGIN_PATH), ("POST", LOGIN_PATH)}
FILL = {"slug": "demo", "kind": "responses"}


def _flat_routes(app: Any) -> list[Any]:
    """Every effective route. FastAPI >= 0.16x keeps included routers as ``_IncludedRouter``
    entries whose ``effective_route_contexts()`` carry the final path and dependant."""
    flat: list[Any] = []
    for route in app.routes:
        if isinstance(route, APIRoute):
            flat.append(route)
        elif hasattr(route, "effective_route_contexts"):
            flat.extend(route.effective_route_contexts())
    return flat


def _researcher_routes(app: Any) -> list[tuple[str, str, Any]]:
    found = []
    for route in _flat_routes(app):
        path = route.path
        if not path or route.dependant is None:
            continue
        if not (path == "/admin" or path.startswith(("/admin/", "/api/v1/admin"))
                or "/export/" in path):
            continue
        for method in sorted(route.methods or ()):
            if (method, path) not in PUBLIC:
                found.append((method, path, route))
    return found


def _concrete(path: str) -> str:
    return re.sub(r"\{(\w+)(?::\w+)?\}", lambda m: FILL.get(m.group(1), "1"), path)


def _depends_on(dependant: Dependant, target: Any) -> bool:
    return any(d.call is target or _depends_on(d, target) for d in dependant.dependencies)


def test_inventory_is_not_empty(app: Any) -> None:
    paths = {(method, path) for method, path, _ in _researcher_routes(app)}
    for expected in [("GET", "/admin"), ("POST", "/admin/logout"),
                     ("GET", "/api/v1/admin/studies")]:
        assert expected in paths


def test_every_researcher_route_depends_on_require_researcher(app: Any) -> None:
    missing = [(m, p) for m, p, route in _researcher_routes(app)
               if not _depends_on(route.dependant, require_researcher)]
    assert missing == []


def test_every_researcher_route_refuses_without_credentials(client: Any) -> None:
    answers = {}
    for method, path, _ in _researcher_routes(client.app):
        response = client.request(method, _concrete(path), follow_redirects=False)
        location = response.headers.get("location", "")
        redirect_to_login = response.status_code in (302, 303, 307) and location.startswith(
            LOGIN_PATH
        )
        answers[(method, path)] = response.status_code
        assert response.status_code in (401, 403) or redirect_to_login, (method, path, response)
    assert answers  # the loop ran


def test_a_bogus_session_cookie_is_ignored(client: Any) -> None:
    client.cookies.set("demeanor_session", "eyJ1c2VyX2lkIjogMX0=.forged.signature")
    response = client.get("/admin", follow_redirects=False)
    assert response.status_code == 303
    assert client.get("/api/v1/admin/studies").status_code == 401
