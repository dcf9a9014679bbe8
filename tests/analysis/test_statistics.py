"""server.analysis.statistics against scipy and statsmodels called here, on the predictions CSV
as the export writes it (read back with pandas), never on the module's own intermediates."""

from __future__ import annotations

import json
import warnings
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import statsmodels.formula.api as smf
from scipy import stats
from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM
from statsmodels.stats.multitest import multipletests
from statsmodels.tools.sm_exceptions import ConvergenceWarning

from server.analysis.mixed_models import mixed_log_rt
from server.analysis.paper import AnalysisOptions, StepRow, TrajectoryRow, table1
from server.analysis.statistics import (
    Design,
    compute_statistics,
    model_expectations,
    prediction_frame,
)
from server.study.runtime import build_runtime
from tests.analysis.longtable import CONDITIONS, MAZES, expectations, make_rows, write_csv
from tests.analysis.simulated import paper_study

SEED = 7
RESAMPLES = 2000  # enough for the checks; the default is 9999


def close(a: Any, b: Any, rel: float = 1e-9) -> bool:
    return a == pytest.approx(float(b), rel=rel, abs=1e-12)


@pytest.fixture(scope="module")
def within_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_csv(make_rows("within"), tmp_path_factory.mktemp("within") / "predictions.csv")


@pytest.fixture(scope="module")
def between_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("between") / "predictions.csv"
    return write_csv(make_rows("between", n=30), path)


def run(path: Path, kind: str, **kw: Any) -> dict[str, Any]:
    design = Design(kind, CONDITIONS, {"mdp_s": "MDP-s"}, MAZES)
    kw.setdefault("n_resamples", RESAMPLES)
    return compute_statistics(pd.read_csv(path), design, expectations(), seed=SEED, **kw)


@pytest.fixture(scope="module")
def within(within_csv: Path) -> dict[str, Any]:
    return run(within_csv, "within")


@pytest.fixture(scope="module")
def between(between_csv: Path) -> dict[str, Any]:
    return run(between_csv, "between", mixed_models=False)


def counted(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path)
    df = df[(df["phase"] == "test") & (df["step"] != 0)].copy()
    df["wrong"] = ~df["correct"].astype(bool)
    return df


def errors_wide(path: Path, maze: str | None = None) -> pd.DataFrame:
    """sessions x conditions: errors over counted steps (all mazes, or one)."""
    df = counted(path)
    if maze is not None:
        df = df[df["maze"] == maze]
    return df.groupby(["session_id", "policy"])["wrong"].sum().unstack()[list(CONDITIONS)]


# ---- within-subject ------------------------------------------------------------------------


def check_friedman(got: dict[str, Any], wide: pd.DataFrame) -> None:
    res = stats.friedmanchisquare(*(wide[c].to_numpy(float) for c in CONDITIONS))
    n, k = wide.shape
    assert got["n"] == n == 14
    assert close(got["statistic"], res.statistic) and close(got["p"], res.pvalue)
    assert close(got["kendall_w"], res.statistic / (n * (k - 1)))


def check_wilcoxon(got: list[dict[str, Any]], wide: pd.DataFrame) -> None:
    pairs = list(combinations(CONDITIONS, 2))
    assert [(r["a"], r["b"]) for r in got] == pairs
    ps = []
    for row, (a, b) in zip(got, pairs, strict=True):
        x, y = wide[a].to_numpy(float), wide[b].to_numpy(float)
        res = stats.wilcoxon(x, y)
        ps.append(res.pvalue)
        assert row["n"] == len(x)
        assert close(row["statistic"], res.statistic) and close(row["p"], res.pvalue)
        # Rank-biserial from scipy's one-sided statistic (R+) and the rank total of the
        # nonzero differences: r = (R+ - R-) / (R+ + R-).
        nonzero = int(np.count_nonzero(x - y))
        total = nonzero * (nonzero + 1) / 2
        r_plus = stats.wilcoxon(x, y, alternative="greater").statistic
        assert close(row["effect_size"], (2 * r_plus - total) / total)
    holm = multipletests(ps, method="holm")[1]
    for row, q in zip(got, holm, strict=True):
        assert close(row["p_holm"], q)


def test_friedman_overall_and_per_maze(within: dict[str, Any], within_csv: Path) -> None:
    check_friedman(within["overall"]["friedman"], errors_wide(within_csv))
    for maze in MAZES:
        check_friedman(within["mazes"][maze]["friedman"], errors_wide(within_csv, maze))
    # The data were made with a real condition effect: the test finds it.
    assert within["overall"]["friedman"]["p"] < 0.05


