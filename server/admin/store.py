"""Every SQL statement of the experimenter's side: credentials, admin sessions, audit, dashboard,
withdraw/delete, manual exclusions and the analysis Dataset (the exported tables' row streams are
server/admin/tables.py).

Routes call these functions only; they never build queries themselves.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import false, func, select
from sqlalchemy.orm import Session

from server.admin import tables
from server.analysis.dataset import Dataset, analysis_rows
from server.analysis.paper import AnalysisOptions, QuestionnaireRow, RankingRow, TrajectoryRow
from server.clock import as_utc
from server.db.models import (
    AdminCredential,
    AdminLogin,
    Assignment,
    AuditRecord,
    FinalQuestionnaire,
    ManualExclusion,
    PageEvent,
    Participant,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    SessionStatus,
    Study,
    SubmissionConflict,
    Trial,
)

# ---- credentials, sessions, audit -------------------------------------------------------------


def get_credential(db: Session) -> AdminCredential | None:
    return db.scalars(select(AdminCredential).order_by(AdminCredential.id)).first()


def set_credential(db: Session, password_hash: str) -> None:
    """Keep exactly one credential row, holding password_hash."""
    for row in db.scalars(select(AdminCredential)).all():
        db.delete(row)
    db.add(AdminCredential(password_hash=password_hash))


def create_admin_session(
    db: Session, token_hash: str, csrf_token: str, client_address: str | None
) -> AdminLogin:
    row = AdminLogin(token_hash=token_hash, csrf_token=csrf_token, client_address=client_address)
    db.add(row)
    db.flush()
    return row


def find_admin_session(db: Session, token_hash: str) -> AdminLogin | None:
    return db.scalars(select(AdminLogin).where(AdminLogin.token_hash == token_hash)).first()


def add_audit(
    db: Session, actor: str, action: str, target: str | None = None, detail: str | None = None
) -> None:
    db.add(AuditRecord(actor=actor, action=action, target=target, detail=detail))


def recent_audit(db: Session, limit: int = 50) -> list[AuditRecord]:
    return list(db.scalars(select(AuditRecord).order_by(AuditRecord.id.desc()).limit(limit)))


# ---- dashboard --------------------------------------------------------------------------------


def _session_ids(slug: str | None) -> Any:
    """A select of the session pks of one slug's studies (of every study for None)."""
    q = (
        select(ParticipantSession.id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
    )
    return q if slug is None else q.where(Study.config_id == slug)


def dashboard_sessions(db: Session, slug: str | None = None) -> list[dict[str, Any]]:
    """One dict per session (of one slug's studies, or of all): identity, status, assignment,
    progress, last prediction, blur count."""
    # The progress columns read only the sessions shown: one study's dashboard must not cost
    # the whole database's trials and predictions.
    shown = _session_ids(slug)
    answered = dict(
        db.execute(
            select(Prediction.trajectory_id, func.count())
            .where(Prediction.session_id.in_(shown))
            .group_by(Prediction.trajectory_id)
        ).all()
    )
    blurs = tables.blur_counts(db, shown)
    trajs: dict[int, list[Trial]] = defaultdict(list)
    trials = select(Trial).where(Trial.session_id.in_(shown))
    for t in db.scalars(trials.order_by(Trial.session_id, Trial.id)):
        trajs[t.session_id].append(t)
    q = (
        select(ParticipantSession, Participant, Study, Assignment)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
        .order_by(ParticipantSession.id)
    )
    if slug is not None:
        q = q.where(Study.config_id == slug)
    rows = db.execute(q).all()
    out = []
    for sess, part, study, assignment in rows:
        ts = sorted(trajs.get(sess.id, []), key=lambda t: (t.block, t.maze_position))
        total = sum(len(t.actions) for t in ts)
        done = sum(answered.get(t.id, 0) for t in ts)
        current = next((t for t in ts if answered.get(t.id, 0) < len(t.actions)), None)
        out.append(
            {
                "session_pk": sess.id,
                "session_id": sess.public_id,
                "participant_id": part.external_id,
                "prolific_pid": part.prolific_pid,
                "study": f"{study.config_id} ({study.content_hash[:8]})",
                "stored_status": sess.status,
                "started_at": as_utc(sess.started_at),
                "last_seen_at": as_utc(sess.last_seen_at),
                "completed_at": as_utc(sess.completed_at),
                "policy_order": list(assignment.policy_order) if assignment else None,
                "order_index": assignment.order_index if assignment else None,
                "answered": done,
                "total": total,
                "current_block": current.block if current else None,
                "current_maze": current.maze if current else None,
                "current_step": answered.get(current.id, 0) if current else None,
                "blur_count": int(blurs.get(sess.id, 0)),
                "pilot": bool(sess.pilot),
            }
        )
    return out


def session_rts(
    db: Session, slug: str | None = None
) -> dict[int, list[tuple[int, int, int, float]]]:
    """Test-phase (block, maze_position, step, rt_ms) per session pk, in presentation order (of
    one slug's sessions, or of all)."""
    out: dict[int, list[tuple[int, int, int, float]]] = defaultdict(list)
    q = (
        select(
            Prediction.session_id,
            Trial.block,
            Trial.maze_position,
            Prediction.step,
            Prediction.rt_ms,
        )
        .join(Trial, Prediction.trajectory_id == Trial.id)
        .where(Trial.phase == "test")
        .order_by(Prediction.session_id, Trial.block, Trial.maze_position, Prediction.step)
    )
    if slug is not None:
        q = q.where(Prediction.session_id.in_(_session_ids(slug)))
    for sid, block, pos, step, rt in db.execute(q).yield_per(tables.YIELD_PER):
        out[sid].append((block, pos, step, rt))
    return out


def find_sessions(
    db: Session,
    *,
    session_id: str | None = None,
    participant_id: str | None = None,
    prolific_pid: str | None = None,
) -> list[ParticipantSession]:
    """Sessions matching a public session id, an external participant id or a Prolific id."""
    q = select(ParticipantSession).join(
        Participant, ParticipantSession.participant_id == Participant.id
    )
    if session_id:
        q = q.where(ParticipantSession.public_id == session_id)
    elif participant_id:
        q = q.where(Participant.external_id == participant_id)
    elif prolific_pid:
        q = q.where(Participant.prolific_pid == prolific_pid)
    else:
        return []
    return list(db.scalars(q.order_by(ParticipantSession.id)))


def withdraw_sessions(db: Session, sessions: list[ParticipantSession], now: datetime) -> int:
    n = 0
    for s in sessions:
        if s.status != SessionStatus.WITHDRAWN:
            s.status = SessionStatus.WITHDRAWN
            s.withdrawn_at = now
            n += 1
    return n


def delete_participants_of(db: Session, sessions: list[ParticipantSession]) -> list[str]:
    """Delete the participants owning these sessions, with every row they produced (cascade)."""
    removed: list[str] = []
    pids = sorted({s.participant_id for s in sessions})
    for pid in pids:
        part = db.get(Participant, pid)
        if part is None:
            continue
        sids = [s.id for s in part.sessions]
        # ORM cascades cover sessions/assignments/trajectories; the rest is bulk-deleted so that
        # a database without ON DELETE CASCADE enforcement (SQLite with foreign keys off) is clean.
        models = (Prediction, QuestionnaireResponse, FinalQuestionnaire, PageEvent, ManualExclusion)
        for model in models:
            db.query(model).filter(model.session_id.in_(sids)).delete(synchronize_session=False)
        db.query(SubmissionConflict).filter(SubmissionConflict.session_id.in_(sids)).delete(
            synchronize_session=False
        )
        removed.append(part.external_id)
        db.delete(part)
    return removed


def study_rows(db: Session, slug: str | None = None) -> list[Study]:
    """Every `studies` row (a content under which data was collected), or one slug's."""
    q = select(Study).order_by(Study.id)
    if slug is not None:
        q = q.where(Study.config_id == slug)
    return list(db.scalars(q))


def session_counts(db: Session, include_pilot: bool) -> dict[int, int]:
    """Study pk -> its number of sessions (pilot sessions only with include_pilot)."""
    q = select(Participant.study_id, func.count()).join(
        ParticipantSession, ParticipantSession.participant_id == Participant.id
    )
    if not include_pilot:
        q = q.where(ParticipantSession.pilot == false())
    return dict(db.execute(q.group_by(Participant.study_id)).all())


def study_pk(db: Session, config_id: str, content_hash: str) -> int | None:
    return db.scalar(
        select(Study.id).where(Study.config_id == config_id, Study.content_hash == content_hash)
    )


# ---- manual exclusions --------------------------------------------------------------------------


def add_manual_exclusion(
    db: Session, session: ParticipantSession, action: str, reason: str, actor: str
) -> ManualExclusion:
    """Append an exclude/include row to the session's log (never updated, never deleted)."""
    row = ManualExclusion(session_id=session.id, action=action, reason=reason, actor=actor)
    db.add(row)
    db.flush()
    return row


def manual_exclusions_in_force(db: Session) -> dict[int, ManualExclusion]:
    """Session pk -> its latest log row, for the sessions whose latest row is an exclude."""
    latest: dict[int, ManualExclusion] = {}
    for row in db.scalars(select(ManualExclusion).order_by(ManualExclusion.id)):
        latest[row.session_id] = row
    return {pk: row for pk, row in latest.items() if row.action == "exclude"}


# ---- analysis rows ------------------------------------------------------------------------------


def data_fingerprint(db: Session) -> tuple[Any, ...]:
    """What changes whenever a row the analysis reads is added, changed or deleted: per table its
    row count and largest id, and the sessions per status (completion and withdrawal update a
    session row in place). Equal fingerprints mean an analysis may be served from the cache."""
    parts: list[Any] = []
    for model in (
        Prediction,
        Trial,
        QuestionnaireResponse,
        FinalQuestionnaire,
        PageEvent,
        ManualExclusion,
        ParticipantSession,
        Study,
    ):
        parts.append(tuple(db.execute(select(func.count(), func.max(model.id))).one()))
    parts.append(
        tuple(
            sorted(
                db.execute(
                    select(ParticipantSession.status, func.count()).group_by(
                        ParticipantSession.status
                    )
                ).all()
            )
        )
    )
    return tuple(parts)


def load_dataset(db: Session, config_id: str, content_hash: str, config_text: str) -> Dataset:
    """The Dataset of one study (empty when the study has no row yet)."""
    pk = study_pk(db, config_id, content_hash)
    if pk is None:
        return Dataset(config_text=config_text)
    return tables.load_dataset(db, pk, config_text)


def load_analysis_rows(
    db: Session, *, config_id: str, content_hash: str
) -> tuple[list[TrajectoryRow], list[QuestionnaireRow], list[RankingRow], dict[str, str]]:
    """Test-phase trajectories with predictions, questionnaires and rankings of the non-withdrawn,
    non-pilot sessions of one study (config id + content hash)."""
    dataset = load_dataset(db, config_id, content_hash, "")
    rows, _ = analysis_rows(dataset, config_id, content_hash, AnalysisOptions())
    return rows.trajectories, rows.questionnaires, rows.rankings, rows.participant_ids


def exclusion_dataset(db: Session, config_id: str, content_hash: str, config_text: str) -> Dataset:
    """The rows the exclusion rules read, and only those columns: the sessions list evaluates the
    rules on every refresh, and the full Dataset (every exported column) costs several times
    more to build. Same row shapes as tables.load_dataset, so the same rules give the same
    verdicts."""
    pk = study_pk(db, config_id, content_hash)
    if pk is None:
        return Dataset(config_text=config_text)
    kw: dict[str, Any] = {"study_pk": pk, "include_pilot": True}
    trajectories = [
        {
            "session_id": sid,
            "phase": "test",
            "block": block,
            "maze_position": pos,
            "maze": maze,
            "policy": policy,
            "bias_order": bias,
            "moves": len(actions),
        }
        for sid, block, pos, maze, policy, bias, actions in db.execute(
            select(
                ParticipantSession.public_id,
                Trial.block,
                Trial.maze_position,
                Trial.maze,
                Trial.policy,
                Trial.bias_order,
                Trial.actions,
            )
            .join(ParticipantSession, Trial.session_id == ParticipantSession.id)
            .join(Participant, ParticipantSession.participant_id == Participant.id)
            .where(Participant.study_id == pk, Trial.phase == "test")
        )
    ]
    q = (
        select(
            ParticipantSession.public_id,
            Trial.block,
            Trial.maze_position,
            Prediction.step,
            Prediction.cell,
            Prediction.correct,
            Prediction.rt_ms,
            Prediction.received_at,
        )
        .join(Trial, Prediction.trajectory_id == Trial.id)
        .join(ParticipantSession, Prediction.session_id == ParticipantSession.id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .where(Participant.study_id == pk, Trial.phase == "test")
    )
    predictions = [
        {
            "session_id": sid,
            "block": block,
            "maze_position": pos,
            "step": step,
            "cell": cell,
            "correct": correct,
            "rt_ms": tables.ms(rt),
            "received_at": as_utc(at),
        }
        for sid, block, pos, step, cell, correct, rt, at in db.execute(
            q.execution_options(yield_per=tables.YIELD_PER)
        )
    ]
    return Dataset(
        config_text=config_text,
        sessions=list(tables.iter_sessions(db, **kw)),
        trajectories=trajectories,
        predictions=predictions,
        events=list(tables.iter_events(db, **kw)),
        exclusions=list(tables.iter_exclusions(db, **kw)),
    )


# ---- one session, for the participant page -------------------------------------------------------


@dataclass
class SessionRecord:
    """Every stored row of one session."""

    session: ParticipantSession
    participant: Participant
    study: Study
    assignment: Assignment | None
    trials: list[Trial]
    predictions: list[Prediction]
    events: list[PageEvent]
    questionnaires: list[QuestionnaireResponse]
    final: FinalQuestionnaire | None
    manual_log: list[ManualExclusion]


def session_record(db: Session, public_id: str) -> SessionRecord | None:
    """One session by its public id, with all its rows in presentation order; None if unknown."""
    row = db.execute(
        select(ParticipantSession, Participant, Study)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .where(ParticipantSession.public_id == public_id)
    ).first()
    if row is None:
        return None
    sess, part, study = row
    pk = sess.id
    return SessionRecord(
        session=sess,
        participant=part,
        study=study,
        assignment=db.get(Assignment, pk),
        trials=list(
            db.scalars(
                select(Trial)
                .where(Trial.session_id == pk)
                .order_by(Trial.block, Trial.maze_position)
            )
        ),
        predictions=list(
            db.scalars(
                select(Prediction)
                .where(Prediction.session_id == pk)
                .order_by(Prediction.trajectory_id, Prediction.step)
            )
        ),
        events=list(
            db.scalars(select(PageEvent).where(PageEvent.session_id == pk).order_by(PageEvent.id))
        ),
        questionnaires=list(
            db.scalars(
                select(QuestionnaireResponse)
                .where(QuestionnaireResponse.session_id == pk)
                .order_by(QuestionnaireResponse.block)
            )
        ),
        final=db.scalars(
            select(FinalQuestionnaire).where(FinalQuestionnaire.session_id == pk)
        ).first(),
        manual_log=list(
            db.scalars(
                select(ManualExclusion)
                .where(ManualExclusion.session_id == pk)
                .order_by(ManualExclusion.id)
            )
        ),
    )
