"""Expected errors, expected steps, visit counts, per-cell model errors and trajectory sampling."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np

# The config readers lived here; re-exported for the callers that import them from here.
from solver.config import (  # noqa: F401
    DEFAULT_ORDERS,
    config_grid,
    config_orders,
    solve_options,
)
from solver.errors import NotConvergedError
from solver.grid import Grid
from solver.models import GridModel, build_model
from solver.policies import (
    DEFAULT_EPSILON,
    PolicyArrays,
    action_prediction,
    compute_policy,
    prediction_reward,
    reachable_from,
    reaches_terminal,
    solve_values,
)
from solver.sparse import SparseMDP
from solver.value_iteration import policy_evaluation

EVAL_ETA = 1e-12
VISIT_TOL = 1e-13
FAST_SWEEPS = 64
DENSE_LIMIT = 3000


def _reachable_system(
    mdp: SparseMDP, policy: np.ndarray, start: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States reachable from start (sorted), I - gamma P_pi on them (terminal rows zeroed) and the
    start's local index: the exact linear system of a policy, for small reachable sets."""
    states = np.flatnonzero(reachable_from(mdp, policy > 0.0, start))
    n = states.size
    local = np.full(mdp.n_states, -1, dtype=np.int64)
    local[states] = np.arange(n)
    w = policy[states][:, :, None] * mdp.prob[states]
    keep = w > 0.0
    rows = np.broadcast_to(np.arange(n)[:, None, None], w.shape)[keep]
    P = np.zeros((n, n))
    np.add.at(P, (rows, local[mdp.succ[states]][keep]), w[keep])
    if mdp.terminal.size:
        P[mdp.terminal[states]] = 0.0
    return states, np.eye(n) - mdp.gamma * P, local[start]


def start_value(mdp: SparseMDP, policy: np.ndarray, start: int, reward: np.ndarray) -> float:
    """V^pi(start) under reward (S, A, K), discounting with mdp.gamma (policy proper if gamma = 1).

    On the paper's mazes the policies' supports are acyclic, so Gauss-Seidel sweeps are exact after
    one or two. Cyclic ones (random walks, firefighter loops) converge slowly: after FAST_SWEEPS the
    reachable states' linear system is solved directly when it has at most DENSE_LIMIT states.
    """
    pomdp = mdp.with_reward(np.ascontiguousarray(reward))
    try:
        return float(policy_evaluation(pomdp, policy, eta=EVAL_ETA, max_sweeps=FAST_SWEEPS)[start])
    except NotConvergedError:
        pass
    states, M, i0 = _reachable_system(mdp, policy, start)
    if states.size > DENSE_LIMIT:
        return float(policy_evaluation(pomdp, policy, eta=EVAL_ETA)[start])
    r = np.einsum("sa,sak,sak->s", policy[states], mdp.prob[states], reward[states])
    if mdp.terminal.size:
        r[mdp.terminal[states]] = 0.0
    return float(np.linalg.solve(M, r)[i0])


def expected_visits(
    mdp: SparseMDP, policy: np.ndarray, start: int, max_sweeps: int = 1_000_000
) -> np.ndarray:
    """Expected visits (S,) of each state from start (discounted by mdp.gamma; a terminal counts 1
    per arrival): the occupancy v = e0 + gamma P^T v.

    Propagated forward (exact once the mass left is below VISIT_TOL: a path's length for acyclic
    supports); a slowly mixing policy switches to the direct solve of the reachable states.
    """
    S = mdp.n_states
    w = (policy[:, :, None] * mdp.prob).ravel()
    src = np.broadcast_to(np.arange(S)[:, None, None], mdp.succ.shape).ravel()
    dst = mdp.succ.ravel()
    live = (w > 0.0) & (~mdp.terminal[src] if mdp.terminal.size else True)
    src, dst, w = src[live], dst[live], w[live]
    mass: np.ndarray = np.zeros(S)
    mass[start] = 1.0
    visits = mass.copy()
    switch = 4 * S + FAST_SWEEPS
    for sweep in range(max_sweeps):
        mass = mdp.gamma * np.bincount(dst, weights=w * mass[src], minlength=S)
        visits += mass
        if mass.sum() < VISIT_TOL:
            return visits
        if sweep == switch:
            states, M, i0 = _reachable_system(mdp, policy, start)
            if states.size <= DENSE_LIMIT:
                e0 = np.zeros(states.size)
                e0[i0] = 1.0
                out = np.zeros(S)
                out[states] = np.linalg.solve(M.T, e0)
                return out
    raise NotConvergedError(f"visit counts did not converge in {max_sweeps} sweeps")


@dataclass(frozen=True)
class Trajectory:
    """A sampled run: cells (moves + 1 cell names, start..end), actions (moves action names of the
    model: "up"... or "forward", "turn_left", "turn_right") and states (moves + 1 state keys, one
    per cell: "C3" for mazes, "C3:full" / "C3:empty" for firefighter, "C3:N" for oriented grids).
    A turn of the oriented robot repeats its cell in cells; states tell the headings apart."""

    cells: list[str]
    actions: list[str]
    states: list[str]

    @property
    def moves(self) -> int:
        return len(self.actions)