def test_wilcoxon_holm_rank_biserial(within: dict[str, Any], within_csv: Path) -> None:
    check_wilcoxon(within["overall"]["pairwise"], errors_wide(within_csv))
    for maze in MAZES:
        check_wilcoxon(within["mazes"][maze]["pairwise"], errors_wide(within_csv, maze))


def test_json_ready(within: dict[str, Any], between: dict[str, Any]) -> None:
    # Plain Python numbers only (json refuses numpy's), no NaN or infinity anywhere.
    json.dumps(within, allow_nan=False)
    json.dumps(between, allow_nan=False)
    assert within["conditions"][0] == {"name": "mdp_s", "label": "MDP-s"}
    assert within["warnings"] == [w for w in within["warnings"] if isinstance(w, str)]


def test_model_expectations_from_the_runtime() -> None:
    loaded, solutions = paper_study()
    runtime = build_runtime(loaded, solutions, 0)
    starts = {m: runtime.grids[m].start for m in ("M1", "M7")}
    got = model_expectations(runtime, [*CONDITIONS, "pred_state"], ["M1", "M7"], starts)
    assert set(got) == set(CONDITIONS)  # pred_state is not solved in this study: left out
    for c in CONDITIONS:
        for m in ("M1", "M7"):
            e = got[c][m]
            assert e["err_p"] == runtime.model_err_p(m, c)
            assert e["cell_error"] == runtime.model_cell_error(m, c)
            assert e["err_p_counted"] == pytest.approx(e["err_p"] - e["cell_error"][starts[m]])
    assert got["mdp_s"]["M1"]["err_p"] == pytest.approx(2.90625)  # Table 1: 2.91


def test_pairwise_keys_are_the_contract(within: dict[str, Any]) -> None:
    keys = {"a", "b", "n", "statistic", "p", "p_holm", "effect_size"}
    for row in within["overall"]["pairwise"]:
        assert set(row) == keys
    assert {"n", "statistic", "p"} <= set(within["mazes"]["A1"]["friedman"])


# ---- between-subject -----------------------------------------------------------------------


def test_kruskal_mann_whitney(between: dict[str, Any], between_csv: Path) -> None:
    for maze in (None, *MAZES):
        df = counted(between_csv)
        if maze is not None:
            df = df[df["maze"] == maze]
        per = df.groupby(["session_id", "policy"])["wrong"].sum().reset_index()
        groups = {c: per.loc[per["policy"] == c, "wrong"].to_numpy(float) for c in CONDITIONS}
        got = between["overall" if maze is None else "mazes"]
        got = got if maze is None else got[maze]
        h = stats.kruskal(*groups.values())
        n = sum(len(g) for g in groups.values())
        assert got["kruskal"]["n"] == n == 30
        assert close(got["kruskal"]["statistic"], h.statistic)
        assert close(got["kruskal"]["p"], h.pvalue)
        assert close(got["kruskal"]["epsilon_squared"], h.statistic / (n - 1))
        ps = []
        for row, (a, b) in zip(got["pairwise"], combinations(CONDITIONS, 2), strict=True):
            x, y = groups[a], groups[b]
            u = stats.mannwhitneyu(x, y, alternative="two-sided")
            ps.append(u.pvalue)
            assert (row["a"], row["b"], row["n"]) == (a, b, len(x) + len(y))
            assert close(row["statistic"], u.statistic) and close(row["p"], u.pvalue)
            # Glass's rank-biserial from the mean ranks: 2 (mean rank a - mean rank b) / n.
            ranks = stats.rankdata(np.concatenate([x, y]))
            glass = 2 * (ranks[: len(x)].mean() - ranks[len(x) :].mean()) / (len(x) + len(y))
            assert close(row["effect_size"], glass)
        for row, q in zip(got["pairwise"], multipletests(ps, method="holm")[1], strict=True):
            assert close(row["p_holm"], q)


def test_between_refuses_a_session_with_two_conditions(within_csv: Path) -> None:
    out = run(within_csv, "between", mixed_models=False)
    assert "has 3 conditions" in out["overall"]["error"]


# ---- human against model -------------------------------------------------------------------


