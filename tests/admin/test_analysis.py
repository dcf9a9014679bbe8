"""The analysis on a constructed dataset, every expected value computed by hand (in comments)."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine
from sqlalchemy.orm import Session

from server.admin import store as admin_store
from server.analysis import AnalysisOptions, StudyDesign, analyze, rt_outliers
from server.analysis.charts import questionnaire_chart
from server.analysis.heatmaps import render_heatmap
from server.db.models import (
    Assignment,
    Base,
    FinalQuestionnaire,
    Participant,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    Study,
    Trial,
)

LAYOUT = ["#######", "#S...G#", "#######"]  # start B1, goal F1: 4 moves B1 C1 D1 E1 -> F1
CELLS = ["B1", "C1", "D1", "E1", "F1"]
ACTIONS = ["right"] * 4
MAZES = ["A", "B"]
ORDER = ["mdp_s", "mdp_b", "pred_action"]
COLORS = ["blue", "orange", "green"]

# participant -> (wrong steps in A, wrong steps in B, RT per step (both mazes), status)
PEOPLE: dict[str, tuple[set[int], set[int], list[float], str]] = {
    "p1": ({0, 2}, {1}, [100, 100, 500, 900], "completed"),  # counted mean (100+500+900)/3 = 500
    "p2": (set(), {1, 2, 3}, [900, 400, 400, 400], "completed"),  # 400
    "p3": ({3}, set(), [600, 600, 600, 600], "completed"),  # 600
    "p4": ({1, 2}, {0}, [50, 200, 300, 400], "completed"),  # 300
    "p5": ({0, 1, 2, 3}, {0, 1, 2, 3}, [1500] * 4, "completed"),  # 1500: the RT outlier
    "p7": ({1}, {1}, [400] * 4, "withdrawn"),  # withdrawn: never counted
}
LIKERT = {"p1": 2, "p2": 4, "p3": 6, "p4": 4}  # mdp_s anticipation
RANKS = {  # as policies, best first -> stored as colors
    "p1": ["pred_action", "mdp_b", "mdp_s"],  # CBA
    "p2": ["pred_action", "mdp_b", "mdp_s"],  # CBA
    "p3": ["mdp_b", "pred_action", "mdp_s"],  # BCA
}


class StubModel:
    """The solver's numbers for mdp_s only; other policies are unknown (KeyError)."""

    err_p = {"A": 1.25, "B": 0.75}
    first = {"A": 0.25, "B": 0.0}

    def _check(self, maze: str, policy: str) -> None:
        if policy != "mdp_s":
            raise KeyError(policy)

    def model_err_p(self, maze: str, policy: str) -> float:
        self._check(maze, policy)
        return self.err_p[maze]

    def model_steps(self, maze: str, policy: str) -> float:
        self._check(maze, policy)
        return 3.0

    def model_cell_error(self, maze: str, policy: str) -> dict[str, float]:
        self._check(maze, policy)
        return {"B1": self.first[maze], "C1": 0.5}

    def model_visits(self, maze: str, policy: str) -> dict[str, float]:
        self._check(maze, policy)
        return {c: 1.0 for c in CELLS}


