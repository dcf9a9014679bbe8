"""Mixed-effects models of the counted predictions (statsmodels): correctness by a Bayesian
mixed logistic regression (BinomialBayesMixedGLM, Laplace approximation), log RT by a linear
mixed model (MixedLM, REML); condition as the fixed effect (the design's first condition is the
reference), crossed random intercepts for participant and maze as variance components.

Why these two and what their intervals mean: docs/analysis.md, "Mixed models". Any fit that
fails (too few levels, no variation, a singular system) gives `{"error": "..."}`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import statsmodels.formula.api as smf
from scipy import stats
from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM

from server.analysis.nonparametric import finite

__all__ = ["FE_PRIOR_SD", "VC_PRIOR_SD", "LMM_METHOD", "mixed_log_rt", "mixed_logistic"]

# statsmodels' defaults, stated so the output can say them: fixed effects ~ N(0, 2^2) on the
# logit scale (weak against thousands of predictions), log SD of each random intercept ~ N(0, 1).
FE_PRIOR_SD = 2.0
VC_PRIOR_SD = 1.0
# Derivative-free optimisers on the two variance ratios: statsmodels' analytic score for one big
# group of crossed effects costs seconds per call, and its gradient path stopped below the REML
# optimum on our test data; Powell (then Nelder-Mead) reach it 7x faster on 200 participants
# (docs/analysis.md, "Speed").
LMM_METHOD = ("powell", "nm")
Z95 = float(stats.norm.ppf(0.975))
# A random intercept's posterior-mode log SD below this (SD < 0.001 on the logit scale) has
# collapsed; |gradient| below MAP_GRADIENT_TOL is a found mode even when BFGS reports precision
# loss (it does on large data sets, at |gradient| ~ 1e-5).
SINGULAR_LOG_SD = math.log(1e-3)
MAP_GRADIENT_TOL = 1e-3
# BFGS iterations for the posterior mode. A fit that finds its mode takes 70-150 on 40-200
# simulated participants; one whose random intercept collapses walks down the funnel for
# thousands (200 s on 200 identical observers) only to be dropped as singular. Capped, the
# collapse shows long before (log SD ~ -12 after 300) and the refit without it follows; a fit
# that is neither found nor collapsed at the cap is reported as not converged
# (docs/analysis.md, "Speed").
MAP_MAX_ITER: int | None = 1000  # None: scipy's default, 200 x the parameters


def _frame(
    counted: pd.DataFrame, conditions: Sequence[str]
) -> tuple[pd.DataFrame, list[str], str | None]:
    """The model's columns, the random intercepts that can be estimated (a factor needs two
    levels), and why the fit cannot run at all (None when it can)."""
    df = pd.DataFrame(
        {
            "participant": counted["session_id"].astype(str).to_numpy(),
            "maze": counted["maze"].astype(str).to_numpy(),
            "condition": pd.Categorical(
                counted["condition"].astype(str), categories=list(conditions)
            ),
            "correct": counted["correct"].astype(float).to_numpy(),
            "rt_ms": counted["rt_ms"].astype(float).to_numpy(),
        }
    )
    present = [c for c in conditions if (df["condition"] == c).any()]
    df["condition"] = df["condition"].cat.remove_unused_categories()
    random = [f for f in ("participant", "maze") if df[f].nunique() >= 2]
    why = None
    if len(present) < 2:
        why = f"needs predictions in at least 2 conditions, got {len(present)}"
    elif df["participant"].nunique() < 2:
        why = "needs at least 2 participants"
    return df, random, why


def _base(df: pd.DataFrame, conditions: Sequence[str], random: list[str]) -> dict[str, Any]:
    present = list(df["condition"].cat.categories) if len(df) else []
    return {
        "formula": "condition (treatment coding) + random intercepts",
        "reference": present[0] if present else (conditions[0] if conditions else None),
        "random_intercepts": random,
        "n_obs": int(len(df)),
        "n_participants": int(df["participant"].nunique()),
        "n_mazes": int(df["maze"].nunique()),
        "coefficients": [],
        "warnings": [],
    }


def _term_condition(term: str) -> str | None:
    """'condition[T.mdp_b]' -> 'mdp_b'; the intercept -> None."""
    if term.startswith("condition[T.") and term.endswith("]"):
        return term[len("condition[T.") : -1]
    return None


def _fit(fn: Any, out: dict[str, Any]) -> Any:
    """Run a statsmodels fit; its warnings go into out['warnings'], a failure into out['error']."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = fn()
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError, FloatingPointError) as e:
            out["error"] = f"the fit failed: {type(e).__name__}: {e}"
            result = None
    out["warnings"] += sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    return result


