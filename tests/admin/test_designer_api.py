"""The designer's API routes on SQLite and PostgreSQL: POST /api/admin/studies/validate (the
loader's error and the line of the text it names: a maze row inside a layout string, a TOML
syntax error, a [study] key) and GET /api/admin/studies/{slug}/sample.json (a trajectory drawn
by the sessions' own sampling, from the stored text's solutions), both behind the admin."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.admin.config_lines import error_line
from server.app import create_app
from server.study.config import load_config_text
from server.study.runtime import solve_all
from tests.admin.conftest import BEARER, SHORT, login, make_settings, new_client
from tests.admin.test_studies_api import variant

SHORT_TEXT = SHORT.read_text(encoding="utf-8")
LINES = SHORT_TEXT.split("\n")


def line_of(text: str, needle: str) -> int:
    """1-based line of the only line of `text` equal to `needle` (stripped)."""
    found = [i + 1 for i, line in enumerate(text.split("\n")) if line.strip() == needle]
    assert len(found) == 1, (needle, found)
    return found[0]


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path, database_url=database_url))
    with TestClient(app):
        yield app


@pytest.fixture
def c(app: FastAPI) -> TestClient:
    return new_client(app)


def validate(c: TestClient, text: str) -> dict[str, object]:
    r = c.post("/api/admin/studies/validate", json={"config_toml": text}, headers=BEARER)
    assert r.status_code == 200, r.text
    return r.json()


def test_validate_valid_text(c: TestClient) -> None:
    assert validate(c, SHORT_TEXT) == {"ok": True}


def test_validate_maps_a_maze_row_to_its_line(c: TestClient) -> None:
    # S1's third layout row "##.~..#" gets an unknown character: the loader says "line 3" of
    # the layout; the text's line is that row's.
    text = SHORT_TEXT.replace("##.~..#", "##.~X.#", 1)
    body = validate(c, text)
    assert body["ok"] is False
    message = (
        "config_toml: [mazes.S1] S1: line 3, cell E2: unknown character 'X'"
        " (a maze allows # . G S ~)"
    )
    assert body["message"] == message
    assert body["errors"] == [{"message": message, "line": line_of(text, "##.~X.#")}]


def test_validate_maps_a_ragged_row_of_the_second_maze(c: TestClient) -> None:
    text = SHORT_TEXT.replace("\n#.~..#\n", "\n#.~...#\n", 1)
    body = validate(c, text)
    assert body["errors"][0]["line"] == line_of(text, "#.~...#")  # type: ignore[index]
    assert "[mazes.S2] S2: line 3: ragged rows" in str(body["message"])


def test_validate_maps_toml_syntax_and_study_keys(c: TestClient) -> None:
    bad_toml = SHORT_TEXT.replace("max_moves = 100", "max_moves = = 100", 1)
    body = validate(c, bad_toml)
    assert "invalid TOML" in str(body["message"])
    assert body["errors"][0]["line"] == line_of(bad_toml, "max_moves = = 100")  # type: ignore[index]

    bad_value = SHORT_TEXT.replace("max_moves = 100", "max_moves = 0", 1)
    body = validate(c, bad_value)
    assert "[study.max_moves]" in str(body["message"])
    assert body["errors"][0]["line"] == line_of(bad_value, "max_moves = 0")  # type: ignore[index]

    missing_maze = SHORT_TEXT.replace('test_mazes = ["S1", "S2"]', 'test_mazes = ["S9", "S2"]', 1)
    body = validate(c, missing_maze)
    assert body["errors"][0]["line"] == line_of(missing_maze, 'test_mazes = ["S9", "S2"]')  # type: ignore[index]


def test_error_line_of_a_practice_layout_and_a_key_that_is_nowhere() -> None:
    text = SHORT_TEXT.replace("#S.G#", "#S.GX", 1)
    assert error_line(text, "study.practice.layout", "P1: line 2, cell E1: open border") == (
        line_of(text, "#S.GX")
    )
    assert error_line(text, "", "no place") is None
    assert error_line(text, "mazes.S7", "no such table") is None


def test_error_line_after_a_blank_first_layout_line_and_literal_quotes(c: TestClient) -> None:
    # S1 in literal quotes, a blank line first (the parser skips it), the closing quotes on the
    # last row's line; the error on the layout's line 2.
    text = SHORT_TEXT.replace('layout = """\n#######', "layout = '''\n\n#######", 1)
    text = text.replace('##...G#\n#######\n"""', "##...G#\n#######'''", 1)
    text = text.replace("#S.#..#", "#S.#.?#", 1)
    body = validate(c, text)
    assert "S1: line 2, cell F3: unknown character '?'" in str(body["message"])
    assert body["errors"][0]["line"] == line_of(text, "#S.#.?#")  # type: ignore[index]


