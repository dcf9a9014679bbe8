"""Named conditions ([conditions.NAME]) and the config readers: what they mean, what they solve,
and every refusal with its table (key) and message."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import solver.evaluation
from solver import (
    DEFAULT_ORDERS,
    DEFAULT_ORIENTED_ORDERS,
    Condition,
    IllDefinedProblemError,
    LayoutError,
    SolverConfigError,
    SolverError,
    condition_from_table,
    condition_rows,
    config_conditions,
    config_grid,
    config_orders,
    config_test_grids,
    policy_table,
    solve_conditions,
    solve_options,
    solve_policies,
    solve_policy,
)

from ._paper import config, grid, table1

PAPER_ORDERS = ("urdl", "rudl", "drul", "lurd")


def paper() -> dict:
    return copy.deepcopy(config())


def with_conditions(names, tables, **extra) -> dict:
    c = paper()
    c["study"] = dict(c["study"], conditions=names)
    c["conditions"] = tables
    c.update(extra)
    return c


# ---- the paper's config through the new path ---------------------------------------------------


def test_the_paper_config_lists_the_three_policies_as_bare_conditions():
    conds = config_conditions(config())
    assert [(c.name, c.policy, c.label) for c in conds] == [
        ("mdp_s", "mdp_s", "MDP-s"),
        ("mdp_b", "mdp_b", "MDP-b"),
        ("pred_action", "pred_action", "pOAMDP"),
    ]
    assert conds[1].orders == PAPER_ORDERS + DEFAULT_ORIENTED_ORDERS
    assert conds[1].solver_keys("maze") == tuple(f"mdp_b:{o}" for o in PAPER_ORDERS)
    assert conds[1].solver_keys("oriented") == tuple(f"mdp_b:{o}" for o in DEFAULT_ORIENTED_ORDERS)
    assert all(c.solve_kwargs() == {} for c in conds)


def test_the_paper_rows_equal_a_direct_solve_and_table_1():
    rows = policy_table(config())
    mazes = ("M1", "M2", "M3", "M4", "M5", "M6", "M7")
    policies = ("mdp_s", "mdp_b", "pred_action")
    assert [(r["maze"], r["policy"]) for r in rows] == [(m, p) for m in mazes for p in policies]
    for r in rows:
        names = ["mdp_s", *(f"mdp_b:{o}" for o in PAPER_ORDERS), "pred_action"]
        sols = solve_policies(grid(r["maze"]), names, **solve_options(config(), "maze"))
        if r["policy"] == "mdp_b":
            group = [sols[n] for n in names[1:-1]]
            err = float(np.mean([s.err_p for s in group]))
            steps = float(np.mean([s.steps for s in group]))
        else:
            err, steps = sols[r["policy"]].err_p, sols[r["policy"]].steps
        assert r["err_p"] == round(err, 9) and r["steps"] == round(steps, 9)
        if r["maze"] in ("M1", "M2", "M3", "M4", "M5"):
            assert (r["steps"], r["err_p"]) == pytest.approx(table1()[(r["maze"], r["policy"])])


def test_conditions_policies_and_nothing_list_the_same_three():
    base = policy_table(config())
    explicit = with_conditions(["mdp_s", "mdp_b", "pred_action"], {})
    assert policy_table(explicit) == base
    bare = paper()
    del bare["study"]
    assert policy_table(bare) == base


# ---- what a condition's options mean -----------------------------------------------------------


TABLES = {
    "b_urdl": {"policy": "mdp_b", "orders": ["urdl"], "label": "MDP-b (urdl)"},
    "soft": {"policy": "pred_state", "softmax_tau": 0.1},
    "mixed": {"policy": "pred_action", "mix_lambda": 0.5},
    "coarse": {"policy": "mdp_s", "epsilon": 0.05},
}


@pytest.mark.parametrize("name", ["M1", "M3", "M8"])
def test_each_condition_solves_as_its_policy_with_its_options(name):
    c = with_conditions(["mdp_s", *TABLES], TABLES)
    conds = config_conditions(c)
    assert [x.label for x in conds] == ["MDP-s", "MDP-b (urdl)", "soft", "mixed", "coarse"]
    g = grid(name)
    sols = solve_conditions(g, conds, solve_options(c, "maze"))
    assert list(sols) == [
        ("mdp_s", "mdp_s"),
        ("b_urdl", "mdp_b:urdl"),
        ("soft", "pred_state"),
        ("mixed", "pred_action"),
        ("coarse", "mdp_s"),
    ]
    expected = {
        "mdp_s": solve_policy(g, "mdp_s"),
        "b_urdl": solve_policy(g, "mdp_b:urdl"),
        "soft": solve_policy(g, "pred_state", softmax_tau=0.1),
        "mixed": solve_policy(g, "pred_action", mix_lambda=0.5),
        "coarse": solve_policy(g, "mdp_s", epsilon=0.05),
    }
    for (cond, _), sol in sols.items():
        assert sol.psi == expected[cond].psi and sol.err_p == expected[cond].err_p
    rows = condition_rows(g, conds, solve_options(c, "maze"))
    assert [r["policy"] for r in rows] == ["mdp_s", *TABLES]
    assert rows[2]["err_p"] == round(expected["soft"].err_p, 9)


def test_the_solver_table_is_the_default_a_condition_overrides():
    c = with_conditions(
        ["pred_action", "mixed", "own"],
        {"mixed": {"policy": "pred_action"}, "own": {"policy": "pred_action", "mix_lambda": 0.9}},
    )
    c["solver"] = dict(c["solver"], mix_lambda=0.05)
    sols = solve_conditions(grid("M1"), config_conditions(c), solve_options(c, "maze"))
    # M1: mostly the task's reward keeps the short way (2 errors); mostly R_pred takes the
    # 2-move-longer way with 1.5 errors, as pred_action does
    assert solve_policy(grid("M1"), "pred_action", mix_lambda=0.05).err_p == 2.0
    assert solve_policy(grid("M1"), "pred_action", mix_lambda=0.9).err_p == 1.5
    assert sols[("pred_action", "pred_action")].err_p == 2.0
    assert sols[("mixed", "pred_action")].err_p == 2.0
    assert sols[("own", "pred_action")].err_p == 1.5
    assert sols[("own", "pred_action")].steps == 17


def test_one_model_and_task_solve_per_distinct_option_set(monkeypatch):
    built, derived = [], []
    real_build, real_compute = solver.evaluation.build_model, solver.evaluation.compute_policy

    def build(grid, **kw):
        built.append(kw)
        return real_build(grid, **kw)

    def compute(mdp, policy, **kw):
        derived.append((policy, kw["softmax_tau"], kw["mix_lambda"]))
        return real_compute(mdp, policy, **kw)

    monkeypatch.setattr(solver.evaluation, "build_model", build)
    monkeypatch.setattr(solver.evaluation, "compute_policy", compute)
    conds = [
        Condition("mdp_s", "mdp_s"),
        Condition("mdp_b", "mdp_b", orders=PAPER_ORDERS),
        Condition("pred_action", "pred_action"),
        Condition("soft", "pred_action", softmax_tau=0.5),
        Condition("soft_too", "pred_action", softmax_tau=0.5, label="the same robot"),
        Condition("mixed", "pred_state", mix_lambda=0.5),
    ]
    sols = solve_conditions(grid("M1"), conds, {"p_slip": 0.5})
    assert len(built) == 3  # defaults, tau 0.5, lambda 0.5
    assert len(derived) == 6 + 1 + 1  # mdp_s, 4 x mdp_b, pred_action; soft once; mixed
    assert sols[("soft", "pred_action")] is sols[("soft_too", "pred_action")]
    assert len(sols) == 1 + 4 + 1 + 1 + 1 + 1


def test_an_ill_defined_condition_names_itself_and_the_grid():
    c = with_conditions(["mdp_s", "hot"], {"hot": {"policy": "pred_state", "softmax_tau": 5.0}})
    conds = config_conditions(c)
    with pytest.raises(IllDefinedProblemError) as info:
        solve_conditions(grid("M1"), conds, solve_options(c, "maze"))
    assert str(info.value).startswith("condition 'hot' (pred_state) on grid M1: ill-defined SSP")
    with pytest.raises(IllDefinedProblemError, match=r"conditions 'hot', 'hot2' \(pred_state\)"):
        solve_conditions(grid("M1"), [*conds, Condition("hot2", "pred_state", softmax_tau=5.0)])
    # mixing with the task reward makes it well defined, as the paper says
    solve_conditions(grid("M1"), [Condition("warm", "pred_state", softmax_tau=5.0, mix_lambda=0.5)])


def test_oriented_and_firefighter_test_grids_join_the_table():
    c = paper()
    c["firefighter"] = copy.deepcopy(c["firefighter"])
    c["firefighter"]["F1"]["test_phase"] = True
    c["oriented"] = {
        "O1": {"layout": c["mazes"]["M1"]["layout"], "test_phase": True, "start_heading": "E"},
        "O2": {"layout": c["mazes"]["M2"]["layout"]},
    }
    names = [g.name for g in config_test_grids(c)]
    assert names == ["M1", "M2", "M3", "M4", "M5", "M6", "M7", "F1", "O1"]
    rows = {(r["maze"], r["policy"]): r for r in policy_table(c)}
    assert rows[("F1", "mdp_s")]["steps"] == math.inf
    o1 = config_grid(c, "O1")
    assert o1.kind == "oriented" and o1.start_heading == "E"
    group = [solve_policy(o1, f"mdp_b:{o}") for o in DEFAULT_ORIENTED_ORDERS]
    assert rows[("O1", "mdp_b")]["err_p"] == round(float(np.mean([s.err_p for s in group])), 9)
    assert rows[("O1", "pred_action")]["err_p"] == solve_policy(o1, "pred_action").err_p
    assert config_grid(c, "O2").start_heading == "N"


def test_oriented_orders_come_from_their_own_key():
    c = paper()
    c["mdp_b"] = dict(c["mdp_b"], oriented_orders=["frl", "lfr"])
    assert config_orders(c, "oriented") == ("frl", "lfr")
    assert config_orders(c) == config_orders(c, "maze") == PAPER_ORDERS
    assert config_conditions(c)[1].solver_keys("oriented") == ("mdp_b:frl", "mdp_b:lfr")
    assert config_orders(paper(), "oriented") == DEFAULT_ORIENTED_ORDERS


def test_programmatic_conditions():
    b = Condition("b", "mdp_b")
    assert b.orders == DEFAULT_ORDERS + DEFAULT_ORIENTED_ORDERS and b.label == "b"
    assert b.solver_keys("firefighter") == tuple(f"mdp_b:{o}" for o in DEFAULT_ORDERS)
    assert Condition("pred_state", "pred_state").label == "pOAMDP-state"
    assert Condition("random", "random").label == "Random"
    soft = Condition("soft", "pred_action", softmax_tau=1, mix_lambda=0, epsilon=0.01)
    assert soft.solve_kwargs() == {"epsilon": 0.01, "softmax_tau": 1.0, "mix_lambda": 0.0}
    assert soft.solver_keys("oriented") == ("pred_action",)
    # a table named after its own policy keeps the policy's display name
    assert condition_from_table("mdp_s", {"policy": "mdp_s", "epsilon": 0.01}).label == "MDP-s"


# ---- refusals: key = the table, message = "key inside it: what is wrong" -----------------------


@pytest.mark.parametrize(
    "table,message",
    [
        ({"policy": "mdp_s", "softmax_tau": 0.5}, "softmax_tau: does not apply to mdp_s"),
        ({"policy": "mdp_b", "softmax_tau": 0.5}, "softmax_tau: does not apply to mdp_b"),
        ({"policy": "random", "softmax_tau": 0.5}, "softmax_tau: does not apply to random"),
        ({"policy": "mdp_s", "mix_lambda": 0.5}, "mix_lambda: does not apply to mdp_s"),
        ({"policy": "mdp_b", "mix_lambda": 0.5}, "mix_lambda: does not apply to mdp_b"),
        ({"policy": "random", "mix_lambda": 0.5}, "mix_lambda: does not apply to random"),
        ({"policy": "pred_action", "orders": ["urdl"]}, "orders: does not apply to pred_action"),
        ({"policy": "random", "orders": ["urdl"]}, "orders: does not apply to random"),
        ({"policy": "pred_state", "mix_lambda": 1.5}, "mix_lambda: must be a number in [0, 1]"),
        ({"policy": "pred_state", "mix_lambda": -0.1}, "mix_lambda: must be a number in [0, 1]"),
        ({"policy": "pred_state", "mix_lambda": True}, "mix_lambda: must be a number in [0, 1]"),
        ({"policy": "pred_state", "mix_lambda": "1"}, "mix_lambda: must be a number in [0, 1]"),
        ({"policy": "pred_action", "softmax_tau": 0}, "softmax_tau: must be a number > 0, got 0"),
        ({"policy": "pred_action", "softmax_tau": -1.0}, "softmax_tau: must be a number > 0"),
        ({"policy": "pred_action", "softmax_tau": math.inf}, "softmax_tau: must be a number > 0"),
        ({"policy": "pred_action", "softmax_tau": math.nan}, "softmax_tau: must be a number > 0"),
        ({"policy": "mdp_s", "epsilon": 0}, "epsilon: must be a number > 0, got 0"),
        ({"policy": "mdp_b", "orders": ["urdd"]}, "orders: 'urdd' is not an ordering"),
        ({"policy": "mdp_b", "orders": ["fl"]}, "orders: 'fl' is not an ordering"),
        ({"policy": "mdp_b", "orders": ["urdl", "urdl"]}, "orders: 'urdl' is listed twice"),
        ({"policy": "mdp_b", "orders": []}, "orders: is empty"),
        ({"policy": "mdp_b", "orders": "urdl"}, "orders: must be a list of strings"),
        ({"policy": "greedy"}, "policy: unknown policy 'greedy'; expected mdp_s, mdp_b"),
        ({"policy": "mdp_b:urdl"}, "policy: 'mdp_b:urdl': write policy = \"mdp_b\""),
        ({"policy": 3}, "policy: must be one of mdp_s"),
        ({"softmax_tau": 1.0}, "policy: missing"),
        ({"policy": "mdp_s", "tau": 1.0}, "tau: unknown key; known: policy, orders, softmax_tau"),
        ({"policy": "mdp_s", "label": "x" * 101}, "label: must be a string of 1 to 100"),
        ({"policy": "mdp_s", "label": ""}, "label: must be a string of 1 to 100"),
        ({"policy": "mdp_s", "label": "   "}, "label: is blank"),
        ({"policy": "mdp_s", "label": 7}, "label: must be a string of 1 to 100"),
    ],
)
def test_a_bad_condition_table_names_its_table_and_key(table, message):
    c = with_conditions(["soft"], {"soft": table})
    with pytest.raises(SolverConfigError) as info:
        config_conditions(c)
    err = info.value
    assert isinstance(err, SolverError) and isinstance(err, ValueError)
    assert err.key == "conditions.soft"
    assert err.message.startswith(message)
    assert str(err) == f"[conditions.soft] {err.message}"


def test_the_full_message_of_a_condition_error():
    with pytest.raises(SolverConfigError) as info:
        config_conditions(
            with_conditions(["soft"], {"soft": {"policy": "mdp_s", "softmax_tau": 1}})
        )
    assert info.value.message == (
        "softmax_tau: does not apply to mdp_s (only pred_action, pred_state)"
    )


@pytest.mark.parametrize(
    "names,tables,key,message",
    [
        (["mdp_s", "mdp_s"], {}, "study", "conditions: 'mdp_s' is listed twice"),
        (["a", "a"], {"a": {"policy": "mdp_s"}}, "study", "conditions: 'a' is listed twice"),
        (["mystery"], {}, "study", "conditions: unknown condition 'mystery': no [conditions."),
        (["mdp_b:urdl"], {}, "study", "conditions: unknown condition 'mdp_b:urdl'"),
        ([], {}, "study", "conditions: is empty"),
        ("mdp_s", {}, "study", "conditions: must be a list of condition names"),
        (["mdp_s"], {"x y": {"policy": "mdp_s"}}, "conditions", "'x y': a condition name is"),
        (["mdp_s"], {"x": "mdp_s"}, "conditions", "x: must be a table"),
        (["mdp_s"], "mdp_s", "conditions", "must be a table of conditions"),
    ],
)
def test_bad_condition_lists(names, tables, key, message):
    with pytest.raises(SolverConfigError) as info:
        config_conditions(with_conditions(names, tables))
    assert (info.value.key, info.value.message[: len(message)]) == (key, message)


def test_the_policies_key_is_named_when_it_is_the_list():
    c = paper()
    c["study"] = dict(c["study"], policies=["mdp_s", "greedy"])
    with pytest.raises(SolverConfigError) as info:
        config_conditions(c)
    assert info.value.key == "study"
    assert info.value.message.startswith("policies: unknown condition 'greedy'")


def test_an_mdp_b_condition_without_an_ordering_for_the_kind():
    cond = condition_from_table("maze_only", {"policy": "mdp_b", "orders": ["urdl"]})
    assert cond.solver_keys("maze") == ("mdp_b:urdl",)
    with pytest.raises(SolverConfigError) as info:
        cond.solver_keys("oriented")
    assert info.value.key == "conditions.maze_only"
    assert info.value.message.startswith("orders: none is a permutation of f l r")


# ---- the config readers: the same key/message shape, their texts unchanged ---------------------


def raised(fn, *args) -> SolverConfigError:
    with pytest.raises(SolverConfigError) as info:
        fn(*args)
    return info.value


def test_mdp_b_order_errors():
    c = paper()
    c["mdp_b"] = {"orders": "urdl"}
    e = raised(config_orders, c)
    assert (e.key, e.message) == ("mdp_b", 'orders: must be a list of strings such as "urdl"')
    assert str(e) == '[mdp_b] orders must be a list of strings such as "urdl"'
    c["mdp_b"] = {"orders": []}
    e = raised(config_orders, c)
    assert e.key == "mdp_b" and e.message.startswith("orders: is empty")
    assert str(e) == "[mdp_b] orders is empty"
    c["mdp_b"] = {"orders": ["urdl", "uurl"]}
    e = raised(config_orders, c)
    assert str(e) == (
        "[mdp_b] orders: mdp_b order 'uurl' must be a permutation of the letters u r d l"
        " (e.g. 'urdl')"
    )
    assert e.message == str(e)[len("[mdp_b] ") :]
    c["mdp_b"] = {"oriented_orders": ["urdl"]}
    e = raised(config_orders, c, "oriented")
    assert e.key == "mdp_b"
    assert e.message.startswith("oriented_orders: mdp_b order 'urdl' must be a permutation of the")
    c["mdp_b"] = {"orders": ["uurl"]}
    assert raised(config_conditions, c).key == "mdp_b"  # bare mdp_b needs them


def test_solver_table_errors():
    c = paper()
    c["solver"] = {"epsilon": 0.001, "colour": "red"}
    e = raised(solve_options, c, "maze")
    assert e.key == "solver" and e.message.startswith("colour: unknown option; known: epsilon")
    assert str(e) == "[solver]: unknown option(s) colour"
    for option, value, what in [
        ("epsilon", 0, "epsilon: must be a number > 0, got 0"),
        ("p_slip", 1.5, "p_slip: must be a number in [0, 1], got 1.5"),
        ("gamma_maze", 0.0, "gamma_maze: must be a number in (0, 1], got 0.0"),
        ("gamma_firefighter", 1, "gamma_firefighter: must be a number in (0, 1), got 1"),
        ("softmax_tau", "hot", "softmax_tau: must be a number > 0, got 'hot'"),
        ("mix_lambda", 2, "mix_lambda: must be a number in [0, 1], got 2"),
    ]:
        c["solver"] = {option: value}
        e = raised(solve_options, c, "maze")
        assert (e.key, e.message, str(e)) == ("solver", what, f"[solver] {what}")
    c["solver"] = {"gamma_maze": 0.9, "gamma_firefighter": 0.95, "epsilon": 1}
    assert solve_options(c, "oriented") == {"epsilon": 1.0, "gamma": 0.9}
    assert solve_options(c, "firefighter") == {"epsilon": 1.0, "gamma": 0.95}


def test_grid_errors():
    c = paper()
    c["mazes"] = copy.deepcopy(c["mazes"])
    c["mazes"]["M1"]["layout"] = 3
    e = raised(config_grid, c, "M1")
    assert (e.key, e.message) == ("mazes.M1", "layout: must be a string (a ''' block of rows)")
    assert str(e) == "[mazes.M1]: 'layout' must be a string (a ''' block of rows)"
    c["mazes"]["M1"] = {"layout": "#####\n#S..#\n#####", "start_heading": "E"}
    e = raised(config_grid, c, "M1")
    assert e.key == "mazes.M1" and e.message.startswith("start_heading: only [oriented.NAME]")
    c["mazes"]["M1"] = {"layout": "#####\n#S..#\n#####"}
    e = raised(config_grid, c, "M1")
    assert isinstance(e.__cause__, LayoutError)
    assert (e.key, e.message, str(e)) == (
        "mazes.M1",
        "layout: no goal: no 'G' cell",
        str(e.__cause__),
    )
    assert str(e) == "M1: no goal: no 'G' cell"
    c["mazes"]["M1"] = {"layout": "#####\n#S.G#\n#####", "start": "Z9"}
    assert raised(config_grid, c, "M1").message.startswith("start: start cell Z9: outside")
    c["oriented"] = {"O1": {"layout": "#####\n#S.G#\n#####", "start_heading": "up"}}
    e = raised(config_grid, c, "O1")
    assert e.key == "oriented.O1" and e.message.startswith("start_heading: start heading 'up'")
    c["oriented"] = {"M2": {"layout": "#####\n#S.G#\n#####"}}
    e = raised(config_grid, c, "M2")
    assert e.key == "oriented.M2" and "used twice ([mazes.M2] and [oriented.M2])" in e.message
    e = raised(config_grid, c, "M42")
    assert e.key == "mazes" and str(e).startswith("unknown maze 'M42'; the config has M1, M2")


def test_solve_conditions_refuses_a_name_given_twice():
    with pytest.raises(ValueError, match="'a' is given twice"):
        solve_conditions(grid("M1"), [Condition("a", "mdp_s"), Condition("a", "pred_action")])
