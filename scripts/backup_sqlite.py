#!/usr/bin/env python3
"""Online backup of the study database through SQLite's backup API, safe while the server writes.

    .venv/bin/python scripts/backup_sqlite.py data/predictability.sqlite3 backups/

writes backups/predictability-YYYYmmddTHHMMSSZ.sqlite3 (or the exact file path given), fsyncs it,
checks it with PRAGMA integrity_check and prints its path and its table row counts. Exit 1 if the
copy is not intact. A copy with `cp` of a live WAL database can be torn; this cannot.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import sys
from datetime import UTC, datetime
from pathlib import Path


def backup(source: Path, target: Path) -> dict[str, int]:
    """Copy `source` into `target` (a new file); returns the row count of each table of the copy."""
    if target.exists():
        raise FileExistsError(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    src = sqlite3.connect(f"file:{source}?mode=ro", uri=True, timeout=30)
    dst = sqlite3.connect(partial)
    try:
        # One step (pages=-1) under one read transaction: in WAL mode the server's writers go on
        # meanwhile and the copy is that read's snapshot. Copying in small steps instead restarts
        # whenever another connection writes, which under steady writes may never finish.
        src.backup(dst, pages=-1)
        dst.execute("PRAGMA journal_mode=DELETE")
        status = dst.execute("PRAGMA integrity_check").fetchone()[0]
        if status != "ok":
            raise RuntimeError(f"integrity_check of the copy: {status}")
        tables = [
            row[0]
            for row in dst.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'"
            )
        ]
        counts = {t: dst.execute(f'SELECT count(*) FROM "{t}"').fetchone()[0] for t in tables}
    finally:
        dst.close()
        src.close()
    with open(partial, "rb") as f:
        os.fsync(f.fileno())
    os.replace(partial, target)
    dir_fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the live SQLite database")
    parser.add_argument("target", type=Path, help="a new file, or a directory for a dated file")
    args = parser.parse_args(argv)
    if not args.source.exists():
        parser.error(f"{args.source} does not exist")
    target: Path = args.target
    if target.is_dir() or str(target).endswith(os.sep):
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        target = target / f"{args.source.stem}-{stamp}.sqlite3"
    try:
        counts = backup(args.source, target)
    except (RuntimeError, sqlite3.Error, FileExistsError) as exc:
        print(f"backup failed: {exc}", file=sys.stderr)
        return 1
    print(target)
    for table, n in sorted(counts.items()):
        print(f"  {table}: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
