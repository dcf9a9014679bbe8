"""The sessions list and one session's detail, through the API and the pages, on SQLite and
PostgreSQL: every filter against the stored rows, sorting, paging, the exclusion column against
analysis.json, the replay data against the exported predictions, and the forms' inline errors."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select, update

from server import simulate
from server.app import create_app
from server.db.models import PageEvent, ParticipantSession, Prediction, Trial
from tests.admin.conftest import BEARER, login, make_settings, new_client


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path, database_url=database_url))
    with TestClient(app):
        yield app


@pytest.fixture
def study(app: FastAPI) -> dict[str, Any]:
    """Six simulated participants: one marked pilot, one withdrawn, one excluded by hand, one whose
    page lost the focus in every maze (the hidden rule), and an unfinished one (entered,
    nothing answered)."""
    report = simulate.run(
        "http://testserver",
        5,
        observer="random",
        seed=7,
        transport_factory=lambda: httpx.ASGITransport(app=app),
    )
    assert report.completed == 5
    ids = [p.session_id for p in report.participants]
    pilot, withdrawn, excluded, hidden = ids[0], ids[1], ids[2], ids[3]
    with app.state.services.sessionmaker() as db:
        db.execute(
            update(ParticipantSession)
            .where(ParticipantSession.public_id == pilot)
            .values(pilot=True)
        )
        # A blur received just before the second response of every test maze of `hidden`.
        pk = db.scalar(select(ParticipantSession.id).where(ParticipantSession.public_id == hidden))
        rows = db.execute(
            select(Trial.block, Trial.maze_position, Prediction.received_at)
            .join(Prediction, Prediction.trajectory_id == Trial.id)
            .where(Trial.session_id == pk, Trial.phase == "test", Prediction.step == 1)
        ).all()
        assert len(rows) == 6
        for n, (block, pos, at) in enumerate(rows):
            db.add(
                PageEvent(
                    client_id=f"00000000-0000-4000-8000-{n:012d}",
                    session_id=pk,
                    kind="blur",
                    block=block,
                    maze_position=pos,
                    received_at=at - timedelta(microseconds=500),
                )
            )
        db.commit()
    c = new_client(app)
    unfinished = new_client(app)
    assert unfinished.get("/", params={"participant": "late-comer"}).status_code == 200
    assert unfinished.post("/api/consent", json={}).status_code == 200
    r = c.post("/api/admin/participants/withdraw", headers=BEARER, json={"session_id": withdrawn})
    assert r.status_code == 200
    r = c.post(
        "/api/admin/participants/exclude",
        headers=BEARER,
        json={"session_id": excluded, "reason": "pressed at random"},
    )
    assert r.status_code == 200
    return {"ids": ids, "pilot": pilot, "withdrawn": withdrawn, "excluded": excluded,
            "hidden": hidden, "c": c}  # fmt: skip


def listing(c: TestClient, **params: Any) -> dict[str, Any]:
    r = c.get("/api/admin/sessions.json", headers=BEARER, params=params)
    assert r.status_code == 200, r.text
    return r.json()


def session_ids(body: dict[str, Any]) -> set[str]:
    return {s["session_id"] for s in body["sessions"]}


def test_filters_sort_and_pages(app: FastAPI, study: dict[str, Any]) -> None:
    c = study["c"]
    status = c.get("/api/admin/status.json", headers=BEARER).json()["sessions"]
    by_id = {s["session_id"]: s for s in status}
    everyone = set(by_id)
    assert len(everyone) == 6
    default = listing(c)
    assert default["total"] == 6
    assert session_ids(default) == everyone - {study["pilot"]}  # pilots out by default
    assert set(default) >= {"total", "matching", "page", "per_page", "pages", "sessions", "query"}
    assert session_ids(listing(c, pilot="only")) == {study["pilot"]}
    assert session_ids(listing(c, pilot="include")) == everyone
    # status, computed by the dashboard's rules (status.json is the reference)
    for wanted in ("completed", "withdrawn", "in_progress"):
        expect = {sid for sid, s in by_id.items() if s["status"] == wanted and not s["pilot"]}
        assert session_ids(listing(c, status=wanted)) == expect, wanted
    assert session_ids(listing(c, status="withdrawn")) == {study["withdrawn"]}
    # exclusion rules: the same verdicts as analysis.json's participants.excluded
    analysis = c.get("/api/admin/analysis.json", headers=BEARER).json()
    by_rule: dict[str, set[str]] = {}
    for e in analysis["participants"]["excluded"]:
        by_rule.setdefault(e["rule"], set()).add(e["session_id"])
    assert by_rule.get("manual") == {study["excluded"]}
    assert by_rule.get("hidden") == {study["hidden"]}
    for rule in ("manual", "reflex", "hidden", "rt_outlier"):
        assert session_ids(listing(c, excluded=rule)) == by_rule.get(rule, set()), rule
    excluded_any = set().union(*by_rule.values())
    assert session_ids(listing(c, excluded="excluded")) == excluded_any
    judged = {s["session_id"] for s in listing(c)["sessions"] if s["excluded_by"] is not None}
    # the analysis judges neither pilots nor withdrawn sessions
    assert study["withdrawn"] not in judged and study["pilot"] not in judged
    assert session_ids(listing(c, excluded="included")) == judged - excluded_any
    row = next(s for s in listing(c)["sessions"] if s["session_id"] == study["excluded"])
    assert row["excluded_by"] == ["manual"] and row["exclusion_reasons"] == ["pressed at random"]
    row = next(s for s in listing(c)["sessions"] if s["session_id"] == study["hidden"])
    assert row["excluded_by"] == ["hidden"] and "hidden" in row["exclusion_reasons"][0]
    # condition order, stored as policy order
    order = by_id[study["ids"][3]]["policy_order"]
    expect = {sid for sid, s in by_id.items() if s["policy_order"] == order and not s["pilot"]}
    assert session_ids(listing(c, order=order)) == expect
    # quality flags, as the dashboard computes them
    flagged = {sid for sid, s in by_id.items() if s["flags"] and not s["pilot"]}
    assert session_ids(listing(c, flag="any")) == flagged
    assert session_ids(listing(c, flag="none")) == everyone - flagged - {study["pilot"]}
    blur = {sid for sid, s in by_id.items() if "blur" in s["flags"] and not s["pilot"]}
    assert session_ids(listing(c, flag="blur")) == blur
    # start date (UTC days, inclusive)
    today = datetime.now(UTC).date()
    assert session_ids(listing(c, started_from=today.isoformat())) == everyone - {study["pilot"]}
    tomorrow = (today + timedelta(days=1)).isoformat()
    assert listing(c, started_from=tomorrow)["matching"] == 0
    assert listing(c, started_to=(today - timedelta(days=1)).isoformat())["matching"] == 0
    assert listing(c, started_from=today.isoformat(), started_to=today.isoformat())["matching"] == 5
    # an id fragment
    assert session_ids(listing(c, q="late-comer")) == {
        sid for sid, s in by_id.items() if s["participant_id"] == "late-comer"
    }
    assert session_ids(listing(c, q=study["ids"][3][:8])) == {study["ids"][3]}
    # sorting: values in order, missing values last both ways
    for key in ("mean_rt_ms", "participant_id", "started_at"):
        for direction in ("asc", "desc"):
            rows = listing(c, sort=key, dir=direction, pilot="include")["sessions"]
            values = [s[key] for s in rows if s[key] is not None]
            assert values == sorted(values, reverse=direction == "desc"), (key, direction)
            assert all(s[key] is None for s in rows[len(values) :])
    # pages: disjoint, complete, the last one clamped
    pages = [listing(c, per_page=2, page=n, pilot="include") for n in (1, 2, 3)]
    assert [p["pages"] for p in pages] == [3, 3, 3]
    seen = [sid for p in pages for sid in session_ids(p)]
    assert len(seen) == 6 and set(seen) == everyone
    assert listing(c, per_page=2, page=99, pilot="include")["page"] == 3
    # bad input: 422 naming the field, nothing else
    reversed_dates = {"started_from": "2026-02-02", "started_to": "2026-02-01"}
    for bad in ({"status": "lost"}, {"per_page": 0}, {"sort": "seed"}, {"started_from": "May"},
                reversed_dates, {"colour": "red"}):  # fmt: skip
        r = c.get("/api/admin/sessions.json", headers=BEARER, params=bad)
        assert r.status_code == 422, (bad, r.text)


def test_session_detail_is_the_stored_rows(app: FastAPI, study: dict[str, Any]) -> None:
    c = study["c"]
    sid = study["ids"][4]
    detail = c.get(f"/api/admin/sessions/{sid}.json", headers=BEARER)
    assert detail.status_code == 200, detail.text
    d = detail.json()
    preds = [
        p
        for p in csv.DictReader(
            io.StringIO(c.get("/api/admin/export/predictions.csv", headers=BEARER).text)
        )
        if p["session_id"] == sid
    ]
    trajs = [
        t
        for t in csv.DictReader(
            io.StringIO(c.get("/api/admin/export/trajectories.csv", headers=BEARER).text)
        )
        if t["session_id"] == sid
    ]
    assert len(d["trials"]) == len(trajs) and preds
    for t, row in zip(d["trials"], trajs, strict=True):
        assert (t["block"], t["maze_position"], t["maze"], t["policy"]) == (
            int(row["block"]), int(row["maze_position"]), row["maze"], row["policy"]
        )  # fmt: skip
        assert ">".join(t["cells"]) == row["cells"] and ">".join(t["actions"]) == row["actions"]
        assert t["layout"] and all(len(line) == len(t["layout"][0]) for line in t["layout"])
        mine = [
            p
            for p in preds
            if (int(p["block"]), int(p["maze_position"])) == (t["block"], t["maze_position"])
        ]
        assert [s["step"] for s in t["steps"]] == [int(p["step"]) for p in mine]
        for s, p in zip(t["steps"], mine, strict=True):
            assert s["predicted_action"] == p["predicted_action"]
            assert s["robot_action"] == p["robot_action"] == t["actions"][s["step"]]
            assert s["cell"] == p["cell"] == t["cells"][s["step"]]
            assert s["correct"] == (p["correct"] == "true")
            assert s["correct"] == (s["predicted_action"] == s["robot_action"])
            assert s["rt_ms"] == pytest.approx(float(p["rt_ms"]), abs=1e-3)
            assert s["t_key_ms"] is not None and s["t_key_ms"] >= s["t_onset_ms"]
        if t["steps"]:
            assert t["steps"][0]["t_onset_ms"] == 0.0
    labels = {"mdp_s": "MDP-s", "mdp_b": "MDP-b", "pred_action": "pOAMDP"}
    assert d["assignment"]["policy_labels"] == [labels[p] for p in d["assignment"]["policy_order"]]
    assert [q["block"] for q in d["questionnaires"]] == [1, 2, 3]
    assert d["final"] is not None and {r["policy"] for r in d["final"]["rank_logic"]} == set(labels)
    assert d["exclusion"]["analysed"] is True and d["exclusion"]["excluded_by"] == []
    gone = c.get("/api/admin/sessions/no-such-session.json", headers=BEARER)
    assert gone.status_code == 404 and "no-such-session" in gone.json()["detail"]
    excluded = c.get(f"/api/admin/sessions/{study['excluded']}.json", headers=BEARER).json()
    assert excluded["exclusion"]["excluded_by"] == ["manual"]
    assert excluded["exclusion"]["manual"]["reason"] == "pressed at random"
    hidden = c.get(f"/api/admin/sessions/{study['hidden']}.json", headers=BEARER).json()
    assert hidden["exclusion"]["excluded_by"] == ["hidden"]
    # the injected blurs (no page clock): in step 1 of each maze, by their receipt order
    blurs = [e for t in hidden["trials"] for e in t["events"] if e["client_ts"] is None]
    assert len(blurs) == 6 and all(e["at_step"] == 1 and e["t_ms"] is None for e in blurs)
    pilot = c.get(f"/api/admin/sessions/{study['pilot']}.json", headers=BEARER).json()
    assert pilot["pilot"] is True and pilot["exclusion"]["analysed"] is False


def location(r: httpx.Response) -> tuple[str, str]:
    """A form's 303: the page and the form's anchor; the outcome itself travels in the flash
    cookie, never in the URL (no page prints text taken from its URL)."""
    assert r.status_code == 303, r.text
    url = urlparse(r.headers["location"])
    assert url.query == "", url.query
    return url.path, url.fragment


def test_pages_and_forms_answer_inline(app: FastAPI, study: dict[str, Any]) -> None:
    browser = new_client(app)
    csrf = login(browser)
    sid = study["ids"][4]
    # a bad filter: the default list, the error shown on the page
    page = browser.get("/admin/sessions", params={"status": "lost"})
    assert page.status_code == 200 and 'data-testid="filter-error"' in page.text
    assert "status" in page.text and page.text.count('data-key="') >= 5
    rows = browser.get("/admin/sessions/rows", params={"status": "withdrawn"})
    assert rows.status_code == 200 and rows.text.count("<tr data-key=") == 1
    assert study["withdrawn"] in rows.text
    # a mistyped id: inline errors, never a JSON page
    path, frag = location(
        browser.post(
            "/admin/participants/withdraw",
            follow_redirects=False,
            data={"csrf_token": csrf, "target_kind": "participant_id", "target_id": "sim-7-x"},
        )
    )
    assert (path, frag) == ("/admin", "withdraw")
    html = browser.get(path).text
    assert 'data-testid="withdraw-error"' in html and "sim-7-x" in html
    assert 'data-testid="withdraw-error"' not in browser.get(path).text  # shown once
    path, frag = location(
        browser.get("/admin/find", params={"id": "nobody"}, follow_redirects=False)
    )
    assert (path, frag) == ("/admin", "find")
    html = browser.get(path).text
    assert 'data-testid="find-error"' in html and "nobody" in html
    found = browser.get("/admin/find", params={"id": "late-comer"}, follow_redirects=False)
    assert found.status_code == 303
    assert re.fullmatch(r"/admin/sessions/[0-9a-f-]{36}", found.headers["location"])
    missing = browser.get("/admin/sessions/not-a-session")
    assert missing.status_code == 404 and 'data-testid="not-found"' in missing.text
    # the participant page's forms come back to it
    page = browser.get(f"/admin/sessions/{sid}")
    assert page.status_code == 200 and 'data-testid="replay"' in page.text
    no_reason = {"csrf_token": csrf, "action": "exclude", "session_id": sid, "reason": "",
                 "return_to": "session"}  # fmt: skip
    path, frag = location(browser.post("/admin/exclusions", data=no_reason, follow_redirects=False))
    assert (path, frag) == (f"/admin/sessions/{sid}", "exclusions")
    assert 'data-testid="exclusion-error"' in browser.get(path).text
    # a forged flash cookie shows nothing
    forged = new_client(app)
    login(forged)
    forged.cookies.set(
        "pl_admin_flash", "eyJmb3JtIjoiZmluZCIsImVycm9yIjoiaGkifQ.x.y", path="/admin"
    )
    assert 'data-testid="find-error"' not in forged.get("/admin").text
    path, _ = location(
        browser.post(
            "/admin/exclusions",
            data={**no_reason, "reason": "looked away"},
            follow_redirects=False,
        )
    )
    assert path == f"/admin/sessions/{sid}"
    assert "looked away" in browser.get(path).text
    path, _ = location(
        browser.post(
            "/admin/participants/withdraw",
            follow_redirects=False,
            data={
                "csrf_token": csrf,
                "target_kind": "session_id",
                "target_id": sid,
                "return_to": "session",
            },  # fmt: skip
        )
    )
    assert path == f"/admin/sessions/{sid}"
    assert "withdraw: 1 session(s)" in browser.get(path).text
    body = study["c"].get(f"/api/admin/sessions/{sid}.json", headers=BEARER).json()
    assert body["status"] == "withdrawn"
    # an open redirect is not on offer: return_to takes two values only
    r = browser.post(
        "/admin/exclusions",
        data={**no_reason, "return_to": "https://evil.example"},
        follow_redirects=False,
    )
    assert r.status_code == 422
