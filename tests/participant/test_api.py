"""Participant API against a real database (SQLite file, then PostgreSQL): entry, assignment,
trajectories, idempotency, resume, validation, isolation between participants."""

from __future__ import annotations

import json
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from sqlalchemy import func, select

from server.db.models import (
    Assignment,
    FinalQuestionnaire,
    PageEvent,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    SubmissionConflict,
    Trial,
)
from tests.participant.conftest import (
    Harness,
    config_text,
    final_body,
    new_id,
    prediction,
    run_whole_study,
    seven_maze_config,
)

VALID_TABLES = (Prediction, QuestionnaireResponse, FinalQuestionnaire, PageEvent)


def count(h: Harness, model: Any) -> int:
    with h.db() as db:
        return int(db.scalar(select(func.count()).select_from(model)))


def consented(h: Harness, pid: str | None = None) -> Any:
    c = h.participant(pid)
    assert c.post("/api/consent", json={}).status_code == 200
    return c


# ---- entry and assignment ----------------------------------------------------------------------


def test_policy_orders_balanced_over_60_participants(make_harness: Any) -> None:
    h = make_harness(config_text(order_balance='"all"'))
    for i in range(60):
        consented(h, f"bal-{i}")
    with h.db() as db:
        orders = [tuple(a.policy_order) for a in db.scalars(select(Assignment))]
        indexes = Counter(a.order_index for a in db.scalars(select(Assignment)))
    assert len(orders) == 60
    assert sorted(indexes) == list(range(6))
    assert set(indexes.values()) == {10}
    assert set(Counter(orders).values()) == {10}
    assert {tuple(sorted(o)) for o in orders} == {("mdp_b", "mdp_s", "pred_action")}


def test_constraints_hold_on_seven_mazes(make_harness: Any) -> None:
    h = make_harness(seven_maze_config())
    rt = h.runtime
    for i in range(12):
        consented(h, f"c-{i}")
    with h.db() as db:
        assignments = list(db.scalars(select(Assignment)))
        trajectories = list(db.scalars(select(Trial).where(Trial.phase == "test")))
    first_positions = Counter()
    for a in assignments:
        assert len(a.maze_orders) == 3
        for order in a.maze_orders:
            assert order[3] == "M6"  # 4th, 1-based position 4
            assert sorted(order) == sorted(rt.test_mazes)  # every maze once, none twice
            first_positions[order[0]] += 1
        assert len(set(a.robot_colors)) == 3
        assert set(a.robot_colors) <= set(rt.config.study.robot_colors)
    assert "M6" not in first_positions and len(first_positions) > 2  # shuffled, not fixed
    biased = [t for t in trajectories if t.policy == "mdp_b"]
    assert biased and {t.bias_order for t in biased} <= set(rt.bias_orders)
    assert all(t.bias_order is None for t in trajectories if t.policy != "mdp_b")
    # balanced sampling: within a block of 7 with 4 orderings, each ordering used 1 or 2 times
    per_session: dict[int, Counter[str]] = {}
    for t in biased:
        per_session.setdefault(t.session_id, Counter())[t.bias_order] += 1
    for counts in per_session.values():
        assert sum(counts.values()) == 7 and set(counts.values()) <= {1, 2} and len(counts) == 4


