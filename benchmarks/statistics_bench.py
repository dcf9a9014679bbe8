"""Statistics and observer models on N simulated participants of the paper's study (in-process).

    .venv/bin/python benchmarks/statistics_bench.py                  # 200 participants, 3 runs
    .venv/bin/python benchmarks/statistics_bench.py --participants 50 --runs 5 --baseline-runs 1

Participants are lapsing psi observers (each its own lapse, 0.1-0.4, so that participants
differ) on trajectories sampled from the paper's three policies (tests/analysis/simulated.py).
Prints the median seconds of each part of `compute_statistics` and of `fit_observer_models`,
and, side by side, the log-RT mixed model with statsmodels' default gradient-based optimiser
(lbfgs) against the derivative-free one the module uses (LMM_METHOD), with the ratio and both
REML log-likelihoods (the higher is the better optimum).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import statsmodels.formula.api as smf  # noqa: E402

from server.analysis.bootstrap import bootstrap_table1  # noqa: E402
from server.analysis.long_table import (  # noqa: E402
    Design,
    counted_predictions,
    prediction_frame,
    unit_summaries,
)
from server.analysis.mixed_models import LMM_METHOD, mixed_log_rt, mixed_logistic  # noqa: E402
from server.analysis.model_agreement import human_vs_model, model_expectations  # noqa: E402
from server.analysis.observers import fit_observer_models  # noqa: E402
from server.analysis.statistics import rank_tests  # noqa: E402
from server.study.runtime import build_runtime  # noqa: E402
from tests.analysis.simulated import (  # noqa: E402
    CONDITIONS,
    paper_inputs,
    paper_study,
    psi_observer,
    simulate_rows,
)


def dataset(n: int, seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    for i in range(n):
        eps = float(rng.uniform(0.1, 0.4))
        rows += simulate_rows(psi_observer(eps), 1, seed=seed * 100_003 + i, prefix=f"b{i:04d}")
    return rows


def timed(fn: Callable[[], Any], runs: int) -> tuple[float, Any]:
    times, result = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline-runs", type=int, default=1, help="runs of the lbfgs baseline")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    loaded, solutions = paper_study()
    runtime = build_runtime(loaded, solutions, 0)
    mazes = tuple(runtime.test_mazes)
    starts = {m: runtime.grids[m].start for m in mazes}
    design = Design("within", CONDITIONS, mazes=mazes)
    t0 = time.perf_counter()
    rows = dataset(args.participants, args.seed)
    print(
        f"{args.participants} participants, {len(rows)} predictions "
        f"(generated in {time.perf_counter() - t0:.1f} s); medians of {args.runs} runs"
    )
    frame = prediction_frame(rows)
    counted = counted_predictions(frame)
    expectations = model_expectations(runtime, CONDITIONS, mazes, starts)
    inputs = paper_inputs()
    parts: dict[str, Callable[[], Any]] = {
        "prediction_frame": lambda: prediction_frame(rows),
        "rank tests (Friedman, Wilcoxon; overall + 7 mazes)": lambda: rank_tests(
            unit_summaries(frame), design, mazes, lambda _: None
        ),
        "mixed logistic (BinomialBayesMixedGLM.fit_map)": lambda: mixed_logistic(
            counted, CONDITIONS
        ),
        f"mixed log RT (MixedLM, {'+'.join(LMM_METHOD)})": lambda: mixed_log_rt(
            counted, CONDITIONS
        ),
        "human vs model (Spearman)": lambda: human_vs_model(frame, expectations, design),
        "bootstrap CIs (BCa, 9999 resamples, 24 rows x 2)": lambda: bootstrap_table1(frame, design),
        "observer models (4 models, pooled + conditions + participants)": lambda: (
            fit_observer_models(rows, inputs, conditions=CONDITIONS)
        ),
    }
    total = 0.0
    results: dict[str, Any] = {}
    for name, fn in parts.items():
        seconds, results[name] = timed(fn, args.runs)
        total += seconds
        print(f"  {name:<66} {seconds:8.2f} s")
    print(f"  {'sum':<66} {total:8.2f} s")

    # The baseline: the same LMM with statsmodels' default optimiser.
    df = pd.DataFrame(
        {
            "participant": counted["session_id"],
            "maze": counted["maze"],
            "condition": pd.Categorical(counted["condition"], categories=list(CONDITIONS)),
            "log_rt": np.log(counted["rt_ms"]),
            "group": 1,
        }
    )
    vc = {"maze": "0 + C(maze)", "participant": "0 + C(participant)"}

    def fit(method: list[str]) -> Any:
        model = smf.mixedlm(
            "log_rt ~ condition",
            df,
            groups="group",
            re_formula="0",
            vc_formula=vc,
            use_sparse=True,
        )
        return model.fit(reml=True, method=method)

    ours, ours_fit = timed(lambda: fit(list(LMM_METHOD)), args.baseline_runs)
    base, base_fit = timed(lambda: fit(["lbfgs"]), args.baseline_runs)
    print(
        f"log-RT LMM alone, medians of {args.baseline_runs}: lbfgs {base:.2f} s "
        f"(REML loglik {base_fit.llf:.3f}), {'+'.join(LMM_METHOD)} {ours:.2f} s "
        f"(REML loglik {ours_fit.llf:.3f}); ratio lbfgs / ours = {base / ours:.2f}"
    )
    obs = results["observer models (4 models, pooled + conditions + participants)"]
    print("observer models, best by AIC:", json.dumps(obs["best_counts"]["aic"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
