"""StudyRuntime: what startup computed (config, grids, every policy solved), frozen for the app's
lifetime and handed to handlers through the application state (server/app.py)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from server.study.config import ConfigError, LoadedConfig, StudyConfig
from server.study.horizon import HorizonStats, horizon_stats
from solver import (
    KIND_ACTIONS,
    Condition,
    Grid,
    IllDefinedProblemError,
    NotConvergedError,
    PolicySolution,
    solve_conditions,
    solve_policies,
)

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
    # (maze, key) -> solution; key = the condition's name, or "NAME:ORDER" for each ordering of
    # an mdp_b condition ("mdp_b:urdl" for the paper's bare mdp_b)
    solutions: Mapping[tuple[str, str], PolicySolution]
    bias_orders: tuple[str, ...]  # every mdp_b ordering in use, e.g. ("urdl", "rudl", ...)
    policies: tuple[str, ...]  # the conditions' names, e.g. ("mdp_s", "mdp_b", "pred_action")
    policy_orders: tuple[tuple[str, ...], ...]  # the design's arms; order_index indexes this
    test_mazes: tuple[str, ...]
    practice_maze: str | None
    practice_policy: str | None
    conditions: tuple[Condition, ...] = ()  # the study's conditions, in the config's order
    kind: str = "maze"  # the study's grid kind (test mazes and practice)
    condition_orders: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # mdp_b
    arm_groups: tuple[int, ...] = ()  # the design group of each arm (policy_orders)
    # The keys a participant may send: the actions of the study's grid kind (read per prediction)
    action_names: frozenset[str] = frozenset(KIND_ACTIONS["maze"])
    # Firefighter test trials last a fixed number of moves: the model's numbers over them
    # (server/study/horizon.py), per (maze, key); empty for mazes and oriented grids.
    horizons: Mapping[tuple[str, str], HorizonStats] = field(default_factory=dict)

    @property
    def design(self) -> str:
        return self.config.study.design

    @property
    def labels(self) -> dict[str, str]:
        """Condition name -> the label shown to the researcher (MDP-s, MDP-b, pOAMDP...)."""
        return {c.name: c.label for c in self.conditions}

    @property
    def item_names(self) -> tuple[str, ...]:
        """The questionnaire's item names, in the config's order."""
        return tuple(i.name for i in self.config.study.questionnaire.items)

    def policy_keys(self, policy: str) -> tuple[str, ...]:
        """Solution keys behind a condition: NAME:ORDER per mdp_b ordering, else the name."""
        orders = self.condition_orders.get(policy)
        if orders:
            return tuple(f"{policy}:{o}" for o in orders)
        return (policy,)

    def _solutions(self, maze: str, policy: str) -> list[PolicySolution]:
        try:
            return [self.solutions[(maze, k)] for k in self.policy_keys(policy)]
        except KeyError:
            raise KeyError(
                f"no precomputed solution for maze {maze!r}, policy {policy!r}"
            ) from None

    def _horizons(self, maze: str, policy: str) -> list[HorizonStats] | None:
        if not self.horizons:
            return None
        self._solutions(maze, policy)  # the same KeyError for an unknown pair
        return [self.horizons[(maze, k)] for k in self.policy_keys(policy)]

    def model_err_p(self, maze: str, policy: str) -> float:
        """Expected observer errors per trajectory; mdp_b = mean over the configured orderings.
        Firefighter: over the trial's moves (horizon.py), not the solver's discounted err_p."""
        horizons = self._horizons(maze, policy)
        if horizons is not None:
            return float(np.mean([h.err_p for h in horizons]))
        return float(np.mean([s.err_p for s in self._solutions(maze, policy)]))

    def model_steps(self, maze: str, policy: str) -> float:
        """Expected steps (moves - 1, as the paper counts); mdp_b averaged over orderings.
        Firefighter: the trial's moves - 1."""
        horizons = self._horizons(maze, policy)
        if horizons is not None:
            return float(horizons[0].moves - 1)
        return float(np.mean([s.steps for s in self._solutions(maze, policy)]))

    def model_cell_error(self, maze: str, policy: str) -> dict[str, float]:
        """Per state, the probability that the model observer mispredicts; mdp_b averaged."""
        return _mean_dicts([s.cell_error for s in self._solutions(maze, policy)])

    def model_visits(self, maze: str, policy: str) -> dict[str, float]:
        """Per state, expected visits from the start; mdp_b averaged over orderings.
        Firefighter: the visits of the trial's moves (the solver's are discounted)."""
        horizons = self._horizons(maze, policy)
        if horizons is not None:
            return _mean_dicts([h.visits for h in horizons])
        return _mean_dicts([s.visits for s in self._solutions(maze, policy)])


def _mean_dicts(dicts: list[Mapping[str, float]]) -> dict[str, float]:
    keys = dicts[0].keys()
    return {k: float(np.mean([d[k] for d in dicts])) for k in keys}


def solution_key(condition: str, solver_key: str) -> str:
    """The runtime's key of a condition's solution: NAME:ORDER for an mdp_b ordering, else NAME."""
    if solver_key.startswith("mdp_b:"):
        return f"{condition}:{solver_key.removeprefix('mdp_b:')}"
    return condition


# A stage of solve_all as it starts: (maze, keys), keys the (maze, key) pairs it solves, () for
# building the maze's model and solving its task MDP.
StageHook = Callable[[str, tuple[str, ...]], None]


