"""StudyRuntime: what startup computed (config, grids, every policy solved), frozen for the app's
lifetime and handed to handlers through the application state (server/app.py)."""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from server.study.config import LoadedConfig, StudyConfig
from solver import Grid, PolicySolution, solve_policies

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StudyRuntime:
    """Immutable: handlers and the admin's analysis read it, nobody writes it after startup."""

    study_id: int  # the studies row of this config (config_id + content_hash)
    config_id: str
    content_hash: str
    config_text: str
    config_path: Path
    config: StudyConfig
    grids: Mapping[str, Grid]  # test mazes and the practice maze
    solutions: Mapping[tuple[str, str], PolicySolution]  # (maze, policy_key) -> solution
    bias_orders: tuple[str, ...]  # mdp_b orderings, e.g. ("urdl", "rudl", "drul", "lurd")
    policies: tuple[str, ...]  # block policies, e.g. ("mdp_s", "mdp_b", "pred_action")
    policy_orders: tuple[tuple[str, ...], ...]  # the balanced orders; order_index indexes this
    test_mazes: tuple[str, ...]
    practice_maze: str | None
    practice_policy: str | None

    def policy_keys(self, policy: str) -> tuple[str, ...]:
        """Solver keys behind a block policy: mdp_b -> every configured mdp_b:ORDER, else itself."""
        if policy == "mdp_b":
            return tuple(f"mdp_b:{o}" for o in self.bias_orders)
        return (policy,)

    def _solutions(self, maze: str, policy: str) -> list[PolicySolution]:
        try:
            return [self.solutions[(maze, k)] for k in self.policy_keys(policy)]
        except KeyError:
            raise KeyError(
                f"no precomputed solution for maze {maze!r}, policy {policy!r}"
            ) from None

    def model_err_p(self, maze: str, policy: str) -> float:
        """Expected observer errors per trajectory; mdp_b = mean over the configured orderings."""
        return float(np.mean([s.err_p for s in self._solutions(maze, policy)]))

    def model_steps(self, maze: str, policy: str) -> float:
        """Expected steps (moves - 1, as the paper counts); mdp_b averaged over orderings."""
        return float(np.mean([s.steps for s in self._solutions(maze, policy)]))

    def model_cell_error(self, maze: str, policy: str) -> dict[str, float]:
        """Per cell, the probability that the model observer mispredicts; mdp_b averaged."""
        return _mean_dicts([s.cell_error for s in self._solutions(maze, policy)])

    def model_visits(self, maze: str, policy: str) -> dict[str, float]:
        """Per cell, expected visits from the start; mdp_b averaged over orderings."""
        return _mean_dicts([s.visits for s in self._solutions(maze, policy)])


def _mean_dicts(dicts: list[Mapping[str, float]]) -> dict[str, float]:
    keys = dicts[0].keys()
    return {k: float(np.mean([d[k] for d in dicts])) for k in keys}


def solve_all(loaded: LoadedConfig) -> dict[tuple[str, str], PolicySolution]:
    """Every (maze, policy_key) a session can draw, solved once at startup (never on a request):
    one solve_policies call per grid, so each grid's model and task are built once."""
    study = loaded.config.study
    keys: list[str] = []
    for p in study.policies:
        keys += [f"mdp_b:{o}" for o in loaded.bias_orders] if p == "mdp_b" else [p]
    wanted: dict[str, list[str]] = {maze: list(keys) for maze in study.test_mazes}
    if study.practice.enabled:
        wanted.setdefault(study.practice.maze, []).append(study.practice.policy)
    out: dict[tuple[str, str], PolicySolution] = {}
    t0 = time.perf_counter()
    for maze, policy_keys in wanted.items():
        solved = solve_policies(loaded.grids[maze], policy_keys, **loaded.solve_options)
        out.update(((maze, key), sol) for key, sol in solved.items())
    log.info("solved %d (maze, policy) pairs in %.2f s", len(out), time.perf_counter() - t0)
    return out


def build_runtime(
    loaded: LoadedConfig, solutions: dict[tuple[str, str], PolicySolution], study_id: int
) -> StudyRuntime:
    study = loaded.config.study
    practice = study.practice if study.practice.enabled else None
    return StudyRuntime(
        study_id=study_id,
        config_id=loaded.config_id,
        content_hash=loaded.content_hash,
        config_text=loaded.text,
        config_path=loaded.path,
        config=loaded.config,
        grids=MappingProxyType(dict(loaded.grids)),
        solutions=MappingProxyType(solutions),
        bias_orders=loaded.bias_orders,
        policies=tuple(study.policies),
        policy_orders=tuple(tuple(o) for o in study.orders),
        test_mazes=tuple(study.test_mazes),
        practice_maze=practice.maze if practice else None,
        practice_policy=practice.policy if practice else None,
    )