def test_trajectories_stored_before_shown_and_follow_psi(harness: Harness) -> None:
    rt = harness.runtime
    c = harness.client()
    r = c.get("/", params={"participant": "traj-1"})
    assert r.status_code == 200 and "pl_session" not in r.cookies and "pl_entry" in r.cookies
    assert count(harness, ParticipantSession) == 0  # nothing before consent
    r = c.post("/api/consent", json={})
    assert r.status_code == 200 and "pl_session" in r.cookies
    # Before the client asked for anything else, the whole session is in the database.
    with harness.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        rows = list(
            db.scalars(
                select(Trial)
                .where(Trial.session_id == sess.id)
                .order_by(Trial.block, Trial.maze_position)
            )
        )
        assignment = db.get(Assignment, sess.id)
        assert assignment is not None and assignment.seed >= 0
    assert len(rows) == 1 + 3 * len(rt.test_mazes)
    state = c.get("/api/session").json()
    # Nothing answered yet: each trial shows its first cell and no move (reveal after prediction).
    assert [
        (t["block"], t["maze_position"], t["maze"], t["cells"], t["actions"], t["steps"])
        for t in state["trials"]
    ] == [(t.block, t.maze_position, t.maze, t.cells[:1], [], len(t.actions)) for t in rows]
    assert "policy" not in json.dumps(state["trials"])  # blind design
    for t in rows:
        grid = rt.grids[t.maze]
        assert t.cells[0] == grid.start and len(t.cells) == len(t.actions) + 1
        assert set(t.cells) <= set(grid.open_cells)
        if t.phase == "practice":
            assert t.policy == "random" and len(t.actions) <= rt.config.study.practice.max_moves
            continue
        assert t.cells[-1] in grid.goals
        key = f"mdp_b:{t.bias_order}" if t.policy == "mdp_b" else t.policy
        sol = rt.solutions[(t.maze, key)]
        eps_optimal = rt.solutions[(t.maze, "mdp_s")].psi
        for cell, action in zip(t.cells, t.actions, strict=False):
            assert action in sol.psi[cell], (t.maze, key, cell, action)
            if t.policy == "mdp_b":
                # mdp_b: the first epsilon-optimal action in its ordering
                letters = [a[0] for a in eps_optimal[cell]]
                assert action[0] == next(ch for ch in t.bias_order if ch in letters)


def test_anonymous_and_required_participant_id(make_harness: Any) -> None:
    h = make_harness()
    c = h.client()
    assert c.get("/").status_code == 200
    assert count(h, ParticipantSession) == 0
    assert c.post("/api/consent", json={}).status_code == 200
    with h.db() as db:
        only = db.scalars(select(ParticipantSession)).one()
        assert only.participant.external_id.startswith("anon-")
    h2 = make_harness(config_text(id='"short-req-v1"', require_participant_id="true"))
    r = h2.client().get("/")
    assert r.status_code == 400 and "participant" in r.text
    assert h2.client().get("/", params={"participant": "bad id <script>"}).status_code == 400


def test_prolific_parameters_are_stored(harness: Harness) -> None:
    c = harness.client()
    r = c.get(
        "/",
        params={"PROLIFIC_PID": "5f1a2b3c4d5e6f7a8b9c0d1e", "STUDY_ID": "st1", "SESSION_ID": "se1"},
    )
    assert r.status_code == 200
    assert c.post("/api/consent", json={}).status_code == 200
    with harness.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        assert sess.participant.external_id == "5f1a2b3c4d5e6f7a8b9c0d1e"
        assert sess.participant.prolific_pid == "5f1a2b3c4d5e6f7a8b9c0d1e"
        assert sess.participant.prolific_study_id == "st1" and sess.prolific_session_id == "se1"


# ---- idempotency -------------------------------------------------------------------------------


def test_duplicate_prediction_gets_identical_ack_and_one_row(harness: Harness) -> None:
    c = consented(harness)
    trial = c.get("/api/session").json()["trials"][1]
    body = prediction(trial, 0)
    first = c.post("/api/predictions", json=body)
    second = c.post("/api/predictions", json=body)
    assert first.status_code == second.status_code == 200
    assert first.content == second.content
    ack = first.json()
    assert list(ack) == ["client_id", "received_at", "robot_action", "next_cell"]
    assert ack["client_id"] == body["client_id"]
    assert count(harness, Prediction) == 1
    with harness.db() as db:
        row = db.scalars(select(Prediction)).one()
        traj = db.get(Trial, row.trajectory_id)
        assert row.cell == trial["cells"][0] and row.robot_action == ack["robot_action"]
        assert traj is not None and ack["next_cell"] == traj.cells[1]
        assert row.correct is (body["key"] == ack["robot_action"])
        assert row.rt_ms == 512.25 and row.time_origin == 1.765e12
    state = c.get("/api/session").json()
    assert state["trials"][1]["answered"] == [0] and state["progress"]["answered"] == 1


