"""Assignment functions on their own: fixed positions, bias balance, least-used order, seeds."""

from __future__ import annotations

from collections import Counter

import numpy as np

from server.study.assignment import bias_orders_for_block, least_used, maze_order

MAZES = [f"M{i}" for i in range(1, 8)]
ORDERS = ["urdl", "rudl", "drul", "lurd"]


def test_maze_order_fixed_position_and_no_repeat() -> None:
    rng = np.random.default_rng(1)
    seen = Counter()
    for _ in range(2000):
        order = maze_order(MAZES, {"M6": 4}, rng)
        assert order[3] == "M6" and sorted(order) == sorted(MAZES)
        seen[order[0]] += 1
    # every free maze shows up first, about equally often (1/6 each)
    assert set(seen) == set(MAZES) - {"M6"}
    assert all(abs(n / 2000 - 1 / 6) < 0.04 for n in seen.values())


def test_two_fixed_positions() -> None:
    rng = np.random.default_rng(2)
    for _ in range(200):
        order = maze_order(MAZES, {"M6": 4, "M1": 1}, rng)
        assert order[0] == "M1" and order[3] == "M6" and len(set(order)) == 7


def test_bias_orders_balanced_and_uniform() -> None:
    rng = np.random.default_rng(3)
    for n in range(1, 13):
        biases = bias_orders_for_block(ORDERS, n, "balanced", rng)
        counts = Counter(biases)
        assert len(biases) == n and set(biases) <= set(ORDERS)
        assert max(counts.values()) - min(counts.get(o, 0) for o in ORDERS) <= 1
    draws = Counter(bias_orders_for_block(ORDERS, 8000, "uniform", rng))
    assert set(draws) == set(ORDERS) and all(abs(v / 8000 - 0.25) < 0.03 for v in draws.values())


def test_least_used_breaks_ties_at_random() -> None:
    rng = np.random.default_rng(4)
    assert least_used([3, 1, 2, 1, 5, 9], rng) in {1, 3}
    picks = Counter(least_used([0] * 6, rng) for _ in range(600))
    assert set(picks) == set(range(6))


def test_same_seed_same_draws() -> None:
    a = maze_order(MAZES, {"M6": 4}, np.random.default_rng(99))
    b = maze_order(MAZES, {"M6": 4}, np.random.default_rng(99))
    assert a == b
