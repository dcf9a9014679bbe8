"""Key press to next prompt: how long the page takes, from a prediction's key press to the frame
that shows the robot's next position, now that the acknowledgement gates the move.

    .venv/bin/python benchmarks/prompt_latency.py [--duration 40] [--participants 200]

For each `study.reveal` ("after_prediction", the default, and "upfront", where the move follows
the delay alone) it starts `python -m server` on SQLite with paper.toml, then drives one real
headless Chromium participant pressing an arrow as soon as each prompt is shown: first on an idle
server, then while load.py's human-pace phase runs `--participants` other participants (every
1/2.5 s each, in a thread). The figure comes from what the page stored: for consecutive steps s,
s+1 of a maze, `onset_ts[s+1] - key_ts[s]` (both on the page's performance clock; the onset is the
rAF timestamp of the frame that painted the robot in its cell, docs/timing.md). The move delay
(300 ms) is its floor. Prints median and p99, and load.py's acknowledgement p50/p99 for the load.
Loopback only, bounded in time.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.load import Result, human_pace, make_participants  # noqa: E402
from tests.browser.driver import Driver  # noqa: E402
from tests.conftest import CHROMIUM_ARGS  # noqa: E402
from tests.faults.harness import LiveServer  # noqa: E402

PAPER = ROOT / "study_configs" / "paper.toml"


def config_for(reveal: str, tmp: Path) -> Path:
    text = PAPER.read_text(encoding="utf-8")
    text = text.replace('id = "paper-v2"', f'id = "paper-prompt-{reveal}"', 1)
    text = text.replace("[study]\n", f'[study]\nreveal = "{reveal}"\n', 1)
    path = tmp / f"paper-{reveal}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def gaps(server: LiveServer, pid: str) -> list[float]:
    import sqlite3

    conn = sqlite3.connect(server.sqlite_path)
    try:
        rows = conn.execute(
            "SELECT t.id, p.step, p.onset_ts, p.key_ts FROM predictions p"
            " JOIN trajectories t ON t.id = p.trajectory_id"
            " JOIN sessions s ON s.id = p.session_id"
            " JOIN participants pa ON pa.id = s.participant_id"
            " WHERE pa.external_id = ? ORDER BY t.id, p.step",
            (pid,),
        ).fetchall()
    finally:
        conn.close()
    out = []
    for (t1, s1, _o1, key), (t2, s2, onset, _k2) in zip(rows, rows[1:], strict=False):
        if t1 == t2 and s2 == s1 + 1:
            out.append(onset - key)
    return out


def drive(page: Any, server: LiveServer, pid: str, seconds: float) -> None:
    page.goto(f"{server.url}/?participant={pid}")
    driver = Driver(page)
    end = time.monotonic() + seconds
    while time.monotonic() < end and driver.step() != "complete":
        pass


def in_thread(make: Any, *args: Any) -> Any:
    """asyncio.run(make(*args)) in a thread: sync Playwright owns this thread's event loop."""
    out: list[Any] = []
    thread = threading.Thread(target=lambda: out.append(asyncio.run(make(*args))))
    thread.start()
    thread.join()
    return out[0]


def run_load(out: list[Result], port: int, people: list[Any], rate: float, seconds: float) -> None:
    """load.py's human-pace phase, in its own event loop (a thread beside the browser)."""
    out.append(asyncio.run(human_pace(port, people, rate, seconds, 1)))


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))] if ordered else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--participants", type=int, default=200)
    parser.add_argument("--rate", type=float, default=2.5)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    print(f"command: benchmarks/prompt_latency.py {' '.join(sys.argv[1:])}")
    with tempfile.TemporaryDirectory(prefix="pl-prompt-") as tmp_name, sync_playwright() as pw:
        tmp = Path(tmp_name)
        browser = pw.chromium.launch(
            executable_path="/usr/bin/chromium", args=list(CHROMIUM_ARGS), headless=True
        )
        for reveal in ("after_prediction", "upfront"):
            data = tmp / reveal
            data.mkdir()
            server = LiveServer(data, config=config_for(reveal, tmp))
            server.start(timeout=300)
            try:
                context = browser.new_context(viewport={"width": 1280, "height": 800})
                page = context.new_page()
                drive(page, server, f"idle-{reveal}", args.duration / 2)
                idle = gaps(server, f"idle-{reveal}")
                people = in_thread(make_participants, server.url, args.participants, "load")
                load: list[Result] = []
                thread = threading.Thread(
                    target=run_load, args=(load, server.port, people, args.rate, args.duration)
                )
                thread.start()
                time.sleep(1.0)
                drive(page, server, f"load-{reveal}", args.duration - 2)
                thread.join()
                loaded = gaps(server, f"load-{reveal}")
                context.close()
            finally:
                server.stop()
            acks = load[0]
            for label, values in (("idle", idle), (f"{args.participants} others", loaded)):
                print(
                    f"reveal={reveal:<16} {label:>13}: key -> next prompt median "
                    f"{statistics.median(values):.1f} ms, p99 {pct(values, 99):.1f} ms "
                    f"({len(values)} steps)"
                )
            print(
                f"{'':>31}load.py acknowledgements p50 {acks.pct(50):.1f} ms, "
                f"p99 {acks.pct(99):.1f} ms, {acks.rate:.0f}/s, errors {acks.errors}"
            )
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
