"""The paper's heatmaps as inline SVG: a visit background and an inner square per cell.

Kinds (paper, section Heatmaps): "error" (#errors / #visits, red), "rt" (mean RT, green, capped at
1000 ms, black above), "reflex" (rate of RT < 150 ms, orange, capped at 50 %), plus "model" (the
model's expected error per cell over its expected visits, beyond the paper). Every text node and
attribute is escaped; the output is safe to mark as Markup.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

from markupsafe import Markup

from server.analysis.paper import REFLEX_CAP, RT_CAP_MS

CELL = 18  # px per cell
INNER = 0.6  # inner square side as a fraction of the cell
KINDS: dict[str, tuple[str, str]] = {
    "error": ("#d62728", "error rate"),
    "rt": ("#2ca02c", "mean RT (ms)"),
    "reflex": ("#ff7f0e", "rate of RT < 150 ms"),
    "model": ("#d62728", "model expected error"),
}
BLUE = "#1f3f9f"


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


def render_heatmap(
    rows: Sequence[str],
    heatmap: Mapping[str, Any],
    kind: str,
    *,
    title: str = "",
) -> Markup:
    """One SVG heatmap of a maze (layout rows, top first) for kind in KINDS."""
    color, label = KINDS[kind]
    height, width = len(rows), max((len(r) for r in rows), default=0)
    cells: Mapping[str, Mapping[str, Any]] = heatmap.get("cells", {})
    model_error: Mapping[str, float] = heatmap.get("model_cell_error", {}) or {}
    model_visits: Mapping[str, float] = heatmap.get("model_visits", {}) or {}
    w, h = width * CELL, height * CELL + 16
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="heatmap" data-kind="{escape(kind)}"'
        f' data-maze="{escape(str(heatmap.get("maze", "")))}"'
        f' data-policy="{escape(str(heatmap.get("policy", "")))}"'
        f' viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img">',
        f"<title>{escape(title or label)}</title>",
    ]
    pad = CELL * (1 - INNER) / 2
    for i, line in enumerate(rows):
        y = height - 1 - i
        for x, ch in enumerate(line):
            px, py = x * CELL, i * CELL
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
                fill, op = ("#000", 1.0) if value > 1.0 else (color, value)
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
    out.append(
        f'<text x="0" y="{h - 4}" font-size="11" font-family="sans-serif">'
        f"{escape(title or label)}</text>"
    )
    out.append("</svg>")
    return Markup("".join(out))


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
