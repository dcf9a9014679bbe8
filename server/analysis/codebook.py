"""The codebook: every exported table's columns with type, unit and meaning.

One definition for the writer (server/admin/export.py: CSV, JSON, the bundle's codebook and its
Psych-DS variableMeasured) and the reader (server/analysis/bundle.py parses CSV cells by type).
Types: string, integer, number, boolean, datetime (UTC ISO 8601 with microseconds).
"""

from __future__ import annotations

Column = tuple[str, str, str]  # (type, unit, meaning)

_STUDY: dict[str, Column] = {
    "study": ("string", "", "study config id"),
    "participant_id": ("string", "", "external participant id (participant / PROLIFIC_PID)"),
    "session_id": ("string", "", "public session id (uuid)"),
}
_PILOT: Column = ("boolean", "", "a researcher's pilot run (pilot link); left out unless asked")
_EXCLUDED: Column = (
    "boolean",
    "",
    "excluded by an exclusion rule of the analysis (the study config's [analysis] defaults); "
    "empty when the session is not analysed (withdrawn)",
)
_EXCLUDED_BY: Column = (
    "string",
    "",
    "the rules that exclude it, '>'-separated: manual, reflex, hidden, rt_outlier "
    "(docs/analysis.md, Exclusion rules)",
)
_MS3 = "ms, rounded to 0.001 ms (the clock's resolution)"
_STATE = (
    "the robot's state when asked, where the task has more than the cell: C3:full / C3:empty"
    " (firefighter tank), C3:N / C3:E / C3:S / C3:W (oriented heading); empty for mazes"
)

