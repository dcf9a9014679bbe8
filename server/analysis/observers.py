"""Observer models fitted to the humans' predictions, for `analysis.json` under `observer_models`.

Four models of p(predicted action | the robot's state), each fitted by maximum likelihood with a
bounded 1-D search (scipy.optimize.minimize_scalar) per participant (keyed by session id), per
condition and pooled over everyone:

- `psi`: the paper's observer, uniform over the task MDP's epsilon-optimal set psi(s), with a
  lapse rate: p(a) = (1 - eps) 1[a in psi] / |psi| + eps / |A|;
- `softmax`: p(a) proportional to exp(Q(s, a) / tau), Q the task MDP's (solver task_q);
- `repeat`: the robot repeats its last move, with a lapse: p(a) = (1 - eps) 1[a = last] + eps/|A|;
  with no last move (step 0, or the previous step missing) it guesses: 1/|A|;
- `uniform`: 1/|A|, no parameter.

Counted steps only (step 0 dropped by default, as everywhere). The model inputs are a mapping
maze -> MazeObserverInputs, built from the study runtime or from a config text. Definitions and
choices: docs/analysis.md, "Observer models".
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import pandas as pd
from scipy import optimize, special

from server.analysis.long_table import TRAJECTORY, counted_predictions, prediction_frame
from server.analysis.nonparametric import finite
from solver import PolicySolution, config_grid, config_test_grids, solve_options, solve_policy

__all__ = [
    "MODELS",
    "TAU_BOUNDS",
    "MazeObserverInputs",
    "ObserverData",
    "fit_observer_models",
    "observer_data",
    "observer_inputs",
    "observer_inputs_from_config",
    "observer_inputs_from_runtime",
]

MODELS: tuple[str, ...] = ("psi", "softmax", "repeat", "uniform")
N_PARAMS = {"psi": 1, "softmax": 1, "repeat": 1, "uniform": 0}
# tau in Q units (a move costs 0.04, a bump 1: a wrong-way step is 0.08 below the best, a bump
# about 1). 1e-3 is already an argmax observer, 100 a uniform one; searched on log10(tau).
TAU_BOUNDS = (1e-3, 100.0)
XATOL = 1e-7  # on eps, and on log10(tau)


@dataclass(frozen=True)
class MazeObserverInputs:
    """What the models need of one maze: the model's action names (index order), psi and Q per
    state key (the solver's observer_psi and task_q)."""

    actions: tuple[str, ...]
    psi: Mapping[str, Sequence[str]]
    q: Mapping[str, Mapping[str, float]]


class _Runtime(Protocol):
    test_mazes: Sequence[str]
    solutions: Mapping[tuple[str, str], PolicySolution]


def _from_solution(sol: PolicySolution) -> MazeObserverInputs:
    return MazeObserverInputs(tuple(sol.actions), sol.observer_psi, sol.task_q)


def observer_inputs(
    solutions: Mapping[tuple[str, str], PolicySolution], mazes: Sequence[str]
) -> dict[str, MazeObserverInputs]:
    """From solved (maze, policy) pairs: psi and Q are the task MDP's, the same in every policy of
    a maze, so any one serves (mdp_s's when there is one)."""
    out: dict[str, MazeObserverInputs] = {}
    for maze in mazes:
        keys = sorted((k for k in solutions if k[0] == maze), key=lambda k: k[1] != "mdp_s")
        if keys:
            out[maze] = _from_solution(solutions[keys[0]])
    return out


def observer_inputs_from_runtime(runtime: _Runtime) -> dict[str, MazeObserverInputs]:
    """From the server's StudyRuntime (its test mazes' precomputed solutions; no solve)."""
    return observer_inputs(runtime.solutions, runtime.test_mazes)


def observer_inputs_from_config(
    text: str, mazes: Sequence[str] | None = None
) -> dict[str, MazeObserverInputs]:
    """From a study config's text (the offline command reads it from the bundle): the mazes of
    [study] test_mazes (else the solver's test_phase grids), each solved for mdp_s with the
    config's [solver] options. Raises the solver's SolverConfigError on a bad table."""
    data = tomllib.loads(text)
    names = list(mazes or data.get("study", {}).get("test_mazes") or [])
    if not names:
        names = [g.name for g in config_test_grids(data)]
    out: dict[str, MazeObserverInputs] = {}
    for name in names:
        grid = config_grid(data, name)
        out[name] = _from_solution(solve_policy(grid, "mdp_s", **solve_options(data, grid.kind)))
    return out


# ---- the data as arrays --------------------------------------------------------------------


@dataclass(frozen=True)
class ObserverData:
    """The counted predictions that the models can score, one entry per prediction: the
    session, the condition, the Q row of its state (n, |A|) and the chosen index, whether the
    choice is in psi and |psi|, and whether it repeats the robot's last move (NaN: no last move)."""

    session_id: np.ndarray
    participant_id: np.ndarray
    condition: np.ndarray
    q: np.ndarray
    chosen: np.ndarray
    in_psi: np.ndarray
    psi_size: np.ndarray
    repeats: np.ndarray
    n_actions: int
    n_unmatched: int

    def subset(self, mask: np.ndarray) -> ObserverData:
        return ObserverData(
            self.session_id[mask],
            self.participant_id[mask],
            self.condition[mask],
            self.q[mask],
            self.chosen[mask],
            self.in_psi[mask],
            self.psi_size[mask],
            self.repeats[mask],
            self.n_actions,
            0,
        )

    @property
    def n(self) -> int:
        return int(self.chosen.size)


def observer_data(
    predictions: pd.DataFrame | Iterable[Mapping[str, Any]],
    inputs: Mapping[str, MazeObserverInputs],
    exclude_first_step: bool = True,
) -> ObserverData:
    """The long table (statistics.prediction_frame's columns) as arrays. A prediction whose maze
    or state the inputs do not know, or whose key is not one of the maze's actions, cannot be
    scored: it is left out and counted in n_unmatched."""
    frame = prediction_frame(predictions).sort_values([*TRAJECTORY, "step"])
    frame = frame.reset_index(drop=True)
    by_trajectory = frame.groupby(TRAJECTORY, sort=False)
    prev_step = by_trajectory["step"].shift(1)
    # The previous move is known only if the previous row is the previous step.
    frame["last_move"] = (
        by_trajectory["robot_action"].shift(1).where(prev_step == frame["step"] - 1)
    )
    counted = counted_predictions(frame, exclude_first_step)
    sizes = {len(i.actions) for i in inputs.values()}
    if len(sizes) > 1:
        raise ValueError(f"observer inputs: mazes with different action counts {sorted(sizes)}")
    n_actions = sizes.pop() if sizes else 4
    rows: dict[str, list[Any]] = {k: [] for k in ("sid", "pid", "cond", "q", "chosen")}
    rows |= {"in_psi": [], "psi_size": [], "repeats": []}
    unmatched = 0
    for r in counted.itertuples(index=False):
        maze = inputs.get(r.maze)
        q = maze.q.get(r.state) if maze else None
        if maze is None or q is None or r.predicted_action not in maze.actions:
            unmatched += 1
            continue
        psi = maze.psi.get(r.state) or maze.actions
        rows["sid"].append(r.session_id)
        rows["pid"].append(r.participant_id)
        rows["cond"].append(r.condition)
        rows["q"].append([q[a] for a in maze.actions])
        rows["chosen"].append(maze.actions.index(r.predicted_action))
        rows["in_psi"].append(r.predicted_action in psi)
        rows["psi_size"].append(len(psi))
        last = r.last_move
        rows["repeats"].append(
            float(r.predicted_action == last) if isinstance(last, str) and last else math.nan
        )
    return ObserverData(
        np.asarray(rows["sid"], dtype=object),
        np.asarray(rows["pid"], dtype=object),
        np.asarray(rows["cond"], dtype=object),
        np.asarray(rows["q"], dtype=float).reshape(-1, n_actions),
        np.asarray(rows["chosen"], dtype=int),
        np.asarray(rows["in_psi"], dtype=bool),
        np.asarray(rows["psi_size"], dtype=float),
        np.asarray(rows["repeats"], dtype=float),
        n_actions,
        unmatched,
    )


# ---- likelihoods and fits ------------------------------------------------------------------


def loglik_psi(d: ObserverData, eps: float) -> float:
    p = (1.0 - eps) * d.in_psi / d.psi_size + eps / d.n_actions
    with np.errstate(divide="ignore"):
        return float(np.sum(np.log(p)))


def loglik_softmax(d: ObserverData, tau: float) -> float:
    z = d.q / tau
    return float(np.sum(z[np.arange(d.n), d.chosen] - special.logsumexp(z, axis=1)))


def loglik_repeat(d: ObserverData, eps: float) -> float:
    known = ~np.isnan(d.repeats)
    p = (1.0 - eps) * d.repeats[known] + eps / d.n_actions
    with np.errstate(divide="ignore"):
        guessed = float(np.sum(~known)) * math.log(1.0 / d.n_actions)
        return float(np.sum(np.log(p))) + guessed


def _fit_bounded(
    ll: Callable[[float], float], lo: float, hi: float, endpoints: Sequence[float]
) -> tuple[float, float]:
    """argmax of ll on [lo, hi] by bounded Brent; the endpoints (never evaluated by Brent) are
    tried too, since a lapse of exactly 0 is the MLE of a participant who never leaves psi."""

    def negative(x: float) -> float:
        v = ll(x)
        return -v if math.isfinite(v) else 1e300

    res = optimize.minimize_scalar(
        negative, bounds=(lo, hi), method="bounded", options={"xatol": XATOL}
    )
    best_x, best_ll = float(res.x), ll(float(res.x))
    for x in endpoints:
        v = ll(x)
        if math.isfinite(v) and v >= best_ll:
            best_x, best_ll = x, v
    return best_x, best_ll


def _scores(loglik: float, k: int, n: int) -> dict[str, Any]:
    return {
        "loglik": finite(loglik),
        "aic": finite(2 * k - 2 * loglik),
        "bic": finite(k * math.log(n) - 2 * loglik),
        "n_params": k,
    }


def fit_models(d: ObserverData) -> dict[str, Any]:
    """Every model fitted to these predictions: {"n", "models": {name: {loglik, aic, bic,
    n_params, and its parameter}}, "best" (lowest AIC), "best_bic", "delta_aic"}."""
    if d.n == 0:
        return {"n": 0, "error": "no counted prediction to fit"}
    n = d.n
    eps, ll = _fit_bounded(lambda e: loglik_psi(d, e), 0.0, 1.0, (0.0, 1.0))
    models: dict[str, dict[str, Any]] = {"psi": _scores(ll, 1, n) | {"epsilon": finite(eps)}}
    lo, hi = math.log10(TAU_BOUNDS[0]), math.log10(TAU_BOUNDS[1])
    log_tau, ll = _fit_bounded(lambda t: loglik_softmax(d, 10.0**t), lo, hi, (lo, hi))
    tau = 10.0**log_tau
    at_bound = log_tau - lo < 10 * XATOL or hi - log_tau < 10 * XATOL
    models["softmax"] = _scores(ll, 1, n) | {"tau": finite(tau), "tau_at_bound": at_bound}
    eps, ll = _fit_bounded(lambda e: loglik_repeat(d, e), 0.0, 1.0, (0.0, 1.0))
    models["repeat"] = _scores(ll, 1, n) | {"epsilon": finite(eps)}
    models["repeat"]["n_without_last_move"] = int(np.isnan(d.repeats).sum())
    models["uniform"] = _scores(n * math.log(1.0 / d.n_actions), 0, n)
    # Ties (equal AIC) go to the earlier model in MODELS.
    aic = {m: models[m]["aic"] for m in MODELS}
    bic = {m: models[m]["bic"] for m in MODELS}
    best = min(MODELS, key=lambda m: (aic[m], MODELS.index(m)))
    best_bic = min(MODELS, key=lambda m: (bic[m], MODELS.index(m)))
    return {
        "n": n,
        "models": models,
        "best": best,
        "best_bic": best_bic,
        "delta_aic": {m: finite(aic[m] - aic[best]) for m in MODELS},
    }


def fit_observer_models(
    predictions: pd.DataFrame | Iterable[Mapping[str, Any]],
    inputs: Mapping[str, MazeObserverInputs],
    *,
    conditions: Sequence[str] | None = None,
    exclude_first_step: bool = True,
) -> dict[str, Any]:
    """`analysis.json` `observer_models`: pooled (one parameter set for everyone), per condition
    (pooled within it), per participant (keyed by session id), and how often each model is the
    best one (AIC; BIC beside it)."""
    d = observer_data(predictions, inputs, exclude_first_step)
    conds = list(conditions) if conditions is not None else sorted(set(d.condition.tolist()))
    participants: dict[str, Any] = {}
    for sid in sorted(set(d.session_id.tolist())):
        part = d.subset(d.session_id == sid)
        participants[sid] = {"participant_id": str(part.participant_id[0])} | fit_models(part)
    counts = {
        key: {m: sum(1 for p in participants.values() if p.get(key) == m) for m in MODELS}
        for key in ("best", "best_bic")
    }
    return {
        "models": list(MODELS),
        "exclude_first_step": exclude_first_step,
        "tau_bounds": list(TAU_BOUNDS),
        "n_unmatched": d.n_unmatched,
        "pooled": fit_models(d),
        "conditions": {c: fit_models(d.subset(d.condition == c)) for c in conds},
        "participants": participants,
        "best_counts": {"aic": counts["best"], "bic": counts["best_bic"]},
    }
