"""Precompute time of the three example studies, side by side with the paper's.

    .venv/bin/python benchmarks/precompute_bench.py             # 9 warm runs, 3 fresh processes
    .venv/bin/python benchmarks/precompute_bench.py --quick     # 3 warm runs, 1 fresh process

What the server does at startup before it answers (server/app.py `startup`, without the
database): the config read and validated (`load_config`), every (maze, condition key) solved
(`solve_all`: one `solve_conditions` per test grid plus the practice), and the frozen runtime
built (`build_runtime`: for firefighter grids the model's numbers over the trial's moves). Two
figures per config:

- warm: the median of several runs in one process whose numba kernels are already compiled
  (the first run is discarded), and its ratio to paper.toml's, run by run (interleaved, so load
  on this shared machine hits every config alike);
- fresh process: a new `python` running the same steps once, imports and numba's cached kernels
  included: what a researcher waits for at `python -m server`.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.study.config import load_config  # noqa: E402
from server.study.runtime import build_runtime, solve_all  # noqa: E402

CONFIGS = ("paper", "firefighter", "oriented")
FRESH = """
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from server.study.config import load_config
from server.study.runtime import build_runtime, solve_all
loaded = load_config({path!r})
build_runtime(loaded, solve_all(loaded), 1)
print(time.perf_counter() - t0)
"""


def precompute(path: Path) -> tuple[float, int]:
    """Seconds for load_config + solve_all + build_runtime, and the number of solutions."""
    t = time.perf_counter()
    loaded = load_config(path)
    solutions = solve_all(loaded)
    build_runtime(loaded, solutions, 1)
    return time.perf_counter() - t, len(solutions)


def fresh(path: Path) -> float:
    code = FRESH.format(root=str(ROOT), path=str(path))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=600
    )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 warm runs and 1 fresh process each")
    args = ap.parse_args()
    warm_runs, fresh_runs = (3, 1) if args.quick else (9, 3)
    paths = {name: ROOT / "study_configs" / f"{name}.toml" for name in CONFIGS}
    sizes = {}
    for name, path in paths.items():  # compile the kernels, fill the caches: not measured
        _, sizes[name] = precompute(path)
    warm: dict[str, list[float]] = {name: [] for name in CONFIGS}
    for _ in range(warm_runs):  # interleaved: the machine's load hits every config alike
        for name, path in paths.items():
            warm[name].append(precompute(path)[0])
    cold: dict[str, list[float]] = {name: [] for name in CONFIGS}
    for _ in range(fresh_runs):
        for name, path in paths.items():
            cold[name].append(fresh(path))
    print(f"warm: median of {warm_runs} runs in one process; fresh: median of {fresh_runs}")
    print(
        f"{'config':<12} {'solutions':>9} {'warm ms':>9} {'min ms':>8} {'max ms':>8}"
        f" {'x paper':>8} {'fresh s':>8}"
    )
    for name in CONFIGS:
        ratios = [a / b for a, b in zip(warm[name], warm["paper"], strict=True)]
        print(
            f"{name:<12} {sizes[name]:>9} {statistics.median(warm[name]) * 1e3:>9.1f}"
            f" {min(warm[name]) * 1e3:>8.1f} {max(warm[name]) * 1e3:>8.1f}"
            f" {statistics.median(ratios):>8.2f} {statistics.median(cold[name]):>8.2f}"
        )


if __name__ == "__main__":
    main()