def build(db: Session) -> None:
    study = Study(config_id="t-v1", content_hash="h" * 64, config_text="", solver_version="x")
    db.add(study)
    db.flush()
    n = 0
    people: dict[str, Any] = dict(PEOPLE)
    people["p6"] = (set(), set(), [400] * 4, "in_progress")  # incomplete trajectory below
    for pid, (wrong_a, wrong_b, rts, status) in people.items():
        part = Participant(study_id=study.id, external_id=pid)
        db.add(part)
        db.flush()
        sess = ParticipantSession(
            public_id=f"s-{pid}", participant_id=part.id, token_hash=f"t{pid}", status=status
        )
        db.add(sess)
        db.flush()
        db.add(
            Assignment(
                session_id=sess.id,
                order_index=0,
                policy_order=ORDER,
                maze_orders=[MAZES] * 3,
                robot_colors=COLORS,
                seed=1,
            )
        )
        for pos, (maze, wrong) in enumerate(zip(MAZES, (wrong_a, wrong_b), strict=True)):
            t = Trial(
                session_id=sess.id,
                phase="test",
                block=1,
                maze_position=pos,
                maze=maze,
                policy="mdp_s",
                robot_color="blue",
                cells=CELLS,
                actions=ACTIONS,
            )
            db.add(t)
            db.flush()
            steps = range(2) if pid == "p6" else range(4)
            for step in steps:
                n += 1
                db.add(
                    Prediction(
                        client_id=f"c{n}",
                        session_id=sess.id,
                        trajectory_id=t.id,
                        step=step,
                        cell=CELLS[step],
                        predicted_action="up" if step in wrong else "right",
                        robot_action="right",
                        correct=step not in wrong,
                        rt_ms=rts[step],
                        onset_ts=1000.0,
                        key_ts=1000.0 + rts[step],
                        time_origin=1.7e12,
                        payload_hash="x",
                    )
                )
        if pid in LIKERT:
            db.add(
                QuestionnaireResponse(
                    client_id=f"q{pid}",
                    session_id=sess.id,
                    block=1,
                    policy="mdp_s",
                    robot_color="blue",
                    anticipation=LIKERT[pid],
                    logic=5,
                    surprise=3,
                    payload_hash="x",
                )
            )
        if pid in RANKS:
            colors = [COLORS[ORDER.index(p)] for p in RANKS[pid]]
            db.add(
                FinalQuestionnaire(
                    client_id=f"f{pid}",
                    session_id=sess.id,
                    age=30,
                    gender="female",
                    rank_anticipation=colors,
                    rank_logic=list(reversed(colors)),
                    payload_hash="x",
                )
            )
    db.commit()


@pytest.fixture
def dataset(tmp_path: Path) -> Any:
    engine = create_engine(f"sqlite:///{tmp_path / 'a.sqlite3'}")
    Base.metadata.create_all(engine)
    with Session(engine) as db:
        build(db)
        yield admin_store.load_analysis_rows(db, config_id="t-v1", content_hash="h" * 64)
    engine.dispose()


def run(dataset: Any, **opts: Any) -> dict[str, Any]:
    trajectories, questionnaires, rankings, pids = dataset
    return analyze(
        trajectories,
        questionnaires,
        rankings,
        model=StubModel(),
        mazes=MAZES,
        goals={m: ["F1"] for m in MAZES},
        starts={m: "B1" for m in MAZES},
        options=AnalysisOptions(**opts),
        participant_ids=pids,
        # the study's conditions come from its config (the runtime); here, the paper's three
        design=StudyDesign(conditions=tuple(ORDER), labels={"mdp_s": "MDP-s"}),
    )


def row(result: dict[str, Any], policy: str, maze: str) -> dict[str, Any]:
    return next(r for r in result["table1"] if r["policy"] == policy and r["maze"] == maze)


def test_exclusion_rule_and_listing(dataset: Any) -> None:
    # Participant means (counted steps): 500 400 600 300 1500 -> mean 660,
    # SD = sqrt((160² + 260² + 60² + 360² + 840²) / 4) = sqrt(233000) = 482.70
    r = run(dataset, outlier_sd=1.5)
    p = r["participants"]
    assert p["with_data"] == 5  # p6 incomplete, p7 withdrawn
    assert p["incomplete_trajectories"] == 2
    assert p["overall_mean_rt_ms"] == pytest.approx(660.0)
    assert p["overall_sd_rt_ms"] == pytest.approx(math.sqrt(233000))
    assert p["threshold_ms"] == pytest.approx(660 + 1.5 * math.sqrt(233000))  # 1384.05
    assert [e["participant_id"] for e in p["excluded"]] == ["p5"]
    assert "1500 ms" in p["excluded"][0]["reason"]
    assert p["included"] == 4
    # With the paper's 3 SD, 5 participants cannot produce an outlier (max z = 4/sqrt(5) = 1.79).
    assert run(dataset)["participants"]["excluded"] == []
    assert run(dataset, outlier_sd=None)["participants"]["threshold_ms"] is None


