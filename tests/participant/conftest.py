"""Fixtures of the server tests: an app on a fresh database (SQLite, then PostgreSQL), clients."""

from __future__ import annotations

import re
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    # starlette 1.x warns that its TestClient wants httpx2; httpx is what this project pins.
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ROOT, Settings

SHORT = ROOT / "study_configs" / "short.toml"

# Seven small mazes, for the paper's block shape (7 per block, one fixed at position 4).
SEVEN_MAZES = {
    f"M{i}": layout
    for i, layout in enumerate(
        [
            "#######\n#S.#..#\n##.~..#\n##...G#\n#######",
            "######\n#S..G#\n#.~..#\n######",
            "######\n#S...#\n#.##.#\n#...G#\n######",
            "#######\n#S....#\n#.~~~.#\n#....G#\n#######",
            "#####\n#S..#\n#.#.#\n#..G#\n#####",
            "########\n#S.#...#\n#..#.#.#\n#....#G#\n########",
            "######\n#S.~.#\n#....#\n#.~.G#\n######",
        ],
        start=1,
    )
}


def config_text(**study: str) -> str:
    """short.toml with [study] keys replaced (values are TOML source text)."""
    text = SHORT.read_text(encoding="utf-8")
    for key, value in study.items():
        pattern = re.compile(rf"^{key} = .*$", re.M)
        if pattern.search(text):
            text = pattern.sub(lambda _m, k=key, v=value: f"{k} = {v}", text, count=1)
        else:
            text = text.replace("[study]\n", f"[study]\n{key} = {value}\n", 1)
    return text


def seven_maze_config(**study: str) -> str:
    """The paper's shape: 3 blocks x 7 mazes M1..M7, M6 always 4th."""
    tables = "".join(
        f'[mazes.{name}]\ntest_phase = true\nlayout = """\n{layout}\n"""\n\n'
        for name, layout in SEVEN_MAZES.items()
    )
    defaults = {
        "id": '"seven-v1"',
        "test_mazes": "[" + ", ".join(f'"{m}"' for m in SEVEN_MAZES) + "]",
        "fixed_positions": "{ M6 = 4 }",
    }
    defaults.update(study)
    return tables + config_text(**defaults)


class Harness:
    """One app on one database; `client()` is a new browser (its own cookie jar)."""

    def __init__(self, app: FastAPI, main: TestClient) -> None:
        self.app = app
        self.main = main
        self._clients: list[TestClient] = []

    @property
    def runtime(self) -> Any:
        return self.app.state.services.runtime

    def client(self) -> TestClient:
        c = TestClient(self.app)  # no lifespan: the main client ran it
        self._clients.append(c)
        return c

    def participant(self, pid: str | None = None) -> TestClient:
        c = self.client()
        r = c.get("/", params={"participant": pid or f"p-{uuid.uuid4().hex[:8]}"})
        assert r.status_code == 200, r.text
        return c

    def db(self) -> Any:
        return self.app.state.services.sessionmaker()


@pytest.fixture
def make_harness(tmp_path: Path, database_url: str) -> Iterator[Callable[..., Harness]]:
    """Build apps on this test's database; a config text (or path) per app."""
    stack: list[TestClient] = []

    def build(config: str | Path = SHORT, **settings: Any) -> Harness:
        if isinstance(config, str):
            path = tmp_path / f"config-{len(stack)}.toml"
            path.write_text(config, encoding="utf-8")
        else:
            path = config
        s = Settings(
            data_dir=tmp_path / "data",
            database_url=database_url,
            study_config=path,
            debug=True,
            **{"entry_rate": "100000/minute", **settings},  # every client is one address
        )
        app = create_app(s)
        main = TestClient(app)
        main.__enter__()
        stack.append(main)
        return Harness(app, main)

    yield build
    for c in reversed(stack):
        c.__exit__(None, None, None)


@pytest.fixture
def harness(make_harness: Callable[..., Harness]) -> Harness:
    return make_harness()


def new_id() -> str:
    return str(uuid.uuid4())


def prediction(
    trial: dict[str, Any], step: int, key: str | None = None, **extra: Any
) -> dict[str, Any]:
    body = {
        "client_id": new_id(),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": step,
        # The robot's move when the state has revealed it (upfront), else any of the robot's keys.
        "key": key
        or (
            trial["actions"][step]
            if step < len(trial["actions"])
            else ("forward" if trial.get("kind") == "oriented" else "up")
        ),
        "rt_ms": 512.25,
        "onset_ts": 1000.5,
        "key_ts": 1512.75,
        "time_origin": 1.765e12,
        "early_presses": 0,
    }
    body.update(extra)
    return body


def final_body(colors: list[str], **extra: Any) -> dict[str, Any]:
    body = {
        "client_id": new_id(),
        "age": 30,
        "age_declined": False,
        "gender": "female",
        "rank_anticipation": list(colors),
        "rank_logic": list(reversed(colors)),
    }
    body.update(extra)
    return body


def run_whole_study(c: TestClient) -> dict[str, Any]:
    """Consent, every step not yet answered, every questionnaire, the final questionnaire;
    returns the state."""
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    for trial in state["trials"]:
        for step in range(trial["steps"]):
            if step in trial["answered"]:
                continue
            r = c.post("/api/predictions", json=prediction(trial, step))
            assert r.status_code == 200, r.text
    n_blocks = max(t["block"] for t in state["trials"])
    for block in range(1, n_blocks + 1):
        r = c.post(
            "/api/questionnaire",
            json={
                "client_id": new_id(),
                "block": block,
                "anticipation": 5,
                "logic": 6,
                "surprise": 2,
            },
        )
        assert r.status_code == 200, r.text
    r = c.post("/api/final", json=final_body(state["protocol"]["robot_colors"]))
    assert r.status_code == 200, r.text
    return c.get("/api/session").json()
