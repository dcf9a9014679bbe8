"""Streamed exports: CSV and JSON per table, and a zip bundle with a codebook, the study configs,
the solver version and a SHA-256 per file.

Each stream opens its own database session (the request's session may be closed before a
streamed body ends) and reads with yield_per, so memory stays flat whatever the study's size.
CSV text cells that a spreadsheet would run as a formula (leading = + - @ tab CR) get a leading
apostrophe; numbers and booleans are written as numbers/true/false, never escaped.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import zipfile
from collections.abc import Callable, Iterable, Iterator
from datetime import date, datetime
from typing import Any

from sqlalchemy.orm import Session

from server.admin import store
from server.clock import iso, utcnow
from server.study.registry import solver_version

FLUSH_ROWS = 500
SessionFactory = Callable[[], Session]
FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")

# table -> column -> (type, unit, meaning). The codebook in the bundle is generated from this.
CODEBOOK: dict[str, dict[str, tuple[str, str, str]]] = {
    "predictions": {
        "study": ("string", "", "study config id"),
        "participant_id": ("string", "", "external participant id (participant / PROLIFIC_PID)"),
        "session_id": ("string", "", "public session id (uuid)"),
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
        "rt_ms": ("number", "ms", "response time: key_ts - onset_ts"),
        "onset_ts": (
            "number",
            "ms",
            "rAF timestamp of the frame painting the robot (performance clock)",
        ),
        "key_ts": ("number", "ms", "keydown event.timeStamp (performance clock)"),
        "time_origin": ("number", "ms since epoch", "performance.timeOrigin of the page"),
        "early_presses": (
            "integer",
            "count",
            "arrow presses before the robot's position was painted",
        ),
        "received_at": ("datetime", "UTC ISO 8601", "server receipt time"),
        "first_step": ("boolean", "", "step == 0 (excluded from the paper's analysis)"),
        "client_id": ("string", "", "client UUID of the response (idempotency key)"),
        "state": (
            "string",
            "",
            "the robot's state when asked, where the task has more than the cell: C3:full /"
            " C3:empty (firefighter tank), C3:N / C3:E / C3:S / C3:W (oriented heading); empty"
            " for mazes",
        ),
    },
    "questionnaires": {
        "participant_id": ("string", "", "external participant id"),
        "session_id": ("string", "", "public session id"),
        "block": ("integer", "", "block the questionnaire followed (1..n)"),
        "policy": ("string", "", "policy of that block"),
        "robot_color": ("string", "", "robot color of that block"),
        "anticipation": ("integer", "Likert 1-7", "this robot was easy to anticipate"),
        "logic": ("integer", "Likert 1-7", "its decisions seemed generally logical"),
        "surprise": ("integer", "Likert 1-7", "some of its decisions surprised me"),
        "received_at": ("datetime", "UTC ISO 8601", "server receipt time"),
        "answers": (
            "json",
            "Likert 1-7",
            "every item of the study's questionnaire ([study.questionnaire] items), in the"
            " config's order, as a JSON object; the paper's three items are also in their own"
            " columns (empty where the study does not ask them)",
        ),
    },
    "final": {
        "participant_id": ("string", "", "external participant id"),
        "session_id": ("string", "", "public session id"),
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
        "order_index": ("integer", "", "index of the balanced policy order"),
        "policy_order": ("string", "", "block policies in order, '>'-separated"),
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
}

TABLES: dict[str, Callable[[Session], Iterator[dict[str, Any]]]] = {
    "predictions": store.iter_predictions,
    "questionnaires": store.iter_questionnaires,
    "final": store.iter_finals,
    "sessions": store.iter_sessions,
}


# ---- cell formatting ----------------------------------------------------------------------


def csv_cell(value: Any) -> str | int | float:
    """One CSV cell: numbers stay numbers, text is defused against formula injection."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return value
    if isinstance(value, datetime):
        return iso(value)
    if isinstance(value, date):
        return value.isoformat()
    if isinstance(value, dict | list):  # a JSON column (questionnaire answers)
        return json.dumps(value, ensure_ascii=False)
    text = str(value)
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def json_value(value: Any) -> Any:
    if isinstance(value, datetime):
        return iso(value)
    if isinstance(value, date):
        return value.isoformat()
    return value


# ---- streams ----------------------------------------------------------------------------------


def _rows(factory: SessionFactory, table: str) -> Iterator[dict[str, Any]]:
    with factory() as db:
        yield from TABLES[table](db)


