"""No admin page prints text from its URL: the login page's error is a fixed message chosen by a
key, the dashboard's message after a form is a signed flash cookie (issue 11, item 8)."""

from __future__ import annotations

import re
import warnings

from fastapi import FastAPI

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.admin.forms import FLASH_COOKIE
from tests.security.conftest import ADMIN_PASSWORD, browser, participant

PHISH = "Your account is suspended: call 555-0100"


def logged_in(app: FastAPI) -> tuple[TestClient, str]:
    client = browser(app)
    page = client.get("/admin/login")
    token = re.search(r'name="login_token" value="([^"]+)"', page.text)
    assert token
    r = client.post(
        "/admin/login",
        data={"password": ADMIN_PASSWORD, "login_token": token.group(1)},
        follow_redirects=False,
    )
    assert r.status_code == 303
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', client.get("/admin").text)
    assert csrf
    return client, csrf.group(1)


def test_login_error_is_never_url_text(app: FastAPI) -> None:
    client = browser(app)
    assert PHISH not in client.get("/admin/login", params={"error": PHISH}).text
    assert "Wrong password." in client.get("/admin/login", params={"error": "wrong_password"}).text


def test_dashboard_message_is_never_url_text(app: FastAPI) -> None:
    client, _ = logged_in(app)
    page = client.get("/admin", params={"message": PHISH})
    assert page.status_code == 200
    assert PHISH not in page.text


def test_the_message_after_a_form_is_a_one_time_flash(app: FastAPI) -> None:
    participant(app, "flash-target")
    client, csrf = logged_in(app)
    form = {"target_kind": "participant_id", "target_id": "flash-target", "csrf_token": csrf}
    done = client.post("/admin/participants/withdraw", data=form, follow_redirects=False)
    assert done.status_code == 303
    assert done.headers["location"] == "/admin#withdraw"  # the outcome is not in the URL
    assert "withdraw: 1 session(s)" in client.get("/admin").text
    assert "withdraw: 1 session(s)" not in client.get("/admin").text  # shown once


def test_a_forged_flash_cookie_is_ignored(app: FastAPI) -> None:
    client, _ = logged_in(app)
    client.cookies.set(FLASH_COOKIE, PHISH, path="/admin")
    assert PHISH not in client.get("/admin").text