def test_other_payload_under_same_key_is_409_and_kept(harness: Harness) -> None:
    c = consented(harness)
    trial = c.get("/api/session").json()["trials"][1]
    body = prediction(trial, 0)
    ack = c.post("/api/predictions", json=body)
    # same client_id, other payload
    r1 = c.post("/api/predictions", json={**body, "rt_ms": 900.0})
    # same natural key (trajectory, step), other client_id
    r2 = c.post("/api/predictions", json={**body, "client_id": new_id()})
    assert r1.status_code == r2.status_code == 409
    assert count(harness, Prediction) == 1
    with harness.db() as db:
        conflicts = list(db.scalars(select(SubmissionConflict).order_by(SubmissionConflict.id)))
    assert [cf.endpoint for cf in conflicts] == ["predictions", "predictions"]
    assert json.loads(conflicts[0].payload)["rt_ms"] == 900.0
    assert conflicts[1].natural_key == "block=1 maze_position=0 step=0"
    # the original still answers as before
    assert c.post("/api/predictions", json=body).content == ack.content


def test_questionnaire_final_and_event_idempotency(harness: Harness) -> None:
    c = consented(harness)
    colors = c.get("/api/session").json()["protocol"]["robot_colors"]
    q = {"client_id": new_id(), "block": 2, "anticipation": 3, "logic": 4, "surprise": 5}
    a, b = c.post("/api/questionnaire", json=q), c.post("/api/questionnaire", json=q)
    assert a.status_code == 200 and a.content == b.content
    assert c.post("/api/questionnaire", json={**q, "client_id": new_id()}).status_code == 409
    f = final_body(colors)
    a, b = c.post("/api/final", json=f), c.post("/api/final", json=f)
    assert a.status_code == 200 and a.content == b.content
    assert c.post("/api/final", json={**f, "age": 40}).status_code == 409
    e = {"client_id": new_id(), "kind": "blur", "block": 1, "client_ts": 12.5}
    a, b = c.post("/api/events", json=e), c.post("/api/events", json=e)
    assert a.status_code == 200 and a.content == b.content
    assert c.post("/api/events", json={**e, "kind": "focus"}).status_code == 409
    assert (
        count(harness, QuestionnaireResponse),
        count(harness, FinalQuestionnaire),
        count(harness, PageEvent),
        count(harness, SubmissionConflict),
    ) == (1, 1, 1, 3)
    with harness.db() as db:
        qrow = db.scalars(select(QuestionnaireResponse)).one()
        a_row = db.scalars(select(Assignment)).one()
        assert qrow.policy == a_row.policy_order[1] and qrow.robot_color == a_row.robot_colors[1]


def test_concurrent_retries_store_one_row(harness: Harness) -> None:
    c = consented(harness)
    trial = c.get("/api/session").json()["trials"][1]
    body = prediction(trial, 0)
    with ThreadPoolExecutor(8) as pool:
        responses = list(pool.map(lambda _: c.post("/api/predictions", json=body), range(16)))
    assert {r.status_code for r in responses} == {200}
    assert len({r.content for r in responses}) == 1
    assert count(harness, Prediction) == 1


# ---- resume and completion ---------------------------------------------------------------------


