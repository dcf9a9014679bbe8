"""predictability-lab solver: the paper's grid MDPs, value iteration and predictable policies.

Public API (the server and the command line use only these names):

    grid = parse_grid(text, kind="maze" | "firefighter" | "oriented", start=None, name="",
                      start_heading=None)
    sol = solve_policy(grid, "mdp_s" | "mdp_b:urdl" | "pred_action" | "pred_state" | "random",
                       p_slip=0.5, epsilon=1e-3, gamma=None, softmax_tau=None, mix_lambda=None)
    traj = sol.sample(rng, max_moves=10_000)
    conditions = config_conditions(config_dict)
    sols = solve_conditions(grid, conditions, solve_options(config_dict, grid.kind))
    rows = policy_table(config_dict)
"""

from solver.conditions import (
    CONDITION_KEYS,
    DEFAULT_LABELS,
    POLICY_NAMES,
    Condition,
    condition_from_table,
    condition_rows,
    config_conditions,
    policy_table,
    solve_conditions,
    study_condition_names,
)
from solver.config import (
    DEFAULT_ORDERS,
    DEFAULT_ORIENTED_ORDERS,
    GRID_TABLES,
    SOLVER_OPTIONS,
    config_grid,
    config_orders,
    config_test_grids,
    solve_options,
)
from solver.errors import (
    IllDefinedProblemError,
    LayoutError,
    NotConvergedError,
    SolverConfigError,
    SolverError,
)
from solver.evaluation import PolicySolution, Trajectory, solve_policies, solve_policy
from solver.grid import HEADINGS, Grid, parse_grid
from solver.models import KIND_ACTIONS
from solver.sparse import ACTIONS, ORIENTED_ACTIONS

__all__ = [
    "ACTIONS",
    "CONDITION_KEYS",
    "Condition",
    "DEFAULT_LABELS",
    "DEFAULT_ORDERS",
    "DEFAULT_ORIENTED_ORDERS",
    "GRID_TABLES",
    "Grid",
    "HEADINGS",
    "IllDefinedProblemError",
    "KIND_ACTIONS",
    "LayoutError",
    "NotConvergedError",
    "ORIENTED_ACTIONS",
    "POLICY_NAMES",
    "PolicySolution",
    "SOLVER_OPTIONS",
    "SolverConfigError",
    "SolverError",
    "Trajectory",
    "condition_from_table",
    "condition_rows",
    "config_conditions",
    "config_grid",
    "config_orders",
    "config_test_grids",
    "parse_grid",
    "policy_table",
    "solve_conditions",
    "solve_options",
    "solve_policies",
    "solve_policy",
    "study_condition_names",
]
