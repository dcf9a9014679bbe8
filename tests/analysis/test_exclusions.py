"""Each exclusion rule on a hand-made dataset, every expected value worked out in the comments."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from server.analysis import AnalysisOptions, Dataset, analysis_rows, analyze, mark_hidden_steps

T0 = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)
CELLS = ["B1", "C1", "D1", "E1"]
STUDY = {"study": "x-v1", "study_hash": "h" * 64}


def at(seconds: float) -> str:
    return (T0 + timedelta(seconds=seconds)).isoformat(timespec="microseconds")


# session -> RTs of its 4 test responses (maze A, block 1, position 0), received at
# t = 10, 20, 30, 40 s
RTS: dict[str, list[float]] = {
    "s1": [400, 500, 600, 700],
    "s2": [20, 30, 140, 400],  # 3 of 4 under 150 ms: 75 % > 50 % -> reflex
    "s3": [100, 100, 500, 600],  # 2 of 4: 50 % is not more than 50 % -> kept
    "s4": [400, 400, 400, 400],  # 2 of 4 steps answered while hidden -> hidden
    "s5": [450, 450, 450, 450],  # excluded, then included again -> kept
    "s6": [500, 500, 500, 500],  # excluded by hand -> manual
    "s7": [10, 10, 10, 10],  # a pilot: out of scope unless asked (and then a reflex run)
    "s8": [300, 300, 300, 300],  # withdrawn: never in scope
}


def dataset() -> Dataset:
    ds = Dataset(config_text="")
    for sid, rts in RTS.items():
        ds.sessions.append(
            {
                **STUDY,
                "session_id": sid,
                "participant_id": f"p-{sid}",
                "status": "withdrawn" if sid == "s8" else "completed",
                "pilot": sid == "s7",
            }
        )
        ds.trajectories.append(
            {"session_id": sid, "phase": "test", "block": 1, "maze_position": 0, "maze": "A",
             "policy": "mdp_s", "bias_order": None, "moves": 4}
        )  # fmt: skip
        for step, rt in enumerate(rts):
            ds.predictions.append(
                {"session_id": sid, "block": 1, "maze_position": 0, "step": step,
                 "cell": CELLS[step], "correct": step != 1, "rt_ms": rt,
                 "received_at": at(10 * (step + 1)), "robot_action": "right",
                 "predicted_action": "up" if step == 1 else "right"}
            )  # fmt: skip
    hidden = [
        ("visibility_hidden", 1, 0, 5),  # before the first response -> step 0
        ("visibility_visible", 1, 0, 6),
        ("blur", 1, 0, 25),  # between responses 1 (t=20) and 2 (t=30) -> step 2
        ("focus", 1, 0, 26),
        ("blur", 1, 1, 27),  # another maze: not this one's
        ("blur", 1, None, 28),  # outside a maze (a questionnaire): not a step's
        ("blur", 1, 0, 45),  # after the last response: no step
    ]
    for i, (kind, block, pos, t) in enumerate(hidden):
        ds.events.append(
            {"session_id": "s4", "kind": kind, "block": block, "maze_position": pos,
             "received_at": at(t), "client_id": f"e{i}"}
        )  # fmt: skip
    for sid, score in (("s1", 6), ("s2", 1)):
        ds.questionnaires.append(
            {"session_id": sid, "block": 1, "policy": "mdp_s", "anticipation": score,
             "logic": 4, "surprise": 4}
        )  # fmt: skip
    log = [("s5", "exclude", "wrong", 50), ("s5", "include", "my mistake", 60),
           ("s6", "exclude", "did it twice", 70)]  # fmt: skip
    ds.exclusions = [
        {"session_id": sid, "action": action, "reason": reason, "actor": "a", "at": at(t)}
        for sid, action, reason, t in log
    ]
    return ds


def run(**opts: Any) -> dict[str, Any]:
    options = AnalysisOptions(**opts)
    rows, events = analysis_rows(dataset(), "x-v1", "h" * 64, options)
    return analyze(
        rows.trajectories,
        rows.questionnaires,
        rows.rankings,
        model=None,
        mazes=["A"],
        goals={"A": ["F1"]},
        starts={"A": "B1"},
        options=options,
        participant_ids=rows.participant_ids,
        manual=rows.manual,
        events=events,
    )


def by_rule(result: dict[str, Any]) -> dict[str, list[str]]:
    return {r["rule"]: r["excluded"] for r in result["participants"]["rules"]}


def test_hidden_steps_follow_the_received_order() -> None:
    options = AnalysisOptions()
    rows, events = analysis_rows(dataset(), "x-v1", "h" * 64, options)
    mark_hidden_steps(rows.trajectories, events)
    s4 = next(t for t in rows.trajectories if t.session_id == "s4")
    assert [s.hidden for s in s4.steps] == [True, False, True, False]
    assert not any(s.hidden for t in rows.trajectories if t.session_id != "s4" for s in t.steps)


def test_each_rule_names_its_sessions_and_reasons() -> None:
    r = run()
    assert by_rule(r) == {"manual": ["s6"], "reflex": ["s2"], "hidden": ["s4"], "rt_outlier": []}
    entries = {e["session_id"]: e for e in r["participants"]["excluded"]}
    assert set(entries) == {"s2", "s4", "s6"}
    assert entries["s6"]["rule"] == "manual" and entries["s6"]["reason"] == "did it twice"
    assert entries["s6"]["at"] == at(70)
    assert entries["s2"]["share"] == 0.75 and entries["s2"]["threshold_share"] == 0.5
    assert "3 of 4 test responses (75%) faster than 150 ms" in entries["s2"]["reason"]
    assert entries["s4"]["share"] == 0.5 and entries["s4"]["rule"] == "hidden"
    # Every entry keeps the RT rule's fields (mean RT over counted steps: steps 1..3).
    assert entries["s2"]["mean_rt_ms"] == pytest.approx((30 + 140 + 400) / 3)
    assert entries["s2"]["participant_id"] == "p-s2"
    # in scope: s1..s6 (s7 pilot, s8 withdrawn); included: s1, s3, s5
    assert r["participants"]["with_data"] == 6
    assert r["participants"]["included"] == 3
    assert r["table1"][0]["n"] == 3


def test_switching_rules_off_changes_table1() -> None:
    assert run(reflex_rule=False)["table1"][0]["n"] == 4  # s2 back
    assert run(hidden_rule=False)["table1"][0]["n"] == 4  # s4 back
    assert run(manual_rule=False)["table1"][0]["n"] == 4  # s6 back
    everyone = run(reflex_rule=False, hidden_rule=False, manual_rule=False, outlier_sd=None)
    assert everyone["table1"][0]["n"] == 6
    assert everyone["participants"]["excluded"] == []
    assert by_rule(everyone) == {"manual": [], "reflex": [], "hidden": [], "rt_outlier": []}
    assert [r["enabled"] for r in everyone["participants"]["rules"]] == [False] * 4


def test_thresholds_are_options() -> None:
    # At 150 ms, s3 has exactly 50 %: a 0.49 limit excludes it too.
    assert by_rule(run(reflex_share=0.49))["reflex"] == ["s2", "s3"]
    # Under 25 ms only s2's first response: 25 %.
    assert by_rule(run(reflex_ms=25.0, reflex_share=0.2))["reflex"] == ["s2"]
    assert by_rule(run(reflex_ms=25.0))["reflex"] == []
    assert by_rule(run(hidden_share=0.5))["hidden"] == []  # 50 % is not more than 50 %


def test_pilot_only_when_asked() -> None:
    r = run(include_pilot=True)
    assert by_rule(r)["reflex"] == ["s7", "s2"]  # 100 % then 75 %
    assert r["participants"]["with_data"] == 7
    assert r["options"]["include_pilot"] is True


def test_rt_rule_runs_over_the_participants_the_others_kept() -> None:
    # Means over counted steps: s1 600, s3 400, s5 450 (kept by the three rules) -> the RT
    # rule's mean and SD are theirs; the bot s2 (190 ms) does not pull them down.
    r = run(outlier_sd=1.0)
    p = r["participants"]
    assert p["overall_mean_rt_ms"] == pytest.approx((600 + 400 + 450) / 3)
    sd = ((600 - 483.333) ** 2 + (400 - 483.333) ** 2 + (450 - 483.333) ** 2) / 2
    assert p["overall_sd_rt_ms"] == pytest.approx(sd**0.5, rel=1e-4)
    assert by_rule(r)["rt_outlier"] == ["s1"]  # 600 > 483.3 + 104.1
    assert [e["rule"] for e in p["excluded"]] == ["manual", "reflex", "hidden", "rt_outlier"]


def test_questionnaire_rules() -> None:
    def anticipation(r: dict[str, Any]) -> tuple[int, float]:
        q = next(x for x in r["questionnaire"] if x["policy"] == "mdp_s")
        return q["n"], q["mean"]

    assert anticipation(run()) == (1, 6.0)  # the reflex rule drops s2's answers too
    assert anticipation(run(questionnaire_rules=("rt_outlier",))) == (2, 3.5)