def mixed_logistic(
    counted: pd.DataFrame, conditions: Sequence[str], seed: int = 0
) -> dict[str, Any]:
    """correct ~ condition + (1 | participant) + (1 | maze), BinomialBayesMixedGLM.fit_map.

    Estimates are posterior modes, se the posterior SD of the Laplace approximation, and the 95 %
    interval mode +- 1.96 SD: an approximate credible interval under the priors above. `seed`
    seeds the optimiser's random start of the random effects."""
    df, random, why = _frame(counted, conditions)
    out = _base(df, conditions, random)
    out["model"] = "statsmodels BinomialBayesMixedGLM, fit_map (Laplace approximation)"
    out["priors"] = {"fixed_effect_sd": FE_PRIOR_SD, "log_sd_of_random_intercepts_sd": VC_PRIOR_SD}
    if why is None and df["correct"].nunique() < 2:
        why = "every counted prediction is " + ("correct" if df["correct"].all() else "wrong")
    if why is None and not random:
        why = "no random intercept can be estimated"
    if why is not None:
        out["error"] = why
        return out
    out["dropped_random_intercepts"] = []
    while True:
        vc = {f: f"0 + C({f})" for f in random}
        model = BinomialBayesMixedGLM.from_formula(
            "correct ~ condition", vc, df, vcp_p=VC_PRIOR_SD, fe_p=FE_PRIOR_SD
        )
        result = _fit(
            lambda m=model: m.fit_map(
                rng=np.random.default_rng(seed),
                minim_opts=None if MAP_MAX_ITER is None else {"maxiter": MAP_MAX_ITER},
            ),
            out,
        )
        if result is None:
            return out
        # A random intercept with no variance in the data sends the joint posterior mode to
        # SD -> 0 (the hierarchical "funnel"); the optimiser then stops without converging.
        # That is lme4's singular fit: drop the component and refit without it.
        collapsed = [
            n for n, v in zip(model.vcp_names, result.vcp_mean, strict=True) if v < SINGULAR_LOG_SD
        ]
        if not collapsed or len(collapsed) == len(random):
            break
        out["dropped_random_intercepts"] += collapsed
        random = [f for f in random if f not in collapsed]
    out["random_intercepts"] = random
    retvals = result.optim_retvals
    gradient = float(np.sqrt(np.sum(np.asarray(retvals.jac) ** 2)))
    out["converged"] = bool(retvals.success) or gradient < MAP_GRADIENT_TOL
    if not out["converged"]:
        out["error"] = f"the posterior mode was not found (|gradient| = {gradient:.3g})"
        return out
    for name, m, s in zip(model.fep_names, result.fe_mean, result.fe_sd, strict=True):
        lo, hi = m - Z95 * s, m + Z95 * s
        out["coefficients"].append(
            {
                "term": name,
                "condition": _term_condition(name),
                "estimate": finite(m),
                "se": finite(s),
                "ci_low": finite(lo),
                "ci_high": finite(hi),
                "odds_ratio": finite(math.exp(m)),
                "odds_ratio_ci_low": finite(math.exp(lo)),
                "odds_ratio_ci_high": finite(math.exp(hi)),
            }
        )
    out["random_effects_sd"] = {
        name: {
            "sd": finite(math.exp(m)),
            "ci_low": finite(math.exp(m - Z95 * s)),
            "ci_high": finite(math.exp(m + Z95 * s)),
        }
        for name, m, s in zip(model.vcp_names, result.vcp_mean, result.vcp_sd, strict=True)
    }
    if any(c["se"] is None for c in out["coefficients"]):
        out["error"] = "the posterior covariance is singular (a non-finite standard deviation)"
    return out


def mixed_log_rt(counted: pd.DataFrame, conditions: Sequence[str]) -> dict[str, Any]:
    """log(rt_ms) ~ condition + (1 | participant) + (1 | maze): statsmodels mixedlm, one group
    with the random intercepts as variance components (crossed, not nested), REML; Wald 95 % CIs.
    exp(estimate) is the ratio of geometric-mean RTs to the reference condition."""
    df, random, why = _frame(counted, conditions)
    positive = df["rt_ms"] > 0
    df = df[positive].reset_index(drop=True)
    out = _base(df, conditions, random)
    out["model"] = "statsmodels MixedLM (REML), crossed variance components"
    out["dropped_non_positive_rt"] = int((~positive).sum())
    if why is not None:
        out["error"] = why
        return out
    if not random:
        out["error"] = "no random intercept can be estimated"
        return out
    df["log_rt"] = np.log(df["rt_ms"])
    df["group"] = 1
    vc = {f: f"0 + C({f})" for f in random}
    model = smf.mixedlm(
        "log_rt ~ condition", df, groups="group", re_formula="0", vc_formula=vc, use_sparse=True
    )
    result = _fit(lambda: model.fit(reml=True, method=list(LMM_METHOD)), out)
    if result is None:
        return out
    # A singular fit has a covariance with a negative diagonal: its standard errors, CIs and
    # p-values come out NaN (numpy warns), reported below as a singular fit, never a crash.
    with np.errstate(invalid="ignore"):
        ci = result.conf_int(alpha=0.05)
        for name in result.fe_params.index:
            est, se = float(result.fe_params[name]), float(result.bse_fe[name])
            lo, hi = float(ci.loc[name, 0]), float(ci.loc[name, 1])
            out["coefficients"].append(
                {
                    "term": name,
                    "condition": _term_condition(name),
                    "estimate": finite(est),
                    "se": finite(se),
                    "z": finite(result.tvalues[name]),
                    "p": finite(result.pvalues[name]),
                    "ci_low": finite(lo),
                    "ci_high": finite(hi),
                    "ratio": finite(math.exp(est)),
                    "ratio_ci_low": finite(math.exp(lo)),
                    "ratio_ci_high": finite(math.exp(hi)),
                }
            )
    names = list(model.exog_vc.names)
    out["variance"] = {n: finite(v) for n, v in zip(names, result.vcomp, strict=True)}
    out["variance"]["residual"] = finite(result.scale)
    out["converged"] = bool(result.converged)
    out["reml"] = True
    if any(c["se"] is None for c in out["coefficients"]):
        out["error"] = "singular fit: a fixed effect has no finite standard error"
    return out
