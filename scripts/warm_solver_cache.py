"""Compile the solver's numba kernels into their on-disk cache by solving the paper's study once.

Run by `make setup`, so that the first `make run` starts in about a second instead of spending
11-17 s compiling (numba caches next to the sources, in solver/__pycache__/).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.study.config import load_config  # noqa: E402
from server.study.runtime import solve_all  # noqa: E402


def main() -> int:
    t0 = time.perf_counter()
    solutions = solve_all(load_config(ROOT / "study_configs" / "paper.toml"))
    print(f"solver cache warm: {len(solutions)} policies in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
