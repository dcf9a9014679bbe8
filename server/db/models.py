"""The data model shared by the participant study and the experimenter's side (SQLAlchemy 2).

Every row a participant produces carries the client's UUID (`client_id`, UNIQUE) and a natural key
with a UNIQUE constraint, so that a retried POST can never store a second row: the database, not
the handler, is the last line of defence against duplicates.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    false,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from server.clock import utcnow


class SessionStatus(StrEnum):
    """A participant session's status. ABANDONED is derived (in progress, not seen for the
    study's abandon_after_minutes) and never stored."""

    IN_PROGRESS = "in_progress"
    COMPLETED = "completed"
    WITHDRAWN = "withdrawn"
    ABANDONED = "abandoned"


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class Study(Base):
    """One study config as it was when data was collected (config id + SHA-256 of its content)."""

    __tablename__ = "studies"
    __table_args__ = (UniqueConstraint("config_id", "content_hash"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    config_id: Mapped[str] = mapped_column(String(100))  # e.g. "paper-v1"
    content_hash: Mapped[str] = mapped_column(String(64))
    config_text: Mapped[str] = mapped_column(Text)  # the TOML file, verbatim
    solver_version: Mapped[str] = mapped_column(String(40))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    participants: Mapped[list[Participant]] = relationship(back_populates="study")


class StudyStatus(StrEnum):
    """A registered study's status: draft -> open <-> paused -> closed (docs/studies.md)."""

    DRAFT = "draft"
    OPEN = "open"
    PAUSED = "paused"
    CLOSED = "closed"


class StudyEntry(Base):
    """A study of the server, by slug (its study.id): the config text in force, its status and
    where it comes from (a file of APP_STUDY_CONFIG or the admin API); `studies` keeps every
    content that collected data."""

    __tablename__ = "study_registry"

    id: Mapped[int] = mapped_column(primary_key=True)
    slug: Mapped[str] = mapped_column(String(100), unique=True)  # = study.id, e.g. "paper-v1"
    status: Mapped[str] = mapped_column(String(10))  # StudyStatus
    source: Mapped[str] = mapped_column(String(10))  # file | admin
    config_text: Mapped[str] = mapped_column(Text)
    content_hash: Mapped[str] = mapped_column(String(64))  # SHA-256 of config_text's UTF-8
    version: Mapped[int] = mapped_column(Integer, default=1)  # +1 each time the text changes
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    created_by: Mapped[str] = mapped_column(String(100))  # "file:<path>" or the admin actor


class Participant(Base):
    """A person, known by the external id of the entry URL (`participant` or `PROLIFIC_PID`)."""

    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("study_id", "external_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    external_id: Mapped[str] = mapped_column(String(200))
    prolific_pid: Mapped[str | None] = mapped_column(String(200))
    prolific_study_id: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    study: Mapped[Study] = relationship(back_populates="participants")
    sessions: Mapped[list[ParticipantSession]] = relationship(
        back_populates="participant", cascade="all, delete-orphan"
    )


class ParticipantSession(Base):
    """One run through the study. Its cookie token is stored only as a SHA-256 hash."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    public_id: Mapped[str] = mapped_column(String(36), unique=True)  # uuid4, exported as session_id
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    # in_progress | completed | withdrawn ("abandoned" is derived from last_seen_at, never stored)
    status: Mapped[str] = mapped_column(String(20), default=SessionStatus.IN_PROGRESS)
    prolific_session_id: Mapped[str | None] = mapped_column(String(200))
    user_agent: Mapped[str | None] = mapped_column(String(500))
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    consented_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    completed_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    withdrawn_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    completion_code: Mapped[str | None] = mapped_column(String(64))
    # A researcher's own test run (a pilot link): out of balance, analysis and exports by default.
    pilot: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())

    participant: Mapped[Participant] = relationship(back_populates="sessions")
    assignment: Mapped[Assignment | None] = relationship(
        back_populates="session", cascade="all, delete-orphan", uselist=False
    )
    trials: Mapped[list[Trial]] = relationship(
        back_populates="session", cascade="all, delete-orphan", order_by="Trial.id"
    )

    @property
    def consented(self) -> bool:
        return self.consented_at is not None


class Assignment(Base):
    """The randomisation drawn for a session, all of it from `seed`, stored before anything is
    shown."""

    __tablename__ = "assignments"

    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    order_index: Mapped[int] = mapped_column(Integer)  # which arm of the design (policy order)
    policy_order: Mapped[list[Any]] = mapped_column(JSON)  # ["mdp_b", "mdp_s", "pred_action"]
    maze_orders: Mapped[list[Any]] = mapped_column(JSON)  # one list of maze names per block
    robot_colors: Mapped[list[Any]] = mapped_column(JSON)  # one color name per block
    seed: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # maze_order = "latin": the session's row of the balanced Latin square (block b: row + b - 1)
    latin_row: Mapped[int | None] = mapped_column(Integer)

    session: Mapped[ParticipantSession] = relationship(back_populates="assignment")


class Trial(Base):
    """One trial: the robot's path for one maze of one session (table "trajectories"), sampled
    from its block's policy on the server."""

    __tablename__ = "trajectories"
    __table_args__ = (UniqueConstraint("session_id", "block", "maze_position"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    phase: Mapped[str] = mapped_column(String(10))  # practice | test
    block: Mapped[int] = mapped_column(Integer)  # 0 = practice, then 1..n_blocks
    maze_position: Mapped[int] = mapped_column(Integer)  # 0-based position within the block
    maze: Mapped[str] = mapped_column(String(50))
    policy: Mapped[str] = mapped_column(String(30))  # the block's condition name (mdp_s, ...)
    bias_order: Mapped[str | None] = mapped_column(String(4))  # "urdl" for mdp_b, else NULL
    robot_color: Mapped[str] = mapped_column(String(30))
    cells: Mapped[list[Any]] = mapped_column(JSON)  # paper cell names, start..end (moves + 1)
    actions: Mapped[list[Any]] = mapped_column(JSON)  # the robot's action at each step (moves)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # State keys, start..end (moves + 1), where the task's state is more than the cell:
    # "C3:full" / "C3:empty" (firefighter tank), "C3:N" (oriented heading); NULL for mazes.
    states: Mapped[list[Any] | None] = mapped_column(JSON)

    session: Mapped[ParticipantSession] = relationship(back_populates="trials")


class Prediction(Base):
    """One arrow-key prediction: the key is (trajectory, step), the retry id is client_id."""

    __tablename__ = "predictions"
    __table_args__ = (
        UniqueConstraint("trajectory_id", "step"),
        Index("ix_predictions_session", "session_id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    client_id: Mapped[str] = mapped_column(String(36), unique=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(Integer)  # 0-based; step 0 is the maze's first response
    cell: Mapped[str] = mapped_column(String(10))  # robot's cell when the prediction was made
    # up | down | left | right, or forward | turn_left | turn_right (oriented robot). Widened from
    # String(5) in place on PostgreSQL (db/engine.py widen_columns); SQLite never enforced it.
    predicted_action: Mapped[str] = mapped_column(String(12))
    robot_action: Mapped[str] = mapped_column(String(12))
    correct: Mapped[bool] = mapped_column(Boolean)
    rt_ms: Mapped[float] = mapped_column(Float)  # key_ts - onset_ts
    onset_ts: Mapped[float] = mapped_column(Float)  # rAF timestamp of the frame painting the robot
    key_ts: Mapped[float] = mapped_column(Float)  # keydown event.timeStamp
    time_origin: Mapped[float] = mapped_column(Float)  # performance.timeOrigin (ms since epoch)
    early_presses: Mapped[int] = mapped_column(Integer, default=0)
    payload_hash: Mapped[str] = mapped_column(String(64))
    received_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # The robot's state key when asked, where the task has more than the cell: "C3:full"
    # (firefighter tank), "C3:N" (oriented heading); NULL for mazes.
    state: Mapped[str | None] = mapped_column(String(20))


class QuestionnaireResponse(Base):
    """The Likert questionnaire after a block (1 = strongly disagree .. 7 = strongly agree): the
    study's items in `answers`; the paper's three also in their own columns."""

    __tablename__ = "questionnaire_responses"
    __table_args__ = (UniqueConstraint("session_id", "block"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    client_id: Mapped[str] = mapped_column(String(36), unique=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    block: Mapped[int] = mapped_column(Integer)
    policy: Mapped[str] = mapped_column(String(30))
    robot_color: Mapped[str] = mapped_column(String(30))
    # Filled when the study asks the paper's item of that name, else NULL (NOT NULL relaxed in
    # place on older databases: db/engine.py relax_not_null).
    anticipation: Mapped[int | None] = mapped_column(Integer)
    logic: Mapped[int | None] = mapped_column(Integer)
    surprise: Mapped[int | None] = mapped_column(Integer)
    payload_hash: Mapped[str] = mapped_column(String(64))
    received_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # {item name: 1..7} in the config's order; NULL on rows stored before items were the study's
    answers: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class FinalQuestionnaire(Base):
    """Demographics and the two rankings of the robots (stored as robot colors, best first)."""

    __tablename__ = "final_questionnaires"

    id: Mapped[int] = mapped_column(primary_key=True)
    client_id: Mapped[str] = mapped_column(String(36), unique=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), unique=True
    )
    age: Mapped[int | None] = mapped_column(Integer)  # NULL when declined
    age_declined: Mapped[bool] = mapped_column(Boolean, default=False)
    gender: Mapped[str] = mapped_column(String(30))
    gender_self_description: Mapped[str | None] = mapped_column(String(200))
    rank_anticipation: Mapped[list[Any]] = mapped_column(JSON)  # easiest -> most difficult
    rank_logic: Mapped[list[Any]] = mapped_column(JSON)  # most logical -> most unexpected
    comments: Mapped[str | None] = mapped_column(Text)
    payload_hash: Mapped[str] = mapped_column(String(64))
    received_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class PageEvent(Base):
    """Blur/focus, visibility, fullscreen exits, reloads, early presses: the data-quality trail."""

    __tablename__ = "page_events"
    __table_args__ = (Index("ix_page_events_session", "session_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    client_id: Mapped[str] = mapped_column(String(36), unique=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(30))
    block: Mapped[int | None] = mapped_column(Integer)
    maze_position: Mapped[int | None] = mapped_column(Integer)
    step: Mapped[int | None] = mapped_column(Integer)
    client_ts: Mapped[float | None] = mapped_column(Float)  # performance.now() at the event
    detail: Mapped[str | None] = mapped_column(String(500))
    received_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class ManualExclusion(Base):
    """A researcher's exclude or include of one session, with its reason: an append-only log whose
    latest row per session is in force (the analysis's "manual" rule; docs/analysis.md)."""

    __tablename__ = "manual_exclusions"
    __table_args__ = (Index("ix_manual_exclusions_session", "session_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    action: Mapped[str] = mapped_column(String(10))  # exclude | include
    reason: Mapped[str] = mapped_column(String(500))
    actor: Mapped[str] = mapped_column(String(100))  # "admin-session:<id>" or "admin-token"
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class SubmissionConflict(Base):
    """A payload refused with 409 because another one is stored under the same key: kept, not
    lost."""

    __tablename__ = "submission_conflicts"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id", ondelete="SET NULL"))
    endpoint: Mapped[str] = mapped_column(String(50))
    natural_key: Mapped[str] = mapped_column(String(200))
    client_id: Mapped[str] = mapped_column(String(36))
    payload: Mapped[str] = mapped_column(Text)
    received_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AdminCredential(Base):
    """The admin password, only as an argon2 hash (one row)."""

    __tablename__ = "admin_credentials"

    id: Mapped[int] = mapped_column(primary_key=True)
    password_hash: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AdminLogin(Base):
    """A server-side admin login session; the cookie holds a random token, stored hashed."""

    __tablename__ = "admin_sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    client_address: Mapped[str | None] = mapped_column(String(100))


class AuditRecord(Base):
    """What an experimenter did to participant data (withdraw, delete), kept after the data goes."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    actor: Mapped[str] = mapped_column(String(100))  # "admin-session:<id>" or "admin-token"
    action: Mapped[str] = mapped_column(String(50))  # withdraw | delete | login | logout ...
    target: Mapped[str | None] = mapped_column(String(200))  # external id / session public id
    detail: Mapped[str | None] = mapped_column(Text)


class HealthProbe(Base):
    """One row that /healthz rewrites when no write has been committed for a second: proof that
    the database takes writes (server/health.py)."""

    __tablename__ = "health_probe"

    id: Mapped[int] = mapped_column(primary_key=True)
    probed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AuthFailure(Base):
    """A failed admin login or bearer token from one client address (server/admin/throttle.py:
    kept for the throttle's 60 s window, then deleted)."""

    __tablename__ = "auth_failures"
    __table_args__ = (Index("ix_auth_failures_scope_address_at", "scope", "address", "at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    scope: Mapped[str] = mapped_column(String(20))  # login | token
    address: Mapped[str] = mapped_column(String(100))
    at: Mapped[float] = mapped_column(Float)  # seconds since the epoch (time.time())


class AuthLockout(Base):
    """A client address locked out of admin logins (or tokens) until `until` (epoch seconds)."""

    __tablename__ = "auth_lockouts"

    scope: Mapped[str] = mapped_column(String(20), primary_key=True)
    address: Mapped[str] = mapped_column(String(100), primary_key=True)
    until: Mapped[float] = mapped_column(Float)


class SolveJobStatus(StrEnum):
    """A solve job's status (docs/studies.md, "Solve jobs"): queued -> running -> done | failed."""

    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


class SolveJob(Base):
    """A study's text solved off the request path (server/study/jobs.py): its status, progress and
    result live here, so that every worker process sees a job any one of them runs."""

    __tablename__ = "solve_jobs"
    __table_args__ = (Index("ix_solve_jobs_status_updated", "status", "updated_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)  # uuid4 hex
    slug: Mapped[str] = mapped_column(String(100))
    content_hash: Mapped[str] = mapped_column(String(64))  # of the text that was solved
    solver_version: Mapped[str] = mapped_column(String(40))
    # "slug:content_hash:solver_version" while queued, running or done, NULL once failed: UNIQUE,
    # so two workers asked at once start one solve (several NULLs are allowed everywhere).
    live_key: Mapped[str | None] = mapped_column(String(250), unique=True)
    status: Mapped[str] = mapped_column(String(10))  # SolveJobStatus
    progress: Mapped[float] = mapped_column(Float, default=0.0)  # 0.0 .. 1.0
    message: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[str | None] = mapped_column(Text)
    result: Mapped[str | None] = mapped_column(Text, deferred=True)  # (before 2026-12-17)
    # The preview.json body, gzip at level 1: a 200 x 200 maze's 4.6 MB are 1 MB, so its commit
    # holds SQLite's one write lock (and a participant's write behind it) a quarter as long.
    result_gz: Mapped[bytes | None] = mapped_column(LargeBinary, deferred=True)
    owner: Mapped[str] = mapped_column(String(100))  # the process running it: host:pid:nonce
    heartbeat: Mapped[float] = mapped_column(Float)  # epoch seconds, renewed by its process
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
