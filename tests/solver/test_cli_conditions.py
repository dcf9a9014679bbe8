"""The command line beyond the paper: conditions in `table`; softmax, lambda, oriented `policy`."""

from __future__ import annotations

import json
import tomllib

import pytest

from solver import parse_grid, solve_policy

from ._paper import CONFIG_PATH, config
from .test_cli import run

# `python -m solver table study_configs/paper.toml --json` before conditions existed, byte for byte
PAPER_ROWS = [
    ("M1", "mdp_s", 15, 2.90625),
    ("M1", "mdp_b", 15, 2.0),
    ("M1", "pred_action", 17, 1.5),
    ("M2", "mdp_s", 13, 3.26953125),
    ("M2", "mdp_b", 13, 2.125),
    ("M2", "pred_action", 13, 2.0),
    ("M3", "mdp_s", 15, 2.90625),
    ("M3", "mdp_b", 15, 2.125),
    ("M3", "pred_action", 15, 2.0),
    ("M4", "mdp_s", 15, 3.052734375),
    ("M4", "mdp_b", 15, 2.125),
    ("M4", "pred_action", 15, 2.0),
    ("M5", "mdp_s", 16, 3.25),
    ("M5", "mdp_b", 16, 2.5),
    ("M5", "pred_action", 16, 2.0),
    ("M6", "mdp_s", 84, 11.0859375),
    ("M6", "mdp_b", 84, 10.875),
    ("M6", "pred_action", 86, 2.5),
    ("M7", "mdp_s", 29, 2.5),
    ("M7", "mdp_b", 29, 2.75),
    ("M7", "pred_action", 29, 1.5),
]
CORRIDOR = "######\n#S..G#\n######\n"


def test_paper_table_json_is_unchanged():
    out = run("table", str(CONFIG_PATH), "--json")
    assert out.returncode == 0, out.stderr
    keys = ("maze", "policy", "steps", "err_p")
    assert out.stdout == json.dumps([dict(zip(keys, r, strict=True)) for r in PAPER_ROWS]) + "\n"


def study_toml(conditions: list[str], tables: str, grids: tuple[str, ...] = ("M1", "M3")) -> str:
    """A small study: two paper mazes, the paper's [solver] and [mdp_b], these conditions."""
    text = ["[solver]", "epsilon = 0.001", "p_slip = 0.5", "", "[mdp_b]"]
    text.append(f"orders = {json.dumps(list(config()['mdp_b']['orders']))}")
    for name in grids:
        layout = config()["mazes"][name]["layout"]
        text += ["", f"[mazes.{name}]", "test_phase = true", f"layout = '''{layout}'''"]
    text += ["", "[study]", f"conditions = {json.dumps(conditions)}", "", tables]
    return "\n".join(text)


TABLES = """
[conditions.b_urdl]
policy = "mdp_b"
orders = ["urdl"]

[conditions.mixed]
policy = "pred_action"
mix_lambda = 0.05
label = "mostly the task"

[conditions.soft]
policy = "pred_state"
softmax_tau = 0.1
"""


