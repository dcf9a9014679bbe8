"""An analysis dict as files: every table as CSV rows and every figure as SVG (what
`python -m server.analysis BUNDLE --out DIR` writes, and what the analysis page's downloads
serve, so the two give the same files)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from server.analysis.charts import maze_chart, questionnaire_chart
from server.analysis.heatmaps import KINDS, heatmap_title, render_heatmap
from server.analysis.labels import condition_labels, label_of
from server.analysis.observer_figure import observer_models_svg
from server.analysis.result_tables import section_tables

Rows = list[dict[str, Any]]


def tables(result: Mapping[str, Any]) -> dict[str, Rows]:
    """name -> rows: Table 1, the exclusions and the rules, heatmap cells, questionnaire,
    rankings (orderings and scores), demographics. Rows naming a condition carry its label."""
    labels = condition_labels(result)

    def labelled(rows: Any) -> Rows:
        return [
            {**r, "label": label_of(labels, str(r["policy"]))} if "policy" in r else dict(r)
            for r in rows
        ]

    out: dict[str, Rows] = {
        "table1": labelled(result["table1"]),
        "exclusions": list(result["participants"]["excluded"]),
        "exclusion_rules": [
            {
                "rule": r["rule"],
                "enabled": r["enabled"],
                "parameters": json.dumps(r["parameters"], sort_keys=True),
                "excluded": ">".join(r["excluded"]),
                "n_excluded": len(r["excluded"]),
            }
            for r in result["participants"]["rules"]
        ],
        "questionnaire": labelled(result["questionnaire"]),
        "heatmap_cells": labelled(
            {
                "maze": hm["maze"],
                "policy": hm["policy"],
                **({"tank": hm["tank"]} if hm.get("tank") else {}),  # firefighter grids only
                "cell": name,
                **cell,
            }
            for hm in result["heatmaps"]
            for name, cell in hm["cells"].items()
        ),
    }
    if "demographics" in result:
        out["demographics"] = demographics_rows(result["demographics"])
    out.update(section_tables(result, labels))
    for which, rk in result["rankings"].items():
        out[f"rankings_{which}_orderings"] = list(rk["orderings"])
        out[f"rankings_{which}_scores"] = [
            {"position": pos, **counts} for pos, counts in rk["scores"].items()
        ]
    return out


def figures(result: Mapping[str, Any]) -> dict[str, str]:
    """name -> SVG text: every heatmap (maze x condition x kind), the per-maze error and RT
    graphs, the questionnaire chart and, with observer models, their figure."""
    out: dict[str, str] = {}
    for name in figure_names(result):
        svg = figure_svg(result, name)
        if svg is not None:
            out[name] = svg
    return out


CHARTS = ("errors_per_maze", "rt_per_maze", "questionnaire", "observer_models")


def figure_names(result: Mapping[str, Any]) -> list[str]:
    names = [
        heatmap_name(hm["maze"], hm["policy"], kind, hm.get("tank") or "")
        for hm in result["heatmaps"]
        for kind in KINDS
    ]
    return names + list(CHARTS)


def figure_svg(result: Mapping[str, Any], name: str) -> str | None:
    """One figure by its name, rendered alone (None: no such figure in this analysis)."""
    labels = condition_labels(result)
    if name.startswith("heatmap_"):
        layouts = result.get("layouts", {})
        for hm in result["heatmaps"]:
            for kind in KINDS:
                tank = hm.get("tank") or ""
                if heatmap_name(hm["maze"], hm["policy"], kind, tank) == name:
                    label = label_of(labels, str(hm["policy"])) + (f", tank {tank}" if tank else "")
                    title = heatmap_title(str(hm["maze"]), label, kind)
                    rows = layouts.get(hm["maze"], [])
                    return str(render_heatmap(rows, hm, kind, title=title))
        return None
    if name == "errors_per_maze":
        return str(maze_chart(result["table1"], "err_h", labels))
    if name == "rt_per_maze":
        return str(maze_chart(result["table1"], "rt_ms", labels))
    if name == "questionnaire":
        items = (result.get("design") or {}).get("items")
        return str(questionnaire_chart(result["questionnaire"], items=items, labels=labels))
    observers = result.get("observer_models")
    if name == "observer_models" and isinstance(observers, Mapping):
        return observer_models_svg(observers) if observers.get("participants") else None
    return None


def heatmap_name(maze: str, policy: str, kind: str, tank: str = "") -> str:
    """A heatmap's file name; a firefighter grid has one per tank state."""
    return f"heatmap_{maze}_{policy}{'_' + tank if tank else ''}_{kind}"


def demographics_rows(summary: Mapping[str, Any]) -> Rows:
    """One row per population (all, included) and measure: n, each gender's count, age."""
    rows: Rows = []
    for population, s in summary.items():
        rows.append({"population": population, "measure": "n", "value": s["n"]})
        for gender, count in s["genders"].items():
            rows.append({"population": population, "measure": f"gender:{gender}", "value": count})
        for key in ("n", "mean", "sd", "min", "max"):
            rows.append({"population": population, "measure": f"age_{key}", "value": s["age"][key]})
        rows.append(
            {"population": population, "measure": "age_declined", "value": s["age_declined"]}
        )
    return rows


def table_csv(result: Mapping[str, Any], name: str) -> str | None:
    """One table of the analysis as CSV text (the file --out writes), None if there is none."""
    rows = tables(result).get(name)
    return None if rows is None else csv_text(rows)


def csv_text(rows: Rows) -> str:
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(v) for k, v in row.items()})
    return buf.getvalue()


def _cell(value: Any) -> Any:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True)
    return value


def write_all(result: Mapping[str, Any], directory: Path) -> list[Path]:
    """analysis.json, tables/NAME.csv, figures/NAME.svg under directory; the paths written."""
    written: list[Path] = []
    (directory / "tables").mkdir(parents=True, exist_ok=True)
    (directory / "figures").mkdir(parents=True, exist_ok=True)
    path = directory / "analysis.json"
    path.write_text(dumps(result), encoding="utf-8")
    written.append(path)
    for name, rows in tables(result).items():
        path = directory / "tables" / f"{name}.csv"
        path.write_text(csv_text(rows), encoding="utf-8")
        written.append(path)
    for name, svg in figures(result).items():
        path = directory / "figures" / f"{name}.svg"
        path.write_text(svg, encoding="utf-8")
        written.append(path)
    return written


def dumps(result: Mapping[str, Any]) -> str:
    """The analysis as JSON text (no NaN or Infinity: JSON has none, the API refuses them too)."""
    return json.dumps(result, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
