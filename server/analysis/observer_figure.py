"""The observer-model figure: per participant, each model's AIC minus the best model's (0 = the
participant's best), one row of dots per model, and how many participants each model fits best.
Plain escaped SVG (no plotting library), neutral colours."""

from __future__ import annotations

import math
from collections.abc import Mapping
from html import escape
from typing import Any

__all__ = ["MODEL_LABELS", "observer_models_svg"]

MODEL_LABELS = {
    "psi": "ψ + lapse (paper)",
    "softmax": "softmax over Q",
    "repeat": "repeats last move",
    "uniform": "uniform guess",
}
TICKS = (0, 2, 10, 100, 1000, 10000)  # ΔAIC; 2 and 10 are the usual "some" and "strong" marks


def _x(delta: float, left: float, width: float, top_delta: float) -> float:
    """log10(1 + ΔAIC) scale: the best model (0) and differences of thousands on one axis."""
    return left + width * math.log10(1.0 + max(0.0, delta)) / math.log10(1.0 + top_delta)


def observer_models_svg(observer_models: Mapping[str, Any]) -> str:
    """The figure of fit_observer_models' output as a standalone SVG document (a string)."""
    models = list(observer_models.get("models", MODEL_LABELS))
    participants = observer_models.get("participants", {})
    counts = observer_models.get("best_counts", {}).get("aic", {})
    deltas = [
        float(p["delta_aic"][m])
        for p in participants.values()
        for m in models
        if p.get("delta_aic", {}).get(m) is not None
    ]
    top = next((t for t in TICKS if t >= max(deltas, default=0.0)), TICKS[-1])
    top = max(top, 10)
    w, left, right, row_h, head, foot = 720, 150, 130, 44, 34, 40
    plot_w = w - left - right
    h = head + row_h * len(models) + foot
    n = len(participants)
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="chart observer-models"'
        f' viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img" font-family="sans-serif">'
        "<title>Observer models: AIC difference to each participant's best model</title>",
        f'<text x="{left}" y="18" font-size="13">ΔAIC to the participant\'s best model'
        f" (n = {n} participants; 0 = best)</text>",
    ]
    axis_y = head + row_h * len(models)
    for t in TICKS:
        if t > top:
            break
        x = _x(t, left, plot_w, top)
        out.append(
            f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{head}" y2="{axis_y}" stroke="#ddd"/>'
            f'<text x="{x:.1f}" y="{axis_y + 16}" font-size="11" text-anchor="middle">{t}</text>'
        )
    out.append(
        f'<text x="{left + plot_w / 2:.1f}" y="{axis_y + 34}" font-size="11"'
        ' text-anchor="middle">ΔAIC (log scale: log10(1 + ΔAIC))</text>'
    )
    for i, m in enumerate(models):
        y0 = head + i * row_h
        label = MODEL_LABELS.get(m, m)
        out.append(
            f'<text x="{left - 8}" y="{y0 + row_h / 2 + 4:.1f}" font-size="12"'
            f' text-anchor="end">{escape(label)}</text>'
            f'<text x="{w - right + 8}" y="{y0 + row_h / 2 + 4:.1f}" font-size="12">'
            f"best for {int(counts.get(m, 0))}/{n}</text>"
        )
        for j, (sid, p) in enumerate(sorted(participants.items())):
            d = p.get("delta_aic", {}).get(m)
            if d is None:
                continue
            x = _x(float(d), left, plot_w, top)
            y = y0 + row_h * (0.2 + 0.6 * ((j * 0.618034) % 1.0))  # deterministic jitter
            fill = "#333" if p.get("best") == m else "#999"
            out.append(
                f'<circle class="participant" data-model="{escape(m)}"'
                f' data-session="{escape(str(sid))}" cx="{x:.1f}" cy="{y:.1f}" r="3"'
                f' fill="{fill}" fill-opacity="0.7"><title>{escape(str(sid))}: ΔAIC'
                f" {float(d):.1f}</title></circle>"
            )
    out.append("</svg>")
    return "".join(out)
