"""Every SQL statement of the experimenter's side: credentials, admin sessions, audit, dashboard,
withdraw/delete, export row streams and the rows the analysis reads.

Routes call these functions only; they never build queries themselves.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.analysis import QuestionnaireRow, RankingRow, StepRow, TrajectoryRow
from server.clock import as_utc
from server.db.models import (
    AdminCredential,
    AdminLogin,
    Assignment,
    AuditRecord,
    FinalQuestionnaire,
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

YIELD_PER = 1000
BLUR_KINDS = ("blur", "visibility_hidden")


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


def blur_counts(db: Session) -> dict[int, int]:
    """Blur and hidden-page events per session id: the data-quality flag's count."""
    return dict(
        db.execute(
            select(PageEvent.session_id, func.count())
            .where(PageEvent.kind.in_(BLUR_KINDS))
            .group_by(PageEvent.session_id)
        ).all()
    )


# ---- dashboard --------------------------------------------------------------------------------


def dashboard_sessions(db: Session) -> list[dict[str, Any]]:
    """One dict per session: identity, status, assignment, progress, last prediction, blur count."""
    answered = dict(
        db.execute(
            select(Prediction.trajectory_id, func.count()).group_by(Prediction.trajectory_id)
        ).all()
    )
    blurs = blur_counts(db)
    trajs: dict[int, list[Trial]] = defaultdict(list)
    for t in db.scalars(select(Trial).order_by(Trial.session_id, Trial.id)):
        trajs[t.session_id].append(t)
    rows = db.execute(
        select(ParticipantSession, Participant, Study, Assignment)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
        .order_by(ParticipantSession.id)
    ).all()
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
            }
        )
    return out


def session_rts(db: Session) -> dict[int, list[tuple[int, int, int, float]]]:
    """Test-phase (block, maze_position, step, rt_ms) per session pk, in presentation order."""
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
    for sid, block, pos, step, rt in db.execute(q).yield_per(YIELD_PER):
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
        for model in (Prediction, QuestionnaireResponse, FinalQuestionnaire, PageEvent):
            db.query(model).filter(model.session_id.in_(sids)).delete(synchronize_session=False)
        db.query(SubmissionConflict).filter(SubmissionConflict.session_id.in_(sids)).delete(
            synchronize_session=False
        )
        removed.append(part.external_id)
        db.delete(part)
    return removed


# ---- export streams -----------------------------------------------------------------------------


def count_rows(db: Session, table: str) -> int:
    model = {
        "predictions": Prediction,
        "questionnaires": QuestionnaireResponse,
        "final": FinalQuestionnaire,
        "sessions": ParticipantSession,
        "events": PageEvent,
    }[table]
    return int(db.scalar(select(func.count()).select_from(model)) or 0)


