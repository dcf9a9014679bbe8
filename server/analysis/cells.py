"""A value as a CSV cell of the exports, and back (the offline analysis reads the bundle): the
one place the formula-defusing rule (CSV_CELL_RULE) is written, so writer and reader agree."""

from __future__ import annotations

import re
import unicodedata
from datetime import date, datetime
from typing import Any

from server.clock import iso

# Where a free-text cell's first visible character could start a spreadsheet formula, the cell
# gets a leading apostrophe (CSV_CELL_RULE). Identifiers that the server validated itself are
# written unchanged: a participant id "-1cmd" is the id, not a formula (and only these characters
# can be in it: no call, no DDE, nothing but arithmetic on names).
FORMULA_STARTS = frozenset("=+-@")
ENTRY_ID = re.compile(r"[A-Za-z0-9_.@:+\-]{1,200}")  # participant/pages.py: the link's ids
UUID = re.compile(r"[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}")
CONFIG_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]{0,49}")  # study/config.py Name
IDENTIFIER_COLUMNS: dict[str, re.Pattern[str]] = {
    "participant_id": ENTRY_ID,
    "prolific_pid": ENTRY_ID,
    "prolific_study_id": ENTRY_ID,
    "prolific_session_id": ENTRY_ID,
    "session_id": UUID,
    "client_id": UUID,
    "maze": CONFIG_NAME,
    "condition": CONFIG_NAME,
    "robot_color": CONFIG_NAME,
}
CSV_CELL_RULE = (
    "CSV text cells: a cell whose first visible character (after spaces, line breaks, tabs and "
    "invisible characters such as U+200B, with full-width forms read as their ASCII twins, e.g. "
    "U+FF1D as '=') is = + - or @, or that starts with a tab, a carriage return or an "
    "apostrophe, is written with one leading apostrophe; remove one leading apostrophe to get "
    "the text back. Identifier columns (" + ", ".join(IDENTIFIER_COLUMNS) + ") are written "
    "unchanged when they have the form the server validated. The JSON exports hold every text "
    "verbatim."
)


def _invisible(ch: str) -> bool:
    return ch.isspace() or unicodedata.category(ch) in ("Cc", "Cf", "Zs", "Zl", "Zp")


def needs_defusing(text: str) -> bool:
    """Whether a spreadsheet could read `text` as a formula (or it starts with the apostrophe
    that defusing adds, so that removing one apostrophe always gives the text back)."""
    if text.startswith(("\t", "\r", "'")):
        return True
    for ch in text:
        if not _invisible(ch):
            return unicodedata.normalize("NFKC", ch)[:1] in FORMULA_STARTS
    return False


def csv_cell(value: Any, column: str | None = None) -> str | int | float:
    """One CSV cell: numbers stay numbers, text is defused against formula injection
    (CSV_CELL_RULE), an identifier of `column` that the server validated is left as it is."""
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
    text = str(value)
    pattern = IDENTIFIER_COLUMNS.get(column) if column is not None else None
    if pattern is not None and pattern.fullmatch(text):
        return text
    return "'" + text if needs_defusing(text) else text


def csv_text(text: str) -> str:
    """The text a string cell was written from: one defusing apostrophe taken off (the exact
    inverse of csv_cell: a written cell starts with an apostrophe only when it was defused)."""
    return text[1:] if text.startswith("'") and needs_defusing(text[1:]) else text