def csv_chunks(rows: Iterable[dict[str, Any]], columns: list[str]) -> Iterator[bytes]:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\r\n")
    writer.writerow(columns)
    n = 0
    for row in rows:
        writer.writerow([csv_cell(row.get(c)) for c in columns])
        n += 1
        if n % FLUSH_ROWS == 0:
            yield buf.getvalue().encode("utf-8")
            buf.seek(0)
            buf.truncate()
    yield buf.getvalue().encode("utf-8")


def json_chunks(rows: Iterable[dict[str, Any]], columns: list[str]) -> Iterator[bytes]:
    parts: list[str] = ["["]
    first = True
    n = 0
    for row in rows:
        obj = {c: json_value(row.get(c)) for c in columns}
        parts.append(("\n" if first else ",\n") + json.dumps(obj, ensure_ascii=False))
        first = False
        n += 1
        if n % FLUSH_ROWS == 0:
            yield "".join(parts).encode("utf-8")
            parts = []
    parts.append("\n]\n")
    yield "".join(parts).encode("utf-8")


def stream_table(factory: SessionFactory, table: str, fmt: str) -> Iterator[bytes]:
    columns = list(CODEBOOK[table])
    rows = _rows(factory, table)
    return csv_chunks(rows, columns) if fmt == "csv" else json_chunks(rows, columns)


def codebook_csv() -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    w.writerow(["file", "column", "type", "unit", "meaning"])
    for table, cols in CODEBOOK.items():
        for col, (typ, unit, meaning) in cols.items():
            w.writerow([f"{table}.csv", col, typ, unit, meaning])
    return buf.getvalue().encode("utf-8")


class _Sink(io.RawIOBase):
    """A write-only, non-seekable file for zipfile: written bytes are drained by the generator."""

    def __init__(self) -> None:
        self._chunks: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._chunks.append(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def drain(self) -> bytes:
        data = b"".join(self._chunks)
        self._chunks = []
        return data


def stream_bundle(
    factory: SessionFactory, config_text: str | None, config_id: str | None
) -> Iterator[bytes]:
    """bundle.zip: every table as CSV and JSON, codebook.csv, the study configs, manifest.json
    (solver version, row counts, SHA-256 per file) and SHA256SUMS."""
    sink = _Sink()
    digests: dict[str, str] = {}
    counts: dict[str, int] = {}
    with zipfile.ZipFile(sink, "w", compression=zipfile.ZIP_DEFLATED) as zf:

        def add(name: str, chunks: Iterable[bytes]) -> Iterator[bytes]:
            h = hashlib.sha256()
            with zf.open(name, "w", force_zip64=True) as member:
                for chunk in chunks:
                    h.update(chunk)
                    member.write(chunk)
                    out = sink.drain()
                    if out:
                        yield out
            digests[name] = h.hexdigest()
            yield sink.drain()

        for table in TABLES:
            columns = list(CODEBOOK[table])
            for fmt in ("csv", "json"):
                counter = _Counter(_rows(factory, table))
                chunks = (
                    csv_chunks(counter, columns) if fmt == "csv" else json_chunks(counter, columns)
                )
                yield from add(f"{table}.{fmt}", chunks)
                counts[table] = counter.n
        yield from add("codebook.csv", [codebook_csv()])
        with factory() as db:
            studies = [
                (s.config_id, s.content_hash, s.config_text, s.solver_version)
                for s in store.study_rows(db)
            ]
        for cid, chash, text, _ in studies:
            yield from add(f"study_configs/{cid}-{chash[:12]}.toml", [text.encode("utf-8")])
        if config_text is not None and not studies:
            yield from add(
                f"study_configs/{config_id or 'current'}.toml", [config_text.encode("utf-8")]
            )
        manifest = {
            "created_at": iso(utcnow()),
            "solver_version": solver_version(),
            "studies": [
                {"config_id": c, "content_hash": h, "solver_version": v} for c, h, _, v in studies
            ],
            "row_counts": counts,
            "sha256": dict(digests),
        }
        yield from add("manifest.json", [json.dumps(manifest, indent=2).encode("utf-8")])
        sums = "".join(f"{d}  {n}\n" for n, d in digests.items())
        yield from add("SHA256SUMS", [sums.encode("utf-8")])
    yield sink.drain()


class _Counter:
    def __init__(self, rows: Iterator[dict[str, Any]]) -> None:
        self.rows = rows
        self.n = 0

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for row in self.rows:
            self.n += 1
            yield row
