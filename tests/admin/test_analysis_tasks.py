"""analysis.json for studies beyond the paper, with simulated participants (in-process API): the
firefighter task (model numbers over the trial's moves, heatmaps per tank), the oriented task
(heatmaps by cell), a between-subject design (group tests, no rankings), the study's own items
and condition labels, and the exports of the new columns."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server import simulate
from server.analysis.__main__ import main as offline_main
from server.app import create_app
from tests.admin.conftest import BEARER, TestClient, make_settings
from tests.participant.conftest import Harness
from tests.study.texts import FIREFIGHTER, ORIENTED, example, short

ITEMS = """items = [
  { name = "predictable", text = "I could tell what it would do." },
  { name = "anticipation", text = "This robot was easy to anticipate." },
]"""


def _run(harness: Harness, n: int, seed: int = 1) -> None:
    report = simulate.run(
        "http://testserver",
        n,
        observer="model",
        seed=seed,
        concurrency=4,
        transport_factory=lambda: httpx.ASGITransport(app=harness.app),
    )
    assert report.completed == n, [p.error for p in report.participants if not p.ok][:3]


OPTIONS = {"mixed_models": "false", "outlier_sd": "0", "reflex": "false", "hidden": "false"}


def _analysis(harness: Harness) -> dict[str, Any]:
    r = harness.client().get("/api/admin/analysis.json", params=OPTIONS, headers=BEARER)
    assert r.status_code == 200, r.text
    result: dict[str, Any] = r.json()
    return result


def _offline_agrees(harness: Harness, server: dict[str, Any], tmp_path: Path, capsys: Any) -> None:
    """`python -m server.analysis BUNDLE` gives the server's analysis (the study solved again
    from the bundle's config, the rows read back from its CSV files)."""
    bundle = tmp_path / "bundle.zip"
    r = harness.client().get("/api/admin/export/bundle.zip", headers=BEARER)
    assert r.status_code == 200
    bundle.write_bytes(r.content)
    capsys.readouterr()
    args = [f"--option={k}={v}" for k, v in OPTIONS.items()]
    assert offline_main([str(bundle), "--json", *args]) == 0
    local = json.loads(capsys.readouterr().out)

    def strip(result: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in result.items() if k != "generated_at"}

    assert strip(local) == strip(server)


@pytest.fixture
def make_harness(tmp_path: Path, database_url: str) -> Iterator[Callable[..., Harness]]:
    """Apps on this test's database (SQLite, then PostgreSQL), each on its config text."""
    clients: list[TestClient] = []

    def build(text: str) -> Harness:
        path = tmp_path / f"config-{len(clients)}.toml"
        path.write_text(text, encoding="utf-8")
        settings = make_settings(tmp_path, path, database_url=database_url)
        main = TestClient(create_app(settings))
        main.__enter__()
        clients.append(main)
        return Harness(main.app, main)  # type: ignore[arg-type]

    yield build
    for c in reversed(clients):
        c.__exit__(None, None, None)


def _harness(make_harness: Callable[..., Harness], text: str) -> Harness:
    return make_harness(text)


def test_firefighter_analysis(
    make_harness: Callable[..., Harness], tmp_path: Path, capsys: Any
) -> None:
    harness = _harness(make_harness, example(FIREFIGHTER, firefighter_moves="12"))
    _run(harness, 6)
    result = _analysis(harness)
    runtime = harness.runtime
    assert result["design"]["kind"] == "firefighter" and result["design"]["design"] == "within"
    assert [c["label"] for c in result["design"]["conditions"]] == ["MDP-s", "MDP-b", "pOAMDP"]
    for row in result["table1"]:
        if row["maze"] == "⊕":
            continue
        # the model's errors over the trial's 12 moves, not the solver's discounted err_p
        assert row["err_p"] == pytest.approx(runtime.model_err_p(row["maze"], row["policy"]))
        assert row["steps"] == 11.0 and row["steps_observed"] == 11.0 and row["n"] == 6
    tanks = {(h["maze"], h["policy"], h.get("tank")) for h in result["heatmaps"]}
    assert len(tanks) == 3 * 3 * 2 and {t for *_, t in tanks} == {"empty", "full"}
    for h in result["heatmaps"]:
        assert all(":" not in cell for cell in h["cells"])  # cells, one map per tank state
        assert all(":" not in cell for cell in h["model_cell_error"])
    full_visits = sum(
        c["visits_all"]
        for h in result["heatmaps"]
        if h["tank"] == "full"
        for c in h["cells"].values()
    )
    assert full_visits > 0  # the robots did fill their tanks
    preds = harness.client().get("/api/admin/export/predictions.csv", headers=BEARER)
    rows = list(csv.DictReader(io.StringIO(preds.text)))
    assert {r["state"].split(":")[1] for r in rows} == {"empty", "full"}
    trajs = harness.client().get("/api/admin/export/trajectories.json", headers=BEARER).json()
    assert all(len(t["states"].split(">")) == t["moves"] + 1 for t in trajs)
    _offline_agrees(harness, result, tmp_path, capsys)


