"""An analysis dict as files: every table as CSV rows and every figure as SVG (what
`python -m server.analysis BUNDLE --out DIR` writes)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from server.analysis.charts import questionnaire_chart
from server.analysis.heatmaps import KINDS, render_heatmap

Rows = list[dict[str, Any]]


def tables(result: Mapping[str, Any]) -> dict[str, Rows]:
    """name -> rows: Table 1, the exclusions and the rules, heatmap cells, questionnaire,
    rankings (orderings and scores)."""
    out: dict[str, Rows] = {
        "table1": list(result["table1"]),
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
        "questionnaire": list(result["questionnaire"]),
        "heatmap_cells": [
            {
                "maze": hm["maze"],
                "policy": hm["policy"],
                **({"tank": hm["tank"]} if hm.get("tank") else {}),  # firefighter grids only
                "cell": name,
                **cell,
            }
            for hm in result["heatmaps"]
            for name, cell in hm["cells"].items()
        ],
    }
    for which, rk in result["rankings"].items():
        out[f"rankings_{which}_orderings"] = list(rk["orderings"])
        out[f"rankings_{which}_scores"] = [
            {"position": pos, **counts} for pos, counts in rk["scores"].items()
        ]
    return out


def figures(result: Mapping[str, Any]) -> dict[str, str]:
    """name -> SVG text: every heatmap (maze x policy x kind) and the questionnaire chart."""
    out: dict[str, str] = {}
    layouts = result.get("layouts", {})
    for hm in result["heatmaps"]:
        rows = layouts.get(hm["maze"], [])
        for kind, (_, label) in KINDS.items():
            tank = f"_{hm['tank']}" if hm.get("tank") else ""  # firefighter: one per tank state
            name = f"heatmap_{hm['maze']}_{hm['policy']}{tank}_{kind}"
            what = f"{hm['maze']} {hm.get('label', hm['policy'])}{tank.replace('_', ', tank ')}"
            out[name] = str(render_heatmap(rows, hm, kind, title=f"{what}: {label}"))
    design = result.get("design", {})
    conditions = design.get("conditions") or []
    out["questionnaire"] = str(
        questionnaire_chart(
            result["questionnaire"],
            items=design.get("items"),
            policies=[c["name"] for c in conditions] or None,
            labels={c["name"]: c["label"] for c in conditions},
        )
    )
    return out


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