def test_spearman_cells_and_mazes(within: dict[str, Any], within_csv: Path) -> None:
    df = counted(within_csv)
    model = expectations()
    got = within["human_vs_model"]
    assert got["err_p"] == "err_p_counted"
    for c in CONDITIONS:
        rates = df[df["policy"] == c].groupby(["maze", "cell"])["wrong"].mean()
        human = rates.to_numpy(float)
        expected = [model[c][m]["cell_error"][cell] for m, cell in rates.index]
        res = stats.spearmanr(human, expected)
        assert got["cells"][c]["n"] == len(human)
        assert close(got["cells"][c]["statistic"], res.statistic)
        assert close(got["cells"][c]["p"], res.pvalue)
        # The humans of these data follow the model's per-cell difficulty.
        assert got["cells"][c]["statistic"] > 0.3
        err_h = df[df["policy"] == c].groupby(["maze", "session_id"])["wrong"].sum()
        mean_h = err_h.groupby(level=0).mean()
        res = stats.spearmanr(
            mean_h.to_numpy(), [model[c][m]["err_p_counted"] for m in mean_h.index]
        )
        assert close(got["mazes"][c]["statistic"], res.statistic)
        assert close(got["mazes"][c]["p"], res.pvalue)


# ---- bootstrap -----------------------------------------------------------------------------


def table1_rows(path: Path) -> list[dict[str, Any]]:
    """The paper's Table 1 (server.analysis.paper) of the same CSV."""
    df = pd.read_csv(path)
    df = df[df["phase"] == "test"]
    trajectories = []
    for (sid, _, _), t in df.groupby(["session_id", "block", "maze_position"]):
        trajectories.append(
            TrajectoryRow(
                sid,
                str(t["participant_id"].iloc[0]),
                str(t["policy"].iloc[0]),
                str(t["maze"].iloc[0]),
                len(t),
                [
                    StepRow(int(s), str(c), bool(k), float(r))
                    for s, c, k, r in zip(
                        t["step"], t["cell"], t["correct"], t["rt_ms"], strict=True
                    )
                ],
            )
        )
    return table1(trajectories, None, MAZES, {}, {}, AnalysisOptions())


def test_bootstrap_means_are_table1s(within: dict[str, Any], within_csv: Path) -> None:
    boot = within["bootstrap"]
    expected = {(r["policy"], r["maze"]): r for r in table1_rows(within_csv)}
    assert len(boot["rows"]) == len(expected) == len(CONDITIONS) * (len(MAZES) + 1)
    for row in boot["rows"]:
        t1 = expected[(row["condition"], row["maze"])]
        assert row["n"] == t1["n"]
        assert close(row["err_h"]["mean"], t1["err_h"]) and close(row["rt_ms"]["mean"], t1["rt_ms"])
        for what in ("err_h", "rt_ms"):
            ci = row[what]
            assert ci["ci_low"] <= ci["mean"] <= ci["ci_high"], (row, what)
            assert ci["ci_low"] < ci["ci_high"]


def test_bootstrap_seeded(within: dict[str, Any], within_csv: Path) -> None:
    boot = within["bootstrap"]
    assert (boot["seed"], boot["n_resamples"], boot["method"]) == (SEED, RESAMPLES, "BCa")
    again = run(within_csv, "within", mixed_models=False)["bootstrap"]
    assert again == boot
    other = compute_statistics(
        pd.read_csv(within_csv),
        Design("within", CONDITIONS, mazes=MAZES),
        seed=SEED + 1,
        n_resamples=RESAMPLES,
        mixed_models=False,
    )["bootstrap"]
    assert other["rows"] != boot["rows"]
    # The first row is the first draw of the seeded generator: scipy's own bootstrap agrees.
    first = boot["rows"][0]
    df = counted(within_csv)
    errs = df[(df["policy"] == first["condition"]) & (df["maze"] == first["maze"])]
    x = errs.groupby("session_id")["wrong"].sum().to_numpy(float)
    res = stats.bootstrap(
        (x,), np.mean, n_resamples=RESAMPLES, method="BCa", rng=np.random.default_rng(SEED)
    )
    assert close(first["err_h"]["ci_low"], res.confidence_interval.low)
    assert close(first["err_h"]["ci_high"], res.confidence_interval.high)


# ---- mixed models --------------------------------------------------------------------------


def model_frame(path: Path) -> pd.DataFrame:
    df = counted(path)
    return pd.DataFrame(
        {
            "participant": df["session_id"].astype(str),
            "maze": df["maze"].astype(str),
            "condition": pd.Categorical(df["policy"], categories=list(CONDITIONS)),
            "correct": df["correct"].astype(float),
            "log_rt": np.log(df["rt_ms"].astype(float)),
            "group": 1,
        }
    )


