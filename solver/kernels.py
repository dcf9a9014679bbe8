"""Fused numba kernels for Bellman sweeps: one pass over the successor index arrays per sweep.

Why numba: a fused single pass over the (S, A, K) arrays is what reaches memory bandwidth; numpy
needs several temporaries per sweep (about 2x the peer at best); numba is a pure-wheel dependency.

Shapes, for the sweep kernels: successors as offsets (S, A, K), succ = s + offset, int16 when they
fit (grids: about +-2 rows) else int32; probabilities as codes pcode (S, A, K) into a float64 table
ptab; expected rewards rbar = sum_k prob * reward as codes rcode (S, A) into rtab (see `encode`:
lossless, uint8 when at most 256 distinct values, as in every maze); terminal bool (S,); V float64
(S,). A sweep is bound by the bytes it reads, and offsets and codes cut them from 40 to 7 per
(state, action) in a 2-outcome maze (plus V).
Gauss-Seidel kernels sweep states in index order: callers relabel the states (see `relabel`) rather
than pass an order, so every array is read sequentially.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

_F = TypeVar("_F", bound=Callable[..., Any])


def njit(**options: Any) -> Callable[[_F], _F]:
    """numba.njit, typed as returning the function it compiles (mypy sees a Dispatcher)."""
    return cast(Callable[[_F], _F], numba.njit(**options))


@njit(cache=True, nogil=True)
def expected_reward(prob, reward):  # pragma: no cover - compiled
    """rbar (S, A) = sum_k prob * reward."""
    S, A, K = prob.shape
    rbar = np.empty((S, A))
    for s in range(S):
        for a in range(A):
            acc = 0.0
            for k in range(K):
                acc += prob[s, a, k] * reward[s, a, k]
            rbar[s, a] = acc
    return rbar


@njit(cache=True, nogil=True)
def q_table(succ, prob, reward, terminal, gamma, V):  # pragma: no cover - compiled
    """Q (S, A) = sum_k prob * (reward + gamma * V[succ]); terminal rows are 0."""
    S, A, K = succ.shape
    Q = np.zeros((S, A))
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            acc = 0.0
            for k in range(K):
                acc += prob[s, a, k] * (reward[s, a, k] + gamma * V[succ[s, a, k]])
            Q[s, a] = acc
    return Q


@njit(inline="always")
def _jacobi_sweep_body(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out, A, K, det
):  # pragma: no cover - compiled
    S = offset.shape[0]
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            V_out[s] = 0.0
        else:
            best = -np.inf
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += (1.0 if det else ptab[pcode[s, a, k]]) * V[s + offset[s, a, k]]
                best = max(best, rtab[rcode[s, a]] + gamma * acc)
            V_out[s] = best
        d = abs(V_out[s] - V[s])
        # d != d: a NaN propagates, so divergence is never mistaken for convergence
        if d > residual or d != d:
            residual = d
    return residual


@njit(cache=True, nogil=True)
def jacobi_sweep(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out
):  # pragma: no cover - compiled
    """One synchronous optimality sweep V_out <- max_a Q(V); returns max |V_out - V|."""
    A, K = offset.shape[1], offset.shape[2]
    # Constant A and K let LLVM unroll the inner loops: about 2x per sweep on the mazes.
    if A == 4 and K == 2:
        return _jacobi_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out, 4, 2, False
        )
    if A == 4 and K == 1:
        if ptab.size == 1 and ptab[0] == 1.0:  # deterministic: no probability reads
            return _jacobi_sweep_body(
                offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out, 4, 1, True
            )
        return _jacobi_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out, 4, 1, False
        )
    return _jacobi_sweep_body(
        offset, pcode, ptab, rcode, rtab, terminal, gamma, V, V_out, A, K, False
    )


@njit(inline="always")
def _jacobi_policy_sweep_body(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out, A, K, det
):  # pragma: no cover - compiled
    S = offset.shape[0]
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            V_out[s] = 0.0
        else:
            v = 0.0
            for a in range(A):
                w = policy[s, a]
                if w != 0.0:
                    acc = 0.0
                    for k in range(K):
                        acc += (1.0 if det else ptab[pcode[s, a, k]]) * V[s + offset[s, a, k]]
                    v += w * (rtab[rcode[s, a]] + gamma * acc)
            V_out[s] = v
        d = abs(V_out[s] - V[s])
        if d > residual or d != d:
            residual = d
    return residual


@njit(cache=True, nogil=True)
def jacobi_policy_sweep(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out
):  # pragma: no cover - compiled
    """One synchronous evaluation sweep V_out <- sum_a policy * Q(V); returns max |V_out - V|."""
    A, K = offset.shape[1], offset.shape[2]
    # Constant A and K let LLVM unroll the inner loops: about 2x per sweep on the mazes.
    if A == 4 and K == 2:
        return _jacobi_policy_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out, 4, 2, False
        )
    if A == 4 and K == 1:
        if ptab.size == 1 and ptab[0] == 1.0:  # deterministic: no probability reads
            return _jacobi_policy_sweep_body(
                offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out, 4, 1, True
            )
        return _jacobi_policy_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out, 4, 1, False
        )
    return _jacobi_policy_sweep_body(
        offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, V_out, A, K, False
    )


@njit(inline="always")
def _gauss_seidel_sweep_body(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V, A, K, det
):  # pragma: no cover - compiled
    S = offset.shape[0]
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            new = 0.0
        else:
            new = -np.inf
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += (1.0 if det else ptab[pcode[s, a, k]]) * V[s + offset[s, a, k]]
                new = max(new, rtab[rcode[s, a]] + gamma * acc)
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def gauss_seidel_sweep(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V
):  # pragma: no cover - compiled
    """One in-place optimality sweep in index order; returns the largest change made."""
    A, K = offset.shape[1], offset.shape[2]
    # Constant A and K let LLVM unroll the inner loops: about 2x per sweep on the mazes.
    if A == 4 and K == 2:
        return _gauss_seidel_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, V, 4, 2, False
        )
    if A == 4 and K == 1:
        if ptab.size == 1 and ptab[0] == 1.0:  # deterministic: no probability reads
            return _gauss_seidel_sweep_body(
                offset, pcode, ptab, rcode, rtab, terminal, gamma, V, 4, 1, True
            )
        return _gauss_seidel_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, V, 4, 1, False
        )
    return _gauss_seidel_sweep_body(
        offset, pcode, ptab, rcode, rtab, terminal, gamma, V, A, K, False
    )


@njit(inline="always")
def _gauss_seidel_policy_sweep_body(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, A, K, det
):  # pragma: no cover - compiled
    S = offset.shape[0]
    residual = 0.0
    for s in range(S):
        new = 0.0
        if not terminal[s]:
            for a in range(A):
                w = policy[s, a]
                if w != 0.0:
                    acc = 0.0
                    for k in range(K):
                        acc += (1.0 if det else ptab[pcode[s, a, k]]) * V[s + offset[s, a, k]]
                    new += w * (rtab[rcode[s, a]] + gamma * acc)
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def gauss_seidel_policy_sweep(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V
):  # pragma: no cover - compiled
    """One in-place evaluation sweep in index order; returns the largest change made."""
    A, K = offset.shape[1], offset.shape[2]
    # Constant A and K let LLVM unroll the inner loops: about 2x per sweep on the mazes.
    if A == 4 and K == 2:
        return _gauss_seidel_policy_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, 4, 2, False
        )
    if A == 4 and K == 1:
        if ptab.size == 1 and ptab[0] == 1.0:  # deterministic: no probability reads
            return _gauss_seidel_policy_sweep_body(
                offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, 4, 1, True
            )
        return _gauss_seidel_policy_sweep_body(
            offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, 4, 1, False
        )
    return _gauss_seidel_policy_sweep_body(
        offset, pcode, ptab, rcode, rtab, terminal, gamma, policy, V, A, K, False
    )


@njit(cache=True, nogil=True)
def gauss_seidel_first_pass(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V
):  # pragma: no cover - compiled
    """First in-place optimality sweep, never reading a not-yet-swept value; returns the max change.

    States come terminals first, then by distance to them, so lower indices are already swept. An
    action is scored as if its outcomes at indices >= s were worth V(s) itself:
    Q~ = (rbar + gamma * sum_{t < s} p V[t]) / (1 - gamma * p_rest), exact when p_rest = 0. Reading
    the initial 0 instead is optimistic in a maze (values are negative far from the goal), and that
    optimism, passed down the order, takes ~path-length sweeps to drain. A state with no action
    reaching a lower index gets an ordinary backup. Later sweeps are ordinary, so the fixed point
    and the final residual test are those of plain value iteration; only the starting point changes.
    """
    S, A, K = offset.shape
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            new = 0.0
        else:
            best_low = -np.inf
            best_all = -np.inf
            for a in range(A):
                acc_low = 0.0
                acc_all = 0.0
                p_low = 0.0
                for k in range(K):
                    p = ptab[pcode[s, a, k]]
                    t = s + offset[s, a, k]
                    v = p * V[t]
                    acc_all += v
                    if t < s:
                        acc_low += v
                        p_low += p
                best_all = max(best_all, rtab[rcode[s, a]] + gamma * acc_all)
                rest = gamma * (1.0 - p_low)
                if p_low > 0.0 and rest < 1.0:
                    best_low = max(best_low, (rtab[rcode[s, a]] + gamma * acc_low) / (1.0 - rest))
            new = best_low if best_low > -np.inf else best_all
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def reverse_bfs_order(offset, pcode, ptab, active, terminal):  # pragma: no cover - compiled
    """States by increasing BFS distance to a terminal on the reverse graph: int32 (S,), new -> old.

    Edges are (s -> s + offset[s, a, k]) with prob > 0 and active[s, a]; states that reach no
    terminal follow in index order. With no terminals this is the identity.
    """
    S, A, K = offset.shape
    count = np.zeros(S + 1, dtype=np.int64)
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            if not active[s, a]:
                continue
            for k in range(K):
                if ptab[pcode[s, a, k]] != 0.0:
                    count[s + offset[s, a, k] + 1] += 1
    for i in range(S):
        count[i + 1] += count[i]
    fill = count[:-1].copy()
    pred = np.empty(count[S], dtype=np.int32)
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            if not active[s, a]:
                continue
            for k in range(K):
                if ptab[pcode[s, a, k]] != 0.0:
                    t = s + offset[s, a, k]
                    pred[fill[t]] = s
                    fill[t] += 1
    order = np.empty(S, dtype=np.int32)
    seen = np.zeros(S, dtype=np.bool_)
    head = 0
    tail = 0
    for s in range(S):
        if terminal[s]:
            order[tail] = s
            seen[s] = True
            tail += 1
    while head < tail:
        t = order[head]
        head += 1
        for i in range(count[t], count[t + 1]):
            s = pred[i]
            if not seen[s]:
                seen[s] = True
                order[tail] = s
                tail += 1
    for s in range(S):
        if not seen[s]:
            order[tail] = s
            tail += 1
    return order


@njit(cache=True, nogil=True)
def relabel(offset, pcode, rcode, terminal, order):  # pragma: no cover - compiled
    """The same MDP with state order[i] renamed i: (offset, pcode, rcode, terminal), in one pass."""
    S, A, K = offset.shape
    inv = np.empty(S, dtype=np.int32)
    for i in range(S):
        inv[order[i]] = i
    # Relabelled offsets may outgrow int16: int32 here, the caller narrows them again if it can.
    offset_r = np.empty(offset.shape, dtype=np.int32)
    pcode_r = np.empty_like(pcode)
    rcode_r = np.empty_like(rcode)
    term_r = np.empty_like(terminal)
    for i in range(S):
        s = order[i]
        term_r[i] = terminal[s]
        for a in range(A):
            rcode_r[i, a] = rcode[s, a]
            for k in range(K):
                offset_r[i, a, k] = inv[s + offset[s, a, k]] - i
                pcode_r[i, a, k] = pcode[s, a, k]
    return offset_r, pcode_r, rcode_r, term_r


@njit(cache=True, nogil=True)
def q_table_rbar(
    offset, pcode, ptab, rcode, rtab, terminal, gamma, V
):  # pragma: no cover - compiled
    """Q (S, A) = rbar + gamma * sum_k prob * V[s + offset]; terminal rows are 0."""
    S, A, K = offset.shape
    Q = np.zeros((S, A))
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            acc = 0.0
            for k in range(K):
                acc += ptab[pcode[s, a, k]] * V[s + offset[s, a, k]]
            Q[s, a] = rtab[rcode[s, a]] + gamma * acc
    return Q


@njit(cache=True, nogil=True)
def _encode(flat, capacity):  # pragma: no cover - compiled
    """Distinct values of flat (by bits), each element's index among them, n (-1: overflow)."""
    bits = flat.view(np.int64)
    slots = np.full(capacity, -1, dtype=np.int64)
    table = np.empty(capacity // 2, dtype=np.float64)
    table_bits = np.empty(capacity // 2, dtype=np.int64)
    codes = np.empty(flat.size, dtype=np.int32)
    mask = capacity - 1
    n = 0
    for i in range(flat.size):
        b = bits[i]
        h = (b * -7046029254386353131) >> 17 & mask
        while True:
            j = slots[h]
            if j < 0:
                if n == capacity // 2:
                    return table, codes, -1
                slots[h] = n
                table[n] = flat[i]
                table_bits[n] = b
                codes[i] = n
                n += 1
                break
            if table_bits[j] == b:
                codes[i] = j
                break
            h = (h + 1) & mask
    return table, codes, n


def narrow_offsets(offset: np.ndarray) -> np.ndarray:
    """offset as int16 when every value fits (half the bytes per sweep of int32), else int32."""
    small = offset.size == 0 or (offset.min() >= -(1 << 15) and offset.max() < 1 << 15)
    return offset.astype(np.int16 if small else np.int32)


def encode(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(codes, table) with table[codes] == values; codes uint8, uint16 or int32 by table size."""
    flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
    table, codes, n = _encode(flat, 1 << 17)
    if n < 0:
        table, inverse = np.unique(flat, return_inverse=True)
        codes, n = inverse.astype(np.int32), table.size
    table = np.ascontiguousarray(table[:n])
    dtype = np.uint8 if n <= 1 << 8 else np.uint16 if n <= 1 << 16 else np.int32
    return codes.astype(dtype).reshape(values.shape), table
