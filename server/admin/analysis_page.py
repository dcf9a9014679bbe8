"""/admin/analysis: the analysis built for reading. Exclusion rules (switchable), demographics,
Table 1, the per-maze error and RT graphs, one section per maze with the conditions side by side,
the questionnaire, rankings, and the statistics and observer models when the analysis has them.

Every figure on the page is the very SVG that server/analysis/outputs.py writes for the offline
command's `--out` and that /api/admin/analysis/figures/NAME.svg serves; every table links to its
CSV (/api/admin/analysis/tables/NAME.csv), the same rows again.
"""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response
from markupsafe import Markup

from server.admin import service
from server.admin.auth import AdminDep
from server.analysis import outputs
from server.analysis.heatmaps import KINDS
from server.analysis.labels import condition_labels
from server.analysis.result_tables import section_tables
from server.deps import ReadDbDep, RuntimeDep, ServicesDep

router = APIRouter()

PNG_SCALES = (1, 2, 3, 4)  # the PNG download's pixels per SVG pixel (the page's select)
DEFAULT_PNG_SCALE = 3  # 3x a heatmap's 18 px cells: print quality at a column's width
INLINE_KIND = "error"  # the heatmap kind in the page itself; the others load on opening


def query_string(query: service.AnalysisQuery) -> str:
    return urlencode(
        {
            k: str(v).lower() if isinstance(v, bool) else v
            for k, v in query.model_dump(exclude_none=True).items()
        }
    )


def page_context(result: dict[str, Any]) -> dict[str, Any]:
    """What the template needs beyond the result: the labels, the figures as Markup, the mazes,
    the tables of the optional sections, the rankings' letters as labels."""
    labels = condition_labels(result)
    # Inline: the charts and the error-rate heatmaps (open at first); the other kinds load when
    # their panel opens (static/admin/analysis.js), which keeps the page a fraction of the size.
    inline = [
        n
        for n in outputs.figure_names(result)
        if not n.startswith("heatmap_") or n.endswith(f"_{INLINE_KIND}")
    ]
    figures = {n: Markup(svg) for n in inline if (svg := outputs.figure_svg(result, n))}
    names = set(outputs.figure_names(result))
    mazes = list(dict.fromkeys(str(h["maze"]) for h in result["heatmaps"]))
    # The rankings' letters (A, B, C… in the config's condition order) shown as labels.
    letters = result["rankings"]["anticipation"].get("letters", {})
    letter = {v: labels.get(k, k) for k, v in letters.items()}
    sections = section_tables(result, labels)
    return {
        "labels": labels,
        "conditions": list(labels),
        "figures": figures,
        "figure_names": names,
        "mazes": mazes,
        "kinds": [(k, name) for k, (_, name) in KINDS.items()],
        "heatmap_name": outputs.heatmap_name,
        "participants_of": {
            (h["maze"], h["policy"], h.get("tank") or ""): h["participants"]
            for h in result["heatmaps"]
        },
        # a firefighter grid's heatmaps come per tank state; a maze has one ("")
        "tanks": {
            m: list(
                dict.fromkeys(h.get("tank") or "" for h in result["heatmaps"] if h["maze"] == m)
            )
            for m in mazes
        },
        "sections": sections,
        "section_columns": {
            name: list(dict.fromkeys(k for r in rows for k in r)) for name, rows in sections.items()
        },
        "rank_letter": letter,
        "rank_letters": list(letters.values()),
    }


@router.get("/analysis", response_class=HTMLResponse)
def analysis_page(
    request: Request,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[service.AnalysisQuery, Query()],
    png_scale: Annotated[int, Query(ge=1, le=4)] = DEFAULT_PNG_SCALE,
) -> Response:
    """The analysis of the current study, for reading, with every figure as SVG and PNG and every
    table as CSV."""
    options = service.analysis_options(runtime, query)
    result = service.run_analysis(db, runtime, options, services.analysis_cache)
    return services.templates.TemplateResponse(
        request,
        "admin/analysis.html",
        {
            "result": result,
            "options": options,
            **page_context(result),
            "query_string": query_string(query),
            "png_scales": PNG_SCALES,
            "png_scale": png_scale,
            "genders": {g.value: g.label for g in runtime.config.study.final.genders},
            "csrf_token": principal.csrf_token or "",
        },
    )
