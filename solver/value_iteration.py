"""Value iteration and policy evaluation on the sparse MDP form: residual stop, NotConvergedError.

Methods: "jacobi" (synchronous sweeps, the reference); "gauss_seidel" (in-place sweeps, states
relabelled by BFS distance to a terminal, a first pass that reads only swept states, then sorted by
value); "auto" (Gauss-Seidel: fewer sweeps on every maze measured, ~10^4x fewer on perfect mazes).
Every method stops only once a plain synchronous backup of the returned V moves no value by eta or
more. For an SSP with several fixed points (zero-cost improper cycles) methods may stop at different
ones; with a unique fixed point they agree within tolerance.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from solver import kernels
from solver.errors import NotConvergedError
from solver.sparse import SparseMDP

METHODS: tuple[str, ...] = ("auto", "jacobi", "gauss_seidel")


@dataclass(frozen=True)
class ValueResult:
    """V (S,) optimal values; Q (S, A) action values of V; sweeps done; residual of the last one."""

    V: np.ndarray
    Q: np.ndarray
    sweeps: int
    residual: float


@dataclass(frozen=True)
class _Arrays:
    """The kernels' view of an MDP: prob and rbar = sum_k prob * reward as lossless codes."""

    offset: np.ndarray
    pcode: np.ndarray
    ptab: np.ndarray
    rcode: np.ndarray
    rtab: np.ndarray
    terminal: np.ndarray
    gamma: float

    def kernel_args(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (self.offset, self.pcode, self.ptab, self.rcode, self.rtab, self.terminal)

    def relabelled(self, order: np.ndarray) -> _Arrays:
        offset, pcode, rcode, term = kernels.relabel(
            self.offset, self.pcode, self.rcode, self.terminal, order
        )
        offset = kernels.narrow_offsets(offset)
        return _Arrays(offset, pcode, self.ptab, rcode, self.rtab, term, self.gamma)

    def bytes_per_sweep(self) -> int:
        """Bytes one sweep reads from the model and V, plus the V it writes."""
        S = self.terminal.size
        deterministic = self.offset.shape[2] == 1 and self.ptab.size == 1 and self.ptab[0] == 1.0
        model = self.offset.nbytes + self.rcode.nbytes + self.terminal.nbytes
        return int(model + (0 if deterministic else self.pcode.nbytes) + 16 * S)


def _terminal_mask(mdp: SparseMDP) -> np.ndarray:
    term = np.asarray(mdp.terminal, dtype=bool)
    if term.size == 0:
        return np.zeros(mdp.n_states, dtype=bool)
    if term.shape != (mdp.n_states,):
        raise ValueError(f"terminal has shape {term.shape}, expected ({mdp.n_states},)")
    return np.ascontiguousarray(term)


def _prepare(mdp: SparseMDP) -> _Arrays:
    S = mdp.n_states
    succ = np.ascontiguousarray(mdp.succ, dtype=np.int32)
    prob = np.ascontiguousarray(mdp.prob, dtype=np.float64)
    reward = np.ascontiguousarray(mdp.reward, dtype=np.float64)
    if succ.ndim != 3 or prob.shape != succ.shape or reward.shape != succ.shape:
        raise ValueError(
            f"succ, prob, reward must share one (S, A, K) shape; got {succ.shape}, {prob.shape}, "
            f"{reward.shape}"
        )
    # The kernels do not bounds-check; one pass over succ here is cheaper than a silent wrong read.
    if succ.size and (succ.min() < 0 or succ.max() >= S):
        raise ValueError(f"succ holds indices outside [0, {S})")
    rbar = kernels.expected_reward(prob, reward)
    K = succ.shape[2]
    used = prob.reshape(-1, K).any(axis=0) if succ.size else np.ones(K, dtype=bool)
    if not used.all() and used.any():
        succ = np.ascontiguousarray(succ[:, :, used])
        prob = np.ascontiguousarray(prob[:, :, used])
    offset = kernels.narrow_offsets(succ - np.arange(S, dtype=np.int64)[:, None, None])
    pcode, ptab = kernels.encode(prob)
    rcode, rtab = kernels.encode(rbar)
    return _Arrays(offset, pcode, ptab, rcode, rtab, _terminal_mask(mdp), float(mdp.gamma))


def q_values(mdp: SparseMDP, V: np.ndarray) -> np.ndarray:
    """Q (S, A) = sum_k prob * (reward + gamma * V[succ]); terminal rows are 0."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    if V.shape != (mdp.n_states,):
        raise ValueError(f"V has shape {V.shape}, expected ({mdp.n_states},)")
    return kernels.q_table(
        np.ascontiguousarray(mdp.succ, dtype=np.int32),
        np.ascontiguousarray(mdp.prob, dtype=np.float64),
        np.ascontiguousarray(mdp.reward, dtype=np.float64),
        _terminal_mask(mdp),
        float(mdp.gamma),
        V,
    )


def _not_converged(
    what: str, sweeps: int, residual: float, eta: float, gamma: float
) -> NotConvergedError:
    if not np.isfinite(residual):
        why = f"values became non-finite after {sweeps} sweeps (eta {eta:.3g})."
    else:
        why = f"{sweeps} sweeps done, residual {residual:.3g} still >= eta {eta:.3g}."
    hint = (
        " With gamma = 1 (an SSP) this usually means the problem has improper policies: some policy"
        " never reaches a terminal state, so values drift or diverge."
        if gamma >= 1.0
        else " Raise max_sweeps or eta."
    )
    return NotConvergedError(f"{what} did not converge: {why}{hint}")


def _check_args(method: str, eta: float, max_sweeps: int) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
    if not eta > 0:
        raise ValueError(f"eta must be > 0, got {eta}")
    if max_sweeps < 1:
        raise ValueError(f"max_sweeps must be >= 1, got {max_sweeps}")


def value_iteration(
    mdp: SparseMDP,
    *,
    eta: float,
    max_sweeps: int = 1_000_000,
    method: str = "auto",
    V0: np.ndarray | None = None,
) -> ValueResult:
    """Bellman optimality backups until max|V_k+1 - V_k| < eta; terminals fixed at 0.

    V (S,) in reward units; Q (S, A). Raises NotConvergedError after max_sweeps sweeps.
    """
    _check_args(method, eta, max_sweeps)
    arr = _prepare(mdp)
    S = mdp.n_states
    V = np.zeros(S) if V0 is None else np.array(V0, dtype=np.float64).reshape(S)
    V[arr.terminal] = 0.0
    if method == "jacobi":
        V, sweeps, residual = _jacobi_optimal(arr, V, eta, max_sweeps)
    else:
        known = _remembered_order(mdp)
        V, sweeps, residual = _gauss_seidel_optimal(
            arr, V, eta, max_sweeps, first_pass=V0 is None, order=known
        )
        if known is None:
            _remember_order(mdp, np.argsort(-V, kind="stable").astype(np.int32))
    Q = kernels.q_table_rbar(*arr.kernel_args(), arr.gamma, V)
    return ValueResult(V, Q, sweeps, residual)


def _jacobi_optimal(
    arr: _Arrays, V: np.ndarray, eta: float, max_sweeps: int
) -> tuple[np.ndarray, int, float]:
    W = np.empty_like(V)
    residual = np.inf
    for sweep in range(1, max_sweeps + 1):
        residual = kernels.jacobi_sweep(*arr.kernel_args(), arr.gamma, V, W)
        V, W = W, V
        if residual < eta:
            return V, sweep, residual
        if not np.isfinite(residual):
            raise _not_converged("value iteration", sweep, residual, eta, arr.gamma)
    raise _not_converged("value iteration", max_sweeps, residual, eta, arr.gamma)


# Sweep orders remembered per dynamics (the succ and prob array objects), from the first solve on
# them. The pOAMDP and every policy evaluation reuse the task MDP's arrays (SparseMDP.with_reward),
# and the task's value order suits them far better than their own (their zero-cost moves leave
# ties): on a 30%-wall 1000 x 1000 maze the pOAMDP needs 24 sweeps instead of ~290. Any order has
# the same fixed point, so this changes speed only; identity is checked through weak references.
_ORDER_MEMO: dict[tuple[int, int], tuple[weakref.ref, weakref.ref, np.ndarray]] = {}
_ORDER_MEMO_SIZE = 8


def _remembered_order(mdp: SparseMDP) -> np.ndarray | None:
    entry = _ORDER_MEMO.get((id(mdp.succ), id(mdp.prob)))
    if entry is None:
        return None
    succ_ref, prob_ref, order = entry
    if succ_ref() is not mdp.succ or prob_ref() is not mdp.prob or order.size != mdp.n_states:
        return None
    return order


def _remember_order(mdp: SparseMDP, order: np.ndarray) -> None:
    try:
        refs = weakref.ref(mdp.succ), weakref.ref(mdp.prob)
    except TypeError:  # not weak-referenceable (not an ndarray): nothing to key on safely
        return
    key = (id(mdp.succ), id(mdp.prob))
    _ORDER_MEMO.pop(key, None)
    while len(_ORDER_MEMO) >= _ORDER_MEMO_SIZE:
        _ORDER_MEMO.pop(next(iter(_ORDER_MEMO)))
    _ORDER_MEMO[key] = (refs[0], refs[1], order)


# Sweeps after which Gauss-Seidel re-sorts states by decreasing current value (first solve only).
# Each backup reads its successors, and the successors of a state on a good path are worth more
# than it (every move costs), so high values first is close to a topological order of the optimal
# policy; BFS hop distance is not, once slips make longer paths faster. 30%-wall mazes at
# 1000 x 1000: 198 -> 21 sweeps.
_REORDER_AFTER = (1, 10)


def _by_value(
    arr: _Arrays, order: np.ndarray, V: np.ndarray
) -> tuple[_Arrays, np.ndarray, np.ndarray]:
    """Relabel arr (in `order`) by decreasing V: arrays, composed order, local permutation."""
    local = np.argsort(-V, kind="stable").astype(np.int32)
    return arr.relabelled(local), order[local], local


def _gauss_seidel_optimal(
    arr: _Arrays,
    V: np.ndarray,
    eta: float,
    max_sweeps: int,
    *,
    first_pass: bool,
    order: np.ndarray | None,
) -> tuple[np.ndarray, int, float]:
    S, A = arr.rcode.shape
    reorder_after = _REORDER_AFTER if order is None else ()
    if order is None:
        order = kernels.reverse_bfs_order(
            arr.offset, arr.pcode, arr.ptab, np.ones((S, A), dtype=bool), arr.terminal
        )
    rel = arr.relabelled(order)
    Vr = V[order]
    W = np.empty_like(Vr)
    residual = np.inf
    sweep = 0
    while sweep < max_sweeps:
        if sweep in reorder_after:
            rel, order, local = _by_value(rel, order, Vr)
            Vr = Vr[local]
        args = rel.kernel_args()
        if sweep == 0 and first_pass:
            change = kernels.gauss_seidel_first_pass(*args, arr.gamma, Vr)
        else:
            change = kernels.gauss_seidel_sweep(*args, arr.gamma, Vr)
        sweep += 1
        if not np.isfinite(change):
            raise _not_converged("value iteration", sweep, change, eta, arr.gamma)
        if change < eta:
            # An in-place sweep's change is not the Bellman residual; a synchronous backup decides.
            residual = kernels.jacobi_sweep(*args, arr.gamma, Vr, W)
            if residual < eta:
                out = np.empty(S)
                out[order] = W
                return out, sweep, residual
        residual = change
    raise _not_converged("value iteration", max_sweeps, residual, eta, arr.gamma)


def policy_evaluation(
    mdp: SparseMDP,
    policy: np.ndarray,
    *,
    eta: float,
    max_sweeps: int = 1_000_000,
    method: str = "auto",
) -> np.ndarray:
    """V^pi (S,) of policy (S, A) (action probabilities per state); sweeps until residual < eta."""
    _check_args(method, eta, max_sweeps)
    arr = _prepare(mdp)
    S, A = arr.rcode.shape
    pi = np.ascontiguousarray(policy, dtype=np.float64)
    if pi.shape != (S, A):
        raise ValueError(f"policy has shape {pi.shape}, expected ({S}, {A})")
    V = np.zeros(S)
    residual = np.inf
    if method == "jacobi":
        W = np.empty_like(V)
        for sweep in range(1, max_sweeps + 1):
            residual = kernels.jacobi_policy_sweep(*arr.kernel_args(), arr.gamma, pi, V, W)
            V, W = W, V
            if residual < eta:
                return V
            if not np.isfinite(residual):
                raise _not_converged("policy evaluation", sweep, residual, eta, arr.gamma)
        raise _not_converged("policy evaluation", max_sweeps, residual, eta, arr.gamma)
    # Without a remembered order: distance to a terminal along the policy's own moves, a topological
    # order for a deterministic proper policy (one sweep is then exact). Re-sorting by value, which
    # helps the optimality sweeps, slows these down (zero-cost moves tie), so it is not done here.
    order = _remembered_order(mdp)
    if order is None:
        order = kernels.reverse_bfs_order(arr.offset, arr.pcode, arr.ptab, pi > 0.0, arr.terminal)
    rel = arr.relabelled(order)
    pi_r = np.ascontiguousarray(pi[order])
    W = np.empty_like(V)
    args = rel.kernel_args()
    for sweep in range(1, max_sweeps + 1):
        change = kernels.gauss_seidel_policy_sweep(*args, arr.gamma, pi_r, V)
        if not np.isfinite(change):
            raise _not_converged("policy evaluation", sweep, change, eta, arr.gamma)
        if change < eta:
            residual = kernels.jacobi_policy_sweep(*args, arr.gamma, pi_r, V, W)
            if residual < eta:
                out = np.empty(S)
                out[order] = W
                return out
        residual = change
    raise _not_converged("policy evaluation", max_sweeps, residual, eta, arr.gamma)


def _numpy_value_iteration(
    mdp: SparseMDP, *, eta: float, max_sweeps: int = 1_000_000
) -> ValueResult:
    """Plain vectorised-numpy Jacobi value iteration: the independent reference of the tests."""
    term = _terminal_mask(mdp)
    V = np.zeros(mdp.n_states)
    for sweep in range(1, max_sweeps + 1):
        Q = np.einsum("sak,sak->sa", mdp.prob, mdp.reward + mdp.gamma * V[mdp.succ])
        Q[term] = 0.0
        V_new = Q.max(axis=1)
        residual = float(np.max(np.abs(V_new - V)))
        V = V_new
        if residual < eta:
            Q = np.einsum("sak,sak->sa", mdp.prob, mdp.reward + mdp.gamma * V[mdp.succ])
            Q[term] = 0.0
            return ValueResult(V, Q, sweep, residual)
    raise _not_converged("value iteration", max_sweeps, residual, eta, mdp.gamma)