def test_oriented_analysis(make_harness: Callable[..., Harness]) -> None:
    harness = _harness(make_harness, example(ORIENTED))
    _run(harness, 4)
    result = _analysis(harness)
    assert result["design"]["kind"] == "oriented"
    m1 = next(h for h in result["heatmaps"] if h["maze"] == "M1" and h["policy"] == "mdp_s")
    assert m1["cells"] and all(":" not in c for c in m1["cells"])
    # the model's headings pooled by cell: the start cell's error is its North state's
    runtime = harness.runtime
    start = runtime.grids["M1"].start
    assert m1["model_cell_error"][start] == pytest.approx(
        runtime.model_cell_error("M1", "mdp_s")[f"{start}:N"]
    )
    observed = next(r for r in result["table1"] if r["maze"] == "M1" and r["policy"] == "mdp_s")
    assert observed["n"] == 4 and observed["steps"] == pytest.approx(19.0)
    preds = harness.client().get("/api/admin/export/predictions.json", headers=BEARER).json()
    assert {p["predicted_action"] for p in preds} <= {"forward", "turn_left", "turn_right"}


def test_between_design_with_its_own_items(
    make_harness: Callable[..., Harness], tmp_path: Path, capsys: Any
) -> None:
    head, _, rest = short(
        ["plain", "soft"],
        '[conditions.plain]\npolicy = "mdp_s"\nlabel = "Plain"\n'
        '[conditions.soft]\npolicy = "pred_action"\nsoftmax_tau = 0.3\nlabel = "Soft"\n',
        design='"between"',
        blocks="2",
    ).partition("items = [")
    text = head + ITEMS + "\n" + rest.partition("]\n")[2]
    harness = _harness(make_harness, text)
    _run(harness, 8)
    result = _analysis(harness)
    assert result["design"]["design"] == "between"
    assert result["design"]["participants"] == {"plain": 4, "soft": 4}
    assert [r["label"] for r in result["table1"] if r["maze"] == "⊕"] == ["Plain", "Soft"]
    assert {r["n"] for r in result["table1"]} == {4}  # participants, not their 2 blocks each
    assert [(q["policy"], q["item"]) for q in result["questionnaire"]] == [
        ("plain", "predictable"),
        ("plain", "anticipation"),
        ("soft", "predictable"),
        ("soft", "anticipation"),
    ]
    assert {q["n"] for q in result["questionnaire"]} == {4}
    assert result["rankings"]["anticipation"]["n"] == 0  # one robot per participant
    assert result["statistics"]["design"] == "between"
    assert "kruskal" in result["statistics"]["overall"]  # group tests, not paired ones
    qs = harness.client().get("/api/admin/export/questionnaires.json", headers=BEARER).json()
    assert all(set(json.loads(q["answers"])) == {"predictable", "anticipation"} for q in qs)
    assert all(q["logic"] is None and q["anticipation"] is not None for q in qs)
    page = harness.client().get("/admin/analysis", headers=BEARER)
    assert page.status_code == 200 and "Plain" in page.text and "Soft" in page.text
    _offline_agrees(harness, result, tmp_path, capsys)
