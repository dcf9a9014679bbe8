"""The analysis's figures and tables as a reader gets them: colour bars with units on every
heatmap, the per-maze graphs' bars equal to Table 1's mean ± SD, neutral condition colours that
are never a robot's, one label per condition, the demographics, the statistics sections as rows,
and the replay's time line on the page clock."""

from __future__ import annotations

import re
import statistics
import tomllib
import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from server.admin.participant_view import timeline
from server.analysis import outputs
from server.analysis.charts import completions_chart, maze_chart, nice_ticks, questionnaire_chart
from server.analysis.demographics import demographics
from server.analysis.heatmaps import KIND_DEFS, KINDS, render_heatmap
from server.analysis.labels import NEUTRAL_FILLS, condition_labels, order_label
from server.analysis.result_tables import section_tables
from server.db.models import PageEvent, Prediction
from server.settings import ROOT

NS = "{http://www.w3.org/2000/svg}"
LAYOUT = ["#####", "#S..#", "#..G#", "#####"]


def parse(svg: str) -> ET.Element:
    return ET.fromstring(svg)


def texts(root: ET.Element) -> list[str]:
    return [t.text or "" for t in root.iter(f"{NS}text")]


def table1(
    rows: list[tuple[str, str, float | None, float | None, float, float]],
) -> list[dict[str, Any]]:
    return [
        {"policy": p, "maze": m, "err_h": e, "err_h_sd": esd, "rt_ms": rt, "rt_ms_sd": rsd, "n": 5}
        for p, m, e, esd, rt, rsd in rows
    ]


def test_every_heatmap_has_its_two_colour_bars_with_units() -> None:
    hm = {
        "maze": "A",
        "policy": "mdp_s",
        "participants": 2,
        "cells": {
            "B2": {
                "visits": 2,
                "visits_all": 2,
                "errors": 1,
                "visit_rate": 1.0,
                "error_rate": 0.5,
                "mean_rt_ms": 1500.0,
                "reflex_rate": 0.25,
            }
        },  # fmt: skip
        "model_cell_error": {"B2": 0.3},
        "model_visits": {"B2": 1.0},
    }
    units = {"error": "errors / counted responses", "rt": "(ms)", "reflex": "150 ms",
             "model": "error probability"}  # fmt: skip
    for kind in KINDS:
        root = parse(str(render_heatmap(LAYOUT, hm, kind, title=f"A · MDP-s: {kind}")))
        bars = [g for g in root.iter(f"{NS}g") if g.get("class") == "colour-bar"]
        assert [b.get("data-role") for b in bars] == ["background", "inner"], kind
        inner = " ".join(texts(bars[1]))
        assert units[kind] in inner, (kind, inner)
        assert KIND_DEFS[kind].inner.ticks[-1] in inner
        assert "per participant" in " ".join(texts(bars[0])) or "expected visits" in " ".join(
            texts(bars[0])
        )
        # the bar's steps run from light to full in the kind's colour
        steps = [r for r in bars[1].iter(f"{NS}rect") if r.get("fill") == KIND_DEFS[kind].color]
        opacities = [float(r.get("fill-opacity", "1")) for r in steps]
        assert len(opacities) == 10 and opacities == sorted(opacities) and opacities[-1] > 0.9
        assert f"A · MDP-s: {kind}" in texts(root)  # the title is in the figure itself
    rt = parse(str(render_heatmap(LAYOUT, hm, "rt")))
    assert "> 1000 ms" in texts(rt)  # the black cells are explained
    cell = next(g for g in rt.iter(f"{NS}g") if g.get("data-cell") == "B2")
    assert any(r.get("fill") == "#000" for r in cell.iter(f"{NS}rect"))  # 1500 ms is black


