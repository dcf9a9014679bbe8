"""How long a solve job's `done` write holds SQLite's one write lock (the time a participant's
write may wait behind it): the 200 x 200 maze's result stored as gzip (what the server does,
`job_store.finish`), side by side with the same body stored as text (what it did before).

    .venv/bin/python benchmarks/job_result_write.py              # 7 runs, each on a fresh file
    .venv/bin/python benchmarks/job_result_write.py --runs 11

Each run makes a new SQLite database with the app's schema and pragmas (WAL, synchronous=FULL),
a running job in it, and times the UPDATE + COMMIT (the write lock is held from the UPDATE to
the end of the commit's fsync); then the same on the same, now warm, file. The two forms
alternate. The gzip compression itself runs before, outside the lock, and is timed apart.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from sqlalchemy import update

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.preview_time import large_text  # noqa: E402
from server.db import engine as dbengine  # noqa: E402
from server.db.models import SolveJob  # noqa: E402
from server.study import job_store  # noqa: E402
from server.study.config import load_config_text  # noqa: E402
from server.study.jobs import preview_json  # noqa: E402
from server.study.preview import preview  # noqa: E402


def held_ms(folder: Path, name: str, values: dict[str, object]) -> tuple[float, float]:
    """(ms on a fresh file, ms on the same file again) of one done write."""
    engine = dbengine.make_engine(f"sqlite:///{folder / name}.sqlite3")
    dbengine.create_tables(engine)
    writes, _ = dbengine.make_sessionmakers(engine)
    out = []
    for job_id in ("fresh", "warm"):
        with writes() as db:
            db.add(SolveJob(id=job_id, slug="s", content_hash="0" * 64, solver_version="v",
                            status="running", owner="o", heartbeat=time.time()))  # fmt: skip
            db.commit()
            t0 = time.perf_counter()
            db.execute(update(SolveJob).where(SolveJob.id == job_id).values(**values))
            db.commit()
            out.append((time.perf_counter() - t0) * 1000)
    engine.dispose()
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    body = preview_json(preview(load_config_text(large_text(200, 0), "large.toml")))
    packs = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        packed = job_store.pack(body)
        packs.append((time.perf_counter() - t0) * 1000)
    print(f"result {len(body) / 1e6:.2f} MB of JSON, {len(packed) / 1e6:.2f} MB as gzip "
          f"(level 1: {statistics.median(packs):.0f} ms, before the write)")  # fmt: skip
    forms = {"text (before)": {"result": body}, "gzip (now)": {"result_gz": packed}}
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in forms}
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            for i, (name, values) in enumerate(forms.items()):
                times[name].append(held_ms(Path(tmp), f"r{run}-{i}", values))
    print(f"write lock held, ms (medians of {args.runs} runs; max in brackets):")
    medians = {}
    for name, pairs in times.items():
        fresh, warm = [p[0] for p in pairs], [p[1] for p in pairs]
        medians[name] = (statistics.median(fresh), statistics.median(warm))
        print(f"  {name:14} fresh file {medians[name][0]:7.1f} [{max(fresh):6.1f}]   "
              f"warm file {medians[name][1]:7.1f} [{max(warm):6.1f}]")  # fmt: skip
    (bf, bw), (af, aw) = medians["text (before)"], medians["gzip (now)"]
    print(f"ratio gzip/text: fresh {af / bf:.2f}, warm {aw / bw:.2f}")


if __name__ == "__main__":
    main()
