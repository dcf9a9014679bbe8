"""The command-line contract outside automation depends on (run as a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ._paper import CONFIG_PATH, REPO, table1

M1 = """###########
#........G#
#.#######.#
#.###.....#
#.###.....#
#.###.....#
#.###.....#
#.###.....#
#.....#####
##.########
##S########
###########
"""


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "solver", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_table_json():
    out = run("table", str(CONFIG_PATH), "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert rows[0] == {"maze": "M1", "policy": "mdp_s", "steps": 15, "err_p": 2.90625}
    assert len(rows) == 21
    for r in rows:
        assert list(r) == ["maze", "policy", "steps", "err_p"]
        assert r["policy"] in ("mdp_s", "mdp_b", "pred_action")
        if r["maze"] in ("M1", "M2", "M3", "M4", "M5"):
            steps, err = table1()[(r["maze"], r["policy"])]
            assert r["steps"] == steps and r["err_p"] == pytest.approx(err, abs=1e-6)


def test_table_readable():
    out = run("table", str(CONFIG_PATH))
    assert out.returncode == 0 and "M7" in out.stdout and "pred_action" in out.stdout


def test_table_layout_file(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text(M1)
    out = run("table", "--layout", str(path), "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert [(r["maze"], r["policy"]) for r in rows] == [
        ("mine", "mdp_s"),
        ("mine", "mdp_b"),
        ("mine", "pred_action"),
    ]
    assert rows[1]["err_p"] == 2.0 and rows[2]["steps"] == 17


def test_policy_json_maze():
    out = run("policy", str(CONFIG_PATH), "--maze", "M1", "--policy", "mdp_s", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert list(data) == ["cells"]
    cells = data["cells"]
    assert cells["C1"] == ["up"] and cells["J10"] == ["down", "left", "right", "up"]
    assert cells["F4"] == ["right", "up"]
    assert "A0" not in cells and len(cells) == M1.count(".") + 2


def test_policy_json_mdp_b_and_layout(tmp_path):
    path = tmp_path / "m1.txt"
    path.write_text(M1)
    out = run("policy", "--layout", str(path), "--policy", "mdp_b:rudl", "--json")
    assert out.returncode == 0, out.stderr
    cells = json.loads(out.stdout)["cells"]
    assert cells["F4"] == ["right"]


def test_policy_json_firefighter_keys():
    out = run("policy", str(CONFIG_PATH), "--maze", "F1", "--policy", "pred_action", "--json")
    assert out.returncode == 0, out.stderr
    cells = json.loads(out.stdout)["cells"]
    assert cells["B7:full"] == ["down"] and "B7:empty" in cells


def test_policy_readable_arrow_map_and_options():
    out = run(
        "policy",
        str(CONFIG_PATH),
        "--maze",
        "M8",
        "--policy",
        "pred_state",
        "--p-slip",
        "0.5",
        "--epsilon",
        "0.001",
        "--gamma",
        "1",
    )
    assert out.returncode == 0, out.stderr
    assert "↑" in out.stdout and "G" in out.stdout


@pytest.mark.parametrize(
    "args,needle",
    [
        (["table", "/nonexistent/paper.toml", "--json"], "/nonexistent/paper.toml"),
        (["policy", str(CONFIG_PATH), "--maze", "M42", "--policy", "mdp_s"], "unknown maze 'M42'"),
        (["policy", str(CONFIG_PATH), "--maze", "M1", "--policy", "greedy"], "unknown policy"),
        (["policy", str(CONFIG_PATH), "--maze", "M1", "--policy", "mdp_b:urdd"], "permutation"),
        (["policy", str(CONFIG_PATH), "--maze", "M1"], "--policy"),
        (["frobnicate"], "invalid choice"),
        (["table", str(CONFIG_PATH), "--p-slip", "2"], "p_slip must be in [0, 1]"),
        (["table", str(CONFIG_PATH), "--epsilon", "0"], "epsilon must be > 0"),
        (
            ["policy", str(CONFIG_PATH), "--maze", "F1", "--policy", "mdp_s", "--gamma", "1"],
            "gamma",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(args, needle):
    out = run(*args)
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]


def test_bad_layout_names_file_line_and_cell(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(M1.replace("#.###.....#\n#.....", "#.###..x..#\n#.....", 1))
    out = run("policy", "--layout", str(path), "--policy", "mdp_s", "--json")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(path) in lines[0] and "line 8, cell H4: unknown character 'x'" in lines[0]


def test_bad_config_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[mazes.M1\nlayout = 3\n")
    out = run("table", str(bad), "--json")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert str(bad) in out.stderr
    bad.write_text("[mazes.M1]\ntest_phase = true\nlayout = '''\n#####\n#S..#\n#####\n'''\n")
    out = run("table", str(bad), "--json")
    assert out.returncode == 2 and "no goal" in out.stderr and str(bad) in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    bad.write_text("[mazes.M1]\ntest_phase = true\nlayout = 3\n")
    out = run("table", str(bad), "--json")
    assert out.returncode == 2 and "[mazes.M1]: 'layout' must be a string" in out.stderr
    bad.write_text('[mdp_b]\norders = ["urdl", "uurl"]\n')
    out = run("policy", str(bad), "--maze", "M1", "--policy", "mdp_s")
    assert out.returncode == 2 and "unknown maze 'M1'" in out.stderr