def test_rt_outlier_rule_with_twelve_participants() -> None:
    means = {f"p{i}": 500.0 for i in range(11)} | {"slow": 5000.0}
    m, s, threshold, out = rt_outliers(means, 3.0)
    assert m == pytest.approx((11 * 500 + 5000) / 12)  # 875
    assert out == {"slow"}
    assert threshold == pytest.approx(m + 3 * s)


def test_table1_rows_and_concatenation(dataset: Any) -> None:
    r = run(dataset, outlier_sd=1.5)
    a, b, cat = row(r, "mdp_s", "A"), row(r, "mdp_s", "B"), row(r, "mdp_s", "⊕")
    # Maze A counted errors (first step excluded): p1 {2} -> 1, p2 0, p3 1, p4 2
    # -> mean 1, SD sqrt(2/3)
    assert a["n"] == 4
    assert a["err_h"] == pytest.approx(1.0)
    assert a["err_h_sd"] == pytest.approx(math.sqrt(2 / 3))
    # Maze B: p1 1, p2 3, p3 0, p4 0 (its step-0 error is not counted) -> mean 1, SD sqrt(2)
    assert b["err_h"] == pytest.approx(1.0)
    assert b["err_h_sd"] == pytest.approx(math.sqrt(2))
    # time/step: 500 400 600 300 -> mean 450, SD sqrt(50000/3)
    for x in (a, b):
        assert x["rt_ms"] == pytest.approx(450.0)
        assert x["rt_ms_sd"] == pytest.approx(math.sqrt(50000 / 3))
        assert x["steps"] == 3.0 and x["steps_observed"] == 3.0
    assert a["err_p"] == 1.25 and a["err_p_counted"] == pytest.approx(1.0)
    assert b["err_p"] == 0.75 and b["err_p_counted"] == pytest.approx(0.75)
    # ⊕: totals per participant 2, 3, 1, 2 -> mean 2, SD sqrt(2/3); RT pooled over 24 steps = 450
    assert cat["n"] == 4
    assert cat["err_h"] == pytest.approx(2.0)
    assert cat["err_h_sd"] == pytest.approx(math.sqrt(2 / 3))
    assert cat["rt_ms"] == pytest.approx(450.0)
    assert cat["rt_ms_sd"] == pytest.approx(math.sqrt(50000 / 3))
    assert (
        cat["steps"] == 6.0 and cat["err_p"] == 2.0 and cat["err_p_counted"] == pytest.approx(1.75)
    )
    # No data and no model numbers for the other policies.
    other = row(r, "mdp_b", "⊕")
    assert other["n"] == 0 and other["err_h"] is None and other["err_p"] is None


def test_rules_switched_off(dataset: Any) -> None:
    r = run(dataset, exclude_first_step=False, outlier_sd=None)
    a = row(r, "mdp_s", "A")
    # Every step counted, p5 kept: p1 2, p2 0, p3 1, p4 2, p5 4 -> mean 1.8
    assert a["n"] == 5
    assert a["err_h"] == pytest.approx(1.8)
    assert a["err_p_counted"] == a["err_p"] == 1.25
    assert a["steps_observed"] == 4.0
    # p1 RT over 4 steps = 400; p2 525; p3 600; p4 237.5; p5 1500 -> mean 652.5
    assert a["rt_ms"] == pytest.approx((400 + 525 + 600 + 237.5 + 1500) / 5)


