"""A study's design as arms, and the counterbalancing draws: which arm a new session gets, and the
maze order of each of its blocks (shuffle, fixed, or a balanced Latin square).

An arm is what one session meets: a group and one condition per block. Within: one group, every
condition once, one arm per balanced order. Between: one group per condition, one arm each, the
condition in every block. Mixed: the researcher's groups, one arm per order of the group's
conditions. Pure functions (no database); docs/study.md "Designs" says why each rule is as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import permutations

import numpy as np

DESIGNS = ("within", "between", "mixed")
MAZE_ORDERS = ("shuffle", "fixed", "latin")


@dataclass(frozen=True)
class Arm:
    """One cell of the counterbalancing: a group (index into the design's groups) and the
    condition of each block, in block order."""

    group: int
    conditions: tuple[str, ...]


def design_arms(
    design: str,
    conditions: Sequence[str],
    *,
    groups: Sequence[Sequence[str]] = (),
    blocks: int = 1,
    orders: Sequence[Sequence[str]] = (),
) -> tuple[Arm, ...]:
    """The arms of a design, in a stable order (assignments.order_index indexes it).

    within: `orders` (a given Latin square or any list of permutations) or every permutation of
    `conditions`; between: each condition alone, `blocks` times; mixed: every permutation of each
    group, group by group."""
    if design == "within":
        sequences = [tuple(o) for o in orders] or list(permutations(conditions))
        return tuple(Arm(0, s) for s in sequences)
    if design == "between":
        return tuple(Arm(i, (c,) * blocks) for i, c in enumerate(conditions))
    if design == "mixed":
        return tuple(Arm(g, p) for g, group in enumerate(groups) for p in permutations(group))
    raise ValueError(f"unknown design {design!r}; expected one of {', '.join(DESIGNS)}")


def least_used(counts: Sequence[int], rng: np.random.Generator) -> int:
    """Index of a least-used entry; ties broken at random."""
    low = min(counts)
    ties = [i for i, c in enumerate(counts) if c == low]
    return int(ties[rng.integers(len(ties))])


def pick_arm(arms: Sequence[Arm], counts: Sequence[int], rng: np.random.Generator) -> int:
    """The arm of a new session: the least-used group (sessions summed over its arms), then the
    least-used arm in it, ties at random. Groups first, so that a group with more orders (three
    conditions: 6, two: 2) does not get more sessions. With one group it is least_used(counts)
    and draws exactly what it always drew."""
    groups = sorted({a.group for a in arms})
    if len(groups) > 1:
        per_group = [
            sum(c for a, c in zip(arms, counts, strict=True) if a.group == g) for g in groups
        ]
        group = groups[least_used(per_group, rng)]
    else:
        group = groups[0]
    members = [i for i, a in enumerate(arms) if a.group == group]
    return members[least_used([counts[i] for i in members], rng)]


def williams_rows(n: int) -> list[list[int]]:
    """A balanced Latin square (Williams, 1949) of n treatments, as rows of indices: each index
    once per row and once per column, and each ordered pair of neighbours (a then b) equally
    often. n rows for an even n; 2n for an odd n (the square and its mirror image), since no
    n-row square balances neighbours then."""
    if n <= 0:
        return []
    if n == 1:
        return [[0]]
    first, low, high = [0], 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(x + r) % n for x in first] for r in range(n)]
    if n % 2:
        rows += [row[::-1] for row in rows]
    return rows


def latin_rows(mazes: Sequence[str], fixed_positions: Mapping[str, int]) -> int:
    """How many rows the Latin square over the mazes that are not at a fixed position has."""
    return len(williams_rows(len([m for m in mazes if m not in fixed_positions])))


def _place(mazes: Sequence[str], fixed_positions: Mapping[str, int], free: list[str]) -> list[str]:
    out: list[str | None] = [None] * len(mazes)
    for maze, pos in fixed_positions.items():
        out[pos - 1] = maze
    it = iter(free)
    return [m if m is not None else next(it) for m in out]


def maze_order(
    mazes: Sequence[str], fixed_positions: Mapping[str, int], rng: np.random.Generator
) -> list[str]:
    """A shuffle of `mazes` with each maze of fixed_positions at its 1-based position."""
    free = [m for m in mazes if m not in fixed_positions]
    return _place(mazes, fixed_positions, [free[i] for i in rng.permutation(len(free))])


def latin_maze_order(
    mazes: Sequence[str], fixed_positions: Mapping[str, int], row: int
) -> list[str]:
    """Row `row` (modulo the square's size) of the balanced Latin square over the free mazes,
    in test_mazes order, with the fixed mazes at their positions."""
    free = [m for m in mazes if m not in fixed_positions]
    rows = williams_rows(len(free))
    chosen = rows[row % len(rows)] if rows else []
    return _place(mazes, fixed_positions, [free[i] for i in chosen])
