"""`python -m server.simulate --observer softmax --tau T` against a live server: the observer
models fitted to the exported predictions recover T (docs/analysis.md, "Observer models")."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from server import simulate
from server.analysis.observers import fit_observer_models, observer_inputs_from_runtime
from server.app import create_app
from server.settings import ROOT
from tests.admin.conftest import BEARER, ThreadServer, make_settings

PAPER = ROOT / "study_configs" / "paper.toml"
# Ten participants of the paper's study give ~5,800 counted predictions: the pooled tau is then
# within a few percent; the in-process tests (test_observers.py) check 20 per temperature.
N = 10
TAU = 0.1


@pytest.mark.slow
def test_softmax_run_recovers_tau(tmp_path: Path) -> None:
    tau = TAU
    with ThreadServer(create_app(make_settings(tmp_path, PAPER))) as server:
        report = simulate.run(
            server.base_url,
            N,
            observer="softmax",
            tau=tau,
            seed=5,
            concurrency=10,
            timeout_s=600,
        )
        assert report.completed == N, [p.error for p in report.participants if not p.ok][:3]
        runtime = server.server.config.app.state.services.runtime
        preds = httpx.get(
            f"{server.base_url}/api/admin/export/predictions.json", headers=BEARER, timeout=120
        ).json()
    fit = fit_observer_models(preds, observer_inputs_from_runtime(runtime))
    assert fit["n_unmatched"] == 0
    assert len(fit["participants"]) == N
    pooled = fit["pooled"]["models"]["softmax"]["tau"]
    assert abs(pooled - tau) <= 0.25 * tau, pooled
    assert fit["best_counts"]["aic"]["softmax"] > N / 2, fit["best_counts"]