def test_heatmap_cells(dataset: Any) -> None:
    r = run(dataset, outlier_sd=1.5)
    hm = next(h for h in r["heatmaps"] if h["maze"] == "A" and h["policy"] == "mdp_s")
    assert hm["participants"] == 4
    cells = hm["cells"]
    # B1 = step 0 only: the first responses colour the background (4 of 4 participants, as the
    # paper's full-blue start cells) but are not counted in any rate.
    assert cells["B1"] == {
        "visits": 0,
        "visits_all": 4,
        "errors": 0,
        "visit_rate": 1.0,
        "error_rate": None,
        "mean_rt_ms": None,
        "reflex_rate": None,
    }
    # C1 = step 1: wrong only for p4; RT 100 (p1), 400, 600, 200 -> 325; one reflex (<150) of 4
    assert cells["C1"] == {
        "visits": 4,
        "visits_all": 4,
        "errors": 1,
        "visit_rate": 1.0,
        "error_rate": 0.25,
        "mean_rt_ms": 325.0,
        "reflex_rate": 0.25,
    }
    # D1 = step 2: wrong for p1 and p4; RT 500 400 600 300 -> 450
    assert cells["D1"]["error_rate"] == 0.5 and cells["D1"]["mean_rt_ms"] == 450.0
    # E1 = step 3: wrong for p3; RT 900 400 600 400 -> 575
    assert cells["E1"]["error_rate"] == 0.25 and cells["E1"]["mean_rt_ms"] == 575.0
    assert hm["model_cell_error"]["C1"] == 0.5

    svg = str(render_heatmap(LAYOUT, hm, "error"))

    def value(cell: str, text: str = svg) -> str:
        return re.search(
            rf'data-cell="{cell}" data-visit="([^"]*)" data-value="([^"]*)"', text
        ).groups()

    assert value("C1") == ("1", "0.25")
    assert value("B1") == ("1", "")  # full background, no counted response: no inner square

    def rects(cell: str, text: str) -> int:
        group = re.search(rf'<g class="cell" data-cell="{cell}".*?</g>', text).group(0)
        return group.count("<rect")

    assert rects("C1", svg) == 3  # background + the inner square (white under, colour over)
    assert rects("B1", svg) == 1
    # A zero error rate draws no inner square, as in the paper.
    perfect = {**hm, "cells": {**cells, "C1": {**cells["C1"], "errors": 0, "error_rate": 0.0}}}
    assert rects("C1", str(render_heatmap(LAYOUT, perfect, "error"))) == 1
    rt_svg = str(render_heatmap(LAYOUT, hm, "rt"))
    assert value("E1", rt_svg) == ("1", "0.575")
    reflex_svg = str(render_heatmap(LAYOUT, hm, "reflex"))
    assert value("C1", reflex_svg) == ("1", "0.5")  # 25 % of a 50 % cap
    # Above 1000 ms the cell is black.
    slow = {**hm, "cells": {**cells, "C1": {**cells["C1"], "mean_rt_ms": 1200.0}}}
    assert 'data-cell="C1" data-visit="1" data-value="2"' in str(render_heatmap(LAYOUT, slow, "rt"))


def test_questionnaire_and_rankings(dataset: Any) -> None:
    r = run(dataset, outlier_sd=1.5)
    q = next(
        x for x in r["questionnaire"] if x["policy"] == "mdp_s" and x["item"] == "anticipation"
    )
    # 2 4 6 4 -> mean 4, SD sqrt(8/3), SE = SD / 2
    assert q["n"] == 4 and q["mean"] == 4.0
    assert q["se"] == pytest.approx(math.sqrt(8 / 3) / 2)
    ant = r["rankings"]["anticipation"]
    assert ant["orderings"] == [{"order": "CBA", "votes": 2}, {"order": "BCA", "votes": 1}]
    assert ant["scores"] == {
        "1st": {"A": 0, "B": 1, "C": 2},
        "2nd": {"A": 0, "B": 2, "C": 1},
        "3rd": {"A": 3, "B": 0, "C": 0},
    }
    assert r["rankings"]["logic"]["orderings"][0] == {"order": "ABC", "votes": 2}
    chart = str(questionnaire_chart(r["questionnaire"]))
    assert 'data-item="anticipation" data-policy="mdp_s" data-mean="4"' in chart


def test_svg_escapes_text() -> None:
    hm = {"maze": "<script>alert(1)</script>", "policy": 'x" onload="y', "cells": {}}
    svg = str(render_heatmap(LAYOUT, hm, "error", title="<b>&"))
    assert "<script>" not in svg and 'onload="y' not in svg and "&lt;b&gt;&amp;" in svg
