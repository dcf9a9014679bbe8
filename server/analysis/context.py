"""What an extra section of the analysis (statistics, observer models) reads beside the rows."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from server.analysis.paper import AnalysisOptions, ModelProvider


@dataclass(frozen=True)
class ExtrasContext:
    """What an extra section may read beside the included-rows table."""

    model: ModelProvider | None  # the solved study (StudyRuntime: .solutions, .grids, ...)
    options: AnalysisOptions
    mazes: tuple[str, ...]
    policies: tuple[str, ...]
    result: Mapping[str, Any]  # the paper's part of the analysis, already computed
    starts: Mapping[str, str]  # each maze's start cell (the first, uncounted, response)
    labels: Mapping[str, str] = field(default_factory=dict)  # condition -> label shown
    design: str = "within"  # within | between | mixed (the study config's [study] design)
    groups: tuple[tuple[str, ...], ...] = ()  # mixed: the groups of conditions
