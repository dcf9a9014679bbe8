"""Assignment functions on their own: fixed positions, bias balance, least-used order, seeds,
the design's arms and the balanced Latin squares."""

from __future__ import annotations

from collections import Counter

import numpy as np

from server.study.assignment import bias_orders_for_block, least_used, maze_order
from server.study.design import Arm, design_arms, latin_maze_order, pick_arm, williams_rows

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


def test_williams_squares_are_balanced_latin_squares() -> None:
    for n in range(1, 10):
        rows = williams_rows(n)
        assert len(rows) == (n if n % 2 == 0 or n == 1 else 2 * n)
        assert all(sorted(r) == list(range(n)) for r in rows)  # every row a permutation
        for column in range(n):  # every index equally often at every position
            counts = Counter(r[column] for r in rows)
            assert set(counts.values()) == {len(rows) // n}
        pairs = Counter((a, b) for r in rows for a, b in zip(r, r[1:], strict=False))
        if n > 1:  # every ordered pair of neighbours equally often
            assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1, (n, pairs)


def test_latin_order_keeps_fixed_positions() -> None:
    for row in range(12):
        order = latin_maze_order(MAZES, {"M6": 4}, row)
        assert order[3] == "M6" and sorted(order) == sorted(MAZES)
    assert latin_maze_order(MAZES, {"M6": 4}, 0) == latin_maze_order(MAZES, {"M6": 4}, 6)


def test_one_group_draws_what_least_used_drew() -> None:
    """A within design's arm is drawn exactly as before designs existed: a session's draws stay
    reproducible from its seed (docs/study.md)."""
    arms = [Arm(0, (str(i),)) for i in range(6)]
    for seed in range(50):
        counts = [int(c) for c in np.random.default_rng(seed + 100).integers(0, 3, size=6)]
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        assert pick_arm(arms, counts, a) == least_used(counts, b)
        assert a.random() == b.random()  # and the generator is left in the same state


def test_groups_are_balanced_before_their_orders() -> None:
    arms = [Arm(0, ("a", "b")), Arm(0, ("b", "a")), *(Arm(1, (str(i),)) for i in range(6))]
    rng = np.random.default_rng(5)
    counts = [0] * len(arms)
    for _ in range(120):
        counts[pick_arm(arms, counts, rng)] += 1
    assert sum(counts[:2]) == 60 and counts[:2] == [30, 30] and counts[2:] == [10] * 6


def test_design_arms() -> None:
    assert design_arms("between", ["a", "b"], blocks=3) == (
        Arm(0, ("a", "a", "a")),
        Arm(1, ("b", "b", "b")),
    )
    mixed = design_arms("mixed", ["a", "b", "c"], groups=[["a", "b"], ["c"]])
    assert mixed == (Arm(0, ("a", "b")), Arm(0, ("b", "a")), Arm(1, ("c",)))
    assert len(design_arms("within", ["a", "b", "c"])) == 6
    assert design_arms("within", ["a", "b"], orders=[["b", "a"]]) == (Arm(0, ("b", "a")),)
