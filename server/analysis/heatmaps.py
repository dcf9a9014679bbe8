"""The paper's heatmaps as standalone SVG: a visit background and an inner square per cell, with
a title and two colour bars (the background's and the inner square's, with their units).

Kinds (paper, section Heatmaps): "error" (#errors / #visits, red), "rt" (mean RT, green, capped at
1000 ms, black above), "reflex" (rate of RT < 150 ms, orange, capped at 50 %), plus "model" (the
model's expected error per cell over its expected visits, beyond the paper). Every text node and
attribute is escaped; the output is safe to mark as Markup. No gradients or ids: many of these
sit in one page, and an id would clash (the colour bars are discrete steps, as the cells are).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape
from typing import Any

from markupsafe import Markup

from server.analysis.paper import REFLEX_CAP, RT_CAP_MS

CELL = 18  # px per cell
INNER = 0.6  # inner square side as a fraction of the cell
BLUE = "#1f3f9f"
TITLE_H = 20  # px above the maze
MIN_WIDTH = 250  # px: room for the colour bars' labels under a narrow maze
BAR_STEPS = 10
BAR_STEP_W = 16
LEGEND_ROW_H = 34


@dataclass(frozen=True)
class Scale:
    """A colour bar: what it encodes (with its unit) and the tick labels at 0, 1/2 and 1."""

    label: str
    ticks: tuple[str, str, str]


@dataclass(frozen=True)
class Kind:
    color: str
    name: str  # the figure's subtitle
    inner: Scale
    background: Scale
    above_cap: str = ""  # the black swatch's label, for kinds whose cap turns a cell black


VISITS = Scale("background: responses per participant", ("0", "0.5", "≥ 1"))
KIND_DEFS: dict[str, Kind] = {
    "error": Kind(
        "#d62728",
        "error rate",
        Scale("inner square: errors / counted responses", ("0 %", "50 %", "100 %")),
        VISITS,
    ),
    "rt": Kind(
        "#2ca02c",
        "mean RT (ms)",
        Scale("inner square: mean response time (ms)", ("0", "500", "1000")),
        VISITS,
        above_cap="> 1000 ms",
    ),
    "reflex": Kind(
        "#ff7f0e",
        "rate of RT < 150 ms",
        Scale("inner square: share of RT < 150 ms (capped)", ("0 %", "25 %", "≥ 50 %")),
        VISITS,
    ),
    "model": Kind(
        "#d62728",
        "model expected error",
        Scale("inner square: model's error probability", ("0", "0.5", "1")),
        Scale("background: model's expected visits", ("0", "0.5", "≥ 1")),
    ),
}
# name -> (colour, subtitle), as before the colour bars (pages and outputs iterate over it)
KINDS: dict[str, tuple[str, str]] = {k: (d.color, d.name) for k, d in KIND_DEFS.items()}


def _cell_name(x: int, y: int) -> str:
    # Paper names: column letters then row number counted from the bottom (solver.grid.cell_name).
    letters, n = "", x + 1
    while n:
        n, r = divmod(n - 1, 26)
        letters = chr(ord("A") + r) + letters
    return f"{letters}{y}"


def inner_value(
    kind: str, cell: Mapping[str, Any] | None, model_error: float | None
) -> float | None:
    """The inner square's intensity in [0, 1] (None: no square); > 1 means "above the cap"
    (black)."""
    if kind == "model":
        return None if model_error is None else max(0.0, min(1.0, model_error))
    if not cell or not cell.get("visits"):
        return None  # no counted response here (unvisited, or only the excluded first one)
    if kind == "error":
        return float(cell["error_rate"])
    if kind == "rt":
        rt = float(cell["mean_rt_ms"])
        return 2.0 if rt > RT_CAP_MS else rt / RT_CAP_MS
    if kind == "reflex":
        return min(float(cell["reflex_rate"]), REFLEX_CAP) / REFLEX_CAP
    raise ValueError(f"unknown heatmap kind {kind!r}")


def heatmap_title(maze: str, condition_label: str, kind: str) -> str:
    """The one title of a heatmap, the same on the page and in the downloaded file."""
    return f"{maze} · {condition_label}: {KIND_DEFS[kind].name}"


def render_heatmap(
    rows: Sequence[str],
    heatmap: Mapping[str, Any],
    kind: str,
    *,
    title: str = "",
) -> Markup:
    """One SVG heatmap of a maze (layout rows, top first) for kind in KINDS, titled, with its two
    colour bars under the maze."""
    spec = KIND_DEFS[kind]
    height, width = len(rows), max((len(r) for r in rows), default=0)
    cells: Mapping[str, Mapping[str, Any]] = heatmap.get("cells", {})
    model_error: Mapping[str, float] = heatmap.get("model_cell_error", {}) or {}
    model_visits: Mapping[str, float] = heatmap.get("model_visits", {}) or {}
    maze_w = width * CELL
    w = max(maze_w, MIN_WIDTH)
    legend_y = TITLE_H + height * CELL + 8
    h = legend_y + 2 * LEGEND_ROW_H
    text = title or spec.name
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="heatmap" data-kind="{escape(kind)}"'
        f' data-maze="{escape(str(heatmap.get("maze", "")))}"'
        f' data-policy="{escape(str(heatmap.get("policy", "")))}"'
        f' viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img"'
        ' font-family="sans-serif">',
        f"<title>{escape(text)}</title>",
        f'<rect x="0" y="0" width="{w}" height="{h}" fill="#fff"/>',
        f'<text x="0" y="14" font-size="12" font-weight="bold">{escape(text)}</text>',
    ]
    pad = CELL * (1 - INNER) / 2
    for i, line in enumerate(rows):
        y = height - 1 - i
        for x, ch in enumerate(line):
            px, py = x * CELL, TITLE_H + i * CELL
            if ch == "#":
                out.append(f'<rect x="{px}" y="{py}" width="{CELL}" height="{CELL}" fill="#555"/>')
                continue
            name = _cell_name(x, y)
            cell = cells.get(name)
            if kind == "model":
                bg = min(1.0, float(model_visits.get(name, 0.0)))
                me = model_error.get(name) if bg > 0 else None
                value = inner_value(kind, None, me)
                tip = f"{name}: expected visits {bg:.2f}" + (
                    f", expected error {me:.2f}" if me is not None else ""
                )
            else:
                bg = min(1.0, float(cell["visit_rate"] or 0.0)) if cell else 0.0
                value = inner_value(kind, cell, None)
                tip = _tip(name, cell)
            out.append(
                f'<g class="cell" data-cell="{escape(name)}" data-visit="{bg:.6g}"'
                f' data-value="{"" if value is None else f"{value:.6g}"}">'
                f"<title>{escape(tip)}</title>"
                f'<rect x="{px}" y="{py}" width="{CELL}" height="{CELL}" fill="{BLUE}"'
                f' fill-opacity="{bg:.3f}" stroke="#ccc" stroke-width="0.5"/>'
            )
            # A zero rate draws no inner square, as in the paper (only the visit background).
            if value is not None and value > 0:
                fill, op = ("#000", 1.0) if value > 1.0 else (spec.color, value)
                out.append(
                    f'<rect x="{px + pad:.1f}" y="{py + pad:.1f}" width="{CELL * INNER:.1f}"'
                    f' height="{CELL * INNER:.1f}" fill="#fff"/>'
                    f'<rect x="{px + pad:.1f}" y="{py + pad:.1f}" width="{CELL * INNER:.1f}"'
                    f' height="{CELL * INNER:.1f}" fill="{fill}" fill-opacity="{op:.3f}"/>'
                )
            if ch == "G":
                out.append(
                    f'<rect x="{px + 1}" y="{py + 1}" width="{CELL - 2}" height="{CELL - 2}"'
                    ' fill="none" stroke="#000" stroke-width="1.5"/>'
                )
            if ch == "S":
                out.append(
                    f'<circle cx="{px + CELL / 2}" cy="{py + CELL / 2}" r="{CELL / 2 - 2}"'
                    ' fill="none" stroke="#000"/>'
                )
            out.append("</g>")
    out.append(colour_bar(spec.background, BLUE, 0, legend_y, role="background"))
    out.append(
        colour_bar(spec.inner, spec.color, 0, legend_y + LEGEND_ROW_H, "inner", spec.above_cap)
    )
    out.append("</svg>")
    return Markup("".join(out))


def colour_bar(scale: Scale, color: str, x: float, y: float, role: str, above_cap: str = "") -> str:
    """A labelled, discrete colour bar (BAR_STEPS opacities of color) with ticks at 0, 1/2, 1."""
    bar_w = BAR_STEPS * BAR_STEP_W
    parts = [
        f'<g class="colour-bar" data-role="{role}" font-size="10">',
        f'<text x="{x}" y="{y + 9}">{escape(scale.label)}</text>',
    ]
    for i in range(BAR_STEPS):
        op = (i + 0.5) / BAR_STEPS
        parts.append(
            f'<rect x="{x + i * BAR_STEP_W}" y="{y + 12}" width="{BAR_STEP_W}" height="9"'
            f' fill="{color}" fill-opacity="{op:.3f}"/>'
        )
    parts.append(
        f'<rect x="{x}" y="{y + 12}" width="{bar_w}" height="9" fill="none" stroke="#999"'
        ' stroke-width="0.5"/>'
    )
    for frac, tick, anchor in zip(
        (0.0, 0.5, 1.0), scale.ticks, ("start", "middle", "end"), strict=True
    ):
        parts.append(
            f'<text x="{x + frac * bar_w:.1f}" y="{y + 31}" text-anchor="{anchor}">'
            f"{escape(tick)}</text>"
        )
    if above_cap:
        sx = x + bar_w + 8
        parts.append(
            f'<rect x="{sx}" y="{y + 12}" width="9" height="9" fill="#000"/>'
            f'<text x="{sx + 12}" y="{y + 20}">{escape(above_cap)}</text>'
        )
    parts.append("</g>")
    return "".join(parts)


def _tip(name: str, cell: Mapping[str, Any] | None) -> str:
    if not cell:
        return f"{name}: not visited"
    responses = cell.get("visits_all", cell["visits"])
    head = f"{name}: {responses} responses ({cell['visit_rate']:.2f}/participant)"
    if not cell["visits"]:
        return f"{head}, none counted (first responses are excluded)"
    return (
        f"{head}, {cell['visits']} counted: errors {cell['errors']} ({cell['error_rate']:.0%}), "
        f"mean RT {cell['mean_rt_ms']:.0f} ms, RT<150ms {cell['reflex_rate']:.0%}"
    )