def test_validate_refuses_bad_bodies_and_anonymous(c: TestClient, app: FastAPI) -> None:
    r = c.post("/api/admin/studies/validate", json={"config_toml": ""}, headers=BEARER)
    assert r.status_code == 422
    r = c.post("/api/admin/studies/validate", json={"config_toml": "x", "y": 1}, headers=BEARER)
    assert r.status_code == 422
    assert c.post("/api/admin/studies/validate", json={"config_toml": "x"}).status_code == 401
    # the admin cookie needs the CSRF header, as every state-changing request
    browser = new_client(app)
    csrf = login(browser)
    assert browser.post("/api/admin/studies/validate", json={"config_toml": "x"}).status_code == 403
    r = browser.post(
        "/api/admin/studies/validate",
        json={"config_toml": SHORT_TEXT},
        headers={"X-CSRF-Token": csrf},
    )
    assert r.json() == {"ok": True}


def test_sample_is_the_sessions_sampling_of_the_stored_text(c: TestClient) -> None:
    text = variant("sample-v1")
    assert (
        c.post("/api/admin/studies", json={"config_toml": text}, headers=BEARER).status_code == 201
    )
    solutions = solve_all(load_config_text(text, "x.toml"))
    for maze, condition, seed in [
        ("S1", "mdp_s", 7),
        ("S1", "mdp_b:rudl", 3),
        ("P1", "random", 11),
    ]:
        r = c.get(
            "/api/admin/studies/sample-v1/sample.json",
            params={"maze": maze, "condition": condition, "seed": seed},
            headers=BEARER,
        )
        assert r.status_code == 200, r.text
        cut = 4 if maze == "P1" else 100  # the practice's and the study's max_moves
        expected = solutions[(maze, condition)].sample(np.random.default_rng(seed), max_moves=cut)
        assert r.json() == {"cells": list(expected.cells), "actions": list(expected.actions)}
        assert len(r.json()["cells"]) == len(r.json()["actions"]) + 1
    # another seed, another path somewhere among a few (mdp_s draws among ties in S1's room)
    paths = {
        tuple(
            c.get(
                "/api/admin/studies/sample-v1/sample.json",
                params={"maze": "S1", "condition": "mdp_s", "seed": s},
                headers=BEARER,
            ).json()["cells"]
        )
        for s in range(8)
    }
    assert len(paths) > 1


def test_sample_refusals(c: TestClient) -> None:
    assert (
        c.post(
            "/api/admin/studies", json={"config_toml": variant("s-v1")}, headers=BEARER
        ).status_code
        == 201
    )
    url = "/api/admin/studies/s-v1/sample.json"
    ok = {"maze": "S1", "condition": "mdp_s", "seed": 1}
    assert c.get(url, params=ok).status_code == 401
    assert c.get(url, params={**ok, "maze": "Z9"}, headers=BEARER).status_code == 404
    r = c.get(url, params={**ok, "condition": "mdp_x"}, headers=BEARER)
    assert r.status_code == 404 and "mdp_s" in r.json()["detail"]
    assert c.get(url, params={**ok, "seed": -1}, headers=BEARER).status_code == 422
    assert (
        c.get(url, params={"maze": "S1", "condition": "mdp_s"}, headers=BEARER).status_code == 422
    )
    r = c.get("/api/admin/studies/none-v1/sample.json", params=ok, headers=BEARER)
    assert r.status_code == 404
