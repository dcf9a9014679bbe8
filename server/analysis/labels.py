"""One name and one neutral style per condition, for every table and figure of the analysis.

A condition's name is its key in the data (`mdp_s`, `mdp_b`, `pred_action`, or a configured
condition); its label is what a reader sees: the study config's label when the analysis
carries one (`design.conditions`, `conditions` or `statistics.conditions`: `[{"name",
"label"}]`), else the paper's MDP-s / MDP-b / pOAMDP. Condition colours are greys, never the
robots' colours: those are shuffled per participant, so a robot colour says nothing about a
condition.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

# The paper's names of its policies (pi_mdps, pi_mdpb, pi^A_pred), the solver's one list.
from solver import DEFAULT_LABELS

# (fill, marker) per condition position: greys far apart in lightness (print and colour-blind
# safe), each drawn with a black outline; a marker shape tells the conditions apart in point charts.
NEUTRAL_FILLS: tuple[str, ...] = ("#3a3a3a", "#9e9e9e", "#e6e6e6", "#676767", "#c4c4c4")
MARKERS: tuple[str, ...] = ("circle", "square", "triangle", "diamond", "cross")


def condition_labels(result: Mapping[str, Any]) -> dict[str, str]:
    """name -> label for the conditions of an analysis, in their order of appearance."""
    given: dict[str, str] = {}
    sources = (
        (result.get("design") or {}).get("conditions"),
        result.get("conditions"),
        (result.get("statistics") or {}).get("conditions"),
    )
    for source in sources:
        if isinstance(source, Sequence) and not isinstance(source, str):
            for c in source:
                if isinstance(c, Mapping) and c.get("name"):
                    given.setdefault(str(c["name"]), str(c.get("label") or c["name"]))
    names = list(given)
    for row in result.get("table1", []):
        if row.get("policy") not in names:
            names.append(str(row["policy"]))
    return {n: given.get(n) or DEFAULT_LABELS.get(n, n) for n in names}


def label_of(labels: Mapping[str, str], name: str) -> str:
    return labels.get(name) or DEFAULT_LABELS.get(name, name)


def fill_of(conditions: Sequence[str], name: str) -> str:
    """The neutral fill of a condition, by its position among the analysis's conditions."""
    i = list(conditions).index(name) if name in conditions else len(conditions)
    return NEUTRAL_FILLS[i % len(NEUTRAL_FILLS)]


def marker_of(conditions: Sequence[str], name: str) -> str:
    i = list(conditions).index(name) if name in conditions else len(conditions)
    return MARKERS[i % len(MARKERS)]


def order_label(order: str, labels: Mapping[str, str]) -> str:
    """A condition order as stored ("mdp_s>mdp_b>pred_action") in labels: "MDP-s › MDP-b ›
    pOAMDP"."""
    if not order or order == "(none)":
        return "–"
    return " › ".join(label_of(labels, p) for p in order.split(">"))
