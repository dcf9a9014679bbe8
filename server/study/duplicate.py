"""Duplicate as draft: a study's text under a new study.id (the versioning rule of
docs/study.md: "-v2" becomes "-v3", an id without a version gets "-v2"), nothing else changed."""

from __future__ import annotations

import re
from collections.abc import Container

_VERSION = re.compile(r"^(?P<stem>.*?)-v(?P<n>\d+)$")
_TABLE = re.compile(r"^\s*\[\s*(?P<name>[^\]]+?)\s*\]\s*(#.*)?$")
_ID_LINE = re.compile(r"^(?P<head>\s*id\s*=\s*)(?P<q>[\"'])(?P<id>[^\"']*)(?P=q)(?P<tail>.*)$")


def next_slug(slug: str, taken: Container[str]) -> str:
    """The first free next version of slug: paper-v2 -> paper-v3 (or -v4 if taken), M -> M-v2."""
    m = _VERSION.match(slug)
    stem, n = (m["stem"], int(m["n"])) if m else (slug, 1)
    while True:
        n += 1
        candidate = f"{stem}-v{n}"[:100]
        if candidate not in taken:
            return candidate


def with_study_id(text: str, new_id: str) -> str:
    """The text with the `id` of its [study] table replaced (every other byte kept); ValueError
    when the text has no such line (a dotted or inline form: edit it by hand)."""
    lines = text.splitlines(keepends=True)
    table = None
    for i, line in enumerate(lines):
        head = _TABLE.match(line)
        if head:
            table = head["name"]
            continue
        m = _ID_LINE.match(line.rstrip("\r\n"))
        if table == "study" and m:
            ending = line[len(line.rstrip("\r\n")) :]
            lines[i] = f'{m["head"]}"{new_id}"{m["tail"]}{ending}'
            return "".join(lines)
    raise ValueError('no `id = "…"` line in the [study] table')