def test_resume_same_browser_and_by_participant_id(harness: Harness) -> None:
    c = consented(harness, "resumer")
    trial = c.get("/api/session").json()["trials"][0]
    for step in range(trial["steps"]):
        assert c.post("/api/predictions", json=prediction(trial, step)).status_code == 200
    before = c.get("/api/session").json()
    # reload in the same browser: same session, cookie kept
    r = c.get("/", params={"participant": "resumer"})
    assert r.status_code == 200 and "pl_session" not in r.cookies
    assert c.get("/api/session").json()["session_id"] == before["session_id"]
    # another browser: the same session with a new token; the old one stops working
    other = harness.client()
    r = other.get("/", params={"participant": "resumer"})
    assert "pl_session" in r.cookies
    state = other.get("/api/session").json()
    assert state["session_id"] == before["session_id"] and state["consented"] is True
    assert state["trials"][0]["answered"] == list(range(trial["steps"]))
    assert state["trials"] == before["trials"]
    assert c.get("/api/session").status_code == 401
    assert count(harness, ParticipantSession) == 1


def test_complete_refuses_until_everything_is_stored(make_harness: Any) -> None:
    h = make_harness(
        config_text(completion_redirect='"https://app.prolific.com/submissions/complete?cc={code}"')
    )
    c = h.participant("finisher")
    assert c.post("/api/complete", json={}).status_code == 401  # no session before consent
    assert c.post("/api/consent", json={}).status_code == 200
    r = c.post("/api/complete", json={})
    assert r.status_code == 409
    missing = r.json()["missing"]
    assert missing["consent"] is False and missing["final"] is True
    assert missing["questionnaires"] == [1, 2, 3] and len(missing["steps"]) == 7
    state = run_whole_study(c)
    assert state["status"] == "in_progress" and state["final_done"] is True
    assert state["questionnaires_done"] == [1, 2, 3]
    assert state["progress"]["answered"] == state["progress"]["total"]
    done = c.post("/api/complete", json={})
    assert done.status_code == 200
    code = done.json()["completion_code"]
    assert code and done.json()["redirect_url"] == (
        f"https://app.prolific.com/submissions/complete?cc={code}"
    )
    assert c.post("/api/complete", json={}).json() == done.json()
    # coming back (another browser, same id) shows the completion, never a second run
    other = h.client()
    other.get("/", params={"participant": "finisher"})
    again = other.get("/api/session").json()
    assert again["status"] == "completed" and again["completion_code"] == code
    assert count(h, ParticipantSession) == 1
    # after completion a new response is refused, a retry of a stored one still acknowledged
    trial = again["trials"][1]
    assert other.post("/api/predictions", json=prediction(trial, 0)).status_code == 409


def test_complete_reports_missing_steps_exactly(harness: Harness) -> None:
    c = harness.participant()
    state = run_whole_study(c)
    with harness.db() as db:
        row = db.scalars(select(Prediction).order_by(Prediction.id.desc()).limit(1)).one()
        traj = db.get(Trial, row.trajectory_id)
        db.delete(row)
        db.commit()
    r = c.post("/api/complete", json={})
    assert r.status_code == 409
    assert r.json()["missing"]["steps"] == [
        {"block": traj.block, "maze_position": traj.maze_position, "steps": [row.step]}
    ]
    assert state["status"] == "in_progress"


def test_withdrawn_session_refuses_writes(harness: Harness) -> None:
    c = consented(harness)
    with harness.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        sess.status = "withdrawn"
        db.commit()
    trial = c.get("/api/session").json()["trials"][0]
    assert c.post("/api/predictions", json=prediction(trial, 0)).status_code == 403
    assert c.post("/api/events", json={"client_id": new_id(), "kind": "blur"}).status_code == 403
    assert count(harness, Prediction) == 0


def test_withdrawal_and_a_new_token_count_from_the_next_prediction(harness: Harness) -> None:
    """The prediction path keeps where a token's rows go in memory after the first one of a maze
    (server/participant/cache.py HotPathCache); the session's state must still be read on every
    request."""
    c = consented(harness, "cached")
    trial = c.get("/api/session").json()["trials"][1]
    assert c.post("/api/predictions", json=prediction(trial, 0)).status_code == 200
    # resumed in another browser: the old token is refused from its very next prediction
    other = harness.client()
    other.get("/", params={"participant": "cached"})
    assert c.post("/api/predictions", json=prediction(trial, 1)).status_code == 401
    assert other.post("/api/predictions", json=prediction(trial, 1)).status_code == 200
    # withdrawn: refused from the next prediction on, though this maze is already in the cache
    with harness.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        sess.status = "withdrawn"
        db.commit()
    assert other.post("/api/predictions", json=prediction(trial, 2)).status_code == 403
    assert count(harness, Prediction) == 2


