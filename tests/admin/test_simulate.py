"""The simulator drives a real uvicorn over HTTP; with the model observer, Err.h agrees with err_p
(within 4 standard errors).

err_p = -V(s0) counts the expected errors over EVERY step, so it is compared with errors over all
steps; the paper's Err.h drops the first response, so it is compared with err_p minus the model's
expected error at the start cell (docs/analysis.md, "Checking the simulator").
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable

import httpx

from server import simulate
from tests.admin.conftest import BEARER, ThreadServer

N = 40
# The server draws each session's trajectories from a fresh random seed, so these are statistical
# comparisons. At 3 SE the four of them failed a correct simulator about 1% of runs; at 4 SE about
# 0.03%. The SE here is about 0.07 errors per session, so a bias of 0.3 errors still fails.
K = 4


def within_k_se(residuals: list[float]) -> tuple[bool, float, float]:
    n = len(residuals)
    m = sum(residuals) / n
    sd = math.sqrt(sum((r - m) ** 2 for r in residuals) / (n - 1))
    se = sd / math.sqrt(n)
    return abs(m) <= max(K * se, 1e-9), m, se


def test_model_observer_matches_err_p(live_app: Callable[..., ThreadServer]) -> None:
    with live_app() as server:
        report = simulate.run(
            server.base_url, N, observer="model", seed=11, concurrency=10, timeout_s=300
        )
        assert report.completed == N, [p.error for p in report.participants if not p.ok][:3]
        assert len({p.session_id for p in report.participants}) == N
        runtime = server.server.config.app.state.services.runtime
        preds = httpx.get(
            f"{server.base_url}/api/admin/export/predictions.json", headers=BEARER, timeout=60
        ).json()
        analysis = httpx.get(
            f"{server.base_url}/api/admin/analysis.json",
            headers=BEARER,
            params={"outlier_sd": 0},
            timeout=60,
        ).json()
    assert sum(p.predictions for p in report.participants) == len(preds)
    # Residual per (session, policy): observed errors - the model's expectation, trajectory by
    # trajectory (mdp_b with the ordering that trajectory used).
    all_steps: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    counted: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    seen: set[tuple[str, int, int]] = set()
    for p in preds:
        if p["phase"] != "test":
            continue
        key = p["policy"] if p["policy"] != "mdp_b" else f"mdp_b:{p['bias_order']}"
        sol = runtime.solutions[(p["maze"], key)]
        traj = (p["session_id"], p["block"], p["maze_position"])
        if traj not in seen:
            seen.add(traj)
            all_steps[p["policy"]][p["session_id"]] -= sol.err_p
            start = runtime.grids[p["maze"]].start
            counted[p["policy"]][p["session_id"]] -= sol.err_p - sol.cell_error[start]
        wrong = 0.0 if p["correct"] else 1.0
        all_steps[p["policy"]][p["session_id"]] += wrong
        if p["step"] != 0:
            counted[p["policy"]][p["session_id"]] += wrong
    for policy in ("mdp_s", "mdp_b", "pred_action"):
        ok, m, se = within_k_se(list(all_steps[policy].values()))
        assert len(all_steps[policy]) == N
        assert ok, f"{policy}: mean residual {m:.3f} vs {K} SE {K * se:.3f} (all steps)"
    ok, m, se = within_k_se(list(counted["mdp_s"].values()))
    assert ok, f"mdp_s: mean residual {m:.3f} vs {K} SE {K * se:.3f} (first step excluded)"
    # The analysis page's ⊕ row says the same for mdp_s (one ordering-free policy).
    cat = next(r for r in analysis["table1"] if r["policy"] == "mdp_s" and r["maze"] == "⊕")
    assert cat["n"] == N
    se_h = cat["err_h_sd"] / math.sqrt(cat["n"])
    assert abs(cat["err_h"] - cat["err_p_counted"]) <= K * se_h, cat
    # The statistics and observer models run on the same included rows: all N sessions, and the
    # paper's observer (uniform over psi, no lapse) is what generated these predictions.
    assert analysis["statistics"]["overall"]["friedman"]["n"] == N
    pooled = analysis["observer_models"]["pooled"]
    assert pooled["best"] == "psi" and pooled["models"]["psi"]["epsilon"] < 0.02, pooled
    assert len(analysis["observer_models"]["participants"]) == N


def test_other_observers_run(live_app: Callable[..., ThreadServer]) -> None:
    with live_app() as server:
        for observer in ("biased", "random"):
            report = simulate.run(
                server.base_url, 2, observer=observer, seed=3, id_prefix=observer, timeout_s=120
            )
            assert report.completed == 2, [p.error for p in report.participants]
        status = httpx.get(f"{server.base_url}/api/admin/status.json", headers=BEARER).json()
    assert status["totals"]["completed"] == 4
    assert sum(o["total"] for o in status["orders"]) == 4


def test_cli(live_app: Callable[..., ThreadServer], capsys) -> None:  # noqa: ANN001
    with live_app() as server:
        rc = simulate.main(["--url", server.base_url, "--participants", "1", "--seed", "2"])
    assert rc == 0
    assert '"completed": 1' in capsys.readouterr().out
