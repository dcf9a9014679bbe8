"""CSV formula injection in its other spellings: every free-text cell whose first visible
character could start a formula is defused, identifiers the server validated are written
unchanged, and the codebook says how (issue 11, item 7)."""

from __future__ import annotations

import csv
import io
import re
import uuid
import warnings
import zipfile

import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.admin.export import CSV_CELL_RULE, csv_cell
from tests.security.conftest import BEARER, browser, participant

SPELLINGS = [
    "=1+2",
    " =1+2",  # a leading space
    "\n=1+2",  # a line feed
    "\r\n@SUM(A1)",
    ' \t =HYPERLINK("http://x")',
    "\uff1d1+2",  # full-width equals sign
    "\uff0b1",  # full-width plus
    "\uff0d1",  # full-width hyphen-minus
    "\uff20SUM(A1)",  # full-width commercial at
    "\u200b=1+2",  # zero-width space
    "\ufeff=1+2",  # byte order mark
    "\u2060\u200d-1",  # word joiner, zero-width joiner
    "\u00a0+1",  # no-break space
    "\u3000=1",  # ideographic space
    "\ufe66cmd",  # small equals sign
    "\tx",
    "\rx",
    "'=1+2",  # already an apostrophe: doubled, so that removing one gives the text back
]


@pytest.mark.parametrize("text", SPELLINGS, ids=[repr(t) for t in SPELLINGS])
def test_every_spelling_is_defused(text: str) -> None:
    assert csv_cell(text) == "'" + text
    assert csv_cell(text, "comments") == "'" + text
    assert csv_cell(text, "participant_id") == "'" + text  # not an id the server accepts


@pytest.mark.parametrize("text", ["plain", "a = b", "1 + 1", "e-mail", "", "\u200bplain"])
def test_harmless_text_is_unchanged(text: str) -> None:
    assert csv_cell(text, "comments") == text


def test_validated_identifiers_are_unchanged() -> None:
    assert csv_cell("-1cmd", "participant_id") == "-1cmd"
    assert csv_cell("+44-7700@x", "prolific_pid") == "+44-7700@x"
    assert csv_cell("-1cmd", "comments") == "'-1cmd"
    assert csv_cell("-1cmd") == "'-1cmd"
    session = str(uuid.uuid4())
    assert csv_cell(session, "session_id") == session


def export(app: FastAPI, table: str) -> list[dict[str, str]]:
    response = browser(app).get(f"/api/admin/export/{table}.csv", headers=BEARER)
    assert response.status_code == 200, response.text
    return list(csv.DictReader(io.StringIO(response.text, newline="")))


def final_body(client: TestClient, comments: str) -> dict[str, object]:
    trials = client.get("/api/session").json()["trials"]
    colors = sorted({t["robot_color"] for t in trials if t["block"] > 0})
    return {
        "client_id": str(uuid.uuid4()),
        "age": 30,
        "gender": "declined",
        "rank_anticipation": colors,
        "rank_logic": colors,
        "comments": comments,
    }


def test_the_export_defuses_free_text_and_keeps_ids(app: FastAPI) -> None:
    ids = {}
    for i, text in enumerate(SPELLINGS):
        pid = f"-{i}cmd{uuid.uuid4().hex[:6]}"
        client = participant(app, pid)
        assert client.post("/api/consent", json={}).status_code == 200
        assert client.post("/api/final", json=final_body(client, text)).status_code == 200
        ids[pid] = text
    sessions = {s["participant_id"] for s in export(app, "sessions")}
    assert set(ids) <= sessions  # each id is written as the participant's link gave it
    finals = {f["participant_id"]: f["comments"] for f in export(app, "final")}
    assert {pid: finals[pid] for pid in ids} == {pid: "'" + t for pid, t in ids.items()}


def test_the_codebook_states_the_rule(app: FastAPI) -> None:
    response = browser(app).get("/api/admin/export/bundle.zip", headers=BEARER)
    bundle = zipfile.ZipFile(io.BytesIO(response.content))
    codebook = bundle.read("documentation/codebook.csv").decode()
    assert CSV_CELL_RULE in list(csv.reader(io.StringIO(codebook)))[-1]
    assert re.search(r"first visible character", CSV_CELL_RULE)