CODEBOOK: dict[str, dict[str, Column]] = {
    "predictions": {
        **_STUDY,
        "session_status": ("string", "", "the session's stored status: in_progress | completed"),
        "pilot": _PILOT,
        "excluded": _EXCLUDED,
        "excluded_by": _EXCLUDED_BY,
        "phase": ("string", "", "practice | test"),
        "block": ("integer", "", "0 = practice, then 1..n in presentation order"),
        "policy": (
            "string",
            "",
            "condition of the block ([study] conditions; the paper's: mdp_s | mdp_b |"
            " pred_action; practice: random)",
        ),
        "bias_order": (
            "string",
            "",
            "mdp_b action ordering of this trajectory (e.g. urdl), else empty",
        ),
        "robot_color": ("string", "", "robot color shown to the participant"),
        "maze": ("string", "", "maze name (M1..M7, practice maze)"),
        "maze_position": ("integer", "", "0-based position of the maze within its block"),
        "step": ("integer", "", "0-based step along the trajectory; 0 = the maze's first response"),
        "cell": (
            "string",
            "",
            "robot's cell when the prediction was asked (paper name, row 0 at bottom)",
        ),
        "robot_action": (
            "string",
            "",
            "the robot's next move: up | down | left | right; oriented robot: forward |"
            " turn_left | turn_right",
        ),
        "predicted_action": (
            "string",
            "",
            "the participant's arrow key, as the move it stands for (oriented robot: up ="
            " forward, left = turn_left, right = turn_right)",
        ),
        "correct": ("boolean", "", "predicted_action == robot_action"),
        "rt_ms": ("number", _MS3, "response time: key_ts - onset_ts"),
        "onset_ts": (
            "number",
            _MS3,
            "rAF timestamp of the frame painting the robot (performance clock)",
        ),
        "key_ts": ("number", _MS3, "keydown event.timeStamp (performance clock)"),
        "time_origin": (
            "number",
            "ms since epoch, rounded to 0.001 ms",
            "performance.timeOrigin of the page (one value per page load)",
        ),
        "early_presses": (
            "integer",
            "count",
            "arrow presses before the robot's position was painted",
        ),
        "received_at": ("datetime", "UTC ISO 8601", "server receipt time"),
        "first_step": ("boolean", "", "step == 0 (excluded from the paper's analysis)"),
        "client_id": ("string", "", "client UUID of the response (idempotency key)"),
        "state": ("string", "", _STATE),
    },
    "trajectories": {
        **_STUDY,
        "pilot": _PILOT,
        "phase": ("string", "", "practice | test"),
        "block": ("integer", "", "0 = practice, then 1..n in presentation order"),
        "maze_position": ("integer", "", "0-based position of the maze within its block"),
        "maze": ("string", "", "maze name"),
        "policy": ("string", "", "robot policy of the block"),
        "bias_order": ("string", "", "mdp_b action ordering of this trajectory, else empty"),
        "robot_color": ("string", "", "robot color shown to the participant"),
        "moves": ("integer", "count", "the robot's moves = the predictions a complete maze has"),
        "cells": ("string", "", "the robot's cells from the start to the end, '>'-separated"),
        "actions": ("string", "", "the robot's move at each step, '>'-separated"),
        "created_at": ("datetime", "UTC ISO 8601", "sampled and stored at the session's entry"),
        "states": (
            "string",
            "",
            "the robot's state at each cell, '>'-separated, where the task has more than the"
            " cell (tank, heading; see predictions.state); empty for mazes",
        ),
    },
    "questionnaires": {
        "participant_id": ("string", "", "external participant id"),
        "session_id": ("string", "", "public session id"),
        "pilot": _PILOT,
        "block": ("integer", "", "block the questionnaire followed (1..n)"),
        "policy": ("string", "", "policy of that block"),
        "robot_color": ("string", "", "robot color of that block"),
        "anticipation": ("integer", "Likert 1-7", "this robot was easy to anticipate"),
        "logic": ("integer", "Likert 1-7", "its decisions seemed generally logical"),
        "surprise": ("integer", "Likert 1-7", "some of its decisions surprised me"),
        "received_at": ("datetime", "UTC ISO 8601", "server receipt time"),
        "answers": (
            "string",
            "Likert 1-7",
            "every item of the study's questionnaire ([study.questionnaire] items) as a JSON"
            ' object in the config\'s order, e.g. {"anticipation":5,"logic":6,"surprise":2}; the'
            " paper's three items also fill their own columns (empty where not asked)",
        ),
    },
    "final": {
        "participant_id": ("string", "", "external participant id"),
        "session_id": ("string", "", "public session id"),
        "pilot": _PILOT,
        "age": ("integer", "years", "age; empty when declined"),
        "age_declined": ("boolean", "", "the participant declined to give an age"),
        "gender": ("string", "", "configured gender value"),
        "gender_self_description": ("string", "", "free text, if given"),
        "rank_anticipation": (
            "string",
            "",
            "policies from easiest to most difficult to anticipate, '>'-separated",
        ),
        "rank_logic": (
            "string",
            "",
            "policies from most logical to most unexpected, '>'-separated",
        ),
        "rank_anticipation_colors": ("string", "", "the same ranking as robot colors"),
        "rank_logic_colors": ("string", "", "the same ranking as robot colors"),
        "comments": ("string", "", "free text comments"),
        "received_at": ("datetime", "UTC ISO 8601", "server receipt time"),
    },
    "sessions": {
        "study": ("string", "", "study config id"),
        "study_hash": ("string", "", "SHA-256 of the study config file"),
        "participant_id": ("string", "", "external participant id"),
        "prolific_pid": ("string", "", "PROLIFIC_PID"),
        "prolific_study_id": ("string", "", "STUDY_ID"),
        "prolific_session_id": ("string", "", "SESSION_ID"),
        "session_id": ("string", "", "public session id"),
        "status": ("string", "", "in_progress | completed | withdrawn (stored)"),
        "pilot": _PILOT,
        "excluded": _EXCLUDED,
        "excluded_by": _EXCLUDED_BY,
        "order_index": ("integer", "", "index of the design's arm (the balanced policy order)"),
        "policy_order": ("string", "", "block conditions in order, '>'-separated"),
        "robot_colors": ("string", "", "block robot colors in order, '>'-separated"),
        "seed": ("integer", "", "RNG seed of the assignment"),
        "started_at": ("datetime", "UTC ISO 8601", "session creation"),
        "last_seen_at": ("datetime", "UTC ISO 8601", "last participant request"),
        "consented_at": ("datetime", "UTC ISO 8601", "consent"),
        "completed_at": ("datetime", "UTC ISO 8601", "completion"),
        "withdrawn_at": ("datetime", "UTC ISO 8601", "withdrawal"),
        "completion_code": ("string", "", "completion code shown"),
        "n_predictions": ("integer", "count", "stored predictions (practice included)"),
        "blur_count": ("integer", "count", "blur + visibility_hidden page events"),
        "user_agent": ("string", "", "browser user agent"),
        "latin_row": (
            "integer",
            "",
            'maze_order = "latin": the session\'s row of the balanced Latin square (block b uses'
            " row + b - 1); empty otherwise",
        ),
    },
    "events": {
        **_STUDY,
        "pilot": _PILOT,
        "kind": (
            "string",
            "",
            "blur | focus | visibility_hidden | visibility_visible | fullscreen_enter | "
            "fullscreen_exit | reload | early_press | offline | online",
        ),
        "block": ("integer", "", "block the page was in (empty outside the blocks)"),
        "maze_position": ("integer", "", "maze position within the block (empty outside a maze)"),
        "step": ("integer", "", "step of the maze (early presses and reloads only)"),
        "client_ts": (
            "number",
            _MS3,
            "performance.now() at the event (the page's clock; a reload starts a new one)",
        ),
        "detail": ("string", "", "free text from the page (an early press's key and time)"),
        "received_at": (
            "datetime",
            "UTC ISO 8601",
            "server receipt time; the page sends its events and responses one at a time, in order",
        ),
        "client_id": ("string", "", "client UUID of the event (idempotency key)"),
    },
    "exclusions": {
        **_STUDY,
        "action": ("string", "", "exclude | include (include revokes a manual exclusion)"),
        "reason": ("string", "", "the researcher's reason, as given"),
        "actor": ("string", "", "who: admin-session:<id> or admin-token"),
        "at": ("datetime", "UTC ISO 8601", "when"),
    },
}


def column_types(table: str) -> dict[str, str]:
    return {c: typ for c, (typ, _, _) in CODEBOOK[table].items()}
