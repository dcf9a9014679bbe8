"""The paper's tables generic over the study: its conditions (order, labels), its questionnaire
items, a between-subject design's repeated blocks, rankings of any size, and the heatmaps of the
firefighter (one per tank state) and oriented (headings pooled) tasks. Values by hand."""

from __future__ import annotations

import math

import pytest

from server.analysis import (
    AnalysisOptions,
    QuestionnaireRow,
    RankingRow,
    StepRow,
    StudyDesign,
    TrajectoryRow,
    analyze,
    heatmap_cells,
    questionnaire_summary,
    ranking_tables,
    table1,
)
from server.analysis.pipeline import cell_model

OPTIONS = AnalysisOptions(outlier_sd=None, reflex_rule=False, hidden_rule=False)


def traj(
    sid: str,
    policy: str,
    maze: str,
    wrong: set[int],
    rt: float = 400.0,
    block: int = 1,
    states: list[str] | None = None,
) -> TrajectoryRow:
    """A 4-step trajectory B1..E1 with errors at the given steps."""
    cells = ["B1", "C1", "D1", "E1"]
    steps = [
        StepRow(
            step=i, cell=c, correct=i not in wrong, rt_ms=rt, state=states[i] if states else None
        )
        for i, c in enumerate(cells)
    ]
    return TrajectoryRow(sid, f"p-{sid}", policy, maze, 4, steps, block=block)


def test_conditions_in_the_configs_order_with_their_labels() -> None:
    rows = [traj("s1", "soft", "A", {1}), traj("s2", "plain", "A", {1, 2})]
    out = table1(
        rows, None, ["A"], {}, {}, OPTIONS, ["plain", "soft", "unseen"], {"soft": "Soft observer"}
    )
    assert [(r["policy"], r["maze"]) for r in out] == [
        ("plain", "A"),
        ("plain", "⊕"),
        ("soft", "A"),
        ("soft", "⊕"),
        ("unseen", "A"),
        ("unseen", "⊕"),
    ]
    assert [r["label"] for r in out][::2] == ["plain", "Soft observer", "unseen"]
    assert out[0]["err_h"] == 2.0 and out[2]["err_h"] == 1.0 and out[4]["n"] == 0
    # without a given order: as the rows show them
    assert [r["policy"] for r in table1(rows, None, ["A"], {}, {}, OPTIONS)][::2] == [
        "soft",
        "plain",
    ]


def test_between_repeated_blocks_count_each_participant_once() -> None:
    """A between-subject participant who met "a" in two blocks: one value per participant,
    the mean of their blocks (errors 1 and 3 -> 2), so n counts participants."""
    rows = [
        traj("s1", "a", "A", {1}, rt=300, block=1),
        traj("s1", "a", "A", {1, 2, 3}, rt=500, block=2),
        traj("s2", "a", "A", set(), rt=400, block=1),
        traj("s2", "a", "A", set(), rt=400, block=2),
        traj("s3", "b", "A", {2}, block=1),
    ]
    out = {
        r["policy"]: r
        for r in table1(rows, None, ["A"], {}, {}, OPTIONS, ["a", "b"])
        if r["maze"] == "A"
    }
    assert out["a"]["n"] == 2 and out["a"]["err_h"] == pytest.approx(1.0)  # (2 + 0) / 2
    assert out["a"]["err_h_sd"] == pytest.approx(math.sqrt(2))
    assert out["a"]["rt_ms"] == pytest.approx(400.0)  # s1: (300 + 500) / 2; s2: 400
    assert out["a"]["steps_observed"] == 3.0 and out["b"]["n"] == 1
    q = [
        QuestionnaireRow("s1", "a", answers={"fun": 2}),
        QuestionnaireRow("s1", "a", answers={"fun": 6}),
        QuestionnaireRow("s2", "a", answers={"fun": 7}),
    ]
    (summary,) = questionnaire_summary(q, ["a"], ["fun"])
    assert summary["n"] == 2 and summary["mean"] == pytest.approx(5.5)  # (4 + 7) / 2


def test_the_studys_items_in_the_configs_order() -> None:
    rows = [
        QuestionnaireRow("s1", "a", answers={"smooth": 3, "clear": 6}),
        QuestionnaireRow("s2", "a", answers={"smooth": 5, "clear": 4}),
        # a row stored before items were the study's: the paper's three columns only
        QuestionnaireRow("s3", "a", anticipation=1, logic=2, surprise=3),
    ]
    out = questionnaire_summary(rows, ["a"], ["clear", "smooth", "anticipation"], {"a": "A!"})
    assert [(r["item"], r["mean"], r["n"], r["label"]) for r in out] == [
        ("clear", 5.0, 2, "A!"),
        ("smooth", 4.0, 2, "A!"),
        ("anticipation", 1.0, 1, "A!"),
    ]
    assert out[0]["se"] == pytest.approx(1.0)  # SD sqrt(2) / sqrt(2)


