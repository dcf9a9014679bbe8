"""Every exported table as a stream of rows (dicts keyed by server/analysis/codebook.py's
columns), read with plain column SELECTs and yield_per; and the analysis Dataset built from the
same streams, so the server's analysis reads exactly the rows an export bundle carries.

Pilot sessions are left out unless `include_pilot`; `study_pk` keeps one study's rows.
Millisecond timestamps are rounded to the clock's resolution, 0.001 ms (the stored floats carry
binary noise such as 275.3799999999535).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

from sqlalchemy import false, func, select
from sqlalchemy.orm import Session

from server.analysis.dataset import Dataset
from server.clock import as_utc
from server.db.models import (
    Assignment,
    FinalQuestionnaire,
    ManualExclusion,
    PageEvent,
    Participant,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    Study,
    Trial,
)

YIELD_PER = 1000
BLUR_KINDS = ("blur", "visibility_hidden")
MS_DIGITS = 3  # 0.001 ms


def ms(value: float | None) -> float | None:
    return None if value is None else round(value, MS_DIGITS)


# One `studies` row (its pk), several (a slug's content versions), or None: every study.
StudyPks = int | tuple[int, ...] | None


def _scoped(q: Any, study_pk: StudyPks, include_pilot: bool) -> Any:
    """q joined to its session's participant and study, narrowed to the study rows / no pilots."""
    if isinstance(study_pk, tuple):
        q = q.where(Participant.study_id.in_(study_pk))
    elif study_pk is not None:
        q = q.where(Participant.study_id == study_pk)
    if not include_pilot:
        q = q.where(ParticipantSession.pilot == false())
    return q


def _sessions_join(q: Any, base: Any, session_col: Any) -> Any:
    """q FROM base, joined to the session its session_col names, its participant and study."""
    q = q.select_from(base)
    if base is not ParticipantSession:
        q = q.join(ParticipantSession, session_col == ParticipantSession.id)
    return q.join(Participant, ParticipantSession.participant_id == Participant.id).join(
        Study, Participant.study_id == Study.id
    )


def blur_counts(db: Session, sessions: Any = None) -> dict[int, int]:
    """Blur and hidden-page events per session id: the data-quality flag's count (of the
    sessions a select of their ids names, else of all)."""
    q = select(PageEvent.session_id, func.count()).where(PageEvent.kind.in_(BLUR_KINDS))
    if sessions is not None:
        q = q.where(PageEvent.session_id.in_(sessions))
    return dict(db.execute(q.group_by(PageEvent.session_id)).all())


def iter_predictions(
    db: Session,
    *,
    study_pk: StudyPks = None,
    include_pilot: bool = False,
    test_only: bool = False,
) -> Iterator[dict[str, Any]]:
    q = select(
        Prediction.step,
        Prediction.cell,
        Prediction.robot_action,
        Prediction.predicted_action,
        Prediction.correct,
        Prediction.rt_ms,
        Prediction.onset_ts,
        Prediction.key_ts,
        Prediction.time_origin,
        Prediction.early_presses,
        Prediction.received_at,
        Prediction.client_id,
        Prediction.state,
        Trial.phase,
        Trial.block,
        Trial.policy,
        Trial.bias_order,
        Trial.robot_color,
        Trial.maze,
        Trial.maze_position,
        ParticipantSession.public_id,
        ParticipantSession.status,
        ParticipantSession.pilot,
        Participant.external_id,
        Study.config_id,
    )
    q = _sessions_join(q, Prediction, Prediction.session_id)
    q = _scoped(q.join(Trial, Prediction.trajectory_id == Trial.id), study_pk, include_pilot)
    if test_only:
        q = q.where(Trial.phase == "test")
    q = q.order_by(Prediction.session_id, Trial.block, Trial.maze_position, Prediction.step)
    for r in db.execute(q.execution_options(yield_per=YIELD_PER)):
        yield {
            "study": r.config_id,
            "participant_id": r.external_id,
            "session_id": r.public_id,
            "session_status": r.status,
            "pilot": bool(r.pilot),
            "phase": r.phase,
            "block": r.block,
            "policy": r.policy,
            "bias_order": r.bias_order,
            "robot_color": r.robot_color,
            "maze": r.maze,
            "maze_position": r.maze_position,
            "step": r.step,
            "cell": r.cell,
            "robot_action": r.robot_action,
            "predicted_action": r.predicted_action,
            "correct": bool(r.correct),
            "rt_ms": ms(r.rt_ms),
            "onset_ts": ms(r.onset_ts),
            "key_ts": ms(r.key_ts),
            "time_origin": ms(r.time_origin),
            "early_presses": r.early_presses,
            "received_at": as_utc(r.received_at),
            "first_step": r.step == 0,
            "client_id": r.client_id,
            "state": r.state,
        }