@dataclass(frozen=True, eq=False)
class PolicySolution:
    """A solved policy on a grid; every dict is keyed by state key: the paper cell name ("C3") for
    mazes, "C3:empty" / "C3:full" for firefighter grids, "C3:N" (N, E, S, W) for oriented grids.
    Action names are the model's (`actions`): up right down left, or forward turn_left turn_right.

    err_p:          expected observer errors, -V^pi(s0) under the action-predictability reward
    expected_moves: expected number of moves from the start to a terminal (inf for firefighter)
    steps:          expected_moves - 1, as the paper counts (first response excluded)
    psi:            the agent's epsilon-optimal actions (its policy's support), sorted names;
                    terminal cells list every action
    action_probs:   the agent's pi(a|s) for every action name
    cell_error:     1 - sum_a pi(a|s) pred(a|s), the probability that the observer mispredicts
    visits:         expected visits from the start (discounted for firefighter grids)
    observer_psi:   mdp_s's epsilon-optimal sets = the model observer's argmax (predicted) actions
    task_q:         Q(s, a) of the task MDP (reward units: -0.04 a move...; discounted with the
                    task's gamma), what a softmax observer pi(a|s) ~ exp(Q(s, a) / tau) is built
                    from; terminal states have 0 for every action
    """

    policy: str
    grid: Grid
    err_p: float
    expected_moves: float
    steps: float
    model: GridModel = field(repr=False)
    arrays: PolicyArrays = field(repr=False)

    @property
    def actions(self) -> tuple[str, ...]:
        """The model's action names, in the index order of its arrays."""
        return self.model.actions

    # Per-state views are built on first use: the table and the CLI need only a few of them.
    @cached_property
    def psi(self) -> dict[str, list[str]]:
        return _action_lists(self.arrays.agent_psi, self.model.state_keys, self.model.actions)

    @cached_property
    def observer_psi(self) -> dict[str, list[str]]:
        return _action_lists(self.arrays.task_psi, self.model.state_keys, self.model.actions)

    @cached_property
    def action_probs(self) -> dict[str, dict[str, float]]:
        return _per_action(self.arrays.agent, self.model.state_keys, self.model.actions)

    @cached_property
    def task_q(self) -> dict[str, dict[str, float]]:
        return _per_action(self.arrays.task.Q, self.model.state_keys, self.model.actions)

    @cached_property
    def cell_error(self) -> dict[str, float]:
        mdp = self.model.mdp
        pred = action_prediction(self.arrays.observer)
        err = 1.0 - np.einsum("sa,sa->s", self.arrays.agent, pred)
        if mdp.terminal.size:
            err[mdp.terminal] = 0.0
        return {k: float(err[i]) + 0.0 for i, k in enumerate(self.model.state_keys)}

    @cached_property
    def visits(self) -> dict[str, float]:
        v = expected_visits(self.model.mdp, self.arrays.agent, self.model.start_state)
        return {k: float(v[i]) for i, k in enumerate(self.model.state_keys)}

    def sample(self, rng: np.random.Generator, max_moves: int = 10_000) -> Trajectory:
        """Sample a run from the start (slippery slides included) until a terminal or max_moves."""
        return sample_trajectory(self.model, self.arrays.agent, rng, max_moves=max_moves)


def sample_trajectory(
    model: GridModel, policy: np.ndarray, rng: np.random.Generator, *, max_moves: int = 10_000
) -> Trajectory:
    """Sample states with rng (an explicit numpy Generator: no global seed) under policy (S, A)."""
    mdp = model.mdp
    term = mdp.terminal if mdp.terminal.size else np.zeros(mdp.n_states, dtype=bool)
    names = model.cell_names
    keys = model.state_keys
    s = model.start_state
    cells = [names[model.state_cell[s]]]
    states = [keys[s]]
    actions: list[str] = []
    cum_pi = np.cumsum(policy, axis=1)
    cum_p = np.cumsum(mdp.prob, axis=2)
    while not term[s] and len(actions) < max_moves:
        a = min(
            int(np.searchsorted(cum_pi[s], rng.random() * cum_pi[s, -1], side="right")),
            mdp.n_actions - 1,
        )
        k = int(np.searchsorted(cum_p[s, a], rng.random() * cum_p[s, a, -1], side="right"))
        k = min(k, mdp.prob.shape[2] - 1)
        s = int(mdp.succ[s, a, k])
        actions.append(model.actions[a])
        cells.append(names[model.state_cell[s]])
        states.append(keys[s])
    return Trajectory(cells, actions, states)


@cache
def _subsets(actions: tuple[str, ...]) -> tuple[tuple[str, ...], ...]:
    """Sorted action names of every subset of actions, indexed by its bit mask."""
    return tuple(
        tuple(sorted(a for i, a in enumerate(actions) if code >> i & 1))
        for code in range(1 << len(actions))
    )