def iter_predictions(db: Session) -> Iterator[dict[str, Any]]:
    q = (
        select(
            Prediction,
            Trial,
            ParticipantSession.public_id,
            Participant.external_id,
            Study.config_id,
        )
        .join(Trial, Prediction.trajectory_id == Trial.id)
        .join(ParticipantSession, Prediction.session_id == ParticipantSession.id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .order_by(Prediction.session_id, Trial.block, Trial.maze_position, Prediction.step)
        .execution_options(yield_per=YIELD_PER)
    )
    for p, t, session_id, participant_id, config_id in db.execute(q):
        yield {
            "study": config_id,
            "participant_id": participant_id,
            "session_id": session_id,
            "phase": t.phase,
            "block": t.block,
            "policy": t.policy,
            "bias_order": t.bias_order,
            "robot_color": t.robot_color,
            "maze": t.maze,
            "maze_position": t.maze_position,
            "step": p.step,
            "cell": p.cell,
            "robot_action": p.robot_action,
            "predicted_action": p.predicted_action,
            "correct": p.correct,
            "rt_ms": p.rt_ms,
            "onset_ts": p.onset_ts,
            "key_ts": p.key_ts,
            "time_origin": p.time_origin,
            "early_presses": p.early_presses,
            "received_at": as_utc(p.received_at),
            "first_step": p.step == 0,
            "client_id": p.client_id,
            "state": p.state,
        }


def iter_questionnaires(db: Session) -> Iterator[dict[str, Any]]:
    q = (
        select(QuestionnaireResponse, ParticipantSession.public_id, Participant.external_id)
        .join(ParticipantSession, QuestionnaireResponse.session_id == ParticipantSession.id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .order_by(QuestionnaireResponse.session_id, QuestionnaireResponse.block)
        .execution_options(yield_per=YIELD_PER)
    )
    for r, session_id, participant_id in db.execute(q):
        yield {
            "participant_id": participant_id,
            "session_id": session_id,
            "block": r.block,
            "policy": r.policy,
            "robot_color": r.robot_color,
            "anticipation": r.anticipation,
            "logic": r.logic,
            "surprise": r.surprise,
            "received_at": as_utc(r.received_at),
            # rows stored before items were the study's have only the paper's three
            "answers": r.answers
            if r.answers is not None
            else {"anticipation": r.anticipation, "logic": r.logic, "surprise": r.surprise},
        }


def color_policy_map(assignment: Assignment | None) -> dict[str, str]:
    """Robot color -> the policy of its block, from the stored assignment."""
    if assignment is None:
        return {}
    return dict(zip(assignment.robot_colors, assignment.policy_order, strict=False))


def iter_finals(db: Session) -> Iterator[dict[str, Any]]:
    q = (
        select(
            FinalQuestionnaire, ParticipantSession.public_id, Participant.external_id, Assignment
        )
        .join(ParticipantSession, FinalQuestionnaire.session_id == ParticipantSession.id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
        .order_by(FinalQuestionnaire.session_id)
        .execution_options(yield_per=YIELD_PER)
    )
    for f, session_id, participant_id, assignment in db.execute(q):
        colors = color_policy_map(assignment)
        yield {
            "participant_id": participant_id,
            "session_id": session_id,
            "age": f.age,
            "age_declined": f.age_declined,
            "gender": f.gender,
            "gender_self_description": f.gender_self_description,
            "rank_anticipation": ">".join(colors.get(c, f"?{c}") for c in f.rank_anticipation),
            "rank_logic": ">".join(colors.get(c, f"?{c}") for c in f.rank_logic),
            "rank_anticipation_colors": ">".join(f.rank_anticipation),
            "rank_logic_colors": ">".join(f.rank_logic),
            "comments": f.comments,
            "received_at": as_utc(f.received_at),
        }


def iter_sessions(db: Session) -> Iterator[dict[str, Any]]:
    counts = dict(
        db.execute(
            select(Prediction.session_id, func.count()).group_by(Prediction.session_id)
        ).all()
    )
    blurs = blur_counts(db)
    q = (
        select(ParticipantSession, Participant, Study, Assignment)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
        .order_by(ParticipantSession.id)
        .execution_options(yield_per=YIELD_PER)
    )
    for s, p, study, a in db.execute(q):
        yield {
            "study": study.config_id,
            "study_hash": study.content_hash,
            "participant_id": p.external_id,
            "prolific_pid": p.prolific_pid,
            "prolific_study_id": p.prolific_study_id,
            "prolific_session_id": s.prolific_session_id,
            "session_id": s.public_id,
            "status": s.status,
            "order_index": a.order_index if a else None,
            "policy_order": ">".join(a.policy_order) if a else None,
            "robot_colors": ">".join(a.robot_colors) if a else None,
            "seed": a.seed if a else None,
            "started_at": as_utc(s.started_at),
            "last_seen_at": as_utc(s.last_seen_at),
            "consented_at": as_utc(s.consented_at),
            "completed_at": as_utc(s.completed_at),
            "withdrawn_at": as_utc(s.withdrawn_at),
            "completion_code": s.completion_code,
            "n_predictions": int(counts.get(s.id, 0)),
            "blur_count": int(blurs.get(s.id, 0)),
            "user_agent": s.user_agent,
            "latin_row": a.latin_row if a else None,
        }


def study_rows(db: Session) -> list[Study]:
    return list(db.scalars(select(Study).order_by(Study.id)))


# ---- analysis rows ------------------------------------------------------------------------------


def load_analysis_rows(
    db: Session, *, config_id: str | None = None, content_hash: str | None = None
) -> tuple[list[TrajectoryRow], list[QuestionnaireRow], list[RankingRow], dict[str, str]]:
    """Test-phase trajectories with predictions, questionnaires and rankings of non-withdrawn
    sessions of one study (config id + content hash; None = every study)."""
    sq = (
        select(ParticipantSession.id, ParticipantSession.public_id, Participant.external_id)
        .join(Participant, ParticipantSession.participant_id == Participant.id)
        .join(Study, Participant.study_id == Study.id)
        .where(ParticipantSession.status != SessionStatus.WITHDRAWN)
    )
    if config_id is not None:
        sq = sq.where(Study.config_id == config_id)
    if content_hash is not None:
        sq = sq.where(Study.content_hash == content_hash)
    sessions = {pk: (pub, ext) for pk, pub, ext in db.execute(sq)}
    if not sessions:
        return [], [], [], {}
    ids = list(sessions)
    trajs: dict[int, TrajectoryRow] = {}
    tq = select(Trial).where(Trial.phase == "test", Trial.session_id.in_(ids))
    for t in db.scalars(tq):
        pub, ext = sessions[t.session_id]
        trajs[t.id] = TrajectoryRow(
            session_id=pub,
            participant_id=ext,
            policy=t.policy,
            maze=t.maze,
            moves=len(t.actions),
            bias_order=t.bias_order,
        )
    pq = (
        select(
            Prediction.trajectory_id,
            Prediction.step,
            Prediction.cell,
            Prediction.correct,
            Prediction.rt_ms,
        )
        .where(Prediction.session_id.in_(ids))
        .order_by(Prediction.trajectory_id, Prediction.step)
    )
    for tid, step, cell, correct, rt in db.execute(pq).yield_per(YIELD_PER):
        if tid in trajs:
            trajs[tid].steps.append(StepRow(step=step, cell=cell, correct=bool(correct), rt_ms=rt))
    questionnaires = [
        QuestionnaireRow(
            session_id=sessions[r.session_id][0],
            policy=r.policy,
            anticipation=r.anticipation,
            logic=r.logic,
            surprise=r.surprise,
        )
        for r in db.scalars(
            select(QuestionnaireResponse).where(QuestionnaireResponse.session_id.in_(ids))
        )
    ]
    rankings = []
    fq = (
        select(FinalQuestionnaire, Assignment)
        .outerjoin(Assignment, Assignment.session_id == FinalQuestionnaire.session_id)
        .where(FinalQuestionnaire.session_id.in_(ids))
    )
    for f, a in db.execute(fq):
        colors = color_policy_map(a)
        rankings.append(
            RankingRow(
                session_id=sessions[f.session_id][0],
                rank_anticipation=[colors.get(c, c) for c in f.rank_anticipation],
                rank_logic=[colors.get(c, c) for c in f.rank_logic],
            )
        )
    participant_ids = {pub: ext for pub, ext in sessions.values()}
    return list(trajs.values()), questionnaires, rankings, participant_ids
