"""Authorisation of every route, table-driven (issue 6, acceptance): each route of the OpenAPI
document plus every non-schema route of ``app.routes`` (dashboard pages, figure data, CSV
exports, login) × {anonymous, gateway key, viewer, engineer, admin} gets the status class its
policy says: 401 (anonymous) / 403 (authenticated but not allowed) or allowed (anything else;
a 404/409/422 means the request got past access control). SQLite and PostgreSQL.

A route missing from POLICY is held to the default policy (a read needs a viewer; any other
method at least an engineer), so a route added later cannot be open by accident.
"""

from __future__ import annotations

import re

from tests.security.conftest import SCOPED, UNSCOPED, World

ROLES = ("anonymous", "gateway", "viewer", "engineer", "admin")
# Who may pass, per policy.
ALLOWED = {
    "public": set(ROLES),
    "viewer": {"viewer", "engineer", "admin"},
    "engineer": {"engineer", "admin"},
    "admin": {"admin"},
    "upload": {"gateway", "engineer", "admin"},  # gateway: only to its scoped crossing
}
API = "/api/v1"
POLICY: dict[tuple[str, str], str] = {
    # monitoring probes stay public (README "Security")
    ("GET", "/healthz"): "public",
    ("GET", "/readyz"): "public",
    ("GET", "/metrics"): "public",
    ("GET", "/openapi.json"): "public",
    ("GET", "/docs"): "public",
    ("GET", "/docs/oauth2-redirect"): "public",
    ("GET", f"{API}/crossings"): "viewer",
    ("POST", f"{API}/crossings"): "admin",
    ("GET", f"{API}/crossings/{{code}}"): "viewer",
    ("PATCH", f"{API}/crossings/{{code}}"): "admin",
    ("POST", f"{API}/crossings/{{code}}:reprocess"): "engineer",
    ("POST", f"{API}/crossings/{{code}}/passages"): "upload",
    ("POST", f"{API}/crossings/{{code}}/passages:batch"): "upload",
    ("GET", f"{API}/crossings/{{code}}/passages"): "viewer",
    ("GET", f"{API}/crossings/{{code}}/references"): "viewer",
    ("POST", f"{API}/crossings/{{code}}/references"): "engineer",
    ("DELETE", f"{API}/crossings/{{code}}/references/{{reference_id}}"): "engineer",
    ("GET", f"{API}/passages/{{passage_id}}"): "viewer",
    ("GET", f"{API}/passages/{{passage_id}}/raw"): "viewer",
    ("GET", f"{API}/passages/{{passage_id}}/displacement"): "viewer",
    ("GET", f"{API}/keys"): "admin",
    ("POST", f"{API}/keys"): "admin",
    ("POST", f"{API}/keys/{{key_id}}:revoke"): "admin",
    ("POST", f"{API}/auth/token"): "public",
    ("GET", f"{API}/auth/me"): "viewer",
    ("GET", f"{API}/users"): "admin",
    ("POST", f"{API}/users"): "admin",
    ("PATCH", f"{API}/users/{{username}}"): "admin",
    ("GET", f"{API}/audit"): "admin",
    ("GET", f"{API}/audit.csv"): "admin",
    # browser
    ("GET", "/login"): "public",
    ("POST", "/login"): "public",
    ("POST", "/logout"): "viewer",
    ("GET", "/session/csrf"): "viewer",
    ("GET", "/static/{path}"): "public",
    ("GET", "/static/vendor/plotly.min.js"): "public",
    ("GET", "/"): "viewer",
    ("GET", "/crossings/{code}"): "viewer",
    ("GET", "/passages/{passage_id}"): "viewer",
    ("GET", "/upload"): "viewer",
    ("GET", "/alerts"): "viewer",
    ("POST", "/alerts/{alert_id}/acknowledge"): "engineer",
    ("POST", "/alerts/{alert_id}/resolve"): "engineer",
    ("POST", "/passages/{passage_id}/reference"): "engineer",
    ("POST", "/passages/{passage_id}/reference/remove"): "engineer",
    ("POST", "/crossings/{code}/reprocess"): "engineer",
    ("GET", "/data/crossings/{code}/trend"): "viewer",
    ("GET", "/data/crossings/{code}/band"): "viewer",
    ("GET", "/data/crossings/{code}/summary"): "viewer",
    ("GET", "/data/passages/{passage_id}/figure"): "viewer",
    ("GET", "/export/passages.csv"): "viewer",
    ("GET", "/export/maintenance.csv"): "viewer",
    ("GET", "/export/alerts.csv"): "viewer",
    ("GET", "/export/alert_events.csv"): "viewer",
    ("GET", "/export/passages/{passage_id}/displacement.csv"): "viewer",
}


