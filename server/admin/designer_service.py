"""The designer's logic: a config text validated as one types (its error placed on a line of the
text), and a trajectory sampled from a stored study's solved policy with the sessions' own code."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session
from sqlalchemy.orm import sessionmaker as SessionMaker

from server.admin import studies_service
from server.admin.config_lines import error_line
from server.errors import NotFound
from server.study import catalog
from server.study.config import ConfigError, LoadedConfig, load_config_text
from server.study.runtime import max_test_moves, solve_maze
from solver import PolicySolution

MAX_SEED = 2**63 - 1  # numpy's default_rng takes any non-negative int; sessions draw 63 bits


class ValidateIn(BaseModel):
    """A config text to check (nothing is stored)."""

    model_config = ConfigDict(extra="forbid")
    config_toml: Annotated[str, Field(min_length=1, max_length=studies_service.MAX_CONFIG_CHARS)]


def error_body(text: str, error: ConfigError) -> dict[str, Any]:
    """{"ok": false, "message", "errors": [{"message", "line"}]}: the loader's message and the
    line of `text` it names (null when it names none)."""
    return {
        "ok": False,
        "message": str(error),
        "errors": [{"message": str(error), "line": error_line(text, error.key, error.message)}],
    }


def validate(body: ValidateIn) -> dict[str, Any]:
    """The text through the loader the files use (no solving): ok, or its error and line."""
    try:
        load_config_text(body.config_toml, studies_service.CONFIG_NAME)
    except ConfigError as e:
        return error_body(body.config_toml, e)
    return {"ok": True}


class MazeSolutions:
    """The solved conditions of one maze of a stored text, by (content hash, maze): playing a
    trajectory again and again solves the maze once. A small LRU: a 200 x 200 maze's solutions
    are tens of MB."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self._entries: OrderedDict[tuple[str, str], dict[str, PolicySolution]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, content_hash: str, maze: str, loaded: LoadedConfig) -> dict[str, PolicySolution]:
        key = (content_hash, maze)
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key]
        solved = solve_maze(loaded, maze)  # outside the lock: the same result if two race
        with self._lock:
            self._entries[key] = solved
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return solved


def max_moves(loaded: LoadedConfig, maze: str) -> int:
    """The cut of a sampled trajectory, as the session's plan has it (participant/entry.py)."""
    study = loaded.config.study
    if maze not in study.test_mazes:
        return study.practice.max_moves
    return max_test_moves(loaded.config, loaded.kind)


def sample(
    sessionmaker: SessionMaker[Session],
    cache: MazeSolutions,
    slug: str,
    maze: str,
    condition: str,
    seed: int,
) -> dict[str, Any]:
    """{"cells", "actions"}: one trajectory of `condition` on `maze`, drawn as a session's plan
    draws it (PolicySolution.sample with numpy's default_rng(seed) and the same max_moves)."""
    with sessionmaker() as db:
        entry = catalog.get_entry(db, slug[:100])
        if entry is None:
            raise NotFound(f"no study with id {slug[:100]!r}")
        text, content_hash = entry.config_text, entry.content_hash
    loaded = load_config_text(text, f"{slug}.toml")
    if maze not in loaded.grids:
        raise NotFound(f"no maze {maze[:40]!r} in this study (it has {', '.join(loaded.grids)})")
    solutions = cache.get(content_hash, maze, loaded)
    if condition not in solutions:
        known = ", ".join(solutions)
        raise NotFound(f"no condition {condition[:40]!r} on maze {maze} (it has {known})")
    trajectory = solutions[condition].sample(
        np.random.default_rng(seed), max_moves=max_moves(loaded, maze)
    )
    return {"cells": list(trajectory.cells), "actions": list(trajectory.actions)}
