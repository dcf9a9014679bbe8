"""The studies API's preview (GET /api/admin/studies/{slug}/preview.json) of the paper's study:
every maze x condition solved, side by side with what it is built on, the startup's solve_all.

    .venv/bin/python benchmarks/preview_time.py              # medians of 5
    .venv/bin/python benchmarks/preview_time.py --runs 9 --config study_configs/short.toml
    .venv/bin/python benchmarks/preview_time.py --side 200   # the large maze as a job (default)

"warm": in one process whose solver kernels are compiled (numba's cache in .cache/ loaded) and
which solved once before; every run solves again (the preview keeps no result). "cold": a new
Python process each run, from the first import to the preview's dict: imports, the kernels read
from numba's cache (scripts/warm_solver_cache.py fills it), the solve. The route row is the real
app (create_app, its lifespan, SQLite) driven in-process with the admin token: the stored text
read, validated, solved and sent as JSON. Medians of the runs; a shared 2-core machine.

The large maze: short.toml with its maze S1 replaced by a generated SIDE x SIDE layout
(benchmarks/maze_families.py `random_rooms`, seed 0: 30% independent walls cut to the largest open
component, 20% of the floor slippery, the goal the open cell nearest the bottom right, the start
the one nearest the top left), under the short study's conditions (mdp_s, mdp_b x 4 orderings,
pred_action: 6 pairs on S1, 13 in all). Its row is a solve job through the real routes: POST
/api/admin/studies/{slug}/solve, then GET /api/admin/jobs/{job} every 20 ms until done (each run
under a new title, so a new text and a new job), each run beside preview() of the same layout
in-process (the baseline, alternating with the job so that both see the same load). Then a
participant's predictions against a real uvicorn: their latency idle, and while such jobs run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.maze_families import random_rooms  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import ROOT, Settings  # noqa: E402
from server.study.config import load_config  # noqa: E402
from server.study.preview import preview  # noqa: E402
from server.study.runtime import solve_all  # noqa: E402

PAPER = ROOT / "study_configs" / "paper.toml"
SHORT = ROOT / "study_configs" / "short.toml"
TOKEN = "benchmark-token-7f3a9c1e"
ACTIVE = ("queued", "running")

COLD = """
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from server.study.config import load_config
from server.study.{module} import {name}
{name}(load_config({config!r}))
print(time.perf_counter() - t0)
"""


def median_ms(fn: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000


def cold_ms(module: str, name: str, config: Path, runs: int) -> float:
    code = COLD.format(root=str(ROOT), module=module, name=name, config=str(config))
    times = []
    for _ in range(runs):
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
        )
        times.append(float(out.stdout.strip().splitlines()[-1]))
    return statistics.median(times) * 1000


def route_ms(config: Path, runs: int) -> tuple[float, int]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    text = config.read_text(encoding="utf-8")
    slug = load_config(config).config_id + "-preview"
    text = text.replace(f'id = "{load_config(config).config_id}"', f'id = "{slug}"', 1)
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            data_dir=Path(tmp),
            database_url=f"sqlite:///{Path(tmp) / 'preview.sqlite3'}",
            study_config=config,
            admin_password="benchmark-password-1b2c",
            admin_token=TOKEN,
            debug=True,
        )
        headers = {"Authorization": f"Bearer {TOKEN}"}
        with TestClient(create_app(settings)) as c:
            r = c.post("/api/admin/studies", headers=headers, json={"config_toml": text})
            assert r.status_code == 201, r.text
            url = f"/api/admin/studies/{slug}/preview.json"

            def get() -> int:
                r = c.get(url, headers=headers)
                assert r.status_code == 200, r.text
                return len(r.content)

            size = get()  # the first request of this app
            return median_ms(get, runs), size


def large_layout(side: int) -> str:
    """The generated SIDE x SIDE maze (see the module's docstring) as a layout string."""
    maze = random_rooms(side, np.random.default_rng(0))
    grid = np.where(maze.open, np.where(maze.slippery, "~", "."), "#")
    grid[maze.goal] = "G"
    cells = np.flatnonzero(maze.open & ~maze.goal)
    r, c = np.unravel_index(cells, maze.open.shape)
    grid.flat[cells[np.argmin(r + c)]] = "S"
    return "\n".join("".join(row) for row in grid)


def large_text(side: int, run: int) -> str:
    text = SHORT.read_text(encoding="utf-8")
    start = text.index("[mazes.S1]")
    a = text.index('"""', start) + 3
    b = text.index('"""', a)
    text = text[:a] + "\n" + large_layout(side) + "\n" + text[b:]
    text = text.replace('id = "short-v1"', f'id = "large-{side}-r{run}"', 1)
    return text.replace('title = "Predict', f'title = "Run {run}: predict', 1)


def large_job(side: int, runs: int) -> tuple[float, float, list[int], int]:
    """(median s from POST to done, median preview() s of the text, progress updates seen per
    run, result bytes) of the generated maze solved as a job; prints where the time went."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    from server.study.config import load_config_text

    loaded = load_config_text(large_text(side, 0), "large.toml")
    preview(loaded)  # the first solve of this size (numpy's and the kernels' first calls)
    directs: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            data_dir=Path(tmp),
            database_url=f"sqlite:///{Path(tmp) / 'jobs.sqlite3'}",
            study_config=SHORT,
            admin_password="benchmark-password-1b2c",
            admin_token=TOKEN,
            debug=True,
        )
        headers = {"Authorization": f"Bearer {TOKEN}"}
        times: list[float] = []
        posts: list[float] = []
        threads: list[float] = []
        updates: list[int] = []
        size = 0
        with TestClient(create_app(settings)) as c:
            for run in range(1, runs + 1):
                # The baseline and the job alternate, so that both see the same machine load.
                directs.append(median_ms(lambda: preview(loaded), 1) / 1000)
                r = c.post("/api/admin/studies", headers=headers,
                           json={"config_toml": large_text(side, run)})  # fmt: skip
                assert r.status_code == 201, r.text
                slug = r.json()["slug"]
                t0 = time.perf_counter()
                r = c.post(f"/api/admin/studies/{slug}/solve", headers=headers)
                posts.append(time.perf_counter() - t0)
                assert r.status_code == 202, r.text
                seen: set[tuple[float, str]] = set()
                while True:
                    body = c.get(f"/api/admin/jobs/{r.json()['job']}", headers=headers).json()
                    if body["status"] in ("done", "failed"):
                        break
                    seen.add((body["progress"], body["message"]))
                    time.sleep(0.02)
                times.append(time.perf_counter() - t0)
                assert body["status"] == "done", body
                # "done: 13 (maze, condition) pairs solved in 1.2 s": the thread's solve + JSON
                threads.append(float(body["message"].rsplit(" in ", 1)[1].removesuffix(" s")))
                updates.append(len(seen))
                result = c.get(body["result"], headers=headers)
                size = len(result.content)
                assert json.loads(result.content)["mazes"]["S1"]["layout"][0] == "#" * side
    post, thread = statistics.median(posts), statistics.median(threads)
    print(f"  POST (the text read, parsed and sized): median {post:.2f} s; in the job's thread")
    print(f"  (solve + JSON): median {thread:.2f} s")
    return statistics.median(times), statistics.median(directs), updates, size


def _prediction(trial: dict[str, Any], step: int) -> dict[str, Any]:
    return {
        "client_id": str(uuid.uuid4()), "block": trial["block"],
        "maze_position": trial["maze_position"], "step": step, "key": "up", "rt_ms": 500.0,
        "onset_ts": 1000.0, "key_ts": 1500.0, "time_origin": 1.7e12, "early_presses": 0,
    }  # fmt: skip


def prediction_latency(side: int, runs: int) -> tuple[list[float], list[float]]:
    """(ms of each prediction while idle, ms of each while a SIDE x SIDE job runs): participants
    pressing one at a time, 50 ms apart, against a real uvicorn (in a thread, SQLite), the jobs
    started and polled (every 50 ms) through the same server."""
    import socket
    import threading

    import httpx
    import uvicorn

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            data_dir=Path(tmp),
            database_url=f"sqlite:///{Path(tmp) / 'latency.sqlite3'}",
            study_config=SHORT,
            admin_password="benchmark-password-1b2c",
            admin_token=TOKEN,
            debug=True,
            entry_rate="100000/minute",
        )
        server = uvicorn.Server(
            uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="error")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while not server.started:
            time.sleep(0.05)
        base = f"http://127.0.0.1:{port}"
        steps: list[tuple[httpx.Client, dict[str, Any], int]] = []
        clients: list[httpx.Client] = []

        def press() -> float:
            if not steps:  # a new participant once the last one answered every step
                p = httpx.Client(base_url=base, timeout=60)
                clients.append(p)
                p.get("/", params={"participant": f"latency-{len(clients)}"})
                p.post("/api/consent", json={})
                trials = p.get("/api/session").json()["trials"]
                steps.extend((p, t, i) for t in trials for i in range(t["steps"]))
            p, trial, step = steps.pop(0)
            t0 = time.perf_counter()
            r = p.post("/api/predictions", json=_prediction(trial, step))
            assert r.status_code == 200, r.text
            return (time.perf_counter() - t0) * 1000

        try:
            with httpx.Client(base_url=base, headers=headers, timeout=60) as admin:
                idle = []
                for _ in range(20 * runs):
                    idle.append(press())
                    time.sleep(0.05)
                busy = []
                for run in range(1, runs + 1):
                    text = large_text(side, 100 + run)
                    slug = admin.post("/api/admin/studies", json={"config_toml": text}).json()
                    job = admin.post(f"/api/admin/studies/{slug['slug']}/solve").json()["job"]
                    while admin.get(f"/api/admin/jobs/{job}").json()["status"] in ACTIVE:
                        busy.append(press())
                        time.sleep(0.05)
        finally:
            for p in clients:
                p.close()
            server.should_exit = True
            thread.join(30)
    return idle, busy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, default=PAPER)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--side", type=int, default=200, help="the large maze's side (0: skip it)")
    args = ap.parse_args()
    loaded = load_config(args.config)
    n = len(solve_all(loaded))  # compiles / loads the kernels: every later run is warm
    print(f"{args.config.name}: {n} (maze, condition) pairs; medians of {args.runs} runs")
    print(f"{'':34} {'warm ms':>9} {'cold ms':>9}")
    base_warm = median_ms(lambda: solve_all(loaded), args.runs)
    base_cold = cold_ms("runtime", "solve_all", args.config, args.runs)
    print(f"{'solve_all (startup, the baseline)':34} {base_warm:9.0f} {base_cold:9.0f}", flush=True)
    warm = median_ms(lambda: preview(loaded), args.runs)
    cold = cold_ms("preview", "preview", args.config, args.runs)
    print(f"{'preview() (the service)':34} {warm:9.0f} {cold:9.0f}", flush=True)
    route, size = route_ms(args.config, args.runs)
    print(f"{'GET preview.json (the route)':34} {route:9.0f} {'':>9}   {size / 1024:.0f} KiB")
    print(f"ratio preview/solve_all warm: {warm / base_warm:.2f}; route/solve_all: "
          f"{route / base_warm:.2f}")  # fmt: skip
    if args.side:
        job_s, direct_s, updates, size = large_job(args.side, args.runs)
        print(f"\n{args.side} x {args.side} maze (13 pairs), medians of {args.runs} runs:")
        print(f"{'preview() in-process (the baseline)':38} {direct_s:7.2f} s")
        print(f"{'solve job, POST to done (polled/20 ms)':38} {job_s:7.2f} s   "
              f"{size / 1e6:.1f} MB result")  # fmt: skip
        print(f"ratio job/preview: {job_s / direct_s:.2f}; distinct progress bodies seen per "
              f"run: {updates}")  # fmt: skip
        idle, busy = prediction_latency(args.side, args.runs)
        for name, ms in (("idle", idle), (f"during {args.side}x{args.side} jobs", busy)):
            p95, mid = statistics.quantiles(ms, n=100)[94], statistics.median(ms)
            print(f"POST /api/predictions {name:20} n={len(ms):4}  median {mid:6.1f} ms"
                  f"  p95 {p95:6.1f} ms  max {max(ms):6.1f} ms")  # fmt: skip


if __name__ == "__main__":
    main()