def test_table_prints_one_row_per_maze_and_condition(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(study_toml(["mdp_s", "b_urdl", "mixed", "soft", "mdp_b"], TABLES))
    tomllib.loads(path.read_text())
    out = run("table", str(path), "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    names = ["mdp_s", "b_urdl", "mixed", "soft", "mdp_b"]
    assert [(r["maze"], r["policy"]) for r in rows] == [(m, n) for m in ("M1", "M3") for n in names]
    by = {(r["maze"], r["policy"]): r for r in rows}
    m1 = parse_grid(config()["mazes"]["M1"]["layout"], name="M1")
    assert by[("M1", "b_urdl")]["err_p"] == solve_policy(m1, "mdp_b:urdl").err_p
    assert (by[("M1", "mixed")]["steps"], by[("M1", "mixed")]["err_p"]) == (15, 2.0)
    assert (by[("M1", "mdp_b")]["steps"], by[("M1", "mdp_b")]["err_p"]) == (15, 2.0)
    assert by[("M1", "soft")]["err_p"] == solve_policy(m1, "pred_state", softmax_tau=0.1).err_p
    text = run("table", str(path))
    assert text.returncode == 0 and "b_urdl" in text.stdout and "soft" in text.stdout


def test_a_bad_condition_exits_2_naming_file_table_and_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        study_toml(["soft"], '[conditions.soft]\npolicy = "mdp_s"\nsoftmax_tau = 1.0\n')
    )
    out = run("table", str(path), "--json")
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert lines == [
        f"error: {path}: [conditions.soft] softmax_tau: does not apply to mdp_s"
        " (only pred_action, pred_state)"
    ]


def test_an_ill_defined_condition_exits_2_naming_it(tmp_path):
    path = tmp_path / "hot.toml"
    path.write_text(study_toml(["hot"], '[conditions.hot]\npolicy = "pred_state"\nsoftmax_tau = 5'))
    out = run("table", str(path), "--json")
    assert out.returncode == 2
    (line,) = out.stderr.strip().splitlines()
    assert f"{path}: condition 'hot' (pred_state) on grid M1: ill-defined SSP" in line


def test_firefighter_and_oriented_test_grids(tmp_path):
    text = study_toml(["mdp_s", "mdp_b"], "", grids=("M1",))
    ff = config()["firefighter"]["F1"]["layout"]
    text += f"\n[firefighter.F1]\ntest_phase = true\nlayout = '''{ff}'''\n"
    text += (
        f"\n[oriented.O1]\ntest_phase = true\nstart_heading = \"E\"\nlayout = '''{CORRIDOR}'''\n"
    )
    path = tmp_path / "kinds.toml"
    path.write_text(text)
    out = run("table", str(path), "--json")
    assert out.returncode == 0, out.stderr
    assert '"maze": "F1", "policy": "mdp_s", "steps": Infinity' in out.stdout  # as json.dumps
    rows = json.loads(out.stdout)
    assert [(r["maze"], r["policy"]) for r in rows][-2:] == [("O1", "mdp_s"), ("O1", "mdp_b")]
    assert rows[-1]["steps"] == 2 and rows[-1]["err_p"] == 0.0
    text_out = run("table", str(path))
    assert "F1" in text_out.stdout and " inf " in text_out.stdout


@pytest.mark.parametrize(
    "options,kwargs",
    [
        (["--softmax-tau", "0.5"], {"softmax_tau": 0.5}),
        (["--mix-lambda", "0.05"], {"mix_lambda": 0.05}),
        (["--softmax-tau", "0.1", "--mix-lambda", "0.5"], {"softmax_tau": 0.1, "mix_lambda": 0.5}),
    ],
)
def test_policy_json_with_softmax_and_lambda(options, kwargs):
    out = run(
        "policy", str(CONFIG_PATH), "--maze", "M1", "--policy", "pred_state", "--json", *options
    )
    assert out.returncode == 0, out.stderr
    m1 = parse_grid(config()["mazes"]["M1"]["layout"], name="M1")
    assert json.loads(out.stdout) == {"cells": solve_policy(m1, "pred_state", **kwargs).psi}


def test_policy_json_of_an_oriented_layout(tmp_path):
    path = tmp_path / "corridor.txt"
    path.write_text(CORRIDOR)
    args = ("policy", "--layout", str(path), "--kind", "oriented", "--policy", "mdp_s", "--json")
    out = run(*args)
    assert out.returncode == 0, out.stderr
    cells = json.loads(out.stdout)["cells"]
    assert list(cells) == [f"{c}:{h}" for c in ("B1", "C1", "D1", "E1") for h in "NESW"]
    assert cells["B1:N"] == ["turn_right"] and cells["B1:E"] == ["forward"]
    assert cells["B1:W"] == ["turn_left", "turn_right"]
    assert cells["E1:S"] == ["forward", "turn_left", "turn_right"]
    out = run(*args[:-1], "--start-heading", "W")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("corridor mdp_s: err_p 0.5, steps 4\nstart B1 facing W")
    for h, glyphs in (("N", "↻↻↻"), ("E", "→→→"), ("S", "↺↺↺"), ("W", "+++")):
        assert f"heading {h}:\n  2 ######\n  1 #{glyphs}G#\n" in out.stdout
    out = run(*args[:-2], "mdp_b:lrf", "--json")
    assert json.loads(out.stdout)["cells"]["B1:W"] == ["turn_left"]


def test_policy_on_an_oriented_config_grid(tmp_path):
    text = study_toml(["mdp_s"], "", grids=("M1",))
    text += f"\n[oriented.O1]\nlayout = '''{CORRIDOR}'''\n"
    path = tmp_path / "o.toml"
    path.write_text(text)
    out = run("policy", str(path), "--maze", "O1", "--policy", "pred_action")
    assert out.returncode == 0 and "facing N" in out.stdout, out.stderr
    out = run("policy", str(path), "--maze", "O1", "--policy", "mdp_s", "--start-heading", "E")
    assert out.returncode == 0 and "steps 2" in out.stdout, out.stderr


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--softmax-tau", "0"], "softmax temperature tau must be > 0"),
        (["--mix-lambda", "2"], "mix_lambda must be in [0, 1]"),
        (["--start-heading", "E"], "M1 is a maze, not an oriented grid"),
        (["--policy", "mdp_b:flr"], "permutation of the letters u r d l"),
    ],
)
def test_bad_policy_options_exit_2(args, needle):
    base = ["policy", str(CONFIG_PATH), "--maze", "M1"]
    if "--policy" not in args:
        base += ["--policy", "pred_action"]
    out = run(*base, *args)
    assert out.returncode == 2 and out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert str(CONFIG_PATH) in line and needle in line


def test_bad_oriented_layout_input_exits_2(tmp_path):
    path = tmp_path / "corridor.txt"
    path.write_text(CORRIDOR)
    out = run("policy", "--layout", str(path), "--policy", "mdp_b:urdl", "--kind", "oriented")
    assert out.returncode == 2 and "permutation of the letters f l r" in out.stderr
    out = run("policy", "--layout", str(path), "--policy", "mdp_s", "--start-heading", "E")
    assert (
        out.returncode == 2 and f"{path}: --start-heading applies to --kind oriented" in out.stderr
    )
    out = run("table", str(CONFIG_PATH), "--start-heading", "E")
    assert out.returncode == 2 and "--start-heading goes with --layout" in out.stderr