# ---- isolation between participants ------------------------------------------------------------


def test_participant_cannot_read_or_write_another(harness: Harness) -> None:
    a = consented(harness, "alice")
    b = consented(harness, "bob")
    state_a = a.get("/api/session").json()
    state_b = b.get("/api/session").json()
    assert state_a["session_id"] != state_b["session_id"]
    body = prediction(state_a["trials"][1], 0)
    ack = a.post("/api/predictions", json=body)
    # bob replays alice's exact body: refused, alice's row unchanged, bob gets nothing of hers
    r = b.post("/api/predictions", json=body)
    assert r.status_code == 409 and "received_at" not in r.text
    with harness.db() as db:
        rows = list(db.scalars(select(Prediction)))
        sessions = {s.participant.external_id: s.id for s in db.scalars(select(ParticipantSession))}
    assert len(rows) == 1 and rows[0].session_id == sessions["alice"]
    assert b.get("/api/session").json()["trials"][1]["answered"] == []
    assert a.post("/api/predictions", json=body).content == ack.content
    # no cookie, or a forged one: 401 everywhere
    anon = harness.client()
    assert anon.get("/api/session").status_code == 401
    anon.cookies.set("pl_session", "forged-token")
    assert anon.get("/api/session").status_code == 401
    assert (
        anon.post("/api/predictions", json=prediction(state_a["trials"][1], 1)).status_code == 401
    )
    # an id in the body is not an identity
    assert b.post("/api/consent", json={"session_id": state_a["session_id"]}).status_code == 422


# ---- bad input ---------------------------------------------------------------------------------

BAD_PREDICTIONS: list[tuple[str, dict[str, Any]]] = [
    ("key", {"key": "jump"}),
    ("key", {"key": "UP"}),
    ("step", {"step": -1}),
    ("step", {"step": "0"}),
    ("rt_ms", {"rt_ms": -0.5}),
    ("rt_ms", {"rt_ms": 600000.5}),
    ("rt_ms", {"rt_ms": "NaN"}),
    ("rt_ms", {"rt_ms": "inf"}),
    ("rt_ms", {"rt_ms": "Infinity"}),
    ("rt_ms", {"rt_ms": "512"}),
    ("rt_ms", {"rt_ms": None}),
    ("onset_ts", {"onset_ts": -1.0}),
    ("time_origin", {"time_origin": 0}),
    ("early_presses", {"early_presses": 1001}),
    ("early_presses", {"early_presses": True}),
    ("client_id", {"client_id": "not-a-uuid"}),
    ("session_id", {"session_id": "someone-else"}),
    ("block", {"block": 7}),
    ("maze_position", {"maze_position": 9}),
]


@pytest.mark.parametrize(
    ("field", "change"), BAD_PREDICTIONS, ids=[f"{f}={c}" for f, c in BAD_PREDICTIONS]
)
def test_bad_prediction_is_refused_and_not_stored(
    harness: Harness, field: str, change: dict[str, Any]
) -> None:
    c = consented(harness)
    trial = c.get("/api/session").json()["trials"][1]
    r = c.post("/api/predictions", json={**prediction(trial, 0), **change})
    assert r.status_code == 422, r.text
    assert field in r.json()["message"]
    assert count(harness, Prediction) == 0 and count(harness, SubmissionConflict) == 0


