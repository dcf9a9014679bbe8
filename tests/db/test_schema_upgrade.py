"""create_tables on a database made by an older release: the new columns are added, longer
VARCHARs and dropped NOT NULLs applied in place, data kept."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy import (
    Boolean,
    Column,
    Connection,
    Integer,
    MetaData,
    String,
    Table,
    UniqueConstraint,
    insert,
    inspect,
    select,
)
from sqlalchemy.exc import DBAPIError, IntegrityError

from server.db.engine import (
    add_missing_columns,
    create_tables,
    make_engine,
    relax_not_null,
    widen_columns,
)
from server.db.models import (
    Participant,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    Study,
    Trial,
)


def test_missing_columns_are_added_and_rows_kept(database_url: str) -> None:
    engine = make_engine(database_url)
    create_tables(engine)
    with engine.begin() as conn:  # the sessions table as a release without `pilot` made it
        conn.exec_driver_sql(
            "DROP TABLE sessions CASCADE"
            if conn.dialect.name == "postgresql"
            else "DROP TABLE sessions"
        )
        old = MetaData()
        before = [c for c in ParticipantSession.__table__.columns if c.name != "pilot"]
        Table("sessions", old, *(Column(c.name, c.type, primary_key=c.primary_key) for c in before))
        old.create_all(conn)
        conn.exec_driver_sql(
            "INSERT INTO sessions (id, public_id, participant_id, token_hash, status)"
            " VALUES (1, 'p', 1, 'h', 'completed')"
        )
    create_tables(engine)
    columns = {c["name"] for c in inspect(engine).get_columns("sessions")}
    assert {"pilot", "consented_at", "completion_code"} <= columns
    with engine.connect() as conn:
        row = conn.execute(select(ParticipantSession.__table__)).one()
        assert row.status == "completed" and row.pilot in (False, 0)
        assert add_missing_columns(conn) == []  # nothing left to add
    engine.dispose()


def test_a_required_column_without_default_is_refused(sqlite_url: str) -> None:
    engine = make_engine(sqlite_url)
    create_tables(engine)
    strict = Table(
        "sessions",
        MetaData(),
        Column("id", Integer, primary_key=True),
        Column("required_flag", Boolean, nullable=False),
    )
    with engine.begin() as conn:
        missing = [
            c
            for c in strict.columns
            if c.name not in {c["name"] for c in inspect(conn).get_columns("sessions")}
        ]
        assert [c.name for c in missing] == ["required_flag"]
    from server.db import engine as engine_module

    original = engine_module.Base.metadata
    try:
        engine_module.Base.metadata = strict.metadata  # type: ignore[misc]
        with engine.begin() as conn, pytest.raises(RuntimeError, match="required_flag"):
            add_missing_columns(conn)
    finally:
        engine_module.Base.metadata = original  # type: ignore[misc]
    engine.dispose()


def _old_release_tables(conn: Connection) -> None:
    """predictions and questionnaire_responses as the release before issue 13 made them:
    VARCHAR(5) actions, NOT NULL paper items, no state / answers columns."""
    drop = "DROP TABLE {} CASCADE" if conn.dialect.name == "postgresql" else "DROP TABLE {}"
    for name in ("predictions", "questionnaire_responses"):
        conn.exec_driver_sql(drop.format(name))
    old = MetaData()
    for model, left_out, key in (
        (Prediction, {"state"}, ("trajectory_id", "step")),
        (QuestionnaireResponse, {"answers"}, ("session_id", "block")),
    ):
        columns = []
        for c in model.__table__.columns:
            if c.name in left_out:
                continue
            kind = String(5) if c.name in ("predicted_action", "robot_action") else c.type
            nullable = c.nullable and c.name not in ("anticipation", "logic", "surprise")
            columns.append(
                Column(c.name, kind, primary_key=c.primary_key, nullable=nullable, unique=c.unique)
            )
        Table(model.__tablename__, old, *columns, UniqueConstraint(*key))
    old.create_all(conn)


def _one_session(conn: Connection) -> None:
    """The rows a prediction and a questionnaire response point at (foreign keys hold)."""
    conn.execute(
        insert(Study.__table__).values(
            id=1, config_id="s", content_hash="h", config_text="", solver_version="0"
        )
    )
    conn.execute(insert(Participant.__table__).values(id=1, study_id=1, external_id="p"))
    conn.execute(
        insert(ParticipantSession.__table__).values(
            id=1, public_id="s1", participant_id=1, token_hash="t", status="in_progress"
        )
    )
    conn.execute(
        insert(Trial.__table__).values(
            id=1,
            session_id=1,
            phase="test",
            block=1,
            maze_position=0,
            maze="M1",
            policy="mdp_s",
            robot_color="blue",
            cells=["B1", "C1"],
            actions=["right"],
        )
    )


def _prediction(row_id: int, action: str) -> dict[str, object]:
    return dict(
        id=row_id,
        client_id=f"c{row_id}",
        session_id=1,
        trajectory_id=1,
        step=row_id,
        cell="B1",
        predicted_action=action,
        robot_action=action,
        correct=True,
        rt_ms=1.0,
        onset_ts=1.0,
        key_ts=2.0,
        time_origin=1.0,
        early_presses=0,
        payload_hash="h",
        received_at=datetime(2026, 1, 1, tzinfo=UTC),
    )


def test_old_tables_take_long_actions_and_custom_items(database_url: str) -> None:
    """create_tables widens predictions' action columns on PostgreSQL and drops the paper items'
    NOT NULL (a rebuild on SQLite); the rows stored before are kept as they were."""
    engine = make_engine(database_url)
    create_tables(engine)
    predictions, questionnaires = Prediction.__table__, QuestionnaireResponse.__table__
    legacy = dict(
        client_id="q1",
        session_id=1,
        block=1,
        policy="mdp_s",
        robot_color="blue",
        anticipation=5,
        logic=6,
        surprise=2,
        payload_hash="h",
    )
    with engine.begin() as conn:
        _old_release_tables(conn)
        _one_session(conn)
        conn.execute(insert(predictions).values(**_prediction(1, "up")))
        conn.execute(insert(questionnaires).values(id=1, **legacy))
    postgres = engine.dialect.name == "postgresql"
    if postgres:  # the old schema really refuses both (the test can fail)
        with pytest.raises(DBAPIError), engine.begin() as conn:
            conn.execute(insert(predictions).values(**_prediction(2, "turn_right")))
    with pytest.raises(IntegrityError), engine.begin() as conn:
        conn.execute(
            insert(questionnaires).values(
                id=2, **{**legacy, "anticipation": None, "client_id": "q2", "block": 2}
            )
        )

    create_tables(engine)
    with engine.begin() as conn:
        conn.execute(insert(predictions).values(**_prediction(2, "turn_right"), state="B1:N"))
        conn.execute(
            insert(questionnaires).values(
                id=2,
                **{
                    **legacy,
                    "client_id": "q2",
                    "block": 2,
                    "anticipation": None,
                    "logic": None,
                    "surprise": None,
                },
                answers={"fun": 7},
            )
        )
    with engine.connect() as conn:
        rows = conn.execute(select(predictions).order_by(predictions.c.id)).all()
        assert [(r.predicted_action, r.state) for r in rows] == [
            ("up", None),
            ("turn_right", "B1:N"),
        ]
        qs = conn.execute(select(questionnaires).order_by(questionnaires.c.id)).all()
        assert [(q.anticipation, q.logic, q.surprise, q.answers) for q in qs] == [
            (5, 6, 2, None),
            (None, None, None, {"fun": 7}),
        ]
        # the rebuilt table still refuses a second response for the same block (UNIQUE kept)
        with pytest.raises(IntegrityError):
            conn.execute(insert(questionnaires).values(id=3, **{**legacy, "client_id": "q3"}))
        conn.rollback()
        assert widen_columns(conn) == [] and relax_not_null(conn) == []  # nothing left to do
        lengths = {c["name"]: c["type"] for c in inspect(conn).get_columns("predictions")}
        if postgres:
            assert lengths["predicted_action"].length == 12
    engine.dispose()
