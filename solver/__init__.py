"""predictability-lab solver: the paper's grid MDPs, value iteration and predictable policies.

Public API (the server and the command line use only these names):

    grid = parse_grid(text, kind="maze" | "firefighter" | "oriented", start=None, name="",
                      start_heading=None)
    sol = solve_policy(grid, "mdp_s" | "mdp_b:urdl" | "pred_action" | "pred_state" | "random",
                       p_slip=0.5, epsilon=1e-3, gamma=None, softmax_tau=None, mix_lambda=None)
    traj = sol.sample(rng, max_moves=10_000)
    rows = policy_table(config_dict)
"""

from solver.errors import IllDefinedProblemError, LayoutError, NotConvergedError, SolverError
from solver.evaluation import PolicySolution, Trajectory, policy_table, solve_policies, solve_policy
from solver.grid import HEADINGS, Grid, parse_grid
from solver.models import KIND_ACTIONS
from solver.sparse import ACTIONS, ORIENTED_ACTIONS

__all__ = [
    "ACTIONS",
    "Grid",
    "HEADINGS",
    "IllDefinedProblemError",
    "KIND_ACTIONS",
    "LayoutError",
    "NotConvergedError",
    "ORIENTED_ACTIONS",
    "PolicySolution",
    "SolverError",
    "Trajectory",
    "parse_grid",
    "policy_table",
    "solve_policies",
    "solve_policy",
]