def routes(app) -> set[tuple[str, str]]:
    """(method, path template) of every route: the OpenAPI document, then app.routes."""
    found = {(m.upper(), p) for p, ops in app.openapi()["paths"].items() for m in ops}
    try:  # FastAPI >= 0.16x keeps included routers nested
        from fastapi.routing import iter_route_contexts

        items = [(c.path, c.methods) for c in iter_route_contexts(app.routes)]
    except ImportError:
        items = [(getattr(r, "path", None), getattr(r, "methods", None)) for r in app.routes]
    for path, methods in items:
        if path and methods:
            path = re.sub(r"\{(\w+):\w+\}", r"{\1}", path)  # {code:code}, {path:path}
            found |= {(m, path) for m in methods if m != "HEAD"}
    return found


def policy(method: str, path: str) -> str:
    return POLICY.get((method, path), "viewer" if method == "GET" else "engineer")


def concrete(path: str, w: World) -> str:
    values = {
        "code": SCOPED,
        "passage_id": str(w.passage_scoped),
        "key_id": str(w.spare_key_id),
        "username": "viewer",
        "alert_id": str(w.alert_id),
        "path": "css/dashboard.css",
    }
    # A parameter of a route added later (e.g. {reference_id}): any id; a 404 still shows
    # that the request got past access control.
    return re.sub(r"\{(\w+)\}", lambda m: values.get(m.group(1), "1"), path)


def call(w: World, method: str, path: str, who: str):
    headers = w.auth(who)
    if method in ("POST", "PATCH", "PUT"):
        # An empty JSON object: enough to get past access control (then 4xx or a no-op).
        return w.client.request(method, path, json={}, headers=headers, follow_redirects=False)
    return w.client.request(method, path, headers=headers, follow_redirects=False)


def test_every_route_for_every_role(world: World) -> None:
    w = world
    table = sorted(routes(w.client.app), key=lambda mp: (mp[1], mp[0]))
    assert len(table) >= len(POLICY) - 2  # the walk found the routes (docs may be off)
    wrong, server_errors = [], []
    for method, template in table:
        pol = policy(method, template)
        path = concrete(template, w)
        # The admin goes last: its actions (revoke the spare key, ...) change nothing the
        # other roles' rows depend on.
        for who in ROLES:
            r = call(w, method, path, who)
            if r.status_code >= 500:
                server_errors.append((method, path, who, r.status_code, r.text[:200]))
            allowed = who in ALLOWED[pol]
            if allowed:
                ok = r.status_code not in (401, 403)
            else:
                ok = r.status_code == (401 if who == "anonymous" else 403)
            if not ok:
                wrong.append((method, template, pol, who, r.status_code, r.text[:160]))
    assert not wrong, "\n".join(map(str, wrong))
    assert not server_errors, "\n".join(map(str, server_errors))
    # Every route of the table exists (a renamed route must be renamed here too).
    missing = {k for k in POLICY if k not in set(table)} - {
        ("GET", "/docs"),
        ("GET", "/docs/oauth2-redirect"),
        ("GET", "/openapi.json"),
    }
    assert not missing, missing


def test_gateway_refused_passage_ids_scoped_or_not(world: World) -> None:
    """Object level: a gateway key gets nothing for a passage of a crossing it is not scoped
    to (and, reading nothing, nothing for its own crossing's either); it cannot upload to an
    unscoped crossing."""
    templates = [
        f"{API}/passages/{{id}}",
        f"{API}/passages/{{id}}/raw",
        f"{API}/passages/{{id}}/displacement",
        "/passages/{id}",
        "/data/passages/{id}/figure",
        "/export/passages/{id}/displacement.csv",
    ]
    for template in templates:
        for pid in (world.passage_unscoped, world.passage_scoped):
            r = world.client.get(template.format(id=pid), headers=world.auth("gateway"))
            assert r.status_code == 403, (template, r.text)
            assert r.json()["code"] == "gateway_key_forbidden"
    r = world.client.post(
        f"{API}/crossings/{UNSCOPED}/passages",
        content=b"acc_g\n0.1\n",
        headers={**world.auth("gateway"), "Content-Type": "text/csv"},
    )
    assert r.status_code == 403 and r.json()["code"] == "key_not_scoped"
    # The same ids exist for a viewer: the refusal is about the key, not a missing passage.
    r = world.client.get(f"{API}/passages/{world.passage_unscoped}", headers=world.auth("viewer"))
    assert r.status_code == 200 and r.json()["crossing_code"] == UNSCOPED