def iter_trajectories(
    db: Session,
    *,
    study_pk: StudyPks = None,
    include_pilot: bool = False,
    test_only: bool = False,
) -> Iterator[dict[str, Any]]:
    q = select(
        Trial,
        ParticipantSession.public_id,
        ParticipantSession.pilot,
        Participant.external_id,
        Study.config_id,
    )
    q = _scoped(_sessions_join(q, Trial, Trial.session_id), study_pk, include_pilot)
    if test_only:
        q = q.where(Trial.phase == "test")
    q = q.order_by(Trial.session_id, Trial.block, Trial.maze_position)
    for t, session_id, pilot, participant_id, config_id in db.execute(
        q.execution_options(yield_per=YIELD_PER)
    ):
        yield {
            "study": config_id,
            "participant_id": participant_id,
            "session_id": session_id,
            "pilot": bool(pilot),
            "phase": t.phase,
            "block": t.block,
            "maze_position": t.maze_position,
            "maze": t.maze,
            "policy": t.policy,
            "bias_order": t.bias_order,
            "robot_color": t.robot_color,
            "moves": len(t.actions),
            "cells": ">".join(t.cells),
            "actions": ">".join(t.actions),
            "created_at": as_utc(t.created_at),
            "states": ">".join(t.states) if t.states is not None else None,
        }


def iter_questionnaires(
    db: Session, *, study_pk: StudyPks = None, include_pilot: bool = False
) -> Iterator[dict[str, Any]]:
    q = select(
        QuestionnaireResponse,
        ParticipantSession.public_id,
        ParticipantSession.pilot,
        Participant.external_id,
    )
    q = _scoped(
        _sessions_join(q, QuestionnaireResponse, QuestionnaireResponse.session_id),
        study_pk,
        include_pilot,
    )
    q = q.order_by(QuestionnaireResponse.session_id, QuestionnaireResponse.block)
    for r, session_id, pilot, participant_id in db.execute(
        q.execution_options(yield_per=YIELD_PER)
    ):
        yield {
            "participant_id": participant_id,
            "session_id": session_id,
            "pilot": bool(pilot),
            "block": r.block,
            "policy": r.policy,
            "robot_color": r.robot_color,
            "anticipation": r.anticipation,
            "logic": r.logic,
            "surprise": r.surprise,
            "received_at": as_utc(r.received_at),
            "answers": json.dumps(questionnaire_answers(r), separators=(",", ":")),
        }


def questionnaire_answers(r: QuestionnaireResponse) -> dict[str, int | None]:
    """Every item of a stored questionnaire, in the config's order; a row stored before items
    were the study's has the paper's three only."""
    if r.answers is not None:
        return dict(r.answers)
    return {"anticipation": r.anticipation, "logic": r.logic, "surprise": r.surprise}


def color_policy_map(assignment: Assignment | None) -> dict[str, str]:
    """Robot color -> the policy of its block, from the stored assignment."""
    if assignment is None:
        return {}
    return dict(zip(assignment.robot_colors, assignment.policy_order, strict=False))


