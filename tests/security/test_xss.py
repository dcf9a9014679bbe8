"""XSS payloads in every free-text field never execute, nor even become markup, in the admin pages.

Participants control: their external ids (participant, PROLIFIC_PID, STUDY_ID, SESSION_ID: the
server refuses markup there, checked first), their User-Agent, page event details, the final
questionnaire's gender_self_description and comments. Each is filled with payloads; an admin
then opens the dashboard (and lets it poll), the analysis page and every admin page linked from
them in Chromium. The test fails on any dialog, on any element a payload would have created, and
on any CSP violation (an injected handler that only the CSP stopped is still an injection).
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.faults import harness

pytestmark = [pytest.mark.browser, pytest.mark.slow]

MARK = "plxss"


def payloads(tag: str) -> list[str]:
    """Markup-breaking payloads; each element they would create carries the class MARK."""
    return [
        f"<img src=x class={MARK} onerror=\"alert('{tag}')\">",
        f"<script class={MARK}>alert('{tag}')</script>",
        f'"><svg class={MARK} onload=alert("{tag}")>',
        f"'><iframe class={MARK} srcdoc=\"<script>parent.alert('{tag}')</script>\"></iframe>",
        f"</textarea></title></script><b class={MARK} onmouseover=alert(1)>{tag}</b>",
        f"javascript:alert('{tag}')",
        f"';alert('{tag}');//",
        f"{{{{7*7}}}}<u class={MARK}>{tag}</u>",
    ]


def enter(base: str, params: dict[str, str], user_agent: str) -> httpx.Client:
    client = httpx.Client(base_url=base, timeout=30, headers={"User-Agent": user_agent})
    response = client.get("/", params=params)
    assert response.status_code == 200, response.text
    assert client.post("/api/consent", json={}).status_code == 200
    return client


def prediction(trial: dict[str, Any], step: int) -> dict[str, Any]:
    return {
        "client_id": str(uuid.uuid4()),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": step,
        "key": "up",
        "rt_ms": 400.0 + step,
        "onset_ts": 1000.0,
        "key_ts": 1400.0 + step,
        "time_origin": 1.765e12,
        "early_presses": 0,
    }


def finish(client: httpx.Client, texts: list[str]) -> None:
    """Every step, questionnaire and the final questionnaire, with payloads in the free text."""
    state = client.get("/api/session").json()
    for trial in state["trials"]:
        for step in range(trial["steps"]):
            r = client.post("/api/predictions", json=prediction(trial, step))
            assert r.status_code == 200, r.text
    for block in sorted({t["block"] for t in state["trials"] if t["block"] > 0}):
        r = client.post(
            "/api/questionnaire",
            json={"client_id": str(uuid.uuid4()), "block": block, "anticipation": 4,
                  "logic": 4, "surprise": 4},
        )  # fmt: skip
        assert r.status_code == 200, r.text
    protocol = state["protocol"]
    colors = protocol.get("robot_colors") or sorted(
        {t["robot_color"] for t in state["trials"] if t["block"] > 0}
    )
    genders = [g["value"] for g in protocol["genders"]]
    gender = "self_describe" if "self_describe" in genders else genders[-1]
    r = client.post(
        "/api/final",
        json={
            "client_id": str(uuid.uuid4()),
            "age": 33,
            "age_declined": False,
            "gender": gender,
            "gender_self_description": texts[0][:200],
            "rank_anticipation": colors,
            "rank_logic": colors,
            "comments": "\n".join(texts),
        },
    )
    assert r.status_code == 200, r.text
    r = client.post("/api/complete", json={})
    assert r.status_code == 200, r.text


def seed(base: str) -> int:
    """Participants whose every free-text field is a payload; returns the number of texts sent."""
    sent = 0
    for k, text in enumerate(payloads("id")):
        # External ids are refused unless plain (letters, digits, _ . @ : + -): markup never
        # gets in through the entry URL at all.
        for name in ("participant", "PROLIFIC_PID", "STUDY_ID", "SESSION_ID"):
            params = {"participant": f"ok{k}", name: text}
            refused = httpx.get(base + "/", params=params)
            assert refused.status_code == 400, (name, text, refused.status_code)
        ext = f"x{k}-{MARK}:a+b@c.d"
        params = {"PROLIFIC_PID": ext, "STUDY_ID": f"s{k}.{MARK}", "SESSION_ID": f"q{k}"}
        if k % 2:
            params = {"participant": ext}
        client = enter(base, params, user_agent=f"Mozilla/5.0 {text}"[:480])
        for kind in ("blur", "fullscreen_exit", "reload"):
            detail = payloads(f"{kind}-{k}")[k % 8][:500]
            body = {"client_id": str(uuid.uuid4()), "kind": kind, "detail": detail}
            assert client.post("/api/events", json=body).status_code == 200
            sent += 1
        if k < 3:
            finish(client, payloads(f"final-{k}"))
        client.close()
        sent += 1
    return sent


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[harness.LiveServer]:
    with harness.LiveServer(tmp_path_factory.mktemp("xss")) as server:
        yield server


def test_payloads_never_execute_in_admin_pages(
    live: harness.LiveServer, chromium_path: str, chromium_args: list[str]
) -> None:
    from playwright.sync_api import sync_playwright

    assert seed(live.url) > 20
    dialogs: list[str] = []
    csp_violations: list[str] = []
    errors: list[str] = []
    visited: list[str] = []

    def browse() -> None:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium_path, args=chromium_args)
            try:
                page = browser.new_context().new_page()
                page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.on(
                    "console",
                    lambda m: (
                        csp_violations.append(m.text) if "Security Policy" in m.text else None
                    ),
                )
                page.goto(live.url + "/admin/login")
                page.fill("input[name=password]", harness.ADMIN_PASSWORD)
                page.click("button[type=submit]")
                page.wait_for_url(live.url + "/admin")

                queue = ["/admin", "/admin/analysis"]
                while queue and len(visited) < 25:
                    path = queue.pop(0)
                    if path in visited:
                        continue
                    visited.append(path)
                    page.goto(live.url + path)
                    page.wait_for_load_state("networkidle")
                    page.wait_for_timeout(2500)  # the dashboard polls; let it redraw with the data
                    injected = page.locator(f".{MARK}, [onerror], [onload]").count()
                    assert injected == 0, f"{path}: a payload became markup"
                    html = page.content()
                    assert MARK in html or path != "/admin", "seeded data not on the dashboard"
                    for href in page.eval_on_selector_all(
                        "a[href^='/admin']", "els => els.map(e => e.getAttribute('href'))"
                    ):
                        if href and "logout" not in href and href.split("#")[0] not in visited:
                            queue.append(href.split("#")[0])
            finally:
                browser.close()

    # Playwright's sync API refuses a thread where an event loop runs (other tests' fixtures).
    harness.in_thread(browse)

    assert "/admin" in visited and "/admin/analysis" in visited
    # The exports carry the payloads verbatim: never as a type a browser would render as HTML.
    bearer = {"Authorization": f"Bearer {harness.ADMIN_TOKEN}"}
    for table in ("predictions", "questionnaires", "final", "sessions"):
        for fmt in ("csv", "json"):
            r = httpx.get(f"{live.url}/api/admin/export/{table}.{fmt}", headers=bearer)
            assert r.status_code == 200
            assert "html" not in r.headers["content-type"]
            assert r.headers["x-content-type-options"] == "nosniff"
            assert r.headers.get("content-disposition", "").startswith("attachment")
    assert dialogs == [], dialogs
    assert csp_violations == [], csp_violations
    assert errors == [], errors