def _action_lists(
    mask: np.ndarray, keys: list[str], actions: tuple[str, ...]
) -> dict[str, list[str]]:
    """{key: sorted action names} of a bool (S, A) mask."""
    subsets = _subsets(actions)
    codes = (mask.astype(np.int64) << np.arange(mask.shape[1])).sum(axis=1).tolist()
    return {k: list(subsets[c]) for k, c in zip(keys, codes, strict=True)}


def _per_action(
    table: np.ndarray, keys: list[str], actions: tuple[str, ...]
) -> dict[str, dict[str, float]]:
    """{key: {action name: value}} of a float (S, A) table."""
    rows = table.tolist()
    return {k: dict(zip(actions, row, strict=True)) for k, row in zip(keys, rows, strict=True)}


def evaluate(model: GridModel, arrays: PolicyArrays, policy: str) -> PolicySolution:
    """Score a policy: err_p (action-predictability reward, task gamma) and expected moves."""
    mdp = model.mdp
    s0 = model.start_state
    pi = arrays.agent
    term = mdp.terminal if mdp.terminal.size else np.zeros(mdp.n_states, dtype=bool)
    err = -start_value(mdp, pi, s0, prediction_reward(mdp, arrays.observer, "action"))
    moves = math.inf  # a firefighter run never ends
    if term.any():
        # moves are counted undiscounted, even when a maze is solved with gamma < 1
        support = pi > 0.0
        proper = mdp.gamma >= 1.0 or bool(
            reaches_terminal(mdp, support)[reachable_from(mdp, support, s0)].all()
        )
        if proper:
            undiscounted = SparseMDP(mdp.succ, mdp.prob, mdp.reward, mdp.terminal, 1.0)
            move_cost = np.where(term[:, None, None], 0.0, -np.ones(mdp.reward.shape))
            moves = -start_value(undiscounted, pi, s0, move_cost)
    return PolicySolution(
        policy=policy,
        grid=model.grid,
        err_p=float(err) + 0.0,
        expected_moves=float(moves),
        steps=float(moves) - 1.0,
        model=model,
        arrays=arrays,
    )


def iter_solutions(
    grid: Grid,
    policies: Sequence[str],
    *,
    p_slip: float = 0.5,
    epsilon: float = DEFAULT_EPSILON,
    gamma: float | None = None,
    softmax_tau: float | None = None,
    mix_lambda: float | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> Iterator[tuple[str, PolicySolution]]:
    """(policy, solution) of each policy in turn, on one model and one task solve; an error raised
    while a policy is being solved surfaces at its turn, so callers can say which it was.

    on_stage, when given, is called as each stage starts: "model", "task", then each policy's
    name (its turn: the policy and its evaluation). A caller's progress report; an exception it
    raises stops the solve. Unused, it costs nothing."""
    if not epsilon > 0.0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}")
    if on_stage is not None:
        on_stage("model")
    model = build_model(grid, p_slip=p_slip, gamma=gamma)
    if on_stage is not None:
        on_stage("task")
    task = solve_values(model.mdp, epsilon=epsilon)
    for i, policy in enumerate(policies):
        if on_stage is not None:
            on_stage(policy)
        arrays = compute_policy(
            model.mdp,
            policy,
            epsilon=epsilon,
            start=model.start_state,
            hits_wall=model.hits_wall,
            softmax_tau=softmax_tau,
            mix_lambda=mix_lambda,
            task=task,
            check_task=i == 0,
            letters=model.letters,
        )
        yield policy, evaluate(model, arrays, policy)


def solve_policies(
    grid: Grid,
    policies: Sequence[str],
    *,
    p_slip: float = 0.5,
    epsilon: float = DEFAULT_EPSILON,
    gamma: float | None = None,
    softmax_tau: float | None = None,
    mix_lambda: float | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> dict[str, PolicySolution]:
    """solve_policy for several policies of one grid, building the model and task solve once
    (on_stage: as iter_solutions)."""
    return dict(
        iter_solutions(
            grid,
            policies,
            p_slip=p_slip,
            epsilon=epsilon,
            gamma=gamma,
            softmax_tau=softmax_tau,
            mix_lambda=mix_lambda,
            on_stage=on_stage,
        )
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
    """Solve and score one policy ('mdp_s', 'mdp_b:urdl', 'pred_action', 'pred_state', 'random';
    on an oriented grid mdp_b orders are permutations of f l r: 'mdp_b:flr').

    gamma defaults to 1 (maze, oriented) or 0.99 (firefighter); p_slip is the probability of a
    2-cell move from a slippery cell. Raises ValueError on a bad name or option,
    IllDefinedProblemError (an SSP whose epsilon-optimal policy is improper) or NotConvergedError
    (sweep limit).
    """
    return solve_policies(
        grid,
        [policy],
        p_slip=p_slip,
        epsilon=epsilon,
        gamma=gamma,
        softmax_tau=softmax_tau,
        mix_lambda=mix_lambda,
    )[policy]
