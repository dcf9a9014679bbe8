"""scripts/backup_sqlite.py: an intact, consistent copy taken while a writer keeps committing."""

import importlib.util
import sqlite3
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "backup_sqlite.py"
spec = importlib.util.spec_from_file_location("backup_sqlite", SCRIPT)
assert spec and spec.loader
backup_sqlite = importlib.util.module_from_spec(spec)
spec.loader.exec_module(backup_sqlite)


def test_backup_while_writing(tmp_path: Path) -> None:
    source = tmp_path / "live.sqlite3"
    conn = sqlite3.connect(source, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    conn.execute("CREATE TABLE predictions (id INTEGER PRIMARY KEY, pad TEXT)")
    conn.execute("CREATE TABLE mirror (id INTEGER PRIMARY KEY)")
    conn.execute("BEGIN")
    conn.executemany("INSERT INTO predictions (pad) VALUES (?)", [("x" * 200,)] * 30_000)
    conn.executemany("INSERT INTO mirror DEFAULT VALUES", [()] * 30_000)
    conn.execute("COMMIT")
    # Each transaction writes one row to both tables: a consistent snapshot has equal counts.
    stop = threading.Event()
    started = threading.Event()

    def writer() -> None:
        w = sqlite3.connect(source, isolation_level=None, timeout=30)
        i = 0
        while not stop.is_set() and i < 20_000:
            w.execute("BEGIN IMMEDIATE")
            w.execute("INSERT INTO predictions (pad) VALUES (?)", ("x" * 200,))
            w.execute("INSERT INTO mirror DEFAULT VALUES")
            w.execute("COMMIT")
            i += 1
            if i == 50:
                started.set()
        w.close()

    thread = threading.Thread(target=writer)
    thread.start()
    assert started.wait(30)
    try:
        copies = [backup_sqlite.backup(source, tmp_path / f"copy{k}.sqlite3") for k in range(3)]
    finally:
        stop.set()
        thread.join(timeout=60)
    conn.close()
    for counts in copies:
        assert counts["predictions"] == counts["mirror"]
    assert copies[-1]["predictions"] > copies[0]["predictions"] > 30_000


def test_cli_names_a_dated_file(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    source = tmp_path / "study.sqlite3"
    sqlite3.connect(source).execute("CREATE TABLE t (x)").connection.close()
    out_dir = tmp_path / "backups"
    out_dir.mkdir()
    assert backup_sqlite.main([str(source), str(out_dir)]) == 0
    (made,) = out_dir.iterdir()
    assert made.name.startswith("study-") and made.suffix == ".sqlite3"
    assert "t: 0" in capsys.readouterr().out
