"""Several studies served at once, on SQLite and PostgreSQL (docs/studies.md "Participant URLs"):
a study at /s/{slug}/ with its API under /s/{slug}/api/…, its cookies named per study and scoped
to its path (one browser in two studies), its pilot links, its own balance, exports, status and
analysis, its status and cap, and the default study at / untouched by all of it."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import time
import uuid
import zipfile
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from server import simulate
from server.app import create_app
from server.db.models import Study
from server.participant.availability import REFUSALS
from server.participant.entry import _arm_counts
from tests.admin.conftest import BEARER, login, make_settings, new_client
from tests.admin.test_studies_api import variant

SECOND = "short-second-v1"


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory, module_database_url: str) -> Iterator[FastAPI]:
    """The default study (short.toml) and a second one made in the admin and opened."""
    tmp = tmp_path_factory.mktemp("served")
    app = create_app(make_settings(tmp, database_url=module_database_url))
    with TestClient(app) as admin:
        text = variant(SECOND, title="The second study")
        r = admin.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
        assert r.status_code == 201, r.text
        r = admin.post(f"/api/admin/studies/{SECOND}/open", headers=BEARER)
        assert r.json() == {"status": "open"}
        yield app


def sessions_csv(c: TestClient, path: str) -> list[dict[str, str]]:
    r = c.get(path, headers=BEARER)
    assert r.status_code == 200, r.text
    return list(csv.DictReader(io.StringIO(r.text)))


def enter(c: TestClient, base: str, participant: str) -> dict[str, Any]:
    """Open the link, consent, read the session state."""
    page = c.get(f"{base}/", params={"participant": participant})
    assert page.status_code == 200, page.text
    assert f'data-base="{base}"' in page.text
    assert c.post(f"{base}/api/consent", json={}).status_code == 200
    state = c.get(f"{base}/api/session")
    assert state.status_code == 200, state.text
    body: dict[str, Any] = state.json()
    return body


def first_prediction(
    c: TestClient, base: str, trial: dict[str, Any], step: int = 0
) -> httpx.Response:
    body = {
        "client_id": str(uuid.uuid4()),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": step,
        "key": "up",
        "rt_ms": 500.0,
        "onset_ts": 1000.0,
        "key_ts": 1500.0,
        "time_origin": 1.7e12,
        "early_presses": 0,
    }
    return c.post(f"{base}/api/predictions", json=body)


def test_one_browser_takes_part_in_two_studies(served: FastAPI) -> None:
    c = new_client(served)
    default = enter(c, "", "same-person")
    second = enter(c, f"/s/{SECOND}", "same-person")
    assert default["session_id"] != second["session_id"]
    assert second["protocol"]["title"] == "The second study"
    # Each study's cookie has its own name and path: neither reads the other's session.
    paths = {cookie.name: cookie.path for cookie in c.cookies.jar}
    assert paths["pl_session"] == "/"
    assert paths[f"pl_session_{SECOND}"] == f"/s/{SECOND}/"
    assert c.get("/api/session").json()["session_id"] == default["session_id"]
    assert c.get(f"/s/{SECOND}/api/session").json()["session_id"] == second["session_id"]
    for base, state in (("", default), (f"/s/{SECOND}", second)):
        trial = next(t for t in state["trials"] if t["phase"] == "test")
        ack = first_prediction(c, base, trial)
        assert ack.status_code == 200, ack.text
        assert set(ack.json()) == {"client_id", "received_at", "robot_action", "next_cell"}
        # A second step: the dashboard's mean RT leaves each maze's first step out.
        assert first_prediction(c, base, trial, step=1).status_code == 200
    # A reload of either page resumes its own session.
    assert enter(c, f"/s/{SECOND}", "same-person")["session_id"] == second["session_id"]

    admin = new_client(served)
    mine = sessions_csv(admin, f"/api/admin/studies/{SECOND}/export/sessions.csv")
    theirs = sessions_csv(admin, "/api/admin/export/sessions.csv")
    assert second["session_id"] in {r["session_id"] for r in mine}
    assert default["session_id"] not in {r["session_id"] for r in mine}
    assert default["session_id"] in {r["session_id"] for r in theirs}
    assert second["session_id"] not in {r["session_id"] for r in theirs}
    predictions = sessions_csv(admin, f"/api/admin/studies/{SECOND}/export/predictions.csv")
    assert {r["session_id"] for r in predictions} == {second["session_id"]}
    # Each dashboard's progress columns count that session's own prediction, and only it.
    for url, state in (
        ("/api/admin/status.json", default),
        (f"/api/admin/studies/{SECOND}/status.json", second),
    ):
        rows = admin.get(url, headers=BEARER).json()["sessions"]
        mine = [row for row in rows if row["session_id"] == state["session_id"]]
        assert len(mine) == 1 and mine[0]["answered"] == 2, rows
        assert mine[0]["mean_rt_ms"] == pytest.approx(500.0), rows
        assert mine[0]["total"] == sum(t["steps"] for t in state["trials"]), rows


def test_a_cookie_of_one_study_is_no_session_of_another(served: FastAPI) -> None:
    c = new_client(served)
    state = enter(c, "", "only-default")
    token = c.cookies.get("pl_session", path="/")
    stranger = new_client(served)
    stranger.cookies.set(f"pl_session_{SECOND}", token, path=f"/s/{SECOND}/")
    assert stranger.get(f"/s/{SECOND}/api/session").status_code == 401
    # The default study's entry token does not open a session in the second study either.
    fresh = new_client(served)
    assert fresh.get("/", params={"participant": "ticket-holder"}).status_code == 200
    ticket = fresh.cookies.get("pl_entry", path="/")
    other = new_client(served)
    other.cookies.set(f"pl_entry_{SECOND}", ticket, path=f"/s/{SECOND}/")
    assert other.post(f"/s/{SECOND}/api/consent", json={}).status_code == 401
    assert state["session_id"]


def test_balance_status_and_analysis_are_per_study(served: FastAPI) -> None:
    admin = new_client(served)
    before = admin.get(f"/api/admin/studies/{SECOND}/status.json", headers=BEARER).json()
    before_total = sum(o["total"] for o in before["orders"])
    n_arms = len(served.state.services.runtime.policy_orders)
    for i in range(n_arms):
        enter(new_client(served), "", f"balance-default-{i}")
    for i in range(n_arms):
        enter(new_client(served), f"/s/{SECOND}", f"balance-second-{i}")
    services = served.state.services
    second_runtime = asyncio.run(services.served.runtime(SECOND))
    assert second_runtime.study_id != services.runtime.study_id
    with services.read_sessionmaker() as db:
        default_counts, _ = _arm_counts(db, services.runtime)
        second_counts, _ = _arm_counts(db, second_runtime)
    # Each study balances over its own sessions only: the second's counts hold just its own.
    assert sum(second_counts) == before_total + n_arms
    assert sum(default_counts) >= n_arms
    status = admin.get(f"/api/admin/studies/{SECOND}/status.json", headers=BEARER).json()
    ids = {s["participant_id"] for s in status["sessions"]}
    assert {f"balance-second-{i}" for i in range(n_arms)} <= ids
    assert not any(p.startswith("balance-default") for p in ids)
    analysis = admin.get(f"/api/admin/studies/{SECOND}/analysis.json", headers=BEARER)
    assert analysis.status_code == 200, analysis.text
    assert analysis.json()["study"]["config_id"] == SECOND
    default_analysis = admin.get("/api/admin/analysis.json", headers=BEARER).json()
    assert default_analysis["study"]["config_id"] == services.runtime.config_id


def test_pilot_links_and_drafts(served: FastAPI) -> None:
    admin = new_client(served)
    draft = "short-draft-v1"
    r = admin.post("/api/admin/studies", headers=BEARER, json={"config_toml": variant(draft)})
    assert r.status_code == 201
    # A draft takes no participant, but its pilot link (preview as participant) passes.
    page = new_client(served).get(f"/s/{draft}/", params={"participant": "early"})
    assert REFUSALS["paused"] in page.text
    link = admin.post(f"/api/admin/studies/{draft}/pilot-links", headers=BEARER).json()["url"]
    assert link.startswith(f"/s/{draft}/?participant=pilot-")
    pilot = new_client(served)
    assert 'data-base="/s/' in pilot.get(link).text
    assert pilot.post(f"/s/{draft}/api/consent", json={}).status_code == 200
    state = pilot.get(f"/s/{draft}/api/session").json()
    assert state["pilot"] is True
    # A preview does not freeze the draft: its new text is served (within a second) to the
    # next preview; the first preview's session stays stored under the text it saw, and ends
    # (a preview open during an edit is started again).
    retitled = variant(draft, title="Retitled draft")
    r = admin.put(f"/api/admin/studies/{draft}", headers=BEARER, json={"config_toml": retitled})
    assert r.status_code == 200 and r.json()["version"] == 2, r.text
    time.sleep(1.1)
    again = new_client(served)
    link = admin.post(f"/api/admin/studies/{draft}/pilot-links", headers=BEARER).json()["url"]
    assert again.get(link).status_code == 200
    assert again.post(f"/s/{draft}/api/consent", json={}).status_code == 200
    assert again.get(f"/s/{draft}/api/session").json()["protocol"]["title"] == "Retitled draft"
    assert pilot.get(f"/s/{draft}/api/session").status_code == 401
    with served.state.services.read_sessionmaker() as db:
        rows = db.scalars(select(Study.content_hash).where(Study.config_id == draft)).all()
    assert len(set(rows)) == 2
    # A link works for its own study only.
    default_link = admin.post("/api/admin/pilot-links", headers=BEARER).json()["url"]
    assert default_link.startswith("/?participant=pilot-")
    moved = f"/s/{draft}/" + default_link[1:]
    assert new_client(served).get(moved).status_code == 403
    second_link = admin.post(f"/api/admin/studies/{SECOND}/pilot-links", headers=BEARER)
    moved = second_link.json()["url"].replace(f"/s/{SECOND}/", f"/s/{draft}/")
    assert new_client(served).get(moved).status_code == 403


def test_unknown_study_and_paused_study(served: FastAPI) -> None:
    c = new_client(served)
    page = c.get("/s/no-such-study/", params={"participant": "x"})
    assert page.status_code == 404 and "no such study" in page.text
    assert c.get("/s/no-such-study/api/session").status_code == 404
    assert (
        c.get("/api/admin/studies/no-such-study/export/sessions.csv", headers=BEARER).status_code
        == 404
    )
    third = "short-third-v1"
    admin = new_client(served)
    admin.post("/api/admin/studies", headers=BEARER, json={"config_toml": variant(third)})
    admin.post(f"/api/admin/studies/{third}/open", headers=BEARER)
    inside = new_client(served)
    enter(inside, f"/s/{third}", "before-pause")
    assert admin.post(f"/api/admin/studies/{third}/pause", headers=BEARER).status_code == 200
    served.state.services.study_statuses.forget(third)
    late = new_client(served)
    assert REFUSALS["paused"] in late.get(f"/s/{third}/", params={"participant": "late"}).text
    # The default study stays open, and the one inside the paused study resumes.
    assert 'data-base=""' in new_client(served).get("/", params={"participant": "y"}).text
    assert inside.get(f"/s/{third}/api/session").status_code == 200


def test_a_study_runs_to_its_cap_through_its_own_urls(served: FastAPI) -> None:
    capped = "short-capped-v1"
    admin = new_client(served)
    text = variant(capped, extra="\nmax_participants = 1")
    assert (
        admin.post("/api/admin/studies", headers=BEARER, json={"config_toml": text}).status_code
        == 201
    )
    admin.post(f"/api/admin/studies/{capped}/open", headers=BEARER)
    report = simulate.run(
        f"http://testserver/s/{capped}", 1, observer="random", seed=3, id_prefix="capped",
        transport_factory=lambda: httpx.ASGITransport(app=served),
    )  # fmt: skip
    assert report.completed == 1
    detail = admin.get(f"/api/admin/studies/{capped}", headers=BEARER).json()
    assert detail["status"] == "closed" and detail["completed"] == 1
    assert admin.get(f"/api/admin/studies/{SECOND}", headers=BEARER).json()["status"] == "open"
    bundle = admin.get(f"/api/admin/studies/{capped}/export/bundle.zip", headers=BEARER)
    with zipfile.ZipFile(io.BytesIO(bundle.content)) as zf:
        manifest = json.loads(zf.read("manifest.json"))
    assert [s["config_id"] for s in manifest["studies"]] == [capped]
    assert manifest["current_study"]["config_id"] == capped


def test_duplicate_as_draft_and_download(served: FastAPI) -> None:
    admin = new_client(served)
    original = admin.get(f"/api/admin/studies/{SECOND}", headers=BEARER).json()["config_toml"]
    r = admin.post(f"/api/admin/studies/{SECOND}/duplicate", headers=BEARER)
    assert r.status_code == 201, r.text
    assert r.json() == {"slug": "short-second-v2", "status": "draft", "version": 1}
    copy = admin.get("/api/admin/studies/short-second-v2", headers=BEARER).json()["config_toml"]
    assert copy == original.replace(f'id = "{SECOND}"', 'id = "short-second-v2"', 1)
    again = admin.post(f"/api/admin/studies/{SECOND}/duplicate", headers=BEARER)
    assert again.json()["slug"] == "short-second-v3"
    named = admin.post(
        f"/api/admin/studies/{SECOND}/duplicate", headers=BEARER, json={"slug": "wave-2"}
    )
    assert named.status_code == 201 and named.json()["slug"] == "wave-2"
    taken = admin.post(
        f"/api/admin/studies/{SECOND}/duplicate", headers=BEARER, json={"slug": SECOND}
    )
    assert taken.status_code == 409
    bad = admin.post(f"/api/admin/studies/{SECOND}/duplicate", headers=BEARER, json={"slug": "a b"})
    assert bad.status_code == 422 and bad.json()["errors"][0]["key"] == "study.id"
    assert admin.post("/api/admin/studies/nope/duplicate", headers=BEARER).status_code == 404
    download = admin.get(f"/api/admin/studies/{SECOND}/config.toml", headers=BEARER)
    assert download.status_code == 200 and download.text == original
    assert download.headers["content-disposition"] == f'attachment; filename="{SECOND}.toml"'


def test_open_solves_first_and_refuses_an_ill_defined_study(served: FastAPI) -> None:
    admin = new_client(served)
    hot = variant("short-hot-v1").replace(
        "[study]", '[conditions.hot]\npolicy = "pred_state"\nsoftmax_tau = 1.0\n\n[study]', 1
    )
    hot = hot.replace('"mdp_b", ', '"hot", ', 1)
    r = admin.post("/api/admin/studies", headers=BEARER, json={"config_toml": hot})
    assert r.status_code == 201, r.text
    opened = admin.post("/api/admin/studies/short-hot-v1/open", headers=BEARER)
    assert opened.status_code == 422, opened.text
    assert "ill-defined on maze" in opened.json()["message"]
    assert admin.get("/api/admin/studies/short-hot-v1", headers=BEARER).json()["status"] == "draft"


def test_a_studys_dashboard_page(served: FastAPI) -> None:
    c = new_client(served)
    login(c)
    page = c.get(f"/admin/studies/{SECOND}/dashboard")
    assert page.status_code == 200, page.text
    assert f"{SECOND} · " in page.text
    assert f'href="/api/admin/studies/{SECOND}/export/sessions.csv"' in page.text
    assert f'data-live-src="/admin/studies/{SECOND}/live"' in page.text
    assert f'data-url="/api/admin/studies/{SECOND}/pilot-links"' in page.text
    live = c.get(f"/admin/studies/{SECOND}/live")
    assert (
        live.status_code == 200 and f"/admin/studies/{SECOND}/dashboard?include=pilot" in live.text
    )
    default = c.get("/admin")
    assert 'href="/api/admin/export/sessions.csv"' in default.text
    assert served.state.services.runtime.config_id in default.text
    assert c.get("/admin/studies/nope/dashboard").status_code == 404