VC = {"maze": "0 + C(maze)", "participant": "0 + C(participant)"}


def test_mixed_logistic_is_statsmodels(within: dict[str, Any], within_csv: Path) -> None:
    got = within["mixed_models"]["correct"]
    assert "error" not in got, got
    assert got["random_intercepts"] == ["participant", "maze"] and got["converged"]
    model = BinomialBayesMixedGLM.from_formula("correct ~ condition", VC, model_frame(within_csv))
    res = model.fit_map(rng=np.random.default_rng(SEED))
    by_term = {c["term"]: c for c in got["coefficients"]}
    assert list(by_term) == model.fep_names
    for name, m, s in zip(model.fep_names, res.fe_mean, res.fe_sd, strict=True):
        assert close(by_term[name]["estimate"], m, 1e-6) and close(by_term[name]["se"], s, 1e-6)
        assert close(by_term[name]["ci_low"], m - 1.959963984540054 * s, 1e-6)
    assert by_term["condition[T.pred_action]"]["condition"] == "pred_action"
    # The data were made with easier mdp_b and pred_action robots (+0.5, +1.0 on the logit).
    assert by_term["condition[T.pred_action]"]["ci_low"] > 0


def test_mixed_log_rt_is_statsmodels(within: dict[str, Any], within_csv: Path) -> None:
    got = within["mixed_models"]["log_rt"]
    assert "error" not in got, got
    df = model_frame(within_csv)
    model = smf.mixedlm(
        "log_rt ~ condition", df, groups="group", re_formula="0", vc_formula=VC, use_sparse=True
    )
    with warnings.catch_warnings():
        # "The MLE may be on the boundary": the maze variance is near 0 in these data.
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = model.fit(reml=True, method=["powell", "nm"])
        nelder_mead = model.fit(reml=True, method=["nm"])
        gradient = model.fit(reml=True, method=["lbfgs"])
    ci = res.conf_int()
    by_term = {c["term"]: c for c in got["coefficients"]}
    for name in res.fe_params.index:
        assert close(by_term[name]["estimate"], res.fe_params[name], 1e-6)
        assert close(by_term[name]["se"], res.bse_fe[name], 1e-6)
        assert close(by_term[name]["p"], res.pvalues[name], 1e-6)
        assert close(by_term[name]["ci_high"], ci.loc[name, 1], 1e-6)
    # Another derivative-free optimiser finds the same REML optimum; the gradient-based one
    # (statsmodels' default) stops below it on these data (the reason for LMM_METHOD).
    for name in res.fe_params.index:
        assert by_term[name]["estimate"] == pytest.approx(nelder_mead.fe_params[name], abs=1e-5)
    assert res.llf >= gradient.llf - 1e-6
    assert by_term["condition[T.mdp_b]"]["ci_low"] > 0  # made 6 % slower


def test_a_random_intercept_without_variance_is_dropped(tmp_path: Path) -> None:
    path = write_csv(make_rows("within", skill_sd=0.0, seed=11), tmp_path / "p.csv")
    df = model_frame(path)
    # Every participant alike: their posterior SD collapses; the refit has the maze only.
    got = compute_statistics(
        pd.read_csv(path), Design("within", CONDITIONS), n_resamples=200, seed=SEED
    )["mixed_models"]["correct"]
    assert got["dropped_random_intercepts"] == ["participant"]
    assert got["random_intercepts"] == ["maze"]
    model = BinomialBayesMixedGLM.from_formula("correct ~ condition", {"maze": VC["maze"]}, df)
    res = model.fit_map(rng=np.random.default_rng(SEED))
    for c, m in zip(got["coefficients"], res.fe_mean, strict=True):
        assert close(c["estimate"], m, 1e-6)
    assert "error" not in got and got["converged"]


