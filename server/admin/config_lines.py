"""Where in a config text a loader error points: the `file: [table] key: message` errors of
server/study/config.py mapped to a line of the text (1-based), for the designer's gutter.

A line scanner, not a TOML parser: the text has already been through tomllib (or failed there with
its own "at line N"), so it only needs to find table headers, `key =` lines and the first line of
a multi-line string's content (a maze's layout, whose own "line K" is counted from there).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*(?:#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\.\"' ]+?)\s*=\s*(.*)$")
_TOML_AT = re.compile(r"\(at line (\d+), column \d+\)|^line (\d+), column \d+:")
_LAYOUT_LINE = re.compile(r"(?:^|: )line (\d+)\b")


@dataclass(frozen=True)
class KeyPlace:
    """A `key = value` of the text: the line of the key, and for a multi-line string the line
    its content starts on (the layout parser's line 1, blank leading lines skipped)."""

    line: int
    content_line: int | None


def _clean(part: str) -> str:
    return part.strip().strip("\"'")


def _dotted(name: str) -> str:
    return ".".join(_clean(p) for p in name.split("."))


def scan(text: str) -> tuple[dict[str, int], dict[str, KeyPlace]]:
    """(table -> its header's line, "table.key" -> where it is) for every table and key."""
    tables: dict[str, int] = {}
    keys: dict[str, KeyPlace] = {}
    lines = text.split("\n")
    table = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        header = _HEADER.match(line)
        if header:
            table = _dotted(header.group(1))
            tables.setdefault(table, i + 1)
            i += 1
            continue
        m = _KEY.match(line)
        if not m or line.lstrip().startswith("#"):
            i += 1
            continue
        key = f"{table}.{_dotted(m.group(1))}" if table else _dotted(m.group(1))
        value = m.group(2)
        delim = next((d for d in ("'''", '"""') if value.startswith(d)), None)
        if delim is None:
            keys.setdefault(key, KeyPlace(i + 1, None))
            i += 1
            continue
        rest = value[len(delim) :]
        # TOML trims the newline right after the opening delimiter; the layout parser then
        # strips blank lines at both ends, so its line 1 is the first non-blank line.
        start, first = (i + 1, rest) if rest.strip() else (i + 2, None)
        end = i if delim in rest else None
        j = i + 1
        while end is None and j < len(lines):
            if delim in lines[j]:
                end = j
            j += 1
        content_lines = ([first] if first is not None else []) + lines[i + 1 : (end or i) + 1]
        offset = 0
        while offset < len(content_lines) and content_lines[offset] == "":
            offset += 1
        keys.setdefault(key, KeyPlace(i + 1, start + offset))
        i = (end if end is not None else len(lines) - 1) + 1
    return tables, keys


def error_line(text: str, key: str, message: str) -> int | None:
    """The line of `text` a ConfigError (its key and message) names, or None when it names no
    place in the text (a missing table, say)."""
    toml_at = _TOML_AT.search(message)
    if toml_at:  # tomllib's own position, or a byte that is not UTF-8
        return int(toml_at.group(1) or toml_at.group(2))
    if not key:
        return None
    tables, keys = scan(text)
    layout_line = _LAYOUT_LINE.search(message)
    # A grid table's error from the layout parser: "M1: line 2, cell F10: ..." is the layout's
    # line 2, counted from the first line of the table's layout string.
    for layout_key in (f"{key}.layout", key):
        place = keys.get(layout_key)
        if layout_line and place and place.content_line is not None:
            return place.content_line + int(layout_line.group(1)) - 1
    if key in keys:
        return keys[key].line
    if key in tables:
        return tables[key]
    # The nearest enclosing key or table: "study.practice.max_moves" set as a dotted key,
    # "study.blocks[1]" an item of a list.
    parts = re.sub(r"\[\d+\]", "", key).split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in keys:
            return keys[prefix].line
        if prefix in tables:
            return tables[prefix]
    return None
