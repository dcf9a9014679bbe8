"""The dashboard's data-quality flags per session: RT outlier, reflex run, blur count.

Flags only: they inform the researcher; the exclusion rules (exclusions.py) decide who is left
out of the analysis.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from server.analysis.exclusions import rt_outliers
from server.analysis.paper import REFLEX_MS, AnalysisOptions

REFLEX_RUN = 5  # a run of this many consecutive < 150 ms responses is flagged


def longest_reflex_run(rts: Sequence[float], threshold_ms: float = REFLEX_MS) -> int:
    best = run = 0
    for rt in rts:
        run = run + 1 if rt < threshold_ms else 0
        best = max(best, run)
    return best


def quality_flags(
    rts_by_session: Mapping[str, Sequence[tuple[int, int, int, float]]],
    blur_counts: Mapping[str, int],
    options: AnalysisOptions,
) -> dict[str, dict[str, Any]]:
    """Per session: mean RT (counted test steps), outlier flag (paper's rule), longest run of
    < 150 ms responses, blur count. rts are (block, maze_position, step, rt_ms) in order."""
    means: dict[str, float] = {}
    for sid, rows in rts_by_session.items():
        counted = [rt for _, _, step, rt in rows if not (options.exclude_first_step and step == 0)]
        if counted:
            means[sid] = sum(counted) / len(counted)
    _, _, threshold, outliers = rt_outliers(means, options.outlier_sd)
    out = {}
    for sid in set(rts_by_session) | set(blur_counts):
        run = longest_reflex_run([rt for *_, rt in rts_by_session.get(sid, [])])
        blur = int(blur_counts.get(sid, 0))
        flags = []
        if sid in outliers:
            flags.append("rt_outlier")
        if run >= REFLEX_RUN:
            flags.append("reflex_run")
        if blur > 0:
            flags.append("blur")
        out[sid] = {
            "mean_rt_ms": means.get(sid),
            "rt_threshold_ms": threshold,
            "longest_reflex_run": run,
            "blur_count": blur,
            "flags": flags,
        }
    return out
