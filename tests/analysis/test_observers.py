"""Observer models: the likelihoods by hand on a tiny table, and recovery of simulated observers
(softmax at two temperatures, a lapsing psi observer, a repeater) on the paper's mazes."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pytest

from server.analysis.observer_figure import observer_models_svg
from server.analysis.observers import (
    MODELS,
    MazeObserverInputs,
    fit_observer_models,
    observer_inputs_from_config,
)
from tests.analysis.simulated import (
    CONDITIONS,
    PAPER,
    paper_inputs,
    psi_observer,
    repeat_observer,
    simulate_rows,
    softmax_observer,
)

N = 20
ACTIONS = ("up", "right", "down", "left")


@pytest.fixture(scope="module")
def inputs() -> dict[str, MazeObserverInputs]:
    return paper_inputs()


def fitted(predictor: Any, seed: int, inputs: dict[str, MazeObserverInputs]) -> dict[str, Any]:
    rows = simulate_rows(predictor, N, seed=seed)
    out = fit_observer_models(rows, inputs, conditions=CONDITIONS)
    json.dumps(out, allow_nan=False)
    assert out["n_unmatched"] == 0 and len(out["participants"]) == N
    return out


def recovered(out: dict[str, Any], model: str, param: str, true: float) -> None:
    pooled = out["pooled"]["models"][model][param]
    assert abs(pooled - true) <= 0.25 * true, (model, pooled)
    per = [p["models"][model][param] for p in out["participants"].values()]
    within = sum(abs(v - true) <= 0.25 * true for v in per)
    assert within >= 0.9 * N, (model, true, sorted(per))
    assert out["best_counts"]["aic"][model] >= 0.8 * N, out["best_counts"]


# A wrong-way move is 0.08 below the best Q, a bump about 1 (docs/analysis.md): at tau = 0.05 a
# wrong-way guess has e^-1.6 = 0.2 of a best move's weight, at 0.3 e^-0.27 = 0.77, and bumps
# 2e-9 and 0.04: both temperatures leave their mark on the predictions.
@pytest.mark.parametrize("tau", [0.05, 0.3])
def test_softmax_temperature_recovered(tau: float, inputs: dict[str, MazeObserverInputs]) -> None:
    out = fitted(softmax_observer(tau), seed=int(tau * 1000), inputs=inputs)
    recovered(out, "softmax", "tau", tau)
    for c in CONDITIONS:
        assert abs(out["conditions"][c]["models"]["softmax"]["tau"] - tau) <= 0.25 * tau


def test_psi_lapse_recovered(inputs: dict[str, MazeObserverInputs]) -> None:
    out = fitted(psi_observer(0.2), seed=2, inputs=inputs)
    recovered(out, "psi", "epsilon", 0.2)


def test_repeater_recovered(inputs: dict[str, MazeObserverInputs]) -> None:
    out = fitted(repeat_observer(0.3), seed=3, inputs=inputs)
    recovered(out, "repeat", "epsilon", 0.3)


def test_the_figure_parses(inputs: dict[str, MazeObserverInputs]) -> None:
    out = fitted(softmax_observer(0.3), seed=9, inputs=inputs)
    svg = ET.fromstring(observer_models_svg(out))
    circles = [e for e in svg.iter() if e.tag.endswith("circle")]
    assert len(circles) == N * len(MODELS)
    best = [c for c in circles if c.get("data-model") == "softmax" and c.get("fill") == "#333"]
    assert len(best) == out["best_counts"]["aic"]["softmax"]


# ---- by hand -------------------------------------------------------------------------------

TINY = {
    "T": MazeObserverInputs(
        ACTIONS,
        {"A": ["up"], "B": ["right", "up"]},
        {
            "A": {"up": 0.0, "right": -0.08, "down": -1.0, "left": -0.08},
            "B": {"up": -0.04, "right": -0.04, "down": -0.12, "left": -1.04},
        },
    )
}


def tiny_rows(keys: list[tuple[str, str, str]]) -> list[dict[str, Any]]:
    """One trajectory: (state, robot's move, key pressed) per step."""
    return [
        {
            "session_id": "s1",
            "participant_id": "p1",
            "condition": "mdp_s",
            "maze": "T",
            "block": 1,
            "maze_position": 0,
            "step": i,
            "cell": state,
            "robot_action": robot,
            "predicted_action": key,
            "correct": key == robot,
            "rt_ms": 400.0,
        }
        for i, (state, robot, key) in enumerate(keys)
    ]


def softmax_p(state: str, key: str, tau: float) -> float:
    q = TINY["T"].q[state]
    return math.exp(q[key] / tau) / sum(math.exp(v / tau) for v in q.values())


def test_likelihoods_by_hand() -> None:
    steps = [("A", "up", "up"), ("B", "up", "up"), ("A", "right", "left"), ("B", "up", "right")]
    steps += [("A", "up", "right"), ("B", "right", "up")]
    out = fit_observer_models(tiny_rows(steps), TINY, exclude_first_step=False)
    m = out["participants"]["s1"]["models"]
    n = len(steps)
    # psi: in psi at steps 0, 1, 3, 5 (|psi| = 1, 2, 2, 2), out of it at 2 and 4.
    eps = m["psi"]["epsilon"]
    ll = math.log(1 - eps + eps / 4) + 3 * math.log((1 - eps) / 2 + eps / 4)
    ll += 2 * math.log(eps / 4)
    assert m["psi"]["loglik"] == pytest.approx(ll, rel=1e-12)
    assert m["psi"]["aic"] == pytest.approx(2 - 2 * ll) and m["psi"]["bic"] == pytest.approx(
        math.log(n) - 2 * ll
    )
    # ... and eps is its maximum: the derivative of ll vanishes there.
    h = 1e-6
    grad = (
        math.log(1 - (eps + h) * 3 / 4)
        + 3 * math.log((1 - eps - h) / 2 + (eps + h) / 4)
        + 2 * math.log((eps + h) / 4)
        - ll
    ) / h
    assert abs(grad) < 1e-3
    tau = m["softmax"]["tau"]
    ll = sum(math.log(softmax_p(s, k, tau)) for s, _, k in steps)
    assert m["softmax"]["loglik"] == pytest.approx(ll, rel=1e-12)
    # repeat: step 0 has no last move (1/4); then the key is the robot's previous move at
    # steps 1, 3, 5 (up after up, right after right, up after up), not at 2 and 4.
    assert m["repeat"]["n_without_last_move"] == 1
    eps = m["repeat"]["epsilon"]
    assert eps == pytest.approx(4 * 2 / (3 * 5), abs=1e-6)  # 4 (n - k) / (3 n) over 5 steps
    ll = math.log(0.25) + 3 * math.log(1 - eps + eps / 4) + 2 * math.log(eps / 4)
    assert m["repeat"]["loglik"] == pytest.approx(ll, rel=1e-12)
    assert m["uniform"]["loglik"] == pytest.approx(n * math.log(0.25))
    assert m["uniform"]["n_params"] == 0 and m["uniform"]["aic"] == pytest.approx(
        -2 * n * math.log(0.25)
    )


def test_closed_form_lapse_and_the_first_step() -> None:
    # Every counted state has |psi| = 1: the MLE is eps = 4 (n - k) / (3 n), k = keys in psi.
    steps = [("A", "up", "up")] * 7 + [("A", "up", "down")] * 3
    out = fit_observer_models(tiny_rows(steps), TINY)  # step 0 dropped: n = 9, k = 6
    m = out["participants"]["s1"]
    assert m["n"] == 9
    assert m["models"]["psi"]["epsilon"] == pytest.approx(4 * 3 / (3 * 9), abs=1e-6)
    # Never leaving psi: the lapse is exactly 0 (an endpoint), not Brent's nearest interior point.
    out = fit_observer_models(tiny_rows([("A", "up", "up")] * 5), TINY)
    assert out["pooled"]["models"]["psi"]["epsilon"] == 0.0
    assert out["pooled"]["models"]["psi"]["loglik"] == 0.0


def test_unknown_mazes_states_and_keys_are_counted_not_scored() -> None:
    rows = tiny_rows([("A", "up", "up"), ("B", "up", "up"), ("Z", "up", "up"), ("A", "up", "")])
    rows.append(dict(rows[1], maze="elsewhere", step=9))
    out = fit_observer_models(rows, TINY)
    assert out["n_unmatched"] == 3 and out["pooled"]["n"] == 1
    empty = fit_observer_models([], TINY)
    assert empty["pooled"]["error"] and empty["participants"] == {}


def test_inputs_from_the_config_text_are_the_runtimes(
    inputs: dict[str, MazeObserverInputs],
) -> None:
    from_text = observer_inputs_from_config(PAPER.read_text())
    assert list(from_text) == list(inputs)
    for maze, mi in inputs.items():
        assert from_text[maze].actions == mi.actions
        assert dict(from_text[maze].psi) == dict(mi.psi)
        for state, q in mi.q.items():
            assert np.allclose(
                [from_text[maze].q[state][a] for a in mi.actions], [q[a] for a in mi.actions]
            )
