"""Exports: columns, row counts equal to the database's, formula-injection escaping, the bundle."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import zipfile

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy import func, select

from server import simulate
from server.admin.export import CODEBOOK, csv_cell
from server.db.models import (
    FinalQuestionnaire,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
)
from tests.admin.conftest import BEARER, new_client

REQUIRED = [
    "participant_id",
    "session_id",
    "block",
    "policy",
    "bias_order",
    "robot_color",
    "maze",
    "maze_position",
    "step",
    "cell",
    "robot_action",
    "predicted_action",
    "correct",
    "rt_ms",
    "onset_ts",
    "key_ts",
    "received_at",
    "first_step",
]


@pytest.fixture
def populated(client, admin_app: FastAPI) -> FastAPI:  # noqa: ANN001
    """3 simulated participants through the ASGI app, plus one whose id a spreadsheet would run."""
    report = simulate.run(
        "http://testserver",
        3,
        observer="random",
        seed=5,
        transport_factory=lambda: httpx.ASGITransport(app=admin_app),
    )
    assert report.completed == 3, report.as_dict()
    evil = new_client(admin_app)
    assert evil.get("/", params={"participant": "-2+3@evil"}).status_code == 200
    assert evil.post("/api/consent", json={}).status_code == 200
    return admin_app


def db_count(app: FastAPI, model: type) -> int:
    with app.state.services.sessionmaker() as db:
        return int(db.scalar(select(func.count()).select_from(model)))


def read_csv(client, name: str) -> list[dict[str, str]]:  # noqa: ANN001
    r = client.get(f"/api/admin/export/{name}.csv", headers=BEARER)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    return list(csv.DictReader(io.StringIO(r.text)))


def test_csv_and_json_counts_and_columns(client, populated: FastAPI) -> None:  # noqa: ANN001
    models = {
        "predictions": Prediction,
        "questionnaires": QuestionnaireResponse,
        "final": FinalQuestionnaire,
        "sessions": ParticipantSession,
    }
    for name, model in models.items():
        rows = read_csv(client, name)
        assert len(rows) == db_count(populated, model) > 0, name
        assert list(rows[0]) == list(CODEBOOK[name])
        data = client.get(f"/api/admin/export/{name}.json", headers=BEARER).json()
        assert len(data) == len(rows)
    preds = read_csv(client, "predictions")
    assert set(REQUIRED) <= set(preds[0])
    first = [p for p in preds if p["step"] == "0"]
    assert first and all(p["first_step"] == "true" for p in first)
    assert all(p["correct"] in ("true", "false") for p in preds)
    assert all(float(p["rt_ms"]) >= 0 for p in preds)
    assert {p["policy"] for p in preds if p["phase"] == "test"} == {"mdp_s", "mdp_b", "pred_action"}
    assert all(p["bias_order"] for p in preds if p["policy"] == "mdp_b")
    final = read_csv(client, "final")
    assert all(
        sorted(f["rank_anticipation"].split(">")) == ["mdp_b", "mdp_s", "pred_action"]
        for f in final
    )
    js = client.get("/api/admin/export/predictions.json", headers=BEARER).json()
    assert isinstance(js[0]["rt_ms"], float) and isinstance(js[0]["correct"], bool)


def test_formula_injection_escaped(client, populated: FastAPI) -> None:  # noqa: ANN001
    sessions = read_csv(client, "sessions")
    evil = [s for s in sessions if "evil" in s["participant_id"]]
    assert evil and evil[0]["participant_id"] == "'-2+3@evil"
    js = client.get("/api/admin/export/sessions.json", headers=BEARER).json()
    assert any(s["participant_id"] == "-2+3@evil" for s in js)  # JSON keeps the raw text
    for text in ("=1+2", "+1", "-1", "@SUM(A1)", "\tx", "\rx"):
        assert csv_cell(text) == "'" + text
    assert csv_cell(-1.5) == -1.5 and csv_cell(3) == 3 and csv_cell(True) == "true"
    assert csv_cell("plain") == "plain" and csv_cell(None) == ""


def test_bundle(client, populated: FastAPI) -> None:  # noqa: ANN001
    r = client.get("/api/admin/export/bundle.zip", headers=BEARER)
    assert r.status_code == 200
    zf = zipfile.ZipFile(io.BytesIO(r.content))
    names = set(zf.namelist())
    # The Psych-DS layout (server/analysis/psychds.py): one file per table of the study.
    for t in ("predictions", "questionnaires", "final", "sessions", "events", "trajectories"):
        assert f"data/study-shortv1_description-{t}_data.csv" in names, t
        assert f"json/study-shortv1_description-{t}.json" in names, t
    assert {
        "dataset_description.json",
        "documentation/codebook.csv",
        "manifest.json",
        "SHA256SUMS",
        "results/analysis.json",
    } <= names
    assert any(n.startswith("materials/study_configs/short-v1") for n in names)
    manifest = json.loads(zf.read("manifest.json"))
    assert manifest["solver_version"]
    preds = "data/study-shortv1_description-predictions_data.csv"
    assert manifest["row_counts"][preds] == db_count(populated, Prediction)
    assert manifest["studies"][0]["files"]["predictions"] == preds
    for line in zf.read("SHA256SUMS").decode().splitlines():
        digest, name = line.split("  ", 1)
        assert hashlib.sha256(zf.read(name)).hexdigest() == digest, name
    codebook = list(csv.DictReader(io.StringIO(zf.read("documentation/codebook.csv").decode())))
    assert {"table", "file", "column", "type", "unit", "meaning"} == set(codebook[0])
    assert any(c["column"] == "rt_ms" and c["unit"].startswith("ms") for c in codebook)


def test_withdraw_and_delete_by_prolific_id(client, populated: FastAPI) -> None:  # noqa: ANN001
    c = new_client(populated)
    assert (
        c.get(
            "/", params={"PROLIFIC_PID": "prolific-abc", "STUDY_ID": "s1", "SESSION_ID": "x1"}
        ).status_code
        == 200
    )
    assert c.post("/api/consent", json={}).status_code == 200  # the session exists from here
    r = client.post(
        "/api/admin/participants/withdraw", json={"prolific_pid": "prolific-abc"}, headers=BEARER
    )
    assert r.status_code == 200, r.text
    status = client.get("/api/admin/status.json", headers=BEARER).json()
    mine = [s for s in status["sessions"] if s["prolific_pid"] == "prolific-abc"]
    assert mine and mine[0]["status"] == "withdrawn"
    assert c.post("/api/consent", json={}).status_code == 403  # the participant API refuses writes
    before = db_count(populated, ParticipantSession)
    r = client.post(
        "/api/admin/participants/delete", json={"prolific_pid": "prolific-abc"}, headers=BEARER
    )
    assert r.status_code == 200
    assert db_count(populated, ParticipantSession) == before - 1
    from server.db.models import AuditRecord

    with populated.state.services.sessionmaker() as db:
        actions = [a.action for a in db.scalars(select(AuditRecord))]
    assert "withdraw" in actions and "delete" in actions
    assert client.post("/api/admin/participants/delete", json={}, headers=BEARER).status_code == 422
