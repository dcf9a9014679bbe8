"""Fused numba kernels for Bellman sweeps over successor index arrays (one pass over succ, prob, rbar).

Why numba: a fused single pass over the (S, A, K) index arrays is what reaches memory bandwidth; numpy
needs several temporaries per sweep (about 2x the peer at best) and numba is a pure-wheel dependency.

Shapes, for every kernel: succ int32 (S, A, K) successor indices; prob float32 or float64 (S, A, K);
rbar float64 (S, A) expected reward sum_k prob * reward; terminal bool (S,); V float64 (S,).
Gauss-Seidel kernels sweep states in index order: callers relabel states first (see `relabel`), so the
sweep reads every array sequentially instead of jumping around memory.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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


@njit(cache=True, nogil=True)
def jacobi_sweep(succ, prob, rbar, terminal, gamma, V, V_out):  # pragma: no cover - compiled
    """One synchronous optimality sweep V_out <- max_a Q(V); returns max |V_out - V|."""
    S, A, K = succ.shape
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            V_out[s] = 0.0
        else:
            best = -np.inf
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += prob[s, a, k] * V[succ[s, a, k]]
                q = rbar[s, a] + gamma * acc
                if q > best:
                    best = q
            V_out[s] = best
        d = abs(V_out[s] - V[s])
        if d > residual or d != d:  # NaN propagates, so divergence is never mistaken for convergence
            residual = d
    return residual


@njit(cache=True, nogil=True)
def jacobi_policy_sweep(succ, prob, rbar, terminal, gamma, policy, V, V_out):  # pragma: no cover
    """One synchronous evaluation sweep V_out <- sum_a policy * Q(V); returns max |V_out - V|."""
    S, A, K = succ.shape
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
                        acc += prob[s, a, k] * V[succ[s, a, k]]
                    v += w * (rbar[s, a] + gamma * acc)
            V_out[s] = v
        d = abs(V_out[s] - V[s])
        if d > residual or d != d:
            residual = d
    return residual


@njit(cache=True, nogil=True)
def gauss_seidel_sweep(succ, prob, rbar, terminal, gamma, V):  # pragma: no cover - compiled
    """One in-place optimality sweep in index order; returns the largest change made."""
    S, A, K = succ.shape
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            new = 0.0
        else:
            new = -np.inf
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += prob[s, a, k] * V[succ[s, a, k]]
                q = rbar[s, a] + gamma * acc
                if q > new:
                    new = q
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def gauss_seidel_policy_sweep(succ, prob, rbar, terminal, gamma, policy, V):  # pragma: no cover
    """One in-place evaluation sweep in index order; returns the largest change made."""
    S, A, K = succ.shape
    residual = 0.0
    for s in range(S):
        new = 0.0
        if not terminal[s]:
            for a in range(A):
                w = policy[s, a]
                if w != 0.0:
                    acc = 0.0
                    for k in range(K):
                        acc += prob[s, a, k] * V[succ[s, a, k]]
                    new += w * (rbar[s, a] + gamma * acc)
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def gauss_seidel_first_pass(succ, prob, rbar, terminal, gamma, V):  # pragma: no cover - compiled
    """First in-place optimality sweep, pessimistic where it can be; returns the largest change made.

    In a relabelled SSP (terminals first, then increasing distance to them), an action whose outcomes all
    land on lower indices has an exact value under "then follow what the first pass chose", a proper
    policy; the best such action gives the state the value of a proper policy (a lower bound for
    maximisation) instead of the optimistic 0 that makes plain sweeps crawl along corridors. A state
    with no such action gets an ordinary backup. Later sweeps are ordinary, so the fixed point and the
    final residual test are those of plain value iteration.
    """
    S, A, K = succ.shape
    residual = 0.0
    for s in range(S):
        if terminal[s]:
            new = 0.0
        else:
            best_done = -np.inf
            best_all = -np.inf
            for a in range(A):
                acc = 0.0
                done = True
                for k in range(K):
                    p = prob[s, a, k]
                    if p != 0.0:
                        t = succ[s, a, k]
                        acc += p * V[t]
                        if t >= s:
                            done = False
                q = rbar[s, a] + gamma * acc
                if q > best_all:
                    best_all = q
                if done and q > best_done:
                    best_done = q
            new = best_done if best_done > -np.inf else best_all
        d = abs(new - V[s])
        if d > residual or d != d:
            residual = d
        V[s] = new
    return residual


@njit(cache=True, nogil=True)
def reverse_bfs_order(succ, prob, active, terminal):  # pragma: no cover - compiled
    """States by increasing BFS distance to a terminal on the reverse graph (int32 (S,), new -> old).

    Edges are (s -> succ[s, a, k]) with prob > 0 and active[s, a]; states that reach no terminal
    follow in index order. With no terminals this is the identity.
    """
    S, A, K = succ.shape
    count = np.zeros(S + 1, dtype=np.int64)
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            if not active[s, a]:
                continue
            for k in range(K):
                if prob[s, a, k] != 0.0:
                    count[succ[s, a, k] + 1] += 1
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
                if prob[s, a, k] != 0.0:
                    t = succ[s, a, k]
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
def relabel(succ, prob, rbar, terminal, order):  # pragma: no cover - compiled
    """The same MDP with state order[i] renamed i: (succ, prob, rbar, terminal) in one pass."""
    S, A, K = succ.shape
    inv = np.empty(S, dtype=np.int32)
    for i in range(S):
        inv[order[i]] = i
    succ_r = np.empty_like(succ)
    prob_r = np.empty_like(prob)
    rbar_r = np.empty_like(rbar)
    term_r = np.empty_like(terminal)
    for i in range(S):
        s = order[i]
        term_r[i] = terminal[s]
        for a in range(A):
            rbar_r[i, a] = rbar[s, a]
            for k in range(K):
                succ_r[i, a, k] = inv[succ[s, a, k]]
                prob_r[i, a, k] = prob[s, a, k]
    return succ_r, prob_r, rbar_r, term_r


@njit(cache=True, nogil=True)
def q_table_rbar(succ, prob, rbar, terminal, gamma, V):  # pragma: no cover - compiled
    """Q (S, A) = rbar + gamma * sum_k prob * V[succ]; terminal rows are 0."""
    S, A, K = succ.shape
    Q = np.zeros((S, A))
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            acc = 0.0
            for k in range(K):
                acc += prob[s, a, k] * V[succ[s, a, k]]
            Q[s, a] = rbar[s, a] + gamma * acc
    return Q