def test_rankings_of_any_size_take_the_configs_letters() -> None:
    rows = [
        RankingRow("s1", ["d", "a", "c", "b"], ["a", "b", "c", "d"]),
        RankingRow("s2", ["d", "c", "a", "b"], ["a", "b", "c", "d"]),
        RankingRow("s3", ["a", "d", "c", "b"], ["b", "a", "c", "d"]),
    ]
    r = ranking_tables(rows, "rank_anticipation", ["a", "b", "c", "d"])
    assert r["letters"] == {"a": "A", "b": "B", "c": "C", "d": "D"}
    assert list(r["scores"]) == ["1st", "2nd", "3rd", "4th"]
    assert r["scores"]["1st"] == {"A": 1, "B": 0, "C": 0, "D": 2}
    assert r["scores"]["4th"] == {"A": 0, "B": 3, "C": 0, "D": 0}
    assert r["orderings"][0] == {"order": "DACB", "votes": 1} and r["n"] == 3


def test_firefighter_heatmaps_one_per_tank_state() -> None:
    states = ["B1:empty", "C1:empty", "D1:full", "E1:full"]
    t = traj("s1", "a", "F", {2}, states=states)
    empty = heatmap_cells([t], AnalysisOptions(exclude_first_step=False), tank="empty")
    full = heatmap_cells([t], AnalysisOptions(exclude_first_step=False), tank="full")
    assert set(empty["cells"]) == {"B1", "C1"} and set(full["cells"]) == {"D1", "E1"}
    assert full["cells"]["D1"]["error_rate"] == 1.0 and empty["cells"]["C1"]["errors"] == 0
    # the model's numbers of one tank state, by cell
    errors, visits = cell_model(
        {"B1:empty": 0.5, "B1:full": 0.25, "C1:empty": 0.0, "C1:full": 1.0},
        {"B1:empty": 2.0, "B1:full": 1.0, "C1:empty": 0.0, "C1:full": 3.0},
        "full",
    )
    assert errors == {"B1": 0.25, "C1": 1.0} and visits == {"B1": 1.0, "C1": 3.0}


def test_oriented_heatmaps_pool_the_headings_by_expected_visits() -> None:
    errors, visits = cell_model(
        {
            "B1:N": 0.5,
            "B1:E": 0.0,
            "B1:S": 1.0,
            "B1:W": 0.0,
            "C1:N": 0.2,
            "C1:E": 0.4,
            "C1:S": 0.0,
            "C1:W": 0.0,
        },
        {
            "B1:N": 1.0,
            "B1:E": 1.0,
            "B1:S": 2.0,
            "B1:W": 0.0,
            "C1:N": 0.0,
            "C1:E": 0.0,
            "C1:S": 0.0,
            "C1:W": 0.0,
        },
        None,
    )
    assert errors["B1"] == pytest.approx((0.5 + 0.0 + 2.0) / 4.0) and visits["B1"] == 4.0
    assert errors["C1"] == pytest.approx(0.15)  # never visited: the plain mean of its headings
    maze_errors, _ = cell_model({"B1": 0.3}, {"B1": 1.0}, None)
    assert maze_errors == {"B1": 0.3}  # a maze's states are its cells


def test_analyze_reports_the_design_and_skips_one_robot_rankings() -> None:
    rows = [traj("s1", "a", "A", {1}), traj("s2", "b", "A", set())]
    rankings = [RankingRow("s1", ["a"], ["a"]), RankingRow("s2", ["b"], ["b"])]
    design = StudyDesign(("a", "b"), {"a": "Alpha"}, ("fun",), "between", (("a",), ("b",)))
    out = analyze(
        rows,
        [],
        rankings,
        model=None,
        mazes=["A"],
        goals={},
        starts={},
        options=OPTIONS,
        design=design,
        sections=(),
    )
    assert out["design"]["design"] == "between" and out["design"]["participants"] == {
        "a": 1,
        "b": 1,
    }
    assert out["design"]["conditions"] == [
        {"name": "a", "label": "Alpha"},
        {"name": "b", "label": "b"},
    ]
    assert out["rankings"]["anticipation"]["n"] == 0  # one robot each: nothing to rank
    assert [h["policy"] for h in out["heatmaps"]] == ["a", "b"]
