"""The analysis's charts as standalone, escaped SVG: the questionnaire (mean ± SE per item and
condition), the paper's per-maze error and RT graphs (mean ± SD per maze and condition), and the
dashboard's completions over time.

Conditions are drawn in neutral greys with a black outline (server/analysis/labels.py), never in
the robots' colours, and named by their one label. Axes carry their units.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from datetime import datetime
from html import escape
from typing import Any

from markupsafe import Markup

from server.analysis.labels import DEFAULT_LABELS, fill_of, label_of

FONT = 'font-family="sans-serif"'
PAPER_ITEMS = ("anticipation", "logic", "surprise")


def nice_ticks(top: float, count: int = 5) -> list[float]:
    """Round tick values from 0 to at least `top` (1, 2 or 5 times a power of ten apart)."""
    if not math.isfinite(top) or top <= 0:
        return [0.0, 1.0]
    raw = top / count
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    n = math.ceil(top / step - 1e-9)
    return [round(i * step, 10) for i in range(n + 1)]


def _fmt(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:g}"


def _legend(conditions: Sequence[str], labels: Mapping[str, str], x: float, y: float) -> str:
    out, cx = [], x
    for name in conditions:
        label = label_of(labels, name)
        out.append(
            f'<g class="legend" data-policy="{escape(name)}">'
            f'<rect x="{cx:.1f}" y="{y}" width="11" height="11" fill="{fill_of(conditions, name)}"'
            f' stroke="#000" stroke-width="0.8"/>'
            f'<text x="{cx + 15:.1f}" y="{y + 10}" font-size="11">{escape(label)}</text></g>'
        )
        cx += 26 + 7 * len(label)
    return "".join(out)


def _frame(w: int, h: int, cls: str, title: str) -> list[str]:
    return [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="chart {cls}" viewBox="0 0 {w} {h}"'
        f' width="{w}" height="{h}" role="img" {FONT}><title>{escape(title)}</title>',
        f'<rect x="0" y="0" width="{w}" height="{h}" fill="#fff"/>',
        f'<text x="0" y="14" font-size="12" font-weight="bold">{escape(title)}</text>',
    ]


def _y_axis(
    ticks: Sequence[float], y_of: Any, left: float, right: float, unit: str, mid: float
) -> str:
    out = []
    for v in ticks:
        out.append(
            f'<line x1="{left}" x2="{right}" y1="{y_of(v):.1f}" y2="{y_of(v):.1f}" stroke="#ddd"/>'
            f'<text x="{left - 5}" y="{y_of(v) + 4:.1f}" font-size="10" text-anchor="end">'
            f"{_fmt(v)}</text>"
        )
    out.append(
        f'<text transform="translate(12 {mid:.1f}) rotate(-90)" font-size="11"'
        f' text-anchor="middle">{escape(unit)}</text>'
    )
    return "".join(out)


def _bar(
    x: float,
    width: float,
    mean: float,
    spread: float | None,
    y_of: Any,
    fill: str,
    attrs: str,
    tip: str,
    low: float,
    high: float,
) -> str:
    top, base = y_of(mean), y_of(low)
    out = (
        f'<rect class="bar" {attrs} x="{x:.1f}" y="{min(top, base):.1f}" width="{width:.1f}"'
        f' height="{abs(base - top):.1f}" fill="{fill}" stroke="#000" stroke-width="0.8">'
        f"<title>{escape(tip)}</title></rect>"
    )
    if spread is not None:
        cx = x + width / 2
        y1, y2 = y_of(min(high, mean + spread)), y_of(max(low, mean - spread))
        out += (
            f'<g class="whisker"><line x1="{cx:.1f}" x2="{cx:.1f}" y1="{y1:.1f}" y2="{y2:.1f}"'
            f' stroke="#000"/><line x1="{cx - 3:.1f}" x2="{cx + 3:.1f}" y1="{y1:.1f}"'
            f' y2="{y1:.1f}" stroke="#000"/><line x1="{cx - 3:.1f}" x2="{cx + 3:.1f}"'
            f' y1="{y2:.1f}" y2="{y2:.1f}" stroke="#000"/></g>'
        )
    return out


def questionnaire_chart(
    summary: Sequence[Mapping[str, Any]],
    items: Sequence[str] | None = None,
    policies: Sequence[str] | None = None,
    labels: Mapping[str, str] | None = None,
) -> Markup:
    """Grouped bars: one group per item, one bar per condition, error bars of ± 1 SE. Items and
    conditions default to the summary's, in order (the study's own questionnaire items)."""
    labels = dict(labels or {})
    items = list(items) if items else list(dict.fromkeys(str(r["item"]) for r in summary))
    items = items or list(PAPER_ITEMS)  # no answers yet and no items given: the paper's
    if policies is None:
        policies = list(labels) or list(dict.fromkeys(str(r["policy"]) for r in summary))
        policies = policies or list(DEFAULT_LABELS)
    w, h, left, bottom, top = 480, 290, 48, 36, 48
    plot_h = h - bottom - top
    group_w = (w - left - 10) / len(items)
    bar_w = group_w / (len(policies) + 1)

    def y_of(v: float) -> float:
        return top + plot_h * (1 - (v - 1) / 6)  # scale 1..7

    out = _frame(w, h, "questionnaire", "Questionnaire: mean rating ± SE")
    out.append(_legend(policies, labels, left, 22))
    out.append(
        _y_axis(range(1, 8), y_of, left, w - 10, "rating (1–7), mean ± SE", top + plot_h / 2)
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
            s = None if r.get("se") is None else float(r["se"])
            tip = f"{label_of(labels, policy)} {item}: {m:.2f}" + (
                f" ± {s:.2f} SE" if s is not None else ""
            )
            out.append(
                _bar(
                    gx + bar_w / 2 + pi * bar_w,
                    bar_w * 0.9,
                    m,
                    s,
                    y_of,
                    fill_of(policies, policy),
                    f'data-item="{escape(item)}" data-policy="{escape(policy)}"'
                    f' data-mean="{m:.6g}"',
                    tip + f" (n={int(r['n'])})",
                    1.0,
                    7.0,
                )
            )
    out.append("</svg>")
    return Markup("".join(out))


MAZE_MEASURES: dict[str, tuple[str, str, str]] = {
    # measure -> (sd key, title, y axis)
    "err_h": ("err_h_sd", "Errors per maze (mean ± SD)", "errors per trajectory"),
    "rt_ms": ("rt_ms_sd", "Response time per maze (mean ± SD)", "time per step (ms)"),
}


def maze_chart(
    table1: Sequence[Mapping[str, Any]],
    measure: str,
    labels: Mapping[str, str] | None = None,
) -> Markup:
    """The paper's per-maze graph of errors ("err_h") or response times ("rt_ms"): one group of
    bars per maze, one bar per condition, whiskers of ± 1 sample SD over participants. The ⊕ row
    is left out: it is a sum over mazes, on another scale."""
    sd_key, title, unit = MAZE_MEASURES[measure]
    labels = dict(labels or {})
    rows = [r for r in table1 if r.get("maze") != "⊕"]
    mazes = list(dict.fromkeys(str(r["maze"]) for r in rows))
    policies = list(labels) or list(dict.fromkeys(str(r["policy"]) for r in rows))
    index = {(str(r["maze"]), str(r["policy"])): r for r in rows}
    peak = max(
        (
            float(r[measure]) + float(r.get(sd_key) or 0.0)
            for r in rows
            if r.get(measure) is not None
        ),
        default=1.0,
    )
    ticks = nice_ticks(peak)
    bar_w = 18.0
    group_w = bar_w * len(policies) + 18
    left, top, bottom = 56, 48, 34
    w = int(left + max(1, len(mazes)) * group_w + 12)
    w = max(w, 360)
    h = 300
    plot_h = h - top - bottom

    def y_of(v: float) -> float:
        return top + plot_h * (1 - v / ticks[-1])

    out = _frame(w, h, f"maze-chart measure-{measure}", title)
    out.append(_legend(policies, labels, left, 22))
    out.append(_y_axis(ticks, y_of, left, w - 10, unit, top + plot_h / 2))
    for mi, maze in enumerate(mazes):
        gx = left + 9 + mi * group_w
        out.append(
            f'<text x="{gx + bar_w * len(policies) / 2:.1f}" y="{h - bottom + 16}"'
            f' font-size="12" text-anchor="middle">{escape(maze)}</text>'
        )
        for pi, policy in enumerate(policies):
            r = index.get((maze, policy))
            if not r or r.get(measure) is None:
                continue
            m = float(r[measure])
            s = None if r.get(sd_key) is None else float(r[sd_key])
            tip = f"{maze} · {label_of(labels, policy)}: {m:.1f}" + (
                f" ± {s:.1f} SD" if s is not None else ""
            )
            out.append(
                _bar(
                    gx + pi * bar_w,
                    bar_w - 2,
                    m,
                    s,
                    y_of,
                    fill_of(policies, policy),
                    f'data-maze="{escape(maze)}" data-policy="{escape(policy)}"'
                    f' data-mean="{m:.6g}" data-sd="{"" if s is None else f"{s:.6g}"}"',
                    tip + f" (n={int(r.get('n') or 0)})",
                    0.0,
                    ticks[-1],
                )
            )
    out.append("</svg>")
    return Markup("".join(out))


def completions_chart(
    completed: Sequence[datetime], start: datetime, now: datetime, target: int | None
) -> Markup:
    """Completed sessions over time (a cumulative step line, UTC), from `start` to `now`, with the
    recruitment target as a dashed line when there is one."""
    w, h, left, right, top, bottom = 380, 130, 34, 10, 22, 24
    plot_w, plot_h = w - left - right, h - top - bottom
    times = sorted(completed)
    span = max((now - start).total_seconds(), 1.0)
    ticks = nice_ticks(max(len(times), target or 0, 1), 3)

    def x_of(t: datetime) -> float:
        return left + plot_w * min(1.0, max(0.0, (t - start).total_seconds() / span))

    def y_of(v: float) -> float:
        return top + plot_h * (1 - v / ticks[-1])

    title = f"Completed sessions: {len(times)}" + (f" of {target}" if target else "")
    out = _frame(w, h, "completions", title)
    for v in ticks:
        out.append(
            f'<line x1="{left}" x2="{w - right}" y1="{y_of(v):.1f}" y2="{y_of(v):.1f}"'
            f' stroke="#e5e5e5"/><text x="{left - 4}" y="{y_of(v) + 3:.1f}" font-size="9"'
            f' text-anchor="end">{_fmt(v)}</text>'
        )
    points: list[tuple[float, float]] = [(left, y_of(0))]
    for i, t in enumerate(times):
        x = x_of(t)
        points += [(x, y_of(i)), (x, y_of(i + 1))]
    points.append((left + plot_w, y_of(len(times))))
    path = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
    out.append(
        f'<polyline class="cumulative" data-count="{len(times)}" points="{path}" fill="none"'
        ' stroke="#333" stroke-width="1.5"/>'
    )
    if target:
        out.append(
            f'<line class="target" data-target="{target}" x1="{left}" x2="{w - right}"'
            f' y1="{y_of(target):.1f}" y2="{y_of(target):.1f}" stroke="#333"'
            ' stroke-dasharray="4 3"/>'
        )
    for t, anchor in ((start, "start"), (now, "end")):
        out.append(
            f'<text x="{x_of(t):.1f}" y="{h - 8}" font-size="9" text-anchor="{anchor}">'
            f"{escape(t.strftime('%Y-%m-%d %H:%M'))} UTC</text>"
        )
    out.append("</svg>")
    return Markup("".join(out))
