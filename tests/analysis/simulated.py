"""Simulated observers on the paper's mazes, in-process: trajectories sampled from the paper's
three policies (solver), predictions drawn from a known observer model, as the long table."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from server.analysis.observers import MazeObserverInputs, observer_inputs
from server.settings import ROOT
from server.study.config import load_config
from server.study.runtime import solve_all

PAPER = ROOT / "study_configs" / "paper.toml"
CONDITIONS = ("mdp_s", "mdp_b", "pred_action")

Predictor = Callable[[MazeObserverInputs, str, str | None, np.random.Generator], str]


@functools.cache
def paper_study() -> tuple[Any, dict[tuple[str, str], Any]]:
    loaded = load_config(PAPER)
    return loaded, solve_all(loaded)


def paper_inputs() -> dict[str, MazeObserverInputs]:
    loaded, solutions = paper_study()
    return observer_inputs(solutions, loaded.config.study.test_mazes)


def softmax_observer(tau: float) -> Predictor:
    def predict(
        m: MazeObserverInputs, state: str, last: str | None, rng: np.random.Generator
    ) -> str:
        q = np.array([m.q[state][a] for a in m.actions])
        p = np.exp((q - q.max()) / tau)
        return m.actions[int(rng.choice(len(p), p=p / p.sum()))]

    return predict


def psi_observer(eps: float) -> Predictor:
    def predict(
        m: MazeObserverInputs, state: str, last: str | None, rng: np.random.Generator
    ) -> str:
        if rng.random() < eps:
            return m.actions[int(rng.integers(len(m.actions)))]
        psi = list(m.psi[state])
        return psi[int(rng.integers(len(psi)))]

    return predict


def repeat_observer(eps: float) -> Predictor:
    def predict(
        m: MazeObserverInputs, state: str, last: str | None, rng: np.random.Generator
    ) -> str:
        if last is None or rng.random() < eps:
            return m.actions[int(rng.integers(len(m.actions)))]
        return last

    return predict


def simulate_rows(
    predictor: Predictor, n_participants: int, seed: int, prefix: str = "sim"
) -> list[dict[str, Any]]:
    """The long table of n participants, each seeing every test maze under every condition
    (block order and maze order shuffled), the robot's trajectories sampled from the solver."""
    loaded, solutions = paper_study()
    inputs = paper_inputs()
    mazes = list(loaded.config.study.test_mazes)
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    for i in range(n_participants):
        order = [CONDITIONS[j] for j in rng.permutation(len(CONDITIONS))]
        for block, condition in enumerate(order, start=1):
            for position, k in enumerate(rng.permutation(len(mazes))):
                maze = mazes[k]
                key = condition
                if condition == "mdp_b":
                    key = f"mdp_b:{loaded.bias_orders[int(rng.integers(len(loaded.bias_orders)))]}"
                traj = solutions[(maze, key)].sample(rng)
                last = None
                for step, action in enumerate(traj.actions):
                    state = traj.states[step]
                    predicted = predictor(inputs[maze], state, last, rng)
                    rows.append(
                        {
                            "session_id": f"{prefix}-{i:03d}",
                            "participant_id": f"p-{prefix}-{i:03d}",
                            "policy": condition,
                            "maze": maze,
                            "block": block,
                            "maze_position": position,
                            "step": step,
                            "cell": traj.cells[step],
                            "robot_action": action,
                            "predicted_action": predicted,
                            "correct": predicted == action,
                            "rt_ms": float(rng.lognormal(np.log(450.0), 0.35)),
                        }
                    )
                    last = action
    return rows