def test_step_beyond_trajectory_and_json_nan_literals(harness: Harness) -> None:
    c = consented(harness)
    trial = c.get("/api/session").json()["trials"][1]
    r = c.post("/api/predictions", json=prediction(trial, trial["steps"], key="up"))
    assert r.status_code == 422 and "step" in r.json()["message"]
    for literal in ("NaN", "Infinity", "-Infinity"):
        raw = json.dumps(prediction(trial, 0)).replace("512.25", literal)
        r = c.post("/api/predictions", content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422 and "rt_ms" in r.json()["message"], literal
    r = c.post(
        "/api/predictions", content=b"{not json", headers={"content-type": "application/json"}
    )
    assert r.status_code == 422
    assert count(harness, Prediction) == 0


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("anticipation", {"anticipation": 0}),
        ("logic", {"logic": 8}),
        ("surprise", {"surprise": 3.5}),
        ("surprise", {"surprise": True}),
        ("anticipation", {"anticipation": "5"}),
        ("block", {"block": 0}),
        ("block", {"block": 4}),
        ("extra", {"extra": 1}),
    ],
)
def test_bad_questionnaire(harness: Harness, field: str, change: dict[str, Any]) -> None:
    c = consented(harness)
    body = {
        "client_id": new_id(),
        "block": 1,
        "anticipation": 5,
        "logic": 5,
        "surprise": 5,
        **change,
    }
    r = c.post("/api/questionnaire", json=body)
    assert r.status_code == 422 and field in r.json()["message"], r.text
    assert count(harness, QuestionnaireResponse) == 0


def _bad_finals(colors: list[str]) -> list[tuple[str, dict[str, Any]]]:
    return [
        ("age", {"age": 17}),
        ("age", {"age": 121}),
        ("age", {"age": 30.5}),
        ("age", {"age": None}),  # neither an age nor declined
        ("age", {"age": 30, "age_declined": True}),
        ("gender", {"gender": "robot"}),
        ("rank_anticipation", {"rank_anticipation": colors[:2]}),
        ("rank_anticipation", {"rank_anticipation": [colors[0], colors[0], colors[1]]}),
        ("rank_logic", {"rank_logic": [colors[0], colors[1], "purple"]}),
        ("rank_logic", {"rank_logic": "blue,orange,green"}),
        ("comments", {"comments": "x" * 5001}),
        ("nickname", {"nickname": "x"}),
    ]


def test_bad_final_questionnaire(harness: Harness) -> None:
    c = consented(harness)
    colors = c.get("/api/session").json()["protocol"]["robot_colors"]
    for field, change in _bad_finals(colors):
        r = c.post("/api/final", json={**final_body(colors), **change})
        assert r.status_code == 422, (field, r.text)
        assert field in r.json()["message"], (field, r.json())
    assert count(harness, FinalQuestionnaire) == 0
    declined = final_body(colors, age=None, age_declined=True)
    assert c.post("/api/final", json=declined).status_code == 200


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("kind", {"kind": "keylogger"}),
        ("detail", {"detail": "x" * 501}),
        ("client_ts", {"client_ts": "nan"}),
        ("step", {"step": -3}),
    ],
)
def test_bad_event(harness: Harness, field: str, change: dict[str, Any]) -> None:
    c = harness.participant()
    r = c.post("/api/events", json={"client_id": new_id(), "kind": "blur", **change})
    assert r.status_code == 422 and field in r.json()["message"]
    assert count(harness, PageEvent) == 0


def test_prediction_before_consent_is_refused(harness: Harness) -> None:
    c = harness.participant()
    # Before consent there is no session at all, only the entry token: nothing to write to.
    assert c.get("/api/session").json()["trials"] == []
    fake = {"block": 1, "maze_position": 0}
    assert c.post("/api/predictions", json=prediction(fake, 0, key="up")).status_code == 401
    # A session stored without consent (made by an earlier release) still refuses with 409.
    assert c.post("/api/consent", json={}).status_code == 200
    with harness.db() as db:
        db.scalars(select(ParticipantSession)).one().consented_at = None
        db.commit()
    trial = c.get("/api/session").json()["trials"][0]
    r = c.post("/api/predictions", json=prediction(trial, 0))
    assert r.status_code == 409 and "consent" in r.json()["detail"]
    assert count(harness, Prediction) == 0
