"""Property tests on random layouts: the model's and the evaluation's identities hold everywhere."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from solver import LayoutError, parse_grid, solve_policies
from solver.models import build_model
from solver.policies import default_eta, solve_values
from solver.value_iteration import q_values


@st.composite
def layouts(draw):
    w = draw(st.integers(4, 9))
    h = draw(st.integers(4, 9))
    cells = draw(
        st.lists(st.sampled_from("...~#"), min_size=(w - 2) * (h - 2), max_size=(w - 2) * (h - 2))
    )
    rows = [["#"] * w] + [["#", *cells[i * (w - 2) : (i + 1) * (w - 2)], "#"] for i in range(h - 2)]
    rows.append(["#"] * w)
    free = [(i, j) for i in range(1, h - 1) for j in range(1, w - 1)]
    si, gi = draw(st.lists(st.sampled_from(free), min_size=2, max_size=2, unique=True))
    rows[si[0]][si[1]] = "S"
    rows[gi[0]][gi[1]] = "G"
    return "\n".join("".join(r) for r in rows)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts(), st.sampled_from([0.0, 0.5, 0.8]))
def test_identities_on_random_mazes(text, p):
    try:
        grid = parse_grid(text)
    except LayoutError as exc:
        assert "unreachable from the start" in str(exc)
        return
    model = build_model(grid, p_slip=p)
    np.testing.assert_allclose(model.mdp.prob.sum(axis=2), 1.0)
    res = solve_values(model.mdp)
    backup = q_values(model.mdp, res.V).max(axis=1)
    backup[model.mdp.terminal] = 0.0
    assert np.max(np.abs(backup - res.V)) <= 10 * default_eta(1e-3, 1.0)
    sols = solve_policies(grid, ["mdp_s", "mdp_b:ldru", "pred_action", "random"], p_slip=p)
    s0 = sols["mdp_s"]
    for sol in sols.values():
        assert sol.steps == pytest.approx(sol.expected_moves - 1)
        total = sum(sol.visits[c] * sol.cell_error[c] for c in sol.visits)
        assert total == pytest.approx(sol.err_p, abs=1e-7)
        assert sum(sol.visits[g] for g in grid.goals) == pytest.approx(1.0)
        run = sol.sample(np.random.default_rng(0))
        assert run.cells[-1] in grid.goals
        assert all(a in sol.psi[c] for c, a in zip(run.cells, run.actions, strict=False))
    # the pOAMDP is never less predictable than the policies it is compared with
    assert sols["pred_action"].err_p <= s0.err_p + 1e-6
    assert sols["pred_action"].err_p <= sols["mdp_b:ldru"].err_p + 1e-6
