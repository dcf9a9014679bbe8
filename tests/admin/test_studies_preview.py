"""preview.json against the solver's command line for the same text: `cells` exactly what
`python -m solver policy --json` prints for every condition of a maze (mdp_b once per ordering),
err_p and steps those of the paper's Table 1 (M1), visits a probability flow from start to goal."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ROOT
from tests.admin.conftest import BEARER, make_settings

PAPER_TEXT = (ROOT / "study_configs" / "paper.toml").read_text(encoding="utf-8")
PAPER_ID = 'id = "paper-v2"'


@pytest.fixture
def app(tmp_path: Path) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path))
    with TestClient(app):
        yield app


def cli_cells(config: Path, maze: str, policy: str) -> dict[str, list[str]]:
    out = subprocess.run(
        [sys.executable, "-m", "solver", "policy", str(config), "--maze", maze,
         "--policy", policy, "--json"],
        capture_output=True, text=True, check=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    cells: dict[str, list[str]] = json.loads(out.stdout)["cells"]
    return cells


def test_preview_matches_the_solver_cli(app: FastAPI, tmp_path: Path) -> None:
    assert PAPER_ID in PAPER_TEXT
    text = PAPER_TEXT.replace(PAPER_ID, 'id = "paper-preview-v1"', 1)
    c = TestClient(app)
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
    assert r.status_code == 201, r.text
    r = c.get("/api/admin/studies/paper-preview-v1/preview.json", headers=BEARER)
    assert r.status_code == 200, r.text
    mazes = r.json()["mazes"]
    assert list(mazes) == ["M1", "M2", "M3", "M4", "M5", "M6", "M7", "P1"]
    m1 = mazes["M1"]
    conditions = ["mdp_s", "mdp_b:urdl", "mdp_b:rudl", "mdp_b:drul", "mdp_b:lurd", "pred_action"]
    assert list(m1["conditions"]) == conditions
    start = text.index("[mazes.M1]")
    layout = text[text.index("'''", start) + 3 : text.index("'''", text.index("'''", start) + 3)]
    assert m1["layout"] == layout.strip("\n").split("\n")

    config = tmp_path / "paper-preview.toml"
    config.write_text(text, encoding="utf-8")
    for condition in conditions:
        assert m1["conditions"][condition]["cells"] == cli_cells(config, "M1", condition), condition
    # The paper's Table 1, M1: mdp_s 2.90625 errors in 15 counted steps.
    mdp_s = m1["conditions"]["mdp_s"]
    assert mdp_s["err_p"] == pytest.approx(2.90625, abs=1e-9)
    assert mdp_s["steps"] == pytest.approx(15.0, abs=1e-9)
    # Every non-wall cell has its set (paper names: column letter, row number from the bottom
    # wall row 0); the goal (terminal) lists all four actions.
    floor = {
        f"{chr(ord('A') + x)}{len(m1['layout']) - 1 - y}"
        for y, row in enumerate(m1["layout"])
        for x, ch in enumerate(row)
        if ch != "#"
    }
    assert set(mdp_s["cells"]) == floor
    goal = next(
        f"{chr(ord('A') + x)}{len(m1['layout']) - 1 - y}"
        for y, row in enumerate(m1["layout"])
        for x, ch in enumerate(row)
        if ch == "G"
    )
    assert sorted(mdp_s["cells"][goal]) == ["down", "left", "right", "up"]
    # Visits: the goal is reached exactly once; the start is visited at least once.
    for condition in conditions:
        visits = m1["conditions"][condition]["visits"]
        assert visits[goal] == pytest.approx(1.0, abs=1e-9)
        assert visits["C1"] >= 1.0 - 1e-9  # M1's S: column C, row 1 (the wall row is 0)
        assert all(v >= 0 for v in visits.values())
    # mdp_b is deterministic: one action per non-terminal cell.
    urdl = m1["conditions"]["mdp_b:urdl"]["cells"]
    assert all(len(a) == 1 for cell, a in urdl.items() if cell != goal)
    missing = c.get("/api/admin/studies/nope/preview.json", headers=BEARER)
    assert missing.status_code == 404
