"""Questionnaire bar chart (mean +- SE per item and policy, 7-point scale) as escaped inline SVG."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

from markupsafe import Markup

# One color per condition, in the config's order (matplotlib's tab10, the paper's first three).
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")


def questionnaire_chart(
    summary: Sequence[Mapping[str, Any]],
    items: Sequence[str] | None = None,
    policies: Sequence[str] | None = None,
    labels: Mapping[str, str] | None = None,
) -> Markup:
    """Grouped bars: one group per item, one bar per condition (colors in the conditions'
    order), error bars of +- 1 SE. Items and conditions default to the summary's, in order."""
    items = list(items) if items else list(dict.fromkeys(r["item"] for r in summary))
    policies = list(policies) if policies else list(dict.fromkeys(r["policy"] for r in summary))
    labels = labels or {}
    colors = {p: PALETTE[i % len(PALETTE)] for i, p in enumerate(policies)}
    if not items or not policies:
        return Markup('<p class="empty">No questionnaire answers yet.</p>')
    w, h, left, bottom, top = 460, 260, 40, 40, 20
    plot_h = h - bottom - top
    group_w = (w - left - 10) / len(items)
    bar_w = group_w / (len(policies) + 1)

    def y_of(v: float) -> float:
        return top + plot_h * (1 - (v - 1) / 6)  # scale 1..7

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {w} {h}"'
        f' width="{w}" height="{h}" role="img"><title>Questionnaire: mean and SE</title>'
    ]
    for v in range(1, 8):
        out.append(
            f'<line x1="{left}" x2="{w - 10}" y1="{y_of(v):.1f}" y2="{y_of(v):.1f}" stroke="#ddd"/>'
            f'<text x="{left - 6}" y="{y_of(v) + 4:.1f}" font-size="11" text-anchor="end">'
            f"{v}</text>"
        )
    index = {(r["item"], r["policy"]): r for r in summary}
    for gi, item in enumerate(items):
        gx = left + gi * group_w
        out.append(
            f'<text x="{gx + group_w / 2:.1f}" y="{h - bottom + 16}" font-size="12"'
            f' text-anchor="middle">{escape(item.capitalize())}</text>'
        )
        for pi, policy in enumerate(policies):
            r = index.get((item, policy))
            if not r or r.get("mean") is None:
                continue
            m = float(r["mean"])
            x = gx + bar_w / 2 + pi * bar_w
            color = colors[policy]
            out.append(
                f'<rect class="bar" data-item="{escape(item)}" data-policy="{escape(policy)}"'
                f' data-mean="{m:.6g}" x="{x:.1f}" y="{y_of(m):.1f}" width="{bar_w * 0.9:.1f}"'
                f' height="{y_of(1) - y_of(m):.1f}" fill="{color}">'
                f"<title>{escape(labels.get(policy, policy))} {escape(item)}: {m:.2f}"
                + (f" ± {float(r['se']):.2f}" if r.get("se") is not None else "")
                + f" (n={int(r['n'])})</title></rect>"
            )
            if r.get("se") is not None:
                s = float(r["se"])
                cx = x + bar_w * 0.45
                out.append(
                    f'<line x1="{cx:.1f}" x2="{cx:.1f}" y1="{y_of(min(7, m + s)):.1f}"'
                    f' y2="{y_of(max(1, m - s)):.1f}" stroke="#000"/>'
                )
    for pi, policy in enumerate(policies):
        out.append(
            f'<rect x="{left + pi * 120}" y="4" width="10" height="10" fill="{colors[policy]}"/>'
            f'<text x="{left + pi * 120 + 14}" y="13" font-size="11">'
            f"{escape(labels.get(policy, policy))}</text>"
        )
    out.append("</svg>")
    return Markup("".join(out))