def test_the_posterior_mode_search_stops_at_its_cap(
    within_csv: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """MAP_MAX_ITER reaches scipy: a search stopped there, neither at a mode nor collapsed, is
    reported as not converged (the cap itself is sized in benchmarks/mixed_fit_cap.py)."""
    from server.analysis import mixed_models

    monkeypatch.setattr(mixed_models, "MAP_MAX_ITER", 3)
    rows = counted(within_csv)
    rows["condition"] = rows["policy"]
    got = mixed_models.mixed_logistic(rows, CONDITIONS)
    assert got["converged"] is False
    assert got["error"].startswith("the posterior mode was not found (|gradient| = "), got
    assert not got["coefficients"]


# ---- degenerate data and bad input ---------------------------------------------------------


def tiny(rows: list[dict[str, Any]], sessions: int) -> list[dict[str, Any]]:
    keep = sorted({r["session_id"] for r in rows})[:sessions]
    return [r for r in rows if r["session_id"] in keep]


def test_one_participant_gives_errors_not_exceptions() -> None:
    out = compute_statistics(
        tiny(make_rows("within"), 1),
        Design("within", CONDITIONS, mazes=MAZES),
        expectations(),
        n_resamples=100,
    )
    s = out
    json.dumps(out, allow_nan=False)  # JSON-ready: no NaN, no infinity
    assert "at least 2 participants" in s["overall"]["friedman"]["error"]
    assert all("at least 2" in r["error"] for r in s["overall"]["pairwise"])
    assert "2 participants" in s["mixed_models"]["correct"]["error"]
    assert "2 participants" in s["mixed_models"]["log_rt"]["error"]
    assert all("error" in r["err_h"] for r in s["bootstrap"]["rows"])


def test_all_ties_give_errors() -> None:
    rows = make_rows("within", n=5)
    for r in rows:
        r["predicted_action"], r["correct"] = r["robot_action"], True
    s = compute_statistics(rows, Design("within", CONDITIONS, mazes=MAZES), n_resamples=100)
    assert "all ties" in s["overall"]["friedman"]["error"]
    assert all("all ties" in r["error"] for r in s["overall"]["pairwise"])
    assert "every counted prediction is correct" in s["mixed_models"]["correct"]["error"]
    row = s["bootstrap"]["rows"][0]["err_h"]
    assert row["mean"] == row["ci_low"] == row["ci_high"] == 0.0
    rows = make_rows("between", n=6)
    for r in rows:
        r["predicted_action"], r["correct"] = r["robot_action"], True
    between = compute_statistics(
        rows, Design("between", CONDITIONS), mixed_models=False, n_resamples=50
    )
    assert "all ties" in between["overall"]["kruskal"]["error"]
    assert all("all ties" in r["error"] for r in between["overall"]["pairwise"])


def test_two_conditions_have_no_friedman_but_a_wilcoxon() -> None:
    rows = [r for r in make_rows("within") if r["policy"] != "mdp_b"]
    s = compute_statistics(
        rows, Design("within", ("mdp_s", "pred_action")), mixed_models=False, n_resamples=100
    )
    assert "at least 3 conditions" in s["overall"]["friedman"]["error"]
    assert s["overall"]["pairwise"][0]["p"] is not None


def test_bad_input_is_refused() -> None:
    rows = make_rows("within", n=2)
    with pytest.raises(ValueError, match="missing column"):
        prediction_frame([{k: v for k, v in r.items() if k != "rt_ms"} for r in rows])
    bad = [dict(r) for r in rows]
    bad[5]["rt_ms"] = "fast"
    with pytest.raises(ValueError, match="rt_ms"):
        prediction_frame(bad)
    bad = [dict(r) for r in rows]
    bad[5]["correct"] = "maybe"
    with pytest.raises(ValueError, match="correct"):
        prediction_frame(bad)
    with pytest.raises(ValueError, match="kind"):
        Design("crossover", CONDITIONS)


def test_a_singular_mixed_fit_is_reported_not_raised(
    within_csv: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A covariance with a negative diagonal (a fit at the boundary: it happened on simulated
    participants) gives NaN standard errors: the analysis reports a singular fit, it does not
    fail (under this suite's warnings-as-errors, numpy's sqrt warning was an exception)."""
    from statsmodels.regression.mixed_linear_model import MixedLMResults

    fitted = MixedLMResults.cov_params

    def negative(self: Any, *args: Any, **kwargs: Any) -> Any:
        return -abs(fitted(self, *args, **kwargs))

    monkeypatch.setattr(MixedLMResults, "cov_params", negative)
    rows = counted(within_csv)
    rows["condition"] = rows["policy"]
    got = mixed_log_rt(rows, CONDITIONS)
    assert got["error"] == "singular fit: a fixed effect has no finite standard error"
    assert got["coefficients"] and all(c["se"] is None for c in got["coefficients"])
    assert all(c["estimate"] is not None for c in got["coefficients"])