def test_maze_chart_bars_are_table1_mean_and_sd() -> None:
    rows = table1(
        [("mdp_s", "M1", 2.0, 1.0, 500.0, 50.0), ("mdp_b", "M1", 1.0, None, 400.0, 40.0),
         ("mdp_s", "M2", 6.0, 2.0, 450.0, 30.0), ("mdp_b", "M2", None, None, 420.0, 20.0),
         ("mdp_s", "⊕", 8.0, 2.5, 470.0, 10.0), ("mdp_b", "⊕", 1.0, 0.5, 410.0, 5.0)]
    )  # fmt: skip
    labels = {"mdp_s": "MDP-s", "mdp_b": "MDP-b"}
    root = parse(str(maze_chart(rows, "err_h", labels)))
    bars = {(b.get("data-maze"), b.get("data-policy")): b for b in root.iter(f"{NS}rect")
            if b.get("class") == "bar"}  # fmt: skip
    assert set(bars) == {("M1", "mdp_s"), ("M1", "mdp_b"), ("M2", "mdp_s")}  # no ⊕, no empty
    assert float(bars[("M2", "mdp_s")].get("data-mean")) == 6.0
    assert float(bars[("M2", "mdp_s")].get("data-sd")) == 2.0
    # heights are proportional to the means; the axis tops at a round number >= 6 + 2
    h = {k: float(b.get("height")) for k, b in bars.items()}
    assert h[("M2", "mdp_s")] / h[("M1", "mdp_s")] == pytest.approx(3.0, rel=0.02)
    ticks = nice_ticks(8.0)
    assert ticks[-1] >= 8.0 and ticks[0] == 0.0
    # whiskers span ± 1 SD: 2 SD = 4 errors, in pixels of the same scale as the bars
    whiskers = [g for g in root.iter(f"{NS}g") if g.get("class") == "whisker"]
    assert len(whiskers) == 2  # mdp_b M1 has no SD
    spans = sorted(abs(float(w[0].get("y1")) - float(w[0].get("y2"))) for w in whiskers)
    per_error = h[("M1", "mdp_s")] / 2.0
    assert spans[-1] == pytest.approx(4.0 * per_error, rel=0.02)
    assert "errors per trajectory" in texts(root)
    assert "time per step (ms)" in texts(parse(str(maze_chart(rows, "rt_ms", labels))))
    legend = [t for t in texts(root) if t in ("MDP-s", "MDP-b")]
    assert legend == ["MDP-s", "MDP-b"]


def test_conditions_are_neutral_never_the_robots_colours() -> None:
    robots: set[str] = set()
    for name in ("paper.toml", "short.toml"):
        data = tomllib.loads((ROOT / "study_configs" / name).read_text())
        robots |= {c.lower() for c in data["study"]["colors"].values()}
    assert not robots & {c.lower() for c in NEUTRAL_FILLS}
    summary = [{"policy": p, "item": i, "mean": 4.0, "se": 0.5, "n": 3}
               for p in ("mdp_s", "mdp_b", "pred_action")
               for i in ("anticipation", "logic", "surprise")]  # fmt: skip
    rows = table1([(p, "M1", 1.0, 0.5, 400.0, 20.0) for p in ("mdp_s", "mdp_b", "pred_action")])
    for svg in (questionnaire_chart(summary), maze_chart(rows, "err_h")):
        fills = {r.get("fill").lower() for r in parse(str(svg)).iter(f"{NS}rect")
                 if r.get("class") == "bar"}  # fmt: skip
        assert fills and fills <= {c.lower() for c in NEUTRAL_FILLS}
        assert len(fills) == 3  # one per condition
        assert not fills & robots


def test_one_label_per_condition() -> None:
    three = [(p, "M1", 1.0, 0.5, 400.0, 20.0) for p in ("mdp_s", "mdp_b", "pred_action")]
    result: dict[str, Any] = {"table1": table1(three)}
    assert condition_labels(result) == {"mdp_s": "MDP-s", "mdp_b": "MDP-b", "pred_action": "pOAMDP"}
    result["statistics"] = {"conditions": [{"name": "mdp_b", "label": "Biased"}]}
    assert condition_labels(result)["mdp_b"] == "Biased"
    result["conditions"] = [{"name": "mdp_b", "label": "Robot B"}]
    assert condition_labels(result)["mdp_b"] == "Robot B"  # the analysis's own list wins
    assert order_label("mdp_b>mdp_s>pred_action", condition_labels(result)) == (
        "Robot B › MDP-s › pOAMDP"
    )
    # the label reaches every table and figure of the downloads
    full = {**result, "heatmaps": [{"maze": "M1", "policy": "mdp_b", "participants": 1,
                                    "cells": {}}],  # fmt: skip
            "layouts": {"M1": LAYOUT}, "questionnaire": [], "rankings": {},
            "participants": {"excluded": [], "rules": []}}  # fmt: skip
    assert {r["label"] for r in outputs.tables(full)["table1"]} == {"MDP-s", "Robot B", "pOAMDP"}
    figs = outputs.figures(full)
    assert "M1 · Robot B: error rate" in texts(parse(figs["heatmap_M1_mdp_b_error"]))
    assert "mdp_b" not in " ".join(texts(parse(figs["errors_per_maze"])))


