"""MDP-s, MDP-b(order), pOAMDP action/state predictability policies, and the softmax observer.

Every policy is an (S, A) array of action probabilities over the model's action order (ACTIONS for
mazes and firefighter grids, ORIENTED_ACTIONS for the oriented robot); terminal rows are uniform
(the agent never acts there; the figures draw all four arrows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import IllDefinedProblemError
from solver.sparse import ACTION_LETTERS, SparseMDP
from solver.value_iteration import ValueResult, value_iteration

DEFAULT_EPSILON = 1e-3
# Beliefs are sums of products of rational probabilities: ties are equal up to rounding only.
TIE_TOLERANCE = 1e-9
POLICY_KINDS: tuple[str, ...] = ("mdp_s", "mdp_b", "pred_action", "pred_state", "random")


def default_eta(epsilon: float, gamma: float) -> float:
    """Residual threshold of value iteration (eta << epsilon; see docs/solver.md).

    gamma = 1: epsilon * 1e-3 (the paper only asks eta << epsilon, with no guarantee in SSPs);
    gamma < 1: epsilon (1 - gamma) / gamma * 1e-3, a thousand times tighter than the paper's bound,
    so V is within epsilon / 1000 of V* and VI's error cannot eat the 2 epsilon margin of psi.
    """
    if gamma >= 1.0:
        return epsilon * 1e-3
    return epsilon * (1.0 - gamma) / gamma * 1e-3


def solve_values(
    mdp: SparseMDP, *, epsilon: float = DEFAULT_EPSILON, max_sweeps: int = 1_000_000
) -> ValueResult:
    """Value iteration to the default eta for epsilon (raises NotConvergedError at max_sweeps)."""
    return value_iteration(mdp, eta=default_eta(epsilon, mdp.gamma), max_sweeps=max_sweeps)


def epsilon_optimal_sets(result: ValueResult, terminal: np.ndarray, epsilon: float) -> np.ndarray:
    """psi (S, A) bool: Q(s, a) >= V(s) - 2 epsilon (the text's '<=' is a typo); terminals True."""
    V = result.Q.max(axis=1)
    psi = result.Q >= V[:, None] - 2.0 * epsilon
    if terminal.size:
        psi[terminal] = True
    return psi


def uniform_over(mask: np.ndarray) -> np.ndarray:
    """(S, A) probabilities uniform over the True actions of mask (S, A); rows must be non-empty."""
    m = mask.astype(np.float64)
    return m / m.sum(axis=1, keepdims=True)


def parse_order(order: str, letters: str = ACTION_LETTERS) -> tuple[int, ...]:
    """'urdl' -> action indices (0, 1, 2, 3); raises ValueError unless a permutation of letters
    (the model's one letter per action: "urdl" for mazes, "flr" for the oriented robot)."""
    if not isinstance(order, str) or sorted(order) != sorted(letters):
        raise ValueError(
            f"mdp_b order {order!r} must be a permutation of the letters {' '.join(letters)}"
            f" (e.g. {letters!r})"
        )
    return tuple(letters.index(ch) for ch in order)


def biased_policy(
    psi: np.ndarray,
    order: str,
    terminal: np.ndarray | None = None,
    letters: str = ACTION_LETTERS,
) -> np.ndarray:
    """mdp_b: the first action of psi (S, A) in the order ('urdl'...), deterministic (S, A)."""
    idx = parse_order(order, letters)
    pi = np.zeros(psi.shape)
    chosen = np.full(psi.shape[0], -1)
    for a in reversed(idx):
        chosen = np.where(psi[:, a], a, chosen)
    pi[np.arange(psi.shape[0]), chosen] = 1.0
    if terminal is not None and terminal.size:
        pi[terminal] = 1.0 / psi.shape[1]
    return pi


def snap_ties(Q: np.ndarray, tol: float) -> np.ndarray:
    """Q (S, A) with every value within tol of its row's max raised to the max: ties of V* that
    value iteration left unequal by its own error (~1e-9 on the firefighter grids, where gamma < 1
    stops VI before values are exact) would otherwise decide a softmax observer's argmax."""
    top = Q.max(axis=1, keepdims=True)
    return np.where(Q >= top - tol, top, Q)


def softmax_policy(Q: np.ndarray, tau: float, terminal: np.ndarray | None = None) -> np.ndarray:
    """BST observer model: pi(a|s) proportional to exp(Q(s, a) / tau), (S, A)."""
    if not tau > 0.0:
        raise ValueError(f"softmax temperature tau must be > 0, got {tau}")
    z = (Q - Q.max(axis=1, keepdims=True)) / tau
    e = np.exp(z)
    pi = e / e.sum(axis=1, keepdims=True)
    if terminal is not None and terminal.size:
        pi[terminal] = 1.0 / Q.shape[1]
    return pi


def action_prediction(observer: np.ndarray) -> np.ndarray:
    """pred(a|s) (S, A): the observer predicts uniformly in the argmax of b_s(a) = observer(a|s)."""
    best = observer >= observer.max(axis=1, keepdims=True) - TIE_TOLERANCE
    return uniform_over(best)


def state_prediction(mdp: SparseMDP, observer: np.ndarray) -> np.ndarray:
    """pred(s'|s) per outcome (S, A, K): uniform over argmax b_s(s') = sum_a pi(a|s) T(s,a,s')."""
    S, A, K = mdp.succ.shape
    succ = mdp.succ.reshape(S, A * K).astype(np.int64)
    weight = (observer[:, :, None] * mdp.prob).reshape(S, A * K)
    keys = np.arange(S, dtype=np.int64)[:, None] * S + succ
    uniq, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(S, A * K)
    belief = np.bincount(inverse.ravel(), weights=weight.ravel(), minlength=uniq.size)
    owner = uniq // S
    top = np.full(S, -np.inf)
    np.maximum.at(top, owner, belief)
    in_argmax = belief >= top[owner] - TIE_TOLERANCE
    n_best = np.bincount(owner[in_argmax], minlength=S)
    pred_uniq = np.where(in_argmax, 1.0 / np.maximum(n_best[owner], 1), 0.0)
    return pred_uniq[inverse].reshape(S, A, K)


def prediction_reward(mdp: SparseMDP, observer: np.ndarray, target: str) -> np.ndarray:
    """R_pred(s, a, s') = pred(theta|s) - 1 (S, A, K), target 'action' or 'state'; 0 in terminal."""
    S, A, K = mdp.succ.shape
    if target == "action":
        pred = np.broadcast_to(action_prediction(observer)[:, :, None], (S, A, K))
    elif target == "state":
        pred = state_prediction(mdp, observer)
    else:
        raise ValueError(f"unknown prediction target {target!r}; expected 'action' or 'state'")
    reward = pred - 1.0
    if mdp.terminal.size:
        reward[mdp.terminal] = 0.0
    return np.ascontiguousarray(reward)


def reaches_terminal(mdp: SparseMDP, support: np.ndarray) -> np.ndarray:
    """bool (S,): a terminal is reachable from s in the support graph of support (S, A) bool."""
    S = mdp.n_states
    term = mdp.terminal if mdp.terminal.size else np.zeros(S, dtype=bool)
    edge = support[:, :, None] & (mdp.prob > 0.0)
    src = np.broadcast_to(np.arange(S)[:, None, None], edge.shape)[edge]
    dst = mdp.succ[edge].astype(np.int64)
    # reverse CSR: for each state, the states that can move into it
    order = np.argsort(dst, kind="stable")
    preds = src[order]
    starts = np.searchsorted(dst[order], np.arange(S + 1))
    good = term.copy()
    frontier = np.flatnonzero(good)
    while frontier.size:
        lo, hi = starts[frontier], starts[frontier + 1]
        lengths = hi - lo
        total = int(lengths.sum())
        if total == 0:
            break
        # concatenated ranges lo[i]:hi[i] without a Python loop
        idx = np.arange(total) + np.repeat(lo - np.cumsum(lengths) + lengths, lengths)
        cand = np.unique(preds[idx])
        cand = cand[~good[cand]]
        good[cand] = True
        frontier = cand
    return good


def reachable_from(mdp: SparseMDP, support: np.ndarray, start: int) -> np.ndarray:
    """bool (S,): states reachable from start following support (S, A) bool (terminals not left)."""
    S = mdp.n_states
    term = mdp.terminal if mdp.terminal.size else np.zeros(S, dtype=bool)
    edge = support[:, :, None] & (mdp.prob > 0.0)
    seen = np.zeros(S, dtype=bool)
    seen[start] = True
    frontier = np.array([start])
    while frontier.size:
        live = frontier[~term[frontier]]
        nxt = np.unique(mdp.succ[live][edge[live]])
        nxt = nxt[~seen[nxt]]
        seen[nxt] = True
        frontier = nxt
    return seen


def free_cycles(mdp: SparseMDP, start: int | None = None) -> np.ndarray:
    """bool (S,): non-terminal states of an end component whose actions never cost anything.

    The largest set E of non-terminal states in which every state keeps an action whose outcomes
    all have reward >= 0 and stay in E (found by pruning to a fixed point); restricted to the states
    reachable from start when given. With gamma = 1 such a set is where assumption (A1) fails: a
    policy looping in E forever is worth >= 0 and VI's fixed point is no longer unique.
    """
    S = mdp.n_states
    term = mdp.terminal if mdp.terminal.size else np.zeros(S, dtype=bool)
    live = mdp.prob > 0.0
    free = ~(live & (mdp.reward < 0.0)).any(axis=2)  # (S, A)
    inside = ~term
    while True:
        stays = ~(live & ~inside[mdp.succ]).any(axis=2)  # (S, A): every outcome stays inside
        keep = inside & (free & stays).any(axis=1)
        if (keep == inside).all():
            break
        inside = keep
    if start is not None and inside.any():
        inside &= reachable_from(mdp, np.ones(mdp.succ.shape[:2], dtype=bool), start)
    return inside


def check_proper(
    mdp: SparseMDP,
    support: np.ndarray,
    *,
    start: int | None = None,
    what: str = "policy",
    value: np.ndarray | None = None,
) -> None:
    """Raise IllDefinedProblemError unless the support policy reaches a terminal from every state
    (reachable from start, when given), or when value (S,), VI's answer, sits below 0 on a free
    cycle (VI stopped on a non-maximal fixed point: the optimum loops). SSPs only (gamma = 1)."""
    if mdp.gamma < 1.0:
        return
    if value is not None:
        loops = free_cycles(mdp, start)
        if (loops & (value < -2.0 * DEFAULT_EPSILON)).any():
            n = int(loops.sum())
            raise IllDefinedProblemError(
                f"ill-defined SSP: the {what} problem has {n} state(s) (first: state"
                f" {int(np.flatnonzero(loops)[0])}) where looping forever costs nothing, which"
                " beats"
                " every way to a terminal state: its optimal policy is improper (assumption A1"
                " fails, as in the paper's state-predictability counterexample). Use gamma < 1 or"
                " mix the reward with the task reward (mix_lambda)."
            )
    good = reaches_terminal(mdp, support)
    scope = reachable_from(mdp, support, start) if start is not None else np.ones_like(good)
    bad = np.flatnonzero(scope & ~good)
    if bad.size:
        raise IllDefinedProblemError(
            f"ill-defined SSP: the epsilon-optimal {what} is improper, it never reaches a terminal"
            f" state from {bad.size} state(s) (first: state {int(bad[0])}); with gamma = 1 its"
            " value"
            " is not a shortest-path cost (the paper's state-predictability counterexample)."
            " Use gamma < 1 or mix the reward with the task reward (mix_lambda)."
        )


@dataclass(frozen=True, eq=False)
class PolicyArrays:
    """Everything a policy needs, as arrays.

    task:       ValueResult of the task MDP (V, Q)
    task_psi:   bool (S, A) epsilon-optimal sets of the task (mdp_s's support)
    observer:   (S, A) the observer's model of the agent (mdp_s, or softmax with tau)
    agent_psi:  bool (S, A) the agent policy's support (its epsilon-optimal set for pred_*)
    agent:      (S, A) the agent's action probabilities
    pred_value: ValueResult of the pOAMDP (pred_* only)
    """

    task: ValueResult
    task_psi: np.ndarray
    observer: np.ndarray
    agent_psi: np.ndarray
    agent: np.ndarray
    pred_value: ValueResult | None


def split_policy_name(policy: str, letters: str = ACTION_LETTERS) -> tuple[str, str | None]:
    """'mdp_b:urdl' -> ('mdp_b', 'urdl'); raises ValueError on an unknown name or order (a
    permutation of letters, the model's order alphabet)."""
    kind, _, arg = policy.partition(":")
    if kind not in POLICY_KINDS:
        raise ValueError(
            f"unknown policy {policy!r};"
            " expected mdp_s, mdp_b:ORDER, pred_action, pred_state or random"
        )
    if kind == "mdp_b":
        if not arg:
            raise ValueError(f"policy mdp_b needs an order, e.g. mdp_b:{letters}")
        parse_order(arg, letters)
        return kind, arg
    if arg:
        raise ValueError(f"policy {kind!r} takes no ':' argument (got {policy!r})")
    return kind, None


def compute_policy(
    mdp: SparseMDP,
    policy: str,
    *,
    epsilon: float = DEFAULT_EPSILON,
    start: int | None = None,
    hits_wall: np.ndarray | None = None,
    softmax_tau: float | None = None,
    mix_lambda: float | None = None,
    task: ValueResult | None = None,
    check_task: bool = True,
    letters: str = ACTION_LETTERS,
) -> PolicyArrays:
    """Solve the task MDP and derive the named policy (S, A); raises IllDefinedProblemError when an
    SSP's epsilon-optimal policy is improper. hits_wall (S, A) is needed by 'random' only; task, the
    task's ValueResult when already solved (several policies of one grid share it), check_task
    False when its properness was already checked; letters, the model's mdp_b order alphabet."""
    kind, order = split_policy_name(policy, letters)
    term = mdp.terminal if mdp.terminal.size else np.zeros(mdp.n_states, dtype=bool)
    if task is None:
        task = solve_values(mdp, epsilon=epsilon)
    task_psi = epsilon_optimal_sets(task, term, epsilon)
    if check_task:
        check_proper(mdp, task_psi, start=start, what="task policy (mdp_s)")
    mdp_s = uniform_over(task_psi)
    if softmax_tau is None:
        observer = mdp_s
    else:
        # VI leaves V within epsilon / 1000 of V* (default_eta): closer Q values are ties
        observer = softmax_policy(snap_ties(task.Q, 2e-3 * epsilon), softmax_tau, term)
    pred_value = None
    if kind == "mdp_s":
        agent_psi, agent = task_psi, mdp_s
    elif kind == "mdp_b":
        assert order is not None
        agent = biased_policy(task_psi, order, term, letters)
        agent_psi = agent > 0.0
    elif kind == "random":
        if hits_wall is None:
            raise ValueError("the random policy needs the hits_wall (S, A) mask")
        agent_psi = ~hits_wall
        agent_psi[term] = True
        empty = ~agent_psi.any(axis=1)
        agent_psi[empty] = True  # a cell walled on all sides: every action is as good
        agent = uniform_over(agent_psi)
    else:
        target = "action" if kind == "pred_action" else "state"
        reward = prediction_reward(mdp, observer, target)
        if mix_lambda is not None:
            if not 0.0 <= mix_lambda <= 1.0:
                raise ValueError(f"mix_lambda must be in [0, 1], got {mix_lambda}")
            reward = mix_lambda * reward + (1.0 - mix_lambda) * mdp.reward
        pomdp = mdp.with_reward(reward)
        pred_value = solve_values(pomdp, epsilon=epsilon)
        agent_psi = epsilon_optimal_sets(pred_value, term, epsilon)
        check_proper(pomdp, agent_psi, start=start, what=f"{kind} policy", value=pred_value.V)
        agent = uniform_over(agent_psi)
    return PolicyArrays(task, task_psi, observer, agent_psi, agent, pred_value)
