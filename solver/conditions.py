"""A study's conditions: named policies with their own options, read from a config and solved.

A condition is what a participant's block shows: one policy family (mdp_s, mdp_b, pred_action,
pred_state, random) with its options. `[conditions.NAME]` tables define them:

    [conditions.soft]
    policy = "pred_state"      # required
    softmax_tau = 0.5          # pred_action / pred_state only: the observer the pOAMDP assumes
    mix_lambda = 0.8           # pred_action / pred_state only: weight of R_pred against the task's
    epsilon = 0.001            # any policy
    orders = ["urdl", "flr"]   # mdp_b only (u r d l orderings for mazes, f l r for oriented grids)
    label = "Soft observer"    # display name, at most 100 characters

A study lists condition names ([study] conditions, else [study] policies); a bare policy name with
no table of its own is that policy with the [solver] table's options, so the paper's config, which
lists ["mdp_s", "mdp_b", "pred_action"], gives exactly the paper's numbers. Options a condition
leaves out come from the [solver] table (its epsilon, softmax_tau, mix_lambda, p_slip, gammas).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from solver.config import (
    DEFAULT_ORDERS,
    DEFAULT_ORIENTED_ORDERS,
    check_number,
    config_orders,
    config_test_grids,
    solve_options,
)
from solver.errors import IllDefinedProblemError, NotConvergedError, SolverConfigError
from solver.evaluation import PolicySolution, iter_solutions
from solver.grid import KINDS, Grid
from solver.models import KIND_LETTERS
from solver.policies import POLICY_KINDS

POLICY_NAMES: tuple[str, ...] = POLICY_KINDS
PREDICTION_POLICIES: tuple[str, ...] = ("pred_action", "pred_state")
DEFAULT_LABELS: dict[str, str] = {
    "mdp_s": "MDP-s",
    "mdp_b": "MDP-b",
    "pred_action": "pOAMDP",
    "pred_state": "pOAMDP-state",
    "random": "Random",
}
CONDITION_KEYS: tuple[str, ...] = (
    "policy",
    "orders",
    "softmax_tau",
    "mix_lambda",
    "epsilon",
    "label",
)
DEFAULT_CONDITIONS: tuple[str, ...] = ("mdp_s", "mdp_b", "pred_action")  # the paper's Table 1
LABEL_MAX = 100
# Condition names end up in exports and solver keys: no ':' (it separates mdp_b:ORDER), no spaces.
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]{0,49}$")


def _bad_label(label: Any) -> str:
    got = f"{len(label)} characters" if isinstance(label, str) else repr(label)
    return f"label: must be a string of 1 to {LABEL_MAX} characters, got {got}"


def _is_order(order: str) -> bool:
    return any(sorted(order) == sorted(letters) for letters in set(KIND_LETTERS.values()))


@dataclass(frozen=True)
class Condition:
    """One condition of a study: a policy family and the options it overrides.

    name:        the condition's name ([conditions.NAME], or the bare policy name)
    policy:      mdp_s, mdp_b, pred_action, pred_state or random
    orders:      mdp_b orderings (u r d l ones for mazes and firefighter grids, f l r ones for
                 oriented grids; empty for the other policies); empty for mdp_b means the solver's
                 defaults, DEFAULT_ORDERS + DEFAULT_ORIENTED_ORDERS
    softmax_tau: the observer's softmax temperature the pOAMDP assumes (pred_* only); None: the
                 [solver] table's, else the paper's mdp_s observer
    mix_lambda:  R = lambda R_pred + (1 - lambda) R_task (pred_* only); None: the [solver] table's
    epsilon:     epsilon of the epsilon-optimal sets; None: the [solver] table's, else 1e-3
    label:       display name; "" means the default: DEFAULT_LABELS[policy] when the name is the
                 policy's, else the name

    Invalid values raise SolverConfigError with key "conditions.NAME".
    """

    name: str
    policy: str
    orders: tuple[str, ...] = ()
    softmax_tau: float | None = None
    mix_lambda: float | None = None
    epsilon: float | None = None
    label: str = ""

    @property
    def key(self) -> str:
        """Its config table, "conditions.NAME": the key of its errors."""
        return f"conditions.{self.name}"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise SolverConfigError(
                "conditions",
                f"{self.name!r}: a condition name is a letter, then letters, digits, '_' or '-'"
                " (50 characters at most)",
            )
        key = self.key
        if self.policy not in POLICY_NAMES:
            raise SolverConfigError(
                key, f"policy: unknown policy {self.policy!r}; expected {', '.join(POLICY_NAMES)}"
            )
        if not isinstance(self.orders, tuple):
            object.__setattr__(self, "orders", tuple(self.orders))
        if self.policy == "mdp_b":
            if not self.orders:
                object.__setattr__(self, "orders", DEFAULT_ORDERS + DEFAULT_ORIENTED_ORDERS)
            for o in self.orders:
                if not isinstance(o, str) or not _is_order(o):
                    raise SolverConfigError(
                        key,
                        f"orders: {o!r} is not an ordering: a permutation of u r d l (mazes,"
                        " firefighter grids) or of f l r (oriented grids)",
                    )
            twice = [o for i, o in enumerate(self.orders) if o in self.orders[:i]]
            if twice:
                raise SolverConfigError(key, f"orders: {twice[0]!r} is listed twice")
        elif self.orders:
            raise SolverConfigError(key, f"orders: does not apply to {self.policy} (only mdp_b)")
        for option, low_in, high in (("softmax_tau", False, math.inf), ("mix_lambda", True, 1.0)):
            value = getattr(self, option)
            if value is None:
                continue
            if self.policy not in PREDICTION_POLICIES:
                raise SolverConfigError(
                    key,
                    f"{option}: does not apply to {self.policy}"
                    f" (only {', '.join(PREDICTION_POLICIES)})",
                )
            object.__setattr__(
                self, option, check_number(key, option, value, 0.0, high, low_in, True)
            )
        if self.epsilon is not None:
            eps = check_number(key, "epsilon", self.epsilon, 0.0, math.inf, False, False)
            object.__setattr__(self, "epsilon", eps)
        if not isinstance(self.label, str) or len(self.label) > LABEL_MAX:
            raise SolverConfigError(key, _bad_label(self.label))
        if not self.label.strip():
            if self.label:
                raise SolverConfigError(key, "label: is blank")
            default = DEFAULT_LABELS[self.policy] if self.name == self.policy else self.name
            object.__setattr__(self, "label", default)

    def solver_keys(self, kind: str = "maze") -> tuple[str, ...]:
        """The solve_policies names behind the condition on a grid of that kind: one mdp_b:ORDER
        per ordering of the kind's letters (u r d l, or f l r on oriented grids), else the policy.
        SolverConfigError when an mdp_b condition has no ordering for the kind."""
        if kind not in KINDS:
            raise ValueError(f"unknown grid kind {kind!r}; expected one of {', '.join(KINDS)}")
        if self.policy != "mdp_b":
            return (self.policy,)
        letters = KIND_LETTERS[kind]
        keys = tuple(f"mdp_b:{o}" for o in self.orders if sorted(o) == sorted(letters))
        if not keys:
            raise SolverConfigError(
                self.key,
                f"orders: none is a permutation of {' '.join(letters)}, the actions of {kind}"
                f" grids (add one such as {letters!r})",
            )
        return keys

    def solve_kwargs(self) -> dict[str, float]:
        """The keyword arguments of solve_policies this condition sets (over the [solver] ones)."""
        out = {}
        for option in ("epsilon", "softmax_tau", "mix_lambda"):
            value = getattr(self, option)
            if value is not None:
                out[option] = value
        return out


def condition_from_table(name: str, table: Any, *, default_orders: Sequence[str] = ()) -> Condition:
    """A [conditions.NAME] table -> Condition; default_orders for an mdp_b table without orders
    (the config's [mdp_b] orderings; empty: the solver's defaults)."""
    key = f"conditions.{name}"
    if not isinstance(table, Mapping):
        raise SolverConfigError("conditions", f"{name}: must be a table ([conditions.{name}])")
    unknown = [k for k in table if k not in CONDITION_KEYS]
    if unknown:
        raise SolverConfigError(
            key, f"{unknown[0]}: unknown key; known: {', '.join(CONDITION_KEYS)}"
        )
    if "policy" not in table:
        raise SolverConfigError(key, f"policy: missing (one of {', '.join(POLICY_NAMES)})")
    policy = table["policy"]
    if not isinstance(policy, str):
        raise SolverConfigError(key, f"policy: must be one of {', '.join(POLICY_NAMES)}")
    if policy.startswith("mdp_b:"):
        raise SolverConfigError(
            key,
            f'policy: {policy!r}: write policy = "mdp_b" and orders = ["{policy[6:]}"]',
        )
    orders: tuple[str, ...] = ()
    if "orders" in table:
        raw = table["orders"]
        if not isinstance(raw, list) or not all(isinstance(o, str) for o in raw):
            raise SolverConfigError(key, 'orders: must be a list of strings such as "urdl"')
        if not raw:
            raise SolverConfigError(key, "orders: is empty (give at least one ordering)")
        orders = tuple(raw)
    elif policy == "mdp_b":
        orders = tuple(default_orders)
    label = table.get("label", "")
    if "label" in table and (not isinstance(label, str) or not label):
        raise SolverConfigError(key, _bad_label(label))
    return Condition(
        name=name,
        policy=policy,
        orders=orders,
        softmax_tau=table.get("softmax_tau"),
        mix_lambda=table.get("mix_lambda"),
        epsilon=table.get("epsilon"),
        label=label,
    )


def study_condition_names(config: Mapping[str, Any]) -> tuple[tuple[str, ...], str]:
    """(names, where): [study] conditions if present, else [study] policies, else the paper's
    three (DEFAULT_CONDITIONS); where is the key they came from ("conditions", "policies", "")."""
    study = config.get("study", {})
    if not isinstance(study, Mapping):
        raise SolverConfigError("study", "must be a table ([study])")
    for field in ("conditions", "policies"):
        if field in study:
            raw = study[field]
            if not isinstance(raw, list) or not all(isinstance(n, str) for n in raw):
                raise SolverConfigError("study", f"{field}: must be a list of condition names")
            if not raw:
                raise SolverConfigError("study", f"{field}: is empty (list at least one)")
            return tuple(raw), field
    return DEFAULT_CONDITIONS, ""


def config_conditions(
    config: Mapping[str, Any], names: Sequence[str] | None = None
) -> tuple[Condition, ...]:
    """The study's conditions, in order: names (default: study_condition_names), each either a
    [conditions.NAME] table or a bare policy name (that policy, the [solver] table's options, the
    config's mdp_b orderings). Every [conditions.*] table is validated, listed or not.

    SolverConfigError: a bad table (key "conditions.NAME"), an unknown or duplicate name (key
    "study"), bad [mdp_b] orderings (key "mdp_b").
    """
    tables = config.get("conditions", {})
    if not isinstance(tables, Mapping):
        raise SolverConfigError("conditions", "must be a table of conditions ([conditions.NAME])")
    default_orders = config_orders(config, "maze") + config_orders(config, "oriented")
    defined = {
        name: condition_from_table(name, table, default_orders=default_orders)
        for name, table in tables.items()
    }
    if names is None:
        names, where = study_condition_names(config)
    else:
        names, where = tuple(names), "conditions"
    where = where or "conditions"
    out: list[Condition] = []
    for name in names:
        if any(c.name == name for c in out):
            raise SolverConfigError("study", f"{where}: {name!r} is listed twice")
        if name in defined:
            out.append(defined[name])
        elif name in POLICY_NAMES:
            orders = default_orders if name == "mdp_b" else ()
            out.append(Condition(name=name, policy=name, orders=orders))
        else:
            raise SolverConfigError(
                "study",
                f"{where}: unknown condition {name!r}: no [conditions.{name}] table and not a"
                f" policy name ({', '.join(POLICY_NAMES)})",
            )
    return tuple(out)


def solve_conditions(
    grid: Grid,
    conditions: Sequence[Condition],
    options: Mapping[str, Any] | None = None,
    on_stage: Callable[[str, tuple[str, ...]], None] | None = None,
) -> dict[tuple[str, str], PolicySolution]:
    """{(condition name, solver key): solution} of every condition on one grid.

    options: the solve_policies keyword arguments every condition starts from (solve_options of
    the config for the grid's kind); a condition's own epsilon, softmax_tau and mix_lambda replace
    them. Conditions with the same resulting options share one model and one task solve (one
    iter_solutions run); a solver key two conditions share is solved once. Keys come in condition
    order, then solver-key order. IllDefinedProblemError and NotConvergedError name the
    condition(s) and the grid. on_stage, when given, is called as each stage starts
    (iter_solutions): ("model", ()), ("task", ()) once per group of options, then (solver key,
    names of the conditions behind it) for each solver key.
    """
    names = [c.name for c in conditions]
    twice = [n for i, n in enumerate(names) if n in names[:i]]
    if twice:
        raise ValueError(f"condition {twice[0]!r} is given twice")
    base = dict(options or {})
    groups: dict[tuple[tuple[str, Any], ...], list[Condition]] = {}
    for c in conditions:
        opts = {**base, **c.solve_kwargs()}
        groups.setdefault(tuple(sorted(opts.items())), []).append(c)
    solved: dict[tuple[str, str], PolicySolution] = {}
    for opts_key, members in groups.items():
        owners: dict[str, list[str]] = {}  # solver key -> names of the conditions behind it
        for c in members:
            for k in c.solver_keys(grid.kind):
                owners.setdefault(k, []).append(c.name)
        stage = None if on_stage is None else _stage_hook(on_stage, owners)
        runs = iter_solutions(grid, list(owners), on_stage=stage, **dict(opts_key))
        for k, names in owners.items():
            try:
                _, sol = next(runs)
            except (IllDefinedProblemError, NotConvergedError) as exc:
                who = ", ".join(repr(n) for n in names)
                what = "condition" if len(names) == 1 else "conditions"
                raise type(exc)(f"{what} {who} ({k}) on grid {grid.name}: {exc}") from exc
            for n in names:
                solved[(n, k)] = sol
    return {(c.name, k): solved[(c.name, k)] for c in conditions for k in c.solver_keys(grid.kind)}


def _stage_hook(
    on_stage: Callable[[str, tuple[str, ...]], None], owners: Mapping[str, list[str]]
) -> Callable[[str], None]:
    """iter_solutions' stage names -> (stage, the conditions behind it; () for model and task)."""
    return lambda stage: on_stage(stage, tuple(owners.get(stage, ())))


def condition_rows(
    grid: Grid, conditions: Sequence[Condition], options: Mapping[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Rows {"maze", "policy", "steps", "err_p"} of one grid, one per condition ("policy" = the
    condition's name); an mdp_b condition is the mean over its orderings (steps too: every
    ordering has the same length when psi is optimal)."""
    sols = solve_conditions(grid, conditions, options)
    rows: list[dict[str, Any]] = []
    for c in conditions:
        group = [sols[(c.name, k)] for k in c.solver_keys(grid.kind)]
        if len(group) == 1:
            steps, err = group[0].steps, group[0].err_p
        else:
            steps = float(np.mean([s.steps for s in group]))
            err = float(np.mean([s.err_p for s in group]))
        rows.append(
            {"maze": grid.name, "policy": c.name, "steps": _tidy_steps(steps), "err_p": _tidy(err)}
        )
    return rows


def table_rows(
    grids: Sequence[Grid], orders: Sequence[str], options: Mapping[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Rows per grid x (mdp_s, mdp_b, pred_action), mdp_b over `orders`: the paper's Table 1."""
    conditions = [
        Condition("mdp_s", "mdp_s"),
        Condition("mdp_b", "mdp_b", orders=tuple(orders)),
        Condition("pred_action", "pred_action"),
    ]
    return [row for grid in grids for row in condition_rows(grid, conditions, options)]


def policy_table(
    config: Mapping[str, Any], overrides: Mapping[str, Any] | None = None
) -> list[dict[str, Any]]:
    """The Table 1 model columns of a config: one row per test-phase grid (test_phase = true, in
    [mazes], [firefighter], [oriented] order) x condition (config_conditions). overrides replace
    the [solver] table's options (a condition's own options still win). Firefighter grids never
    end: their steps are inf."""
    conditions = config_conditions(config)
    rows: list[dict[str, Any]] = []
    for grid in config_test_grids(config):
        options = {**solve_options(config, grid.kind), **(overrides or {})}
        rows += condition_rows(grid, conditions, options)
    return rows


def _tidy(x: float) -> float:
    """Round away solver noise (below 1e-9) so exact table values print as in the paper."""
    return round(x, 9) + 0.0 if math.isfinite(x) else x


def _tidy_steps(x: float) -> float | int:
    """Counted steps as an int when whole (the paper's 15), else the expectation."""
    r = _tidy(x)
    return int(r) if math.isfinite(r) and r == int(r) else r
