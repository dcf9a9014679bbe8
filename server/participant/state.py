"""The read model of a session: GET /api/session's state, and what /api/complete still waits for."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db.models import (
    FinalQuestionnaire,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    SessionStatus,
    Trial,
)
from server.participant.cache import HotPathCache
from server.participant.links import EntryTicket
from server.study.runtime import StudyRuntime


def _trajectories(db: Session, sess: ParticipantSession) -> list[Trial]:
    return list(
        db.scalars(
            select(Trial)
            .where(Trial.session_id == sess.id)
            .order_by(Trial.block, Trial.maze_position)
        )
    )


def _answered(db: Session, sess: ParticipantSession) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    rows = db.execute(
        select(Prediction.trajectory_id, Prediction.step)
        .where(Prediction.session_id == sess.id)
        .order_by(Prediction.step)
    )
    for traj_id, step in rows:
        out.setdefault(traj_id, []).append(step)
    return out


def _questionnaire_blocks(db: Session, sess: ParticipantSession) -> list[int]:
    return list(
        db.scalars(
            select(QuestionnaireResponse.block)
            .where(QuestionnaireResponse.session_id == sess.id)
            .order_by(QuestionnaireResponse.block)
        )
    )


def _final_done(db: Session, sess: ParticipantSession) -> bool:
    return (
        db.scalar(select(FinalQuestionnaire.id).where(FinalQuestionnaire.session_id == sess.id))
        is not None
    )


def redirect_url(runtime: StudyRuntime, code: str | None) -> str | None:
    template = runtime.config.study.completion_redirect
    if not template or not code:
        return None
    return template.replace("{code}", code)


def protocol(
    runtime: StudyRuntime, colors_used: list[str], robot_colors: list[str]
) -> dict[str, Any]:
    """The protocol part of the state: every text, timing and label the page shows, from the
    study config (the page hard-codes none of them)."""
    study = runtime.config.study
    texts = study.texts
    markers = study.robot_markers
    return {
        "title": study.title,
        "consent_html": texts.consent_html,
        "consent_contact_html": texts.consent_contact_html,
        "consent_ethics_html": texts.consent_ethics_html,
        "consent_withdraw_html": texts.consent_withdraw_html,
        "declined_html": texts.declined_html,
        "instructions_html": texts.instructions_html,
        "practice_intro_html": texts.practice_intro_html,
        "test_intro_html": texts.test_intro_html,
        "first_block_intro_html": texts.first_block_intro_html or texts.block_intro_html,
        "block_intro_html": texts.block_intro_html,
        "questionnaire_intro_html": texts.questionnaire_intro_html,
        "final_intro_html": texts.final_intro_html,
        "completion_html": texts.completion_html,
        "move_delay_ms": study.move_delay_ms,
        "reveal": study.reveal,
        "key_feedback": study.key_feedback,
        "key_feedback_ms": study.key_feedback_ms,
        "feedback": study.feedback,
        "fullscreen": study.fullscreen,
        "device": {"min_width": study.min_window_width, "min_height": study.min_window_height},
        "likert_labels": list(study.questionnaire.likert_labels),
        "items": [{"name": i.name, "text": i.text} for i in study.questionnaire.items],
        "genders": [{"value": g.value, "label": g.label} for g in study.final.genders],
        "self_describe_value": study.final.self_describe_value,
        "age_min": study.final.age_min,
        "age_max": study.final.age_max,
        "rank_anticipation_prompt": study.final.rank_anticipation_prompt,
        "rank_logic_prompt": study.final.rank_logic_prompt,
        "robot_colors": robot_colors,
        "colors": {c: study.colors[c] for c in colors_used if c in study.colors},
        "markers": {c: markers[c] for c in colors_used if c in markers},
        "floor_color": study.floor_color,
        "goal_color": study.goal_color,
    }


def entry_state(runtime: StudyRuntime, ticket: EntryTicket) -> dict[str, Any]:
    """GET /api/session before consent (an entry token, no session yet): the protocol for the
    device check and the consent page, no trials."""
    return {
        "session_id": None,
        "status": "not_started",
        "consented": False,
        "pilot": ticket.pilot,
        "protocol": protocol(runtime, [], []),
        "trials": [],
        "questionnaires_done": [],
        "final_done": False,
        "completion_code": None,
        "redirect_url": None,
        "progress": {"answered": 0, "total": 0},
    }


def revealed(
    cells: list[str],
    actions: list[str],
    states: list[str] | None,
    answered: list[int],
    upfront: bool,
) -> tuple[list[str], list[str], list[str] | None]:
    """What a trial shows of its trajectory: with reveal "after_prediction", cells[0..k], the
    state keys states[0..k] (firefighter tank, oriented heading: they tell a move as the cells
    do) and the moves of steps 0..k-1 (k = the first unanswered step); "upfront": all of it."""
    if upfront:
        return list(cells), list(actions), None if states is None else list(states)
    done = set(answered)
    k = 0
    while k < len(actions) and k in done:
        k += 1
    return (
        list(cells[: k + 1]),
        list(actions[:k]),
        None if states is None else list(states[: k + 1]),
    )


def session_state(
    db: Session, runtime: StudyRuntime, sess: ParticipantSession, cache: HotPathCache | None = None
) -> dict[str, Any]:
    """GET /api/session: everything the client needs to rebuild its screen (no policy names, and
    no move the participant has not predicted yet unless study.reveal = "upfront").

    With `cache`, the trajectories read here are handed to the prediction path too: it would
    otherwise read them again at the participant's first prediction."""
    study = runtime.config.study
    upfront = study.reveal == "upfront"
    trajectories = _trajectories(db, sess)
    if cache is not None:
        cache.remember(
            sess.token_hash,
            sess.id,
            sess.public_id,
            ((t.id, t.block, t.maze_position, t.cells, t.actions, t.states) for t in trajectories),
        )
    answered = _answered(db, sess)
    colors_used = sorted({t.robot_color for t in trajectories})
    trials = []
    for t in trajectories:
        steps = answered.get(t.id, [])
        cells, actions, states = revealed(t.cells, t.actions, t.states, steps, upfront)
        trials.append(
            {
                "phase": t.phase,
                "block": t.block,
                "maze_position": t.maze_position,
                "maze": t.maze,
                "robot_color": t.robot_color,
                "layout": list(runtime.grids[t.maze].rows),
                "kind": runtime.grids[t.maze].kind,  # maze | firefighter | oriented
                "steps": len(t.actions),
                "cells": cells,
                # State keys (tank, heading) beside cells, cut like them; null for mazes.
                "states": states,
                "actions": actions,
                "answered": steps,
            }
        )
    total = sum(len(t.actions) for t in trajectories)
    robot_colors = list(sess.assignment.robot_colors) if sess.assignment else []
    # No touch here: this is a read (a read session); GET / and every write keep last_seen_at.
    return {
        "session_id": sess.public_id,
        "status": sess.status,
        "consented": sess.consented,
        "pilot": bool(sess.pilot),
        "protocol": protocol(runtime, colors_used, robot_colors),
        "trials": trials,
        "questionnaires_done": _questionnaire_blocks(db, sess),
        "final_done": _final_done(db, sess),
        "completion_code": sess.completion_code if sess.status == SessionStatus.COMPLETED else None,
        "redirect_url": redirect_url(runtime, sess.completion_code)
        if sess.status == SessionStatus.COMPLETED
        else None,
        "progress": {"answered": sum(len(v) for v in answered.values()), "total": total},
    }


def n_blocks(sess: ParticipantSession) -> int:
    return len(sess.assignment.policy_order) if sess.assignment else 0


def missing_responses(db: Session, sess: ParticipantSession) -> dict[str, Any]:
    """What /api/complete still waits for; empty lists and False everywhere when done."""
    answered = _answered(db, sess)
    steps = []
    for t in _trajectories(db, sess):
        done = set(answered.get(t.id, []))
        todo = [s for s in range(len(t.actions)) if s not in done]
        if todo:
            steps.append({"block": t.block, "maze_position": t.maze_position, "steps": todo})
    blocks = set(_questionnaire_blocks(db, sess))
    return {
        "consent": not sess.consented,
        "steps": steps,
        "questionnaires": [b for b in range(1, n_blocks(sess) + 1) if b not in blocks],
        "final": not _final_done(db, sess),
    }
