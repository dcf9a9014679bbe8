"""The studies API on SQLite and PostgreSQL (docs/studies.md): create and validate (the loader's
exact errors), 409 for a known slug, a draft replaced but never by invalid text, the freeze rule,
list and detail, open / pause / close and their 409s, delete rules, the file study registered
once across restarts keeping its status, a paused or closed study refusing new participants while
a consented one finishes, and study.max_participants closing the study."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from server import simulate
from server.app import create_app
from server.clock import utcnow
from server.db.models import AuditRecord, Participant, ParticipantSession, Study, StudyEntry
from server.participant.availability import REFUSALS
from tests.admin.conftest import BEARER, SHORT, login, make_settings, new_client

SHORT_TEXT = SHORT.read_text(encoding="utf-8")
# The maze S1's second layout line of short.toml ("#S.#..#"), whose F column is a floor cell.
S1_LINE_2 = "#S.#..#"


def variant(study_id: str, *, extra: str = "", title: str | None = None) -> str:
    """short.toml under another study.id (with extra [study] keys, another title)."""
    text = SHORT_TEXT.replace('id = "short-v1"', f'id = "{study_id}"{extra}', 1)
    if title is not None:
        text = text.replace('title = "Predict the robot (short test)"', f'title = "{title}"', 1)
    assert study_id in text
    return text


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path, database_url=database_url))
    with TestClient(app):
        yield app


@pytest.fixture
def c(app: FastAPI) -> TestClient:
    return new_client(app)


def audits(app: FastAPI, target: str) -> list[tuple[str, str, str | None]]:
    with app.state.services.sessionmaker() as db:
        rows = db.scalars(
            select(AuditRecord).where(AuditRecord.target == target).order_by(AuditRecord.id)
        ).all()
        return [(r.actor, r.action, r.detail) for r in rows]


def detail(c: TestClient, slug: str) -> dict[str, Any]:
    r = c.get(f"/api/admin/studies/{slug}", headers=BEARER)
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


def consented_session(
    app: FastAPI, slug: str, *, pilot: bool = False, unseen: timedelta | None = None
) -> None:
    """A consented session stored under slug, as a per-study URL will make one (last seen
    `unseen` ago, if given)."""
    last_seen = utcnow() - unseen if unseen is not None else None
    with app.state.services.sessionmaker() as db:
        study = Study(
            config_id=slug, content_hash=uuid.uuid4().hex * 2, config_text="", solver_version="t"
        )
        participant = Participant(study=study, external_id=f"p-{uuid.uuid4()}")
        db.add(
            ParticipantSession(
                participant=participant,
                public_id=str(uuid.uuid4()),
                token_hash=uuid.uuid4().hex,
                consented_at=utcnow(),
                pilot=pilot,
                **({"last_seen_at": last_seen} if last_seen is not None else {}),
            )
        )
        db.commit()


def test_create_validates_with_the_loaders_errors(app: FastAPI, c: TestClient) -> None:
    text = variant("short-v2")
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
    assert r.status_code == 201, r.text
    assert r.json() == {"slug": "short-v2", "status": "draft", "version": 1}
    assert detail(c, "short-v2")["config_toml"] == text
    assert [a[:2] for a in audits(app, "short-v2")] == [("admin-token", "study_create")]

    again = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
    assert again.status_code == 409 and "short-v2" in again.json()["detail"]
    # The file study's slug is taken too.
    file_slug = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": SHORT_TEXT})
    assert file_slug.status_code == 409

    bad = variant("short-v3").replace(S1_LINE_2, "#S.#.X#", 1)
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": bad})
    assert r.status_code == 422, r.text
    message = "config_toml: [mazes.S1] S1: line 2, cell F3: unknown character 'X'"
    assert r.json()["message"] == f"{message} (a maze allows # . G S ~)"
    assert r.json()["errors"] == [
        {
            "file": "config_toml",
            "key": "mazes.S1",
            "message": "S1: line 2, cell F3: unknown character 'X' (a maze allows # . G S ~)",
        }
    ]
    broken = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": "[study\nid="})
    assert broken.status_code == 422
    assert broken.json()["message"].startswith("config_toml: invalid TOML: ")
    policy = variant("short-v4").replace('"mdp_s", ', '"mdp_z", ', 1)
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": policy})
    assert r.status_code == 422 and r.json()["errors"][0]["key"] == "study.policies"
    for body in ({}, {"config_toml": ""}, {"config_toml": text, "more": 1}):
        assert c.post("/api/admin/studies", headers=BEARER, json=body).status_code == 422
    # Nothing of the refused texts was stored.
    slugs = [s["slug"] for s in c.get("/api/admin/studies", headers=BEARER).json()["studies"]]
    assert slugs == ["short-v1", "short-v2"]


def test_list_and_detail(app: FastAPI, c: TestClient) -> None:
    text = variant("short-v2", extra="\nabandon_after_minutes = 5")
    assert c.post("/api/admin/studies", headers=BEARER,
                  json={"config_toml": text}).status_code == 201  # fmt: skip
    page = new_client(app)
    assert page.get("/", params={"participant": "lister"}).status_code == 200
    assert page.post("/api/consent", json={}).status_code == 200
    # Abandoned is derived as the dashboard does: in progress, unseen for longer than the
    # study's own abandon_after_minutes (short.toml: the default 60; short-v2: 5).
    consented_session(app, "short-v1", unseen=timedelta(minutes=61))
    consented_session(app, "short-v1", unseen=timedelta(minutes=30))
    consented_session(app, "short-v1", unseen=timedelta(minutes=90), pilot=True)
    consented_session(app, "short-v2", unseen=timedelta(minutes=6), pilot=True)
    studies = c.get("/api/admin/studies", headers=BEARER).json()["studies"]
    assert [(s["slug"], s["status"], s["source"], s["version"]) for s in studies] == [
        ("short-v1", "open", "file", 1),
        ("short-v2", "draft", "admin", 1),
    ]
    first, second = studies
    assert set(first) == {"slug", "status", "source", "version", "content_hash", "created_at",
                          "updated_at", "created_by", "participants"}  # fmt: skip
    assert first["participants"] == {
        "in_progress": 3, "completed": 0, "withdrawn": 0, "pilot": 1, "abandoned": 1
    }  # fmt: skip
    assert second["participants"] == {
        "in_progress": 0, "completed": 0, "withdrawn": 0, "pilot": 1, "abandoned": 0
    }  # fmt: skip
    assert first["created_by"] == "file:short.toml" and second["created_by"] == "admin-token"
    assert first["created_at"].endswith("+00:00")
    one = detail(c, "short-v1")
    assert one["frozen"] is True and one["config_toml"] == SHORT_TEXT
    assert one["max_participants"] is None and one["completed"] == 0
    assert detail(c, "short-v2")["frozen"] is False
    missing = c.get("/api/admin/studies/no-such-study", headers=BEARER)
    assert missing.status_code == 404 and "no-such-study" in missing.json()["detail"]
    consented_session(app, "short-v2", unseen=timedelta(minutes=6))
    consented_session(app, "short-v2", unseen=timedelta(minutes=4))
    assert detail(c, "short-v2")["participants"] == {
        "in_progress": 2, "completed": 0, "withdrawn": 0, "pilot": 1, "abandoned": 1
    }  # fmt: skip


def test_put_replaces_a_draft_never_with_invalid_text(app: FastAPI, c: TestClient) -> None:
    assert c.post("/api/admin/studies", headers=BEARER,
                  json={"config_toml": variant("short-v2")}).status_code == 201  # fmt: skip
    renamed = variant("short-v2", title="A second look")
    r = c.put("/api/admin/studies/short-v2", headers=BEARER, json={"config_toml": renamed})
    assert r.status_code == 200, r.text
    assert r.json() == {"slug": "short-v2", "status": "draft", "version": 2}
    assert detail(c, "short-v2")["config_toml"] == renamed
    # Invalid text: 422, the valid draft kept as it was.
    bad = renamed.replace(S1_LINE_2, "#S.#.X#", 1)
    r = c.put("/api/admin/studies/short-v2", headers=BEARER, json={"config_toml": bad})
    assert r.status_code == 422
    assert r.json()["message"].startswith("config_toml: [mazes.S1] S1: line 2, cell F3: ")
    other = variant("short-v9")
    r = c.put("/api/admin/studies/short-v2", headers=BEARER, json={"config_toml": other})
    assert r.status_code == 422 and "short-v9" in r.json()["message"]
    kept = detail(c, "short-v2")
    assert (kept["config_toml"], kept["version"]) == (renamed, 2)
    assert [a[1] for a in audits(app, "short-v2")] == ["study_create", "study_edit"]
    # The same lines with other line ends (a textarea's CRLF -> LF) are no edit: the stored
    # text, its version and its hash are kept.
    crlf = variant("short-v7").replace("\n", "\r\n")
    c.post("/api/admin/studies", headers=BEARER, json={"config_toml": crlf})
    before = detail(c, "short-v7")
    r = c.put("/api/admin/studies/short-v7", headers=BEARER,
              json={"config_toml": crlf.replace("\r\n", "\n")})  # fmt: skip
    assert r.status_code == 200 and r.json()["version"] == 1, r.text
    after = detail(c, "short-v7")
    assert (after["config_toml"], after["content_hash"]) == (crlf, before["content_hash"])
    assert [a[1] for a in audits(app, "short-v7")] == ["study_create"]
    # The file study is open, not a draft: 409, whatever the text.
    r = c.put("/api/admin/studies/short-v1", headers=BEARER, json={"config_toml": SHORT_TEXT})
    assert r.status_code == 409 and "not a draft" in r.json()["detail"]
    # A draft's pilot sessions (preview as participant) do not freeze it ...
    consented_session(app, "short-v2", pilot=True)
    assert detail(c, "short-v2")["frozen"] is False
    r = c.put("/api/admin/studies/short-v2", headers=BEARER, json={"config_toml": renamed})
    assert r.status_code == 200, r.text
    # ... a consented participant's session does.
    consented_session(app, "short-v2")
    r = c.put("/api/admin/studies/short-v2", headers=BEARER, json={"config_toml": renamed + "\n"})
    assert r.status_code == 409 and "frozen" in r.json()["detail"]
    assert detail(c, "short-v2")["frozen"] is True
    missing = c.put("/api/admin/studies/nope", headers=BEARER, json={"config_toml": renamed})
    assert missing.status_code == 404


def test_status_transitions_and_their_409s(app: FastAPI, c: TestClient) -> None:
    assert c.post("/api/admin/studies", headers=BEARER,
                  json={"config_toml": variant("short-v2")}).status_code == 201  # fmt: skip

    def act(slug: str, action: str) -> httpx.Response:
        return c.post(f"/api/admin/studies/{slug}/{action}", headers=BEARER)

    for action in ("pause", "close"):  # a draft only opens
        r = act("short-v2", action)
        assert r.status_code == 409 and "draft" in r.json()["detail"]
    steps = [("open", "open"), ("pause", "paused"), ("open", "open"), ("close", "closed")]
    for action, status in steps:
        r = act("short-v2", action)
        assert r.status_code == 200, r.text
        assert r.json() == {"status": status}
    for action in ("open", "pause", "close"):
        assert act("short-v2", action).status_code == 409
    assert act("short-v1", "open").status_code == 409  # already open
    assert act("short-v1", "pause").json() == {"status": "paused"}
    assert act("short-v1", "pause").status_code == 409
    assert act("short-v1", "close").json() == {"status": "closed"}
    assert act("nope", "open").status_code == 404
    assert audits(app, "short-v2") == [
        ("admin-token", "study_create", audits(app, "short-v2")[0][2]),
        ("admin-token", "study_open", "draft -> open"),
        ("admin-token", "study_pause", "open -> paused"),
        ("admin-token", "study_open", "paused -> open"),
        ("admin-token", "study_close", "open -> closed"),
    ]
    statuses = {s["slug"]: s["status"] for s in
                c.get("/api/admin/studies", headers=BEARER).json()["studies"]}  # fmt: skip
    assert statuses == {"short-v1": "closed", "short-v2": "closed"}


def test_delete_a_draft_without_participants_only(app: FastAPI, c: TestClient) -> None:
    for slug in ("short-v2", "short-v3", "short-v4"):
        assert c.post("/api/admin/studies", headers=BEARER,
                      json={"config_toml": variant(slug)}).status_code == 201  # fmt: skip
    r = c.delete("/api/admin/studies/short-v2", headers=BEARER)
    assert r.status_code == 200 and r.json() == {"slug": "short-v2", "deleted": True}
    assert c.get("/api/admin/studies/short-v2", headers=BEARER).status_code == 404
    assert [a[1] for a in audits(app, "short-v2")] == ["study_create", "study_delete"]
    assert c.delete("/api/admin/studies/short-v2", headers=BEARER).status_code == 404
    assert c.post("/api/admin/studies/short-v3/open", headers=BEARER).status_code == 200
    r = c.delete("/api/admin/studies/short-v3", headers=BEARER)
    assert r.status_code == 409 and "only a draft" in r.json()["detail"]
    consented_session(app, "short-v4")
    r = c.delete("/api/admin/studies/short-v4", headers=BEARER)
    assert r.status_code == 409 and "participants" in r.json()["detail"]
    assert c.delete("/api/admin/studies/short-v1", headers=BEARER).status_code == 409
    slugs = [s["slug"] for s in c.get("/api/admin/studies", headers=BEARER).json()["studies"]]
    assert slugs == ["short-v1", "short-v3", "short-v4"]


def test_admin_cookie_needs_csrf(app: FastAPI) -> None:
    browser = new_client(app)
    csrf = login(browser)
    body = {"config_toml": variant("short-v2")}
    assert browser.post("/api/admin/studies", json=body).status_code == 403
    r = browser.post("/api/admin/studies", json=body, headers={"x-csrf-token": csrf})
    assert r.status_code == 201, r.text
    assert browser.post("/api/admin/studies/short-v2/open").status_code == 403
    r = browser.post("/api/admin/studies/short-v2/open", headers={"x-csrf-token": csrf})
    assert r.json() == {"status": "open"}
    assert audits(app, "short-v2")[-1][0].startswith("admin-session:")


def test_file_study_registered_once_keeping_its_status(tmp_path: Path, database_url: str) -> None:
    settings = make_settings(tmp_path, database_url=database_url)
    with TestClient(create_app(settings)) as c:
        assert c.post("/api/admin/studies/short-v1/pause", headers=BEARER).status_code == 200
    for _ in range(2):  # restarts: one row, the admin's status kept
        app = create_app(settings)
        with TestClient(app) as c:
            studies = c.get("/api/admin/studies", headers=BEARER).json()["studies"]
            assert [(s["slug"], s["status"], s["version"]) for s in studies] == [
                ("short-v1", "paused", 1)
            ]
            with app.state.services.sessionmaker() as db:
                assert len(db.scalars(select(StudyEntry)).all()) == 1


def paused_config(tmp_path: Path) -> Path:
    path = tmp_path / "short-redirect.toml"
    redirect = "https://app.prolific.com/submissions/complete?cc=NOPLACES&x=1"
    path.write_text(
        variant("short-v1", extra=f'\nunavailable_redirect = "{redirect}"'), encoding="utf-8"
    )
    return path


def test_paused_and_closed_refuse_new_participants(tmp_path: Path, database_url: str) -> None:
    app = create_app(make_settings(tmp_path, paused_config(tmp_path), database_url=database_url))
    with TestClient(app) as admin:
        early = new_client(app)
        assert early.get("/", params={"participant": "early"}).status_code == 200
        assert early.post("/api/consent", json={}).status_code == 200
        trial = early.get("/api/session").json()["trials"][0]

        assert admin.post("/api/admin/studies/short-v1/pause", headers=BEARER).status_code == 200
        late = new_client(app)
        page = late.get("/", params={"participant": "late"})
        assert page.status_code == 200
        assert REFUSALS["paused"] in page.text and "main.js" not in page.text
        link = "https://app.prolific.com/submissions/complete?cc=NOPLACES&amp;x=1"
        assert f'href="{link}"' in page.text
        assert "pl_entry" not in page.headers.get("set-cookie", "")
        # Consent with an entry token handed out before the pause: 409, no session stored.
        before = new_client(app)
        admin.post("/api/admin/studies/short-v1/open", headers=BEARER)
        assert before.get("/", params={"participant": "before"}).status_code == 200
        admin.post("/api/admin/studies/short-v1/pause", headers=BEARER)
        r = before.post("/api/consent", json={})
        assert r.status_code == 409 and r.json() == {"detail": REFUSALS["paused"]}
        # The participant who consented before the pause goes on: the page, a prediction.
        resumed = early.get("/")
        assert resumed.status_code == 200 and "/static/js/main.js" in resumed.text
        prediction = {
            "client_id": str(uuid.uuid4()), "block": trial["block"],
            "maze_position": trial["maze_position"], "step": 0, "key": "up", "rt_ms": 500.0,
            "onset_ts": 1000.0, "key_ts": 1500.0, "time_origin": 1.7e12,
        }  # fmt: skip
        r = early.post("/api/predictions", json=prediction)
        assert r.status_code == 200, r.text

        assert admin.post("/api/admin/studies/short-v1/close", headers=BEARER).status_code == 200
        closed = new_client(app).get("/", params={"participant": "later"})
        assert closed.status_code == 200 and REFUSALS["closed"] in closed.text
        with app.state.services.sessionmaker() as db:
            ids = db.scalars(select(Participant.external_id)).all()
        assert sorted(ids) == ["early"]


def test_max_participants_closes_the_study(tmp_path: Path, database_url: str) -> None:
    config = tmp_path / "short-cap.toml"
    config.write_text(variant("short-cap-v1", extra="\nmax_participants = 2"), encoding="utf-8")
    app = create_app(make_settings(tmp_path, config, database_url=database_url))
    with TestClient(app) as admin:
        for n in (1, 2):
            report = simulate.run(
                "http://testserver", 1, observer="random", seed=n, id_prefix=f"cap{n}",
                transport_factory=lambda: httpx.ASGITransport(app=app),
            )  # fmt: skip
            assert report.completed == 1
            status = detail(admin, "short-cap-v1")["status"]
            assert status == ("open" if n == 1 else "closed")
        assert audits(app, "short-cap-v1") == [
            ("server", "study_close", "open -> closed: 2 completed of study.max_participants = 2")
        ]
        assert detail(admin, "short-cap-v1")["completed"] == 2
        page = new_client(app).get("/", params={"participant": "third"})
        assert REFUSALS["closed"] in page.text
        # Closed is final: a new wave is a new study (duplicate as draft, a new study.id).
        r = admin.post("/api/admin/studies/short-cap-v1/open", headers=BEARER)
        assert r.status_code == 409


def test_a_large_config_text_fits_and_a_huge_body_does_not(c: TestClient) -> None:
    # Over the 64 KiB limit of every other route (a big maze's layout), within these routes' own.
    padding = "\n".join(f"# {'x' * 70}" for _ in range(1500))
    text = variant("short-big-v1") + padding
    assert len(text.encode()) > 100_000
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
    assert r.status_code == 201, r.text
    assert detail(c, "short-big-v1")["config_toml"] == text
    huge = {"config_toml": "#" * (4 * 1024 * 1024 + 1)}
    assert c.post("/api/admin/studies", headers=BEARER, json=huge).status_code == 413
    assert c.post("/api/consent", content=b"{" + b" " * 70_000 + b"}").status_code == 413