def planned_pairs(loaded: LoadedConfig) -> list[tuple[str, str]]:
    """The (maze, key) pairs solve_all returns, in its order, without solving anything."""
    study = loaded.config.study
    pairs = [
        (maze, solution_key(c.name, k))
        for maze in study.test_mazes
        for c in loaded.conditions
        for k in c.solver_keys(loaded.kind)
    ]
    if study.practice.enabled and (study.practice.maze, study.practice.policy) not in pairs:
        pairs.append((study.practice.maze, study.practice.policy))
    return pairs


def solve_all(
    loaded: LoadedConfig, on_stage: StageHook | None = None
) -> dict[tuple[str, str], PolicySolution]:
    """Every (maze, key) a session can draw, solved once at startup (never on a request): one
    solve_conditions call per test grid, so each grid's model and task are built once per set of
    options. A condition that is ill-defined on a maze stops the start (ConfigError).
    on_stage (a solve job's progress, server/study/jobs.py) is called as each stage starts."""
    study = loaded.config.study
    out: dict[tuple[str, str], PolicySolution] = {}
    t0 = time.perf_counter()
    for maze in study.test_mazes:
        out.update(((maze, key), sol) for key, sol in solve_maze(loaded, maze, on_stage).items())
    if study.practice.enabled:
        p = study.practice
        out[(p.maze, p.policy)] = _solve_practice(loaded, on_stage)
    log.info("solved %d (maze, policy) pairs in %.2f s", len(out), time.perf_counter() - t0)
    return out


def solve_maze(
    loaded: LoadedConfig, maze: str, on_stage: StageHook | None = None
) -> dict[str, PolicySolution]:
    """One maze's solutions by runtime key, as solve_all solves them: a test maze under every
    condition (mdp_b once per ordering), the practice maze under its policy."""
    if maze in loaded.config.study.test_mazes:
        solved = _solve_conditions(loaded, loaded.grids[maze], _maze_hook(on_stage, maze))
        return {solution_key(c, k): sol for (c, k), sol in solved.items()}
    return {loaded.config.study.practice.policy: _solve_practice(loaded, on_stage)}


def max_test_moves(config: StudyConfig, kind: str) -> int:
    """The cut of a sampled test trajectory: a firefighter grid has no terminal, so its
    trajectory lasts study.firefighter_moves; a maze's is capped at study.max_moves."""
    study = config.study
    return study.firefighter_moves if kind == "firefighter" else study.max_moves


def _solve_practice(loaded: LoadedConfig, on_stage: StageHook | None) -> PolicySolution:
    p = loaded.config.study.practice
    hook = None if on_stage is None else _practice_hook(on_stage, p.maze, p.policy)
    solved = solve_policies(loaded.grids[p.maze], [p.policy], on_stage=hook, **loaded.solve_options)
    return solved[p.policy]


def _maze_hook(
    on_stage: StageHook | None, maze: str
) -> Callable[[str, tuple[str, ...]], None] | None:
    """solve_conditions' stages (solver key, conditions) -> (maze, the runtime keys)."""
    if on_stage is None:
        return None
    return lambda stage, names: on_stage(maze, tuple(solution_key(n, stage) for n in names))


def _practice_hook(on_stage: StageHook, maze: str, policy: str) -> Callable[[str], None]:
    return lambda stage: on_stage(maze, (policy,) if stage == policy else ())


def _solve_conditions(
    loaded: LoadedConfig,
    grid: Grid,
    on_stage: Callable[[str, tuple[str, ...]], None] | None = None,
) -> dict[tuple[str, str], PolicySolution]:
    try:
        return solve_conditions(grid, loaded.conditions, loaded.solve_options, on_stage)
    except (IllDefinedProblemError, NotConvergedError):
        pass
    # Which condition: each alone (only on this failure path, so the shared solves stay shared).
    for c in loaded.conditions:
        try:
            solve_conditions(grid, [c], loaded.solve_options)
        except (IllDefinedProblemError, NotConvergedError) as exc:
            problem = "ill-defined" if isinstance(exc, IllDefinedProblemError) else "not solved"
            reason = str(exc).split(f"on grid {grid.name}: ", 1)[-1]
            study = loaded.config.study
            if c.name in loaded.condition_tables:
                key, what = f"conditions.{c.name}", "policy"
            else:
                key, what = f"study.{study.condition_field}", c.name
            raise ConfigError(
                loaded.path,
                key,
                f"{what}: {c.policy} is {problem} on maze {grid.name} with these options"
                f" ({_options(c, loaded)}): {reason}",
            ) from exc
    raise AssertionError("unreachable: the conditions failed together, yet each alone solved")


def _options(c: Condition, loaded: LoadedConfig) -> str:
    opts = {**loaded.solve_options, **c.solve_kwargs()}
    return ", ".join(f"{k} = {v:g}" for k, v in sorted(opts.items()))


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
        policies=tuple(c.name for c in loaded.conditions),
        policy_orders=tuple(a.conditions for a in study.arms),
        test_mazes=tuple(study.test_mazes),
        practice_maze=practice.maze if practice else None,
        practice_policy=practice.policy if practice else None,
        conditions=loaded.conditions,
        kind=loaded.kind,
        condition_orders=MappingProxyType(dict(loaded.condition_orders)),
        arm_groups=tuple(a.group for a in study.arms),
        action_names=frozenset(KIND_ACTIONS[loaded.kind]),
        horizons=MappingProxyType(_horizons(loaded, solutions)),
    )


def _horizons(
    loaded: LoadedConfig, solutions: Mapping[tuple[str, str], PolicySolution]
) -> dict[tuple[str, str], HorizonStats]:
    if loaded.kind != "firefighter":
        return {}
    moves = loaded.config.study.firefighter_moves
    tests = set(loaded.config.study.test_mazes)
    return {key: horizon_stats(sol, moves) for key, sol in solutions.items() if key[0] in tests}