def test_demographics_of_everyone_and_of_the_included() -> None:
    finals = [
        {"session_id": "a", "age": 25, "gender": "female"},
        {"session_id": "b", "age": 31, "gender": "male"},
        {"session_id": "c", "age": None, "age_declined": True, "gender": "declined"},
        {"session_id": "d", "age": "44", "gender": "male"},  # a bundle's CSV text
    ]
    d = demographics(finals, {"a", "b", "c"})
    assert d["all"]["n"] == 4 and d["included"]["n"] == 3
    assert d["all"]["genders"] == {"declined": 1, "female": 1, "male": 2}
    assert d["all"]["age"]["mean"] == pytest.approx(statistics.mean([25, 31, 44]))
    assert d["all"]["age"]["sd"] == pytest.approx(statistics.stdev([25, 31, 44]))
    assert (d["all"]["age"]["min"], d["all"]["age"]["max"]) == (25, 44)
    assert d["included"]["age"]["mean"] == 28.0 and d["included"]["age_declined"] == 1
    rows = outputs.demographics_rows(d)
    assert {"population": "all", "measure": "gender:male", "value": 2} in rows


def test_statistics_sections_become_rows() -> None:
    stats = {
        "design": "within",
        "overall": {
            "friedman": {"n": 12, "statistic": 9.5, "p": 0.008},
            "pairwise": [
                {
                    "a": "mdp_s",
                    "b": "pred_action",
                    "n": 12,
                    "statistic": 3.0,
                    "p": 0.01,
                    "p_holm": 0.03,
                    "effect_size": 0.8,
                }
            ],  # fmt: skip
        },
        "mazes": {"M1": {"friedman": {"n": 12, "statistic": 2.0, "p": 0.4}, "pairwise": []}},
        "mixed_models": {
            "correct": {
                "reference": "mdp_s",
                "n_obs": 900,
                "coefficients": [
                    {
                        "term": "condition[T.pred_action]",
                        "condition": "pred_action",
                        "estimate": 0.7,
                        "se": 0.2,
                        "ci_low": 0.3,
                        "ci_high": 1.1,
                        "odds_ratio": 2.0,
                    }
                ],
            }
        },  # fmt: skip
        "human_vs_model": {"cells": {"mdp_s": {"n": 40, "statistic": 0.6, "p": 0.001}}},
        "bootstrap": {
            "seed": 17,
            "rows": [
                {
                    "condition": "mdp_s",
                    "maze": "M1",
                    "n": 12,
                    "err_h": {"mean": 2.0, "ci_low": 1.5, "ci_high": 2.6},
                }
            ],
        },  # fmt: skip
    }
    obs = {"pooled": {"n": 500, "best": "psi", "models": {
        "psi": {"loglik": -300.0, "aic": 602.0, "bic": 606.0, "epsilon": 0.1},
        "uniform": {"loglik": -693.1, "aic": 1386.2, "bic": 1386.2}}},
        "participants": {"s1": {"n": 40, "best": "uniform", "models": {
            "uniform": {"loglik": -55.0, "aic": 110.0, "bic": 110.0}}}}}  # fmt: skip
    labels = {"mdp_s": "MDP-s", "pred_action": "pOAMDP"}
    t = section_tables({"statistics": stats, "observer_models": obs}, labels)
    assert [(r["scope"], r["test"], r["p"]) for r in t["statistics_rank_tests"]] == [
        ("overall", "friedman", 0.008), ("M1", "friedman", 0.4)
    ]  # fmt: skip
    pair = t["statistics_pairwise"][0]
    assert (pair["a_label"], pair["b_label"], pair["p_holm"], pair["test"]) == (
        "MDP-s", "pOAMDP", 0.03, "wilcoxon"
    )  # fmt: skip
    coef = t["statistics_mixed_models"][0]
    assert (coef["label"], coef["ci_low"], coef["ci_high"], coef["ratio"]) == (
        "pOAMDP",
        0.3,
        1.1,
        2.0,
    )
    assert t["statistics_human_vs_model"][0]["rho"] == 0.6
    assert t["statistics_bootstrap"][0]["err_h_ci_high"] == 2.6
    assert t["statistics_bootstrap"][0]["seed"] == 17
    fits = {(r["scope"], r["model"]): r for r in t["observer_models"]}
    assert fits[("pooled", "psi")]["epsilon"] == 0.1 and fits[("pooled", "psi")]["best_aic"]
    assert fits[("participant", "uniform")]["id"] == "s1"
    assert section_tables({}, labels) == {}


