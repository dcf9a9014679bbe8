"""Streamed exports: CSV and JSON per table, and the bundle: a Psych-DS dataset (data files per
study, dataset_description.json, the codebook, the study configs, the server's analysis, a
manifest and a SHA-256 per file; server/analysis/psychds.py says where each file goes and why).

Each stream opens its own database session (the request's session may be closed before a
streamed body ends), reads one snapshot (SQLite's transaction; REPEATABLE READ on PostgreSQL:
the exclusion flags and the rows they flag come from the same data) with yield_per, so memory
stays flat whatever the study's size; only the exclusion flags need one pass over a study's test
responses first. Pilot sessions are left out unless include_pilot. CSV text cells that a
spreadsheet could run as a formula get a leading apostrophe (CSV_CELL_RULE, also the last row of
the codebook); validated identifiers are written unchanged; numbers and
booleans are written as numbers/true/false, never escaped.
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

from server.admin import service, store, tables
from server.analysis import pipeline, psychds
from server.analysis.cells import CSV_CELL_RULE, csv_cell
from server.analysis.codebook import CODEBOOK
from server.clock import iso, utcnow
from server.study.registry import solver_version
from server.study.runtime import StudyRuntime

FLUSH_ROWS = 500
SessionFactory = Callable[[], Session]

__all__ = ["CODEBOOK", "TABLES", "csv_cell", "stream_bundle", "stream_table"]

TABLES: dict[str, Callable[..., Iterator[dict[str, Any]]]] = {
    "predictions": tables.iter_predictions,
    "trajectories": tables.iter_trajectories,
    "questionnaires": tables.iter_questionnaires,
    "final": tables.iter_finals,
    "sessions": tables.iter_sessions,
    "events": tables.iter_events,
    "exclusions": tables.iter_exclusions,
}
FLAGGED = frozenset({"predictions", "sessions"})  # tables carrying excluded / excluded_by


# ---- cell formatting ----------------------------------------------------------------------


def json_value(value: Any) -> Any:
    if isinstance(value, datetime):
        return iso(value)
    if isinstance(value, date):
        return value.isoformat()
    return value


# ---- snapshot and exclusion flags ------------------------------------------------------------


def snapshot(db: Session) -> None:
    """Make every statement of this session read the same snapshot (SQLite's BEGIN already does)."""
    if db.get_bind().dialect.name == "postgresql":
        db.connection(execution_options={"isolation_level": "REPEATABLE READ"})


def exclusion_flags(
    db: Session, include_pilot: bool, slug: str | None = None
) -> dict[str, list[str]]:
    """session_id -> the exclusion rules that remove it, for every analysed session of every
    study (or of one slug's), each with its own config's [analysis] defaults; withdrawn sessions
    are absent."""
    query = service.AnalysisQuery(include="pilot" if include_pilot else None)
    flags: dict[str, list[str]] = {}
    for st in store.study_rows(db, slug):
        options = service.options_from_config(service.config_analysis(st.config_text), query)
        dataset = tables.load_dataset(db, st.id, st.config_text)
        flags.update(pipeline.exclusion_flags(dataset, st.config_id, st.content_hash, options))
    return flags


def flagged(
    rows: Iterable[dict[str, Any]], flags: dict[str, list[str]]
) -> Iterator[dict[str, Any]]:
    for row in rows:
        rules = flags.get(row["session_id"])
        row["excluded"] = None if rules is None else bool(rules)
        row["excluded_by"] = ">".join(rules) if rules else None
        yield row


def table_rows(
    db: Session, table: str, include_pilot: bool, slug: str | None = None
) -> Iterator[dict[str, Any]]:
    """A table's rows: of every study, or of one slug's (every content version under it)."""
    pks = None if slug is None else tuple(st.id for st in store.study_rows(db, slug))
    rows = TABLES[table](db, study_pk=pks, include_pilot=include_pilot)
    if table in FLAGGED:
        return flagged(rows, exclusion_flags(db, include_pilot, slug))
    return rows


# ---- streams ----------------------------------------------------------------------------------


def csv_chunks(rows: Iterable[dict[str, Any]], columns: list[str]) -> Iterator[bytes]:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\r\n")
    writer.writerow(columns)
    n = 0
    for row in rows:
        writer.writerow([csv_cell(row.get(c), c) for c in columns])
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


def stream_table(
    factory: SessionFactory,
    table: str,
    fmt: str,
    include_pilot: bool = False,
    slug: str | None = None,
) -> Iterator[bytes]:
    """One table of a study's (`slug`; None: every study) as CSV or JSON (one row per database
    row)."""
    columns = list(CODEBOOK[table])
    with factory() as db:
        snapshot(db)
        rows = table_rows(db, table, include_pilot, slug)
        yield from csv_chunks(rows, columns) if fmt == "csv" else json_chunks(rows, columns)


def codebook_csv() -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    w.writerow(["table", "file", "column", "type", "unit", "meaning"])
    for table, cols in CODEBOOK.items():
        for col, (typ, unit, meaning) in cols.items():
            w.writerow([table, psychds.data_file("*", table), col, typ, unit, meaning])
    w.writerow(["*", "*_data.csv", "*", "note", "", CSV_CELL_RULE])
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


class _Bundle:
    """The zip being streamed: add() writes a member and yields the compressed bytes so far."""

    def __init__(self) -> None:
        self.sink = _Sink()
        self.zf = zipfile.ZipFile(self.sink, "w", compression=zipfile.ZIP_DEFLATED)
        self.digests: dict[str, str] = {}
        self.counts: dict[str, int] = {}

    def add(self, name: str, chunks: Iterable[bytes]) -> Iterator[bytes]:
        h = hashlib.sha256()
        with self.zf.open(name, "w", force_zip64=True) as member:
            for chunk in chunks:
                h.update(chunk)
                member.write(chunk)
                out = self.sink.drain()
                if out:
                    yield out
        self.digests[name] = h.hexdigest()
        yield self.sink.drain()

    def add_rows(self, name: str, rows: Iterable[dict[str, Any]], table: str) -> Iterator[bytes]:
        columns = list(CODEBOOK[table])
        counter = _Counter(iter(rows))
        fmt = csv_chunks if name.endswith(".csv") else json_chunks
        yield from self.add(name, fmt(counter, columns))
        self.counts[name] = counter.n


def stream_bundle(
    factory: SessionFactory,
    runtime: StudyRuntime,
    include_pilot: bool = False,
    only_slug: bool = False,
) -> Iterator[bytes]:
    """bundle.zip, a Psych-DS dataset: per study with sessions (the running one always) every
    table under data/ (CSV) and json/, the codebook, the configs, the server's analysis of the
    running study, README, manifest.json (solver version, row counts, SHA-256) and SHA256SUMS.
    only_slug: the studies rows of runtime's slug alone (a study's own bundle)."""
    bundle = _Bundle()
    created = iso(utcnow())
    slug = runtime.config_id if only_slug else None
    with factory() as db:
        snapshot(db)
        flags = exclusion_flags(db, include_pilot, slug)
        counts = store.session_counts(db, include_pilot)
        studies = [
            st
            for st in store.study_rows(db, slug)
            if counts.get(st.id)
            or (st.config_id, st.content_hash) == (runtime.config_id, runtime.content_hash)
        ]
        listed: list[dict[str, Any]] = []
        for st in studies:
            slug = psychds.study_slug(st.config_id, st.content_hash, [s["slug"] for s in listed])
            files = {t: psychds.data_file(slug, t) for t in psychds.DATA_TABLES}
            for table in psychds.DATA_TABLES:
                for name in (files[table], psychds.json_file(slug, table)):
                    rows = TABLES[table](db, study_pk=st.id, include_pilot=include_pilot)
                    if table in FLAGGED:
                        rows = flagged(rows, flags)
                    yield from bundle.add_rows(name, rows, table)
            config = psychds.config_file(st.config_id, st.content_hash)
            yield from bundle.add(config, [st.config_text.encode("utf-8")])
            listed.append(
                {
                    "config_id": st.config_id,
                    "content_hash": st.content_hash,
                    "solver_version": st.solver_version,
                    "slug": slug,
                    "config": config,
                    "files": files,
                }
            )
        options = service.analysis_options(
            runtime, service.AnalysisQuery(include="pilot" if include_pilot else None)
        )
        analysis = service.run_analysis(db, runtime, options)
    yield from bundle.add(psychds.CODEBOOK_FILE, [codebook_csv()])
    yield from bundle.add("results/analysis.json", [_json(analysis)])
    yield from bundle.add("analysis/README.md", [psychds.ANALYSIS_README.encode("utf-8")])
    title = runtime.config.study.title
    description = psychds.dataset_description(
        title=title, studies=listed, created_at=created, solver_version=solver_version()
    )
    yield from bundle.add("dataset_description.json", [_json(description)])
    readme = psychds.readme(title, [*bundle.digests, "manifest.json", "SHA256SUMS"])
    yield from bundle.add("README.md", [readme.encode("utf-8")])
    ignore = "".join(f"{p}\n" for p in psychds.IGNORED)
    yield from bundle.add(".psychds-ignore", [ignore.encode("utf-8")])
    manifest = {
        "created_at": created,
        "solver_version": solver_version(),
        "psych_ds": psychds.SCHEMA_VERSION,
        "include_pilot": include_pilot,
        "current_study": {"config_id": runtime.config_id, "content_hash": runtime.content_hash},
        "studies": listed,
        "row_counts": dict(bundle.counts),
        "sha256": dict(bundle.digests),
    }
    yield from bundle.add("manifest.json", [_json(manifest)])
    sums = "".join(f"{d}  {n}\n" for n, d in bundle.digests.items())
    yield from bundle.add("SHA256SUMS", [sums.encode("utf-8")])
    bundle.zf.close()
    yield bundle.sink.drain()


def _json(obj: Any) -> bytes:
    return json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False).encode("utf-8")


class _Counter:
    def __init__(self, rows: Iterator[dict[str, Any]]) -> None:
        self.rows = rows
        self.n = 0

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for row in self.rows:
            self.n += 1
            yield row
