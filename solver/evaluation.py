"""Expected errors, expected steps, visit counts, per-cell model errors and trajectory sampling."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from solver.grid import Grid, parse_grid
from solver.models import GridModel, build_model
from solver.policies import (
    DEFAULT_EPSILON,
    PolicyArrays,
    action_prediction,
    compute_policy,
    parse_order,
    prediction_reward,
)
from solver.sparse import ACTIONS, SparseMDP
from solver.value_iteration import policy_evaluation

# Dense linear solves are exact and fast for the paper's grids; above this, iterate.
DENSE_LIMIT = 2000
EVAL_ETA = 1e-11
DEFAULT_ORDERS: tuple[str, ...] = ("urdl", "rudl", "drul", "lurd")  # as study_configs/paper.toml
TABLE_POLICIES: tuple[str, ...] = ("mdp_s", "mdp_b", "pred_action")


def _transition_matrix(mdp: SparseMDP, policy: np.ndarray) -> np.ndarray:
    """Dense P_pi (S, S) with terminal rows zeroed (absorbing states contribute nothing)."""
    S = mdp.n_states
    P = np.zeros((S, S))
    w = policy[:, :, None] * mdp.prob
    rows = np.broadcast_to(np.arange(S)[:, None, None], w.shape)
    np.add.at(P, (rows.ravel(), mdp.succ.ravel()), w.ravel())
    if mdp.terminal.size:
        P[mdp.terminal] = 0.0
    return P


def policy_values(mdp: SparseMDP, policy: np.ndarray, rewards: Sequence[np.ndarray]) -> list[np.ndarray]:
    """V^pi (S,) of policy (S, A) for each reward (S, A, K), discounting with mdp.gamma.

    The policy must be proper when gamma = 1 (check_proper): otherwise the system is singular.
    """
    S = mdp.n_states
    if S <= DENSE_LIMIT:
        P = _transition_matrix(mdp, policy)
        r = np.stack([np.einsum("sa,sak,sak->s", policy, mdp.prob, R) for R in rewards], axis=1)
        if mdp.terminal.size:
            r[mdp.terminal] = 0.0
        V = np.linalg.solve(np.eye(S) - mdp.gamma * P, r)
        return [V[:, i] for i in range(len(rewards))]
    return [
        policy_evaluation(mdp.with_reward(np.ascontiguousarray(R)), policy, eta=EVAL_ETA)
        for R in rewards
    ]


def expected_visits(mdp: SparseMDP, policy: np.ndarray, start: int, *, max_sweeps: int = 1_000_000) -> np.ndarray:
    """Expected (discounted when gamma < 1) number of visits (S,) of each state from start.

    A terminal state counts 1 visit per arrival (the agent stops there).
    """
    S = mdp.n_states
    P = None
    if S <= DENSE_LIMIT:
        P = _transition_matrix(mdp, policy)
        e0 = np.zeros(S)
        e0[start] = 1.0
        return np.linalg.solve((np.eye(S) - mdp.gamma * P).T, e0)
    # Sparse forward propagation of the occupancy measure: v = e0 + gamma P^T v.
    w = (policy[:, :, None] * mdp.prob).ravel()
    src = np.broadcast_to(np.arange(S)[:, None, None], mdp.succ.shape).ravel()
    dst = mdp.succ.ravel()
    live = ~mdp.terminal[src] if mdp.terminal.size else np.ones(src.size, dtype=bool)
    src, dst, w = src[live], dst[live], w[live]
    mass = np.zeros(S)
    mass[start] = 1.0
    visits = mass.copy()
    for _ in range(max_sweeps):
        mass = mdp.gamma * np.bincount(dst, weights=w * mass[src], minlength=S)
        visits += mass
        if mass.sum() < 1e-12:
            return visits
    from solver.errors import NotConvergedError

    raise NotConvergedError(f"visit counts did not converge in {max_sweeps} sweeps")


@dataclass(frozen=True)
class Trajectory:
    """A sampled run: cells (moves + 1 names, start..end) and actions (moves names)."""

    cells: list[str]
    actions: list[str]

    @property
    def moves(self) -> int:
        return len(self.actions)


@dataclass(frozen=True)
class PolicySolution:
    """A solved policy on a grid; every dict is keyed by paper cell name ("C3"), or for firefighter
    grids by state ("C3:empty" / "C3:full").

    err_p:          expected observer errors, -V^pi(s0) under the action-predictability reward
    expected_moves: expected number of moves from the start to a terminal (inf for firefighter)
    steps:          expected_moves - 1, as the paper counts (first response excluded)
    psi:            the agent's epsilon-optimal actions (its policy's support), sorted names;
                    terminal cells list all four
    action_probs:   the agent's pi(a|s) for every action name
    cell_error:     1 - sum_a pi(a|s) pred(a|s), the probability that the observer mispredicts
    visits:         expected visits from the start (discounted for firefighter grids)
    observer_psi:   mdp_s's epsilon-optimal sets = the model observer's argmax (predicted) actions
    """

    policy: str
    grid: Grid
    err_p: float
    expected_moves: float
    steps: float
    psi: dict[str, list[str]]
    action_probs: dict[str, dict[str, float]]
    cell_error: dict[str, float]
    visits: dict[str, float]
    observer_psi: dict[str, list[str]]
    model: GridModel = field(repr=False)
    arrays: PolicyArrays = field(repr=False)

    def sample(self, rng: np.random.Generator, max_moves: int = 10_000) -> Trajectory:
        """Sample a run from the start (slippery outcomes included) until a terminal or max_moves."""
        return sample_trajectory(self.model, self.arrays.agent, rng, max_moves=max_moves)


def sample_trajectory(
    model: GridModel, policy: np.ndarray, rng: np.random.Generator, *, max_moves: int = 10_000
) -> Trajectory:
    """Sample states with rng (an explicit numpy Generator: no global seed) under policy (S, A)."""
    mdp = model.mdp
    term = mdp.terminal if mdp.terminal.size else np.zeros(mdp.n_states, dtype=bool)
    names = model.cell_names
    s = model.start_state
    cells = [names[model.state_cell[s]]]
    actions: list[str] = []
    cum_pi = np.cumsum(policy, axis=1)
    cum_p = np.cumsum(mdp.prob, axis=2)
    while not term[s] and len(actions) < max_moves:
        a = min(int(np.searchsorted(cum_pi[s], rng.random() * cum_pi[s, -1], side="right")), mdp.n_actions - 1)
        k = int(np.searchsorted(cum_p[s, a], rng.random() * cum_p[s, a, -1], side="right"))
        k = min(k, mdp.prob.shape[2] - 1)
        s = int(mdp.succ[s, a, k])
        actions.append(ACTIONS[a])
        cells.append(names[model.state_cell[s]])
    return Trajectory(cells, actions)


def _action_lists(mask: np.ndarray, keys: list[str]) -> dict[str, list[str]]:
    return {k: sorted(ACTIONS[a] for a in np.flatnonzero(mask[i])) for i, k in enumerate(keys)}


def evaluate(model: GridModel, arrays: PolicyArrays, policy: str) -> PolicySolution:
    """Score a policy: err_p, expected moves, visits, per-state error probability."""
    mdp = model.mdp
    keys = model.state_keys
    term = mdp.terminal if mdp.terminal.size else np.zeros(mdp.n_states, dtype=bool)
    pi = arrays.agent
    r_action = prediction_reward(mdp, arrays.observer, "action")
    if mdp.gamma >= 1.0:
        move_cost = np.where(term[:, None, None], 0.0, -np.ones(mdp.reward.shape))
        v_err, v_moves = policy_values(mdp, pi, [r_action, move_cost])
        moves = float(-v_moves[model.start_state])
    else:
        (v_err,) = policy_values(mdp, pi, [r_action])
        moves = math.inf  # a firefighter run never ends
    visits = expected_visits(mdp, pi, model.start_state)
    pred = action_prediction(arrays.observer)
    cell_err = 1.0 - np.einsum("sa,sa->s", pi, pred)
    cell_err[term] = 0.0
    return PolicySolution(
        policy=policy,
        grid=model.grid,
        err_p=float(-v_err[model.start_state]) + 0.0,
        expected_moves=moves,
        steps=moves - 1.0,
        psi=_action_lists(arrays.agent_psi, keys),
        action_probs={
            k: {ACTIONS[a]: float(pi[i, a]) for a in range(mdp.n_actions)} for i, k in enumerate(keys)
        },
        cell_error={k: float(cell_err[i]) for i, k in enumerate(keys)},
        visits={k: float(visits[i]) for i, k in enumerate(keys)},
        observer_psi=_action_lists(arrays.task_psi, keys),
        model=model,
        arrays=arrays,
    )


def solve_policy(
    grid: Grid,
    policy: str,
    *,
    p_slip: float = 0.5,
    epsilon: float = DEFAULT_EPSILON,
    gamma: float | None = None,
    softmax_tau: float | None = None,
    mix_lambda: float | None = None,
) -> PolicySolution:
    """Solve and score one policy ('mdp_s', 'mdp_b:urdl', 'pred_action', 'pred_state', 'random').

    gamma defaults to 1 (maze) or 0.99 (firefighter). Raises ValueError on a bad name or option,
    IllDefinedProblemError (improper SSP policy) or NotConvergedError (sweep limit).
    """
    model = build_model(grid, p_slip=p_slip, gamma=gamma)
    arrays = compute_policy(
        model.mdp,
        policy,
        epsilon=epsilon,
        start=model.start_state,
        hits_wall=model.hits_wall,
        softmax_tau=softmax_tau,
        mix_lambda=mix_lambda,
    )
    return evaluate(model, arrays, policy)


# ---- the paper's table, from a config dict (TOML already parsed by the caller) ----------------


def _solver_options(config: Mapping[str, Any]) -> dict[str, Any]:
    opts = dict(config.get("solver", {}))
    unknown = set(opts) - {"epsilon", "p_slip", "gamma_maze", "gamma_firefighter", "softmax_tau", "mix_lambda"}
    if unknown:
        raise ValueError(f"[solver]: unknown option(s) {', '.join(sorted(unknown))}")
    return opts


def config_orders(config: Mapping[str, Any]) -> tuple[str, ...]:
    """The mdp_b orderings of [mdp_b] orders (default DEFAULT_ORDERS), validated."""
    orders = tuple(config.get("mdp_b", {}).get("orders", DEFAULT_ORDERS))
    if not orders:
        raise ValueError("[mdp_b] orders is empty")
    for o in orders:
        parse_order(o)
    return orders


def config_grid(config: Mapping[str, Any], name: str) -> Grid:
    """Parse maze or firefighter grid `name` of a config dict ([mazes.NAME] / [firefighter.NAME])."""
    for table, kind in (("mazes", "maze"), ("firefighter", "firefighter")):
        entry = config.get(table, {}).get(name)
        if entry is not None:
            if "layout" not in entry:
                raise ValueError(f"[{table}.{name}]: missing 'layout'")
            return parse_grid(entry["layout"], kind=kind, start=entry.get("start"), name=name)
    known = sorted(config.get("mazes", {})) + sorted(config.get("firefighter", {}))
    raise ValueError(f"unknown maze {name!r}; the config has {', '.join(known) or 'none'}")


def solve_options(config: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """Keyword arguments of solve_policy from the [solver] table for a grid kind."""
    opts = _solver_options(config)
    out: dict[str, Any] = {}
    for key in ("epsilon", "p_slip", "softmax_tau", "mix_lambda"):
        if key in opts:
            out[key] = opts[key]
    g = opts.get("gamma_maze" if kind == "maze" else "gamma_firefighter")
    if g is not None:
        out["gamma"] = g
    return out


def table_rows(
    grids: Sequence[Grid], orders: Sequence[str], options: Mapping[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Rows {"maze", "policy", "steps", "err_p"} per grid x (mdp_s, mdp_b, pred_action); mdp_b is the
    mean over orders (steps too, though every ordering has the same length when psi is optimal)."""
    options = dict(options or {})
    rows: list[dict[str, Any]] = []
    for grid in grids:
        opts = {k: v for k, v in options.items() if k != "gamma" or grid.kind == "maze"}
        for policy in TABLE_POLICIES:
            if policy == "mdp_b":
                sols = [solve_policy(grid, f"mdp_b:{o}", **opts) for o in orders]
                steps = float(np.mean([s.steps for s in sols]))
                err = float(np.mean([s.err_p for s in sols]))
            else:
                sol = solve_policy(grid, policy, **opts)
                steps, err = sol.steps, sol.err_p
            rows.append({"maze": grid.name, "policy": policy, "steps": _tidy(steps), "err_p": _tidy(err)})
    return rows


def _tidy(x: float) -> float | int:
    """Round away VI noise (1e-9) so exact table values print as in the paper; integers as int."""
    if not math.isfinite(x):
        return x
    r = round(x, 9)
    return int(r) if r == int(r) else r


def policy_table(config: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The paper's Table 1 model columns for every test-phase maze ([mazes.X] test_phase = true)."""
    mazes = config.get("mazes", {})
    names = [n for n, entry in mazes.items() if entry.get("test_phase", False)]
    grids = [config_grid(config, n) for n in names]
    return table_rows(grids, config_orders(config), solve_options(config, "maze"))
