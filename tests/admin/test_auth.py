"""Admin access: every route protected (walk), CSRF, throttle, cookie flags, rotation, logout."""

from __future__ import annotations

import re
import time
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.admin.pages import PUBLIC_ROUTES
from server.admin.throttle import LoginThrottle
from server.db.models import AdminCredential, AdminLogin, AuditRecord
from tests.admin.conftest import ADMIN_PASSWORD, BEARER, login, new_client

ADMIN_PREFIXES = ("/admin", "/api/admin")


def flat_routes(app: FastAPI) -> list[Any]:
    """Every registered route with its full path; FastAPI >= 0.16x nests included routers."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # older FastAPI: app.routes is already flat
        return list(app.routes)
    return list(iter_route_contexts(app.routes))


def admin_routes(app: FastAPI) -> list[tuple[str, str]]:
    """(method, path) of every registered route under /admin or /api/admin."""
    out = []
    for route in flat_routes(app):
        path = getattr(route, "path", "")
        if not path.startswith(ADMIN_PREFIXES):
            continue
        methods = getattr(route, "methods", None) or {"GET"}
        for m in sorted(methods - {"HEAD", "OPTIONS"}):
            out.append((m, path))
    return out


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "withdraw", path)


def refused(resp) -> bool:  # noqa: ANN001
    if resp.status_code == 303:
        return resp.headers.get("location", "").endswith("/admin/login")
    return resp.status_code in (401, 403)


def test_every_admin_route_refuses_anonymous_and_participant(
    client: TestClient, admin_app: FastAPI
) -> None:
    routes = admin_routes(admin_app)
    paths = {p for _, p in routes}
    # The walk must see the routes we know of; a new route is walked automatically.
    assert {
        "/admin",
        "/admin/analysis",
        "/api/admin/analysis.json",
        "/api/admin/status.json",
        "/api/admin/export/predictions.csv",
        "/api/admin/export/bundle.zip",
        "/api/admin/studies",
        "/api/admin/studies/{slug}",
        "/api/admin/studies/{slug}/preview.json",
        "/api/admin/studies/{slug}/pause",
        "/api/admin/studies/{slug}/solve",
        "/api/admin/jobs/{job}",
        "/api/admin/jobs/{job}/result.json",
    } <= paths
    assert {("PUT", "/api/admin/studies/{slug}"), ("DELETE", "/api/admin/studies/{slug}")} <= set(
        routes
    )
    assert PUBLIC_ROUTES <= set(routes), "the exempt login routes must exist"
    participant = new_client(admin_app)
    assert participant.get("/", params={"participant": "walker"}).status_code == 200
    assert participant.post("/api/consent", json={}).status_code == 200  # creates the session
    assert participant.cookies.get("pl_session")
    wrong_bearer = {"Authorization": "Bearer not-the-token"}
    checked = 0
    for method, path in routes:
        if (method, path) in PUBLIC_ROUTES:
            continue
        url = concrete(path)
        anon = new_client(admin_app)
        # Each route sees a wrong token before the address is locked out (the 6th gets 429).
        admin_app.state.services.token_throttle.reset()
        for who, c, headers in (
            ("anonymous", anon, {}),
            ("participant", participant, {}),
            ("wrong bearer", anon, wrong_bearer),
        ):
            r = c.request(
                method,
                url,
                headers=headers,
                follow_redirects=False,
                data={"target_kind": "participant_id", "target_id": "walker"}
                if method == "POST"
                else None,
            )
            assert refused(r), f"{method} {path} answered {r.status_code} to {who}: {r.text[:200]}"
        checked += 1
    assert checked >= 10
    # Nothing was withdrawn or deleted by the walk.
    with admin_app.state.services.sessionmaker() as db:
        assert (
            db.scalars(
                select(AuditRecord).where(AuditRecord.action.in_(["withdraw", "delete"]))
            ).all()
            == []
        )


def solved_job(client: TestClient) -> str:
    """A done solve job of the file study (its result exists)."""
    r = client.post("/api/admin/studies/short-v1/solve", headers=BEARER)
    assert r.status_code == 202, r.text
    deadline = time.monotonic() + 60
    while (
        client.get(f"/api/admin/jobs/{r.json()['job']}", headers=BEARER).json()["status"] != "done"
    ):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return str(r.json()["job"])


def test_bearer_token_reaches_every_get_route(client: TestClient, admin_app: FastAPI) -> None:
    # Path parameters get real values: a session that exists, a table and a figure that do.
    participant = new_client(admin_app)
    assert participant.get("/", params={"participant": "walker"}).status_code == 200
    assert participant.post("/api/consent", json={}).status_code == 200  # the session's start
    sid = client.get("/api/admin/status.json", headers=BEARER).json()["sessions"][0]["session_id"]
    job = solved_job(client)
    values = {
        "/api/admin/jobs/{job}": job,
        "/api/admin/jobs/{job}/result.json": job,
        "/api/admin/analysis/tables/{name}.csv": "table1",
        "/api/admin/analysis/figures/{name}.svg": "questionnaire",
        "/api/admin/studies/{slug}": "short-v1",
        "/api/admin/studies/{slug}/preview.json": "short-v1",
    }
    queries = {"/api/admin/studies/{slug}/sample.json": "?maze=S1&condition=mdp_s&seed=1"}
    for method, path in admin_routes(admin_app):
        if method != "GET" or (method, path) in PUBLIC_ROUTES:
            continue
        # A study's copy of a default-study route (/api/admin/studies/{slug}/…) takes the same
        # values, under the file study's slug.
        default_path = path.replace("/api/admin/studies/{slug}/", "/api/admin/")
        url = re.sub(
            r"\{[^}]+\}", values.get(default_path, sid), path.replace("{slug}", "short-v1")
        ) + queries.get(path, "")
        r = client.get(url, headers=BEARER)
        assert r.status_code == 200, f"{path}: {r.status_code} {r.text[:200]}"


def test_password_stored_only_as_argon2_hash(client: TestClient, admin_app: FastAPI) -> None:
    with admin_app.state.services.sessionmaker() as db:
        rows = db.scalars(select(AdminCredential)).all()
    assert len(rows) == 1
    assert rows[0].password_hash.startswith("$argon2")
    assert ADMIN_PASSWORD not in rows[0].password_hash


def test_generated_password_printed_once(tmp_path, caplog: pytest.LogCaptureFixture) -> None:  # noqa: ANN001
    from server.app import create_app
    from tests.admin.conftest import make_settings

    settings = make_settings(tmp_path, admin_password=None)
    caplog.set_level("WARNING", logger="server.admin")
    with TestClient(create_app(settings)):
        pass
    first = [r.getMessage() for r in caplog.records if "Generated admin password" in r.getMessage()]
    assert len(first) == 1
    password = first[0].rsplit(": ", 1)[1].strip()
    caplog.clear()
    app = create_app(settings)
    with TestClient(app) as c:
        assert not [r for r in caplog.records if "Generated admin password" in r.getMessage()]
        assert any("Admin login" in r.getMessage() for r in caplog.records)
        login(c, password)


def test_cookie_flags_and_rotation(client: TestClient, admin_app: FastAPI) -> None:
    page = client.get("/admin/login")
    token = re.search(r'name="login_token" value="([^"]+)"', page.text).group(1)
    r = client.post(
        "/admin/login",
        data={"password": ADMIN_PASSWORD, "login_token": token},
        follow_redirects=False,
    )
    cookie = r.headers["set-cookie"]
    assert (
        "pl_admin=" in cookie
        and "HttpOnly" in cookie
        and "SameSite=strict" in cookie.replace("Strict", "strict")
    )
    assert "Secure" not in cookie  # plain http test server
    first = client.cookies.get("pl_admin")
    second_csrf = login(client)  # logging in again rotates the token
    second = client.cookies.get("pl_admin")
    assert first and second and first != second
    old = new_client(admin_app)
    old.cookies.set("pl_admin", first)
    assert refused(old.get("/api/admin/status.json"))
    assert client.get("/api/admin/status.json").status_code == 200
    assert second_csrf


def test_secure_cookie_under_https(admin_app: FastAPI, client: TestClient) -> None:
    c = TestClient(admin_app, base_url="https://testserver")
    page = c.get("/admin/login")
    token = re.search(r'name="login_token" value="([^"]+)"', page.text).group(1)
    r = c.post(
        "/admin/login",
        data={"password": ADMIN_PASSWORD, "login_token": token},
        follow_redirects=False,
    )
    assert r.status_code == 303
    assert "Secure" in r.headers["set-cookie"]


def test_logout_revokes_and_replay_fails(client: TestClient, admin_app: FastAPI) -> None:
    csrf = login(client)
    cookie = client.cookies.get("pl_admin")
    r = client.post("/admin/logout", data={"csrf_token": csrf}, follow_redirects=False)
    assert r.status_code == 303
    replay = new_client(admin_app)
    replay.cookies.set("pl_admin", cookie)
    assert refused(replay.get("/api/admin/status.json"))
    assert refused(replay.get("/admin", follow_redirects=False))


def test_csrf_required_on_state_changes(client: TestClient, admin_app: FastAPI) -> None:
    csrf = login(client)
    p = new_client(admin_app)
    p.get("/", params={"participant": "victim"})
    p.post("/api/consent", json={})
    form = {"target_kind": "participant_id", "target_id": "victim"}
    assert (
        client.post("/admin/participants/withdraw", data=form, follow_redirects=False).status_code
        == 403
    )
    assert (
        client.post(
            "/admin/participants/withdraw",
            data={**form, "csrf_token": "x" * 43},
            follow_redirects=False,
        ).status_code
        == 403
    )
    assert (
        client.post(
            "/api/admin/participants/withdraw", json={"participant_id": "victim"}
        ).status_code
        == 403
    )
    assert client.post("/admin/logout", follow_redirects=False).status_code == 403
    r = client.post(
        "/admin/participants/withdraw", data={**form, "csrf_token": csrf}, follow_redirects=False
    )
    assert r.status_code == 303, r.text
    r = client.post(
        "/api/admin/participants/withdraw",
        json={"participant_id": "victim"},
        headers={"X-CSRF-Token": csrf},
    )
    assert r.status_code == 200, r.text
    # The token of another session does not work either.
    other = new_client(admin_app)
    other_csrf = login(other)
    assert other_csrf != csrf
    assert (
        client.post(
            "/api/admin/participants/withdraw",
            json={"participant_id": "victim"},
            headers={"X-CSRF-Token": other_csrf},
        ).status_code
        == 403
    )


def test_login_form_needs_its_token(client: TestClient) -> None:
    r = client.post(
        "/admin/login",
        data={"password": ADMIN_PASSWORD, "login_token": "forged"},
        follow_redirects=False,
    )
    assert r.status_code == 403


def test_login_throttled_after_five_failures(client: TestClient, admin_app: FastAPI) -> None:
    def attempt(pw: str) -> Any:
        page = client.get("/admin/login")
        token = re.search(r'name="login_token" value="([^"]+)"', page.text).group(1)
        return client.post(
            "/admin/login", data={"password": pw, "login_token": token}, follow_redirects=False
        )

    assert [attempt("wrong").status_code for _ in range(5)] == [401] * 5
    r = attempt(ADMIN_PASSWORD)
    assert r.status_code == 429
    assert 1 <= int(r.headers["retry-after"]) <= 60
    # The window moves: when the failures are older than 60 s, login works again.
    throttle: LoginThrottle = admin_app.state.services.login_throttle
    throttle.reset()
    assert attempt(ADMIN_PASSWORD).status_code == 303


def test_successful_logins_are_not_counted(client: TestClient) -> None:
    for _ in range(7):
        login(client)


def test_idle_and_absolute_timeouts(client: TestClient, admin_app: FastAPI) -> None:
    login(client)
    assert client.get("/api/admin/status.json").status_code == 200

    def age(**fields: timedelta) -> None:
        with admin_app.state.services.sessionmaker() as db:
            for row in db.scalars(select(AdminLogin)):
                for name, delta in fields.items():
                    setattr(row, name, datetime.now(UTC) - delta)
            db.commit()

    age(last_seen_at=timedelta(minutes=61))
    assert client.get("/api/admin/status.json").status_code == 401
    login(client)
    age(created_at=timedelta(hours=24, minutes=1), last_seen_at=timedelta(minutes=1))
    assert client.get("/api/admin/status.json").status_code == 401
    login(client)
    age(created_at=timedelta(hours=23), last_seen_at=timedelta(minutes=59))
    assert client.get("/api/admin/status.json").status_code == 200


def test_lockout_lasts_60_s_from_the_fifth_failure(monkeypatch: Any) -> None:
    # Failures spread over 50 s: a plain moving window would reopen 10 s after the 5th.
    clock = {"now": 1_000_000.0}
    monkeypatch.setattr("time.time", lambda: clock["now"])
    throttle = LoginThrottle()
    for _ in range(5):
        assert throttle.allowed("10.0.0.1")
        throttle.failed("10.0.0.1")
        clock["now"] += 12.5
    clock["now"] -= 12.5  # back to the moment of the 5th failure
    assert not throttle.allowed("10.0.0.1")
    assert throttle.allowed("10.0.0.2")
    clock["now"] += 59.0
    assert not throttle.allowed("10.0.0.1")
    assert 1 <= throttle.retry_after("10.0.0.1") <= 2
    clock["now"] += 1.5
    assert throttle.allowed("10.0.0.1")
