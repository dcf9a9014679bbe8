"""The mixed logistic regression's iteration cap (server/analysis/mixed_models.py MAP_MAX_ITER),
side by side with the uncapped fit (statsmodels' BFGS default, 200 iterations per parameter), on
simulated prediction data of the paper's shape: N participants x 3 conditions x 7 mazes x 28
predictions, logit = condition + maze + participant, the participant intercepts' SD given.

    .venv/bin/python benchmarks/mixed_fit_cap.py                     # N = 200, SD 0 and 0.5, 3 runs
    .venv/bin/python benchmarks/mixed_fit_cap.py --participants 100 --runs 1

SD 0 is the case the cap is for (identical observers, as the simulated participants are): the
participant intercept collapses and is dropped. SD 0.5 is people who differ: the fit finds its
mode within the cap and the two columns must agree. Each row prints the median seconds, the
outcome (random intercepts kept, dropped, converged) and the largest coefficient difference
between the two fits. Medians of the runs; a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.analysis import mixed_models  # noqa: E402

CONDITIONS = ["mdp_s", "mdp_b", "pred_action"]
LOGIT = {"mdp_s": 0.8, "mdp_b": 0.3, "pred_action": 1.2}


def predictions(n: int, sd: float, seed: int = 0, per_maze: int = 28) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    frames = []
    for p in range(n):
        u = rng.normal(0, sd) if sd else 0.0
        for c in CONDITIONS:
            for m in range(7):
                eta = LOGIT[c] + u + 0.2 * (m - 3)
                correct = rng.random(per_maze) < 1 / (1 + np.exp(-eta))
                frames.append(
                    pd.DataFrame(
                        {
                            "session_id": f"s{p}",
                            "maze": f"M{m + 1}",
                            "condition": c,
                            "correct": correct,
                            "rt_ms": 450.0,
                        }  # fmt: skip
                    )
                )
    return pd.concat(frames, ignore_index=True)


def fit(df: pd.DataFrame, cap: int | None) -> tuple[float, dict[str, Any]]:
    mixed_models.MAP_MAX_ITER = cap
    t0 = time.perf_counter()
    out = mixed_models.mixed_logistic(df, CONDITIONS)
    return time.perf_counter() - t0, out


def outcome(out: dict[str, Any]) -> str:
    if out.get("error"):
        return f"error: {out['error']}"
    dropped = ",".join(out["dropped_random_intercepts"]) or "none"
    return f"kept {','.join(out['random_intercepts'])}; dropped {dropped}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    capped = mixed_models.MAP_MAX_ITER
    uncapped = None  # scipy's BFGS default, 200 x the parameters: the fit before the cap
    print(f"{args.participants} participants, medians of {args.runs} runs; s")
    for sd in (0.0, 0.5):
        df = predictions(args.participants, sd)
        times: dict[int | None, list[float]] = {capped: [], uncapped: []}
        outs: dict[int | None, dict[str, Any]] = {}
        for _ in range(args.runs):
            for cap in (capped, uncapped):  # alternating, so both see the same load
                seconds, outs[cap] = fit(df, cap)
                times[cap].append(seconds)
        a, b = outs[capped], outs[uncapped]
        diff = max(
            (abs(x["estimate"] - y["estimate"])
             for x, y in zip(a["coefficients"], b["coefficients"], strict=True)),
            default=float("nan"),
        )  # fmt: skip
        t_cap, t_free = statistics.median(times[capped]), statistics.median(times[uncapped])
        print(f"SD {sd}: capped at {capped} {t_cap:7.1f} s  [{outcome(a)}]")
        print(f"        uncapped      {t_free:7.1f} s  [{outcome(b)}]")
        print(f"        ratio capped/uncapped {t_cap / t_free:.3f}; max |coefficient "
              f"difference| {diff:.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
