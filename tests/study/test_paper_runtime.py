"""study_configs/paper.toml, unchanged, gives the same Table 1 through the server's runtime as the
solver gives it (and the paper's published numbers on M1-M5)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from server.settings import ROOT
from server.study.config import load_config
from server.study.runtime import build_runtime, solve_all
from tests.solver._paper import table1

PAPER = ROOT / "study_configs" / "paper.toml"


@pytest.fixture(scope="module")
def runtime():  # noqa: ANN201
    loaded = load_config(PAPER)
    return build_runtime(loaded, solve_all(loaded), 1)


def test_the_runtime_gives_table1(runtime) -> None:  # noqa: ANN001
    assert runtime.policies == ("mdp_s", "mdp_b", "pred_action")
    assert runtime.labels == {"mdp_s": "MDP-s", "mdp_b": "MDP-b", "pred_action": "pOAMDP"}
    for maze in ("M1", "M2", "M3", "M4", "M5"):
        for policy in runtime.policies:
            steps, err_p = table1()[(maze, policy)]
            assert runtime.model_steps(maze, policy) == pytest.approx(steps, abs=1e-6)
            assert runtime.model_err_p(maze, policy) == pytest.approx(err_p, abs=1e-6)
    for maze in ("M6", "M7"):  # reconstructions: the published steps, errors within 15 %
        for policy in runtime.policies:
            steps, err_p = table1()[(maze, policy)]
            assert runtime.model_steps(maze, policy) == pytest.approx(steps)
            assert abs(runtime.model_err_p(maze, policy) - err_p) <= 0.15 * err_p


def test_the_runtime_agrees_with_the_solver_cli(runtime) -> None:  # noqa: ANN001
    out = subprocess.run(
        [sys.executable, "-m", "solver", "table", str(PAPER), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    rows = json.loads(out.stdout)
    assert len(rows) == 21
    for r in rows:
        assert runtime.model_err_p(r["maze"], r["policy"]) == pytest.approx(r["err_p"], abs=1e-8)
        assert runtime.model_steps(r["maze"], r["policy"]) == pytest.approx(r["steps"], abs=1e-8)
    assert runtime.policy_keys("mdp_b") == tuple(
        f"mdp_b:{o}" for o in ("urdl", "rudl", "drul", "lurd")
    )