def iter_finals(
    db: Session, *, study_pk: StudyPks = None, include_pilot: bool = False
) -> Iterator[dict[str, Any]]:
    q = select(
        FinalQuestionnaire,
        ParticipantSession.public_id,
        ParticipantSession.pilot,
        Participant.external_id,
        Assignment,
    )
    q = _scoped(
        _sessions_join(q, FinalQuestionnaire, FinalQuestionnaire.session_id),
        study_pk,
        include_pilot,
    )
    q = q.outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
    q = q.order_by(FinalQuestionnaire.session_id)
    for f, session_id, pilot, participant_id, assignment in db.execute(
        q.execution_options(yield_per=YIELD_PER)
    ):
        colors = color_policy_map(assignment)
        yield {
            "participant_id": participant_id,
            "session_id": session_id,
            "pilot": bool(pilot),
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


def iter_sessions(
    db: Session, *, study_pk: StudyPks = None, include_pilot: bool = False
) -> Iterator[dict[str, Any]]:
    counts = dict(
        db.execute(
            select(Prediction.session_id, func.count()).group_by(Prediction.session_id)
        ).all()
    )
    blurs = blur_counts(db)
    q = select(ParticipantSession, Participant, Study, Assignment)
    q = _scoped(
        _sessions_join(q, ParticipantSession, ParticipantSession.id), study_pk, include_pilot
    )
    q = q.outerjoin(Assignment, Assignment.session_id == ParticipantSession.id)
    q = q.order_by(ParticipantSession.id)
    for s, p, study, a in db.execute(q.execution_options(yield_per=YIELD_PER)):
        yield {
            "study": study.config_id,
            "study_hash": study.content_hash,
            "participant_id": p.external_id,
            "prolific_pid": p.prolific_pid,
            "prolific_study_id": p.prolific_study_id,
            "prolific_session_id": s.prolific_session_id,
            "session_id": s.public_id,
            "status": s.status,
            "pilot": bool(s.pilot),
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


def iter_events(
    db: Session, *, study_pk: StudyPks = None, include_pilot: bool = False
) -> Iterator[dict[str, Any]]:
    q = select(
        PageEvent,
        ParticipantSession.public_id,
        ParticipantSession.pilot,
        Participant.external_id,
        Study.config_id,
    )
    q = _scoped(_sessions_join(q, PageEvent, PageEvent.session_id), study_pk, include_pilot)
    q = q.order_by(PageEvent.session_id, PageEvent.id)
    for e, session_id, pilot, participant_id, config_id in db.execute(
        q.execution_options(yield_per=YIELD_PER)
    ):
        yield {
            "study": config_id,
            "participant_id": participant_id,
            "session_id": session_id,
            "pilot": bool(pilot),
            "kind": e.kind,
            "block": e.block,
            "maze_position": e.maze_position,
            "step": e.step,
            "client_ts": ms(e.client_ts),
            "detail": e.detail,
            "received_at": as_utc(e.received_at),
            "client_id": e.client_id,
        }


def iter_exclusions(
    db: Session, *, study_pk: StudyPks = None, include_pilot: bool = False
) -> Iterator[dict[str, Any]]:
    q = select(
        ManualExclusion, ParticipantSession.public_id, Participant.external_id, Study.config_id
    )
    q = _scoped(
        _sessions_join(q, ManualExclusion, ManualExclusion.session_id), study_pk, include_pilot
    )
    q = q.order_by(ManualExclusion.id)
    for m, session_id, participant_id, config_id in db.execute(q):
        yield {
            "study": config_id,
            "participant_id": participant_id,
            "session_id": session_id,
            "action": m.action,
            "reason": m.reason,
            "actor": m.actor,
            "at": as_utc(m.at),
        }


def load_dataset(db: Session, study_pk: int, config_text: str) -> Dataset:
    """One study's Dataset, pilot sessions included (the pipeline's scope decides), test phase
    only (the analysis reads nothing else)."""
    kw: dict[str, Any] = {"study_pk": study_pk, "include_pilot": True}
    return Dataset(
        config_text=config_text,
        sessions=list(iter_sessions(db, **kw)),
        trajectories=list(iter_trajectories(db, **kw, test_only=True)),
        predictions=list(iter_predictions(db, **kw, test_only=True)),
        questionnaires=list(iter_questionnaires(db, **kw)),
        finals=list(iter_finals(db, **kw)),
        events=list(iter_events(db, **kw)),
        exclusions=list(iter_exclusions(db, **kw)),
    )
