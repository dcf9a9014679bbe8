"""The experimenter's pages at the paper's study with 200 participants: what each page costs on
top of the analysis it shows, and the sessions list's exclusion column, lean rows against the
full Dataset.

    .venv/bin/python benchmarks/admin_pages.py                  # 200 participants, 3 runs
    .venv/bin/python benchmarks/admin_pages.py --participants 50 --runs 5 --cold-runs 2

The rows are benchmarks/analysis_time.py's (the server's own assignment, the paper's model
observer, RTs lognormal around 450 ms), in SQLite; the app is the real one (create_app, its
lifespan) driven in-process with the admin token. "cold" empties the analysis cache before each
run (the first request after new data), "warm" is a cache hit (every later request until the data
changes); a cold analysis computes the statistics' mixed models, tens of seconds at 200
participants, so it runs --cold-runs times (default 1). Medians of the runs; a shared 2-core
machine. Each row is printed as soon as it is measured.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.analysis_time import PAPER, populate, recorded_runtime  # noqa: E402
from server.admin import service, sessions, store  # noqa: E402
from server.admin.cache import AnalysisCache  # noqa: E402
from server.analysis import pipeline  # noqa: E402
from server.app import create_app  # noqa: E402
from server.db.engine import create_tables, make_engine, make_sessionmakers  # noqa: E402
from server.settings import Settings  # noqa: E402
from server.study.config import load_config  # noqa: E402
from server.study.runtime import solve_all  # noqa: E402

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

TOKEN = "bench-admin-token-0123456789"


def median(
    fn: Callable[[], Any], runs: int, before: Callable[[], None] | None = None
) -> list[float]:
    times = []
    for _ in range(runs):
        if before:
            before()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def row(name: str, times: list[float], base: float | None = None) -> str:
    m = statistics.median(times)
    ratio = f"{m / base:6.2f}" if base else "      "
    return f"{name:<58}{m:>9.3f}  {ratio}   {' '.join(f'{t:.3f}' for t in times)}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cold-runs", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    loaded = load_config(PAPER)
    solutions = solve_all(loaded)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.sqlite3'}"
        engine = make_engine(url)
        create_tables(engine)
        write, _ = make_sessionmakers(engine)
        runtime = recorded_runtime(write, loaded, solutions)
        n_pred = populate(url, runtime, args.participants, args.seed)
        engine.dispose()
        print(f"{args.participants} participants, {n_pred} predictions (paper.toml, SQLite)")
        settings = Settings(
            data_dir=Path(tmp) / "data",
            database_url=url,
            study_config=PAPER,
            admin_password="bench-admin-password-0123",
            admin_token=TOKEN,
            debug=True,
        )
        app = create_app(settings)
        bearer = {"Authorization": f"Bearer {TOKEN}"}
        with TestClient(app) as c:
            services = app.state.services

            def cold() -> None:
                services.analysis_cache = AnalysisCache()

            def get(path: str) -> Callable[[], None]:
                def fetch() -> None:
                    r = c.get(path, headers=bearer)
                    assert r.status_code == 200, (path, r.status_code, r.text[:200])

                return fetch

            sid = c.get("/api/admin/status.json", headers=bearer).json()["sessions"][0][
                "session_id"
            ]
            read = services.read_sessionmaker
            rt = services.runtime
            options = service.analysis_options(rt)

            def full_exclusions() -> dict[str, Any]:
                with read() as db:
                    dataset = store.load_dataset(db, rt.config_id, rt.content_hash, rt.config_text)
                return pipeline.exclusion_entries(
                    dataset, rt.config_id, rt.content_hash, options, rt.test_mazes
                )

            def lean_exclusions() -> dict[str, Any]:
                with read() as db:
                    return sessions.session_exclusions(db, rt)

            r, rc = args.runs, args.cold_runs
            print(f"{'request':<58}{'median s':>9}  {'ratio':>6}   runs (s)", flush=True)
            json_cold = median(get("/api/admin/analysis.json"), rc, cold)
            print(row("analysis.json, cold (the pipeline + statistics)", json_cold), flush=True)
            page_cold = median(get("/admin/analysis"), rc, cold)
            print(row("/admin/analysis, cold", page_cold, statistics.median(json_cold)), flush=True)
            json_warm = median(get("/api/admin/analysis.json"), r)
            base = statistics.median(json_warm)
            print(row("analysis.json, warm (cache hit): baseline", json_warm), flush=True)
            size = len(c.get("/admin/analysis", headers=bearer).content)
            page_warm = median(get("/admin/analysis"), r)
            print(row(f"/admin/analysis, warm ({size / 1e6:.2f} MB of HTML)", page_warm, base))
            svg = median(get("/api/admin/analysis/figures/heatmap_M6_mdp_s_error.svg"), r)
            print(row("one figure .svg, warm (M6 heatmap)", svg, base))
            csv = median(get("/api/admin/analysis/tables/heatmap_cells.csv"), r)
            print(row("one table .csv, warm (heatmap cells)", csv, base), flush=True)
            full = median(full_exclusions, r)
            print(row("exclusion rules over the full Dataset: baseline", full))
            lean = median(lean_exclusions, r)
            print(row("exclusion rules over the lean rows (sessions list)", lean,
                      statistics.median(full)))  # fmt: skip
            print(
                "  lean verdicts equal the full Dataset's:", full_exclusions() == lean_exclusions()
            )
            status = median(get("/api/admin/status.json"), r)
            print(row("status.json (the dashboard's data before this change)", status))
            base_status = statistics.median(status)
            rows_cold = median(get("/admin/sessions/rows"), r, cold)
            print(row("/admin/sessions/rows, cold (exclusions computed)", rows_cold, base_status))
            rows_warm = median(get("/admin/sessions/rows"), r)
            print(row("/admin/sessions/rows, warm (exclusions cached)", rows_warm, base_status))
            live = median(get("/admin/live"), r)
            print(row("/admin/live (the dashboard's refresh)", live, base_status))
            detail = median(get(f"/api/admin/sessions/{sid}.json"), r)
            print(row("/api/admin/sessions/{id}.json (the replay's data)", detail))
            person = median(get(f"/admin/sessions/{sid}"), r)
            print(row("/admin/sessions/{id} (the participant page)", person), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