def test_completions_chart_counts_and_target() -> None:
    t0 = datetime(2026, 5, 1, tzinfo=UTC)
    done = [t0 + timedelta(hours=h) for h in (1, 2, 5)]
    root = parse(str(completions_chart(done, t0, t0 + timedelta(hours=6), 20)))
    line = next(p for p in root.iter(f"{NS}polyline"))
    assert line.get("data-count") == "3"
    target = next(x for x in root.iter(f"{NS}line") if x.get("class") == "target")
    assert target.get("data-target") == "20"
    assert "Completed sessions: 3 of 20" in texts(root)
    untargeted = str(completions_chart([], t0, t0, None))
    assert 'class="target"' not in untargeted


def _pred(step: int, origin: float, onset: float, key: float, at: datetime) -> Prediction:
    return Prediction(step=step, cell="B1", predicted_action="up", robot_action="up",
                      correct=True, rt_ms=key - onset, onset_ts=onset, key_ts=key,
                      time_origin=origin, early_presses=0, received_at=at)  # fmt: skip


def _event(kind: str, ts: float | None, at: datetime, step: int | None = None) -> PageEvent:
    return PageEvent(kind=kind, client_ts=ts, received_at=at, step=step, block=1, maze_position=0)


def test_time_line_places_events_on_the_right_page_clock() -> None:
    t = datetime(2026, 5, 1, 12, tzinfo=UTC)
    s = timedelta(seconds=1)
    # Steps 0 and 1 on one page load (time origin 1000), step 2 after a reload (origin 50000).
    preds = [_pred(0, 1000.0, 100.0, 600.0, t + 1 * s), _pred(1, 1000.0, 900.0, 1300.0, t + 2 * s),
             _pred(2, 50000.0, 200.0, 700.0, t + 9 * s)]  # fmt: skip
    events = [
        _event("early_press", 1000.0, t + 1.5 * s, step=1),  # names its step, same load
        _event("blur", 1500.0, t + 3 * s),  # the old page, after step 1: step 2's turn, no clock
        _event("reload", 50.0, t + 8 * s),  # the new page, before step 2
        _event("focus", 800.0, t + 10 * s),  # after the last response, on the last page's clock
    ]
    steps, placed = timeline(preds, events)
    assert [(x["t_onset_ms"], x["t_key_ms"]) for x in steps] == [
        (0.0, 500.0), (800.0, 1200.0), (50000 + 200 - 1100, 50000 + 700 - 1100)
    ]  # fmt: skip
    got = {e["kind"]: (e["at_step"], e["t_ms"]) for e in placed}
    assert got == {
        "early_press": (1, 1000 + 1000 - 1100),
        "blur": (2, None),
        "reload": (2, 50000 + 50 - 1100),
        "focus": (None, 50000 + 800 - 1100),
    }
    assert timeline([], events[:1])[1][0]["t_ms"] is None


def test_every_figure_is_a_standalone_svg() -> None:
    result: dict[str, Any] = {
        "table1": table1([("mdp_s", "M1", 1.0, 0.5, 400.0, 20.0)]),
        "heatmaps": [{"maze": "M1", "policy": "mdp_s", "participants": 1, "cells": {}}],
        "layouts": {"M1": LAYOUT},
        "questionnaire": [],
        "rankings": {},
        "participants": {"excluded": [], "rules": []},
    }
    figures = outputs.figures(result)
    assert set(figures) == {"heatmap_M1_mdp_s_" + k for k in KINDS} | {
        "errors_per_maze", "rt_per_maze", "questionnaire"
    }  # fmt: skip
    assert outputs.figure_svg(result, "heatmap_M9_mdp_s_error") is None
    assert outputs.figure_svg(result, "observer_models") is None  # no such section here
    for name, svg in figures.items():
        assert outputs.figure_svg(result, name) == svg  # one figure alone: the same file
        root = parse(svg)
        assert root.tag == f"{NS}svg", name
        assert re.fullmatch(r"\d+(\.\d+)?", root.get("width")) and root.get("height"), name
        assert " id=" not in svg, name  # many figures share one page: no id may clash
