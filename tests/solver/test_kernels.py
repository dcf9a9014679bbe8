"""The numba kernels one by one: lossless codes, BFS order, relabelling, sweeps against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from solver import kernels
from solver.value_iteration import _prepare
from tests.solver.test_value_iteration import chain, random_mdp


@pytest.mark.parametrize(
    "n_distinct, dtype", [(3, np.uint8), (256, np.uint8), (300, np.uint16), (70_000, np.int32)]
)
def test_encode_is_lossless_and_small(n_distinct: int, dtype: type) -> None:
    rng = np.random.default_rng(n_distinct)
    pool = rng.normal(size=n_distinct)
    pool[0] = 0.0
    values = np.concatenate([pool, rng.choice(pool, size=5000)])
    values = values[: values.size // 5 * 5].reshape(-1, 5)
    codes, table = kernels.encode(values)
    assert codes.dtype == dtype
    assert codes.shape == values.shape
    assert np.array_equal(table[codes], values)
    assert table.size == n_distinct


def numpy_sweep(mdp, V):
    Q = np.einsum("sak,sak->sa", mdp.prob, mdp.reward + mdp.gamma * V[mdp.succ])
    out = Q.max(axis=1)
    out[mdp.terminal] = 0.0
    return out


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_jacobi_sweep_equals_numpy(gamma: float) -> None:
    mdp = random_mdp(4, gamma=gamma)
    arr = _prepare(mdp)
    V = np.random.default_rng(0).normal(size=mdp.n_states)
    out = np.empty_like(V)
    residual = kernels.jacobi_sweep(*arr.kernel_args(), arr.gamma, V, out)
    expected = numpy_sweep(mdp, V)
    np.testing.assert_allclose(out, expected, atol=1e-12)
    assert residual == pytest.approx(np.max(np.abs(expected - V)), abs=1e-12)


def test_policy_sweep_equals_numpy() -> None:
    mdp = random_mdp(6, gamma=0.95)
    arr = _prepare(mdp)
    rng = np.random.default_rng(1)
    pi = rng.random((mdp.n_states, mdp.n_actions))
    pi /= pi.sum(axis=1, keepdims=True)
    V = rng.normal(size=mdp.n_states)
    out = np.empty_like(V)
    kernels.jacobi_policy_sweep(*arr.kernel_args(), arr.gamma, pi, V, out)
    Q = np.einsum("sak,sak->sa", mdp.prob, mdp.reward + mdp.gamma * V[mdp.succ])
    np.testing.assert_allclose(out, (pi * Q).sum(axis=1), atol=1e-12)


def test_gauss_seidel_sweep_uses_values_updated_earlier_in_the_sweep() -> None:
    arr = _prepare(chain(50))
    V = np.zeros(50)
    kernels.gauss_seidel_sweep(*arr.kernel_args(), 1.0, V)
    # State i reads state i - 1 already updated: one sweep walks the whole corridor.
    # (while the true value beats the optimistic 0 of the not-yet-updated neighbour)
    np.testing.assert_allclose(V[1:20], 1.0 - 0.04 * np.arange(19), atol=1e-12)


def test_reverse_bfs_order_is_a_permutation_by_distance() -> None:
    mdp = random_mdp(9, S=60, gamma=1.0)
    arr = _prepare(mdp)
    S, A = arr.rcode.shape
    order = kernels.reverse_bfs_order(
        arr.offset, arr.pcode, arr.ptab, np.ones((S, A), bool), arr.terminal
    )
    assert sorted(order.tolist()) == list(range(S))
    n_term = int(mdp.terminal.sum())
    assert set(order[:n_term].tolist()) == set(np.flatnonzero(mdp.terminal).tolist())
    # Distances by brute force: each state's first predecessor-side appearance is non-decreasing.
    dist = np.full(S, np.inf)
    dist[mdp.terminal] = 0
    for _ in range(S):
        for s in range(S):
            if mdp.terminal[s]:
                continue
            reach = mdp.succ[s][mdp.prob[s] > 0]
            dist[s] = min(dist[s], dist[reach].min() + 1)
    assert np.all(np.diff(dist[order]) >= 0)


def test_reverse_bfs_order_puts_unreachable_states_last() -> None:
    mdp = chain(5)
    succ = mdp.succ.copy()
    succ[4] = 4  # state 4 can no longer leave
    arr = _prepare(type(mdp)(succ, mdp.prob, mdp.reward, mdp.terminal, 1.0))
    order = kernels.reverse_bfs_order(
        arr.offset, arr.pcode, arr.ptab, np.ones((5, 2), bool), arr.terminal
    )
    assert order.tolist() == [0, 1, 2, 3, 4]


def test_relabel_preserves_the_dynamics() -> None:
    mdp = random_mdp(10, gamma=0.9)
    arr = _prepare(mdp)
    order = np.random.default_rng(2).permutation(mdp.n_states).astype(np.int32)
    rel = arr.relabelled(order)
    V = np.random.default_rng(3).normal(size=mdp.n_states)
    out, out_rel = np.empty_like(V), np.empty_like(V)
    kernels.jacobi_sweep(*arr.kernel_args(), 0.9, V, out)
    kernels.jacobi_sweep(*rel.kernel_args(), 0.9, V[order], out_rel)
    np.testing.assert_allclose(out_rel, out[order], atol=1e-12)


def test_first_pass_is_exact_when_every_state_has_a_move_toward_the_goal() -> None:
    arr = _prepare(chain(40))
    V = np.zeros(40)
    kernels.gauss_seidel_first_pass(*arr.kernel_args(), 1.0, V)
    np.testing.assert_allclose(V[1:], 1.0 - 0.04 * np.arange(39), atol=1e-12)


def test_nan_residual_is_reported_not_hidden() -> None:
    arr = _prepare(chain(4))
    V = np.array([0.0, np.nan, 0.0, 0.0])
    out = np.empty(4)
    assert np.isnan(kernels.jacobi_sweep(*arr.kernel_args(), 1.0, V, out))


def test_offsets_narrow_to_int16_only_when_they_fit() -> None:
    assert kernels.narrow_offsets(np.array([-32768, 32767])).dtype == np.int16
    assert kernels.narrow_offsets(np.array([-32769, 0])).dtype == np.int32
    assert kernels.narrow_offsets(np.array([0, 32768])).dtype == np.int32
    big = random_mdp(0, S=70_000, A=2, K=2, gamma=0.9)  # random successors: offsets need int32
    arr = _prepare(big)
    assert arr.offset.dtype == np.int32
    np.testing.assert_array_equal(arr.offset + np.arange(big.n_states)[:, None, None], big.succ)
