"""The analysis options: the study config's [analysis] defaults, overridden by the analysis
page's query parameters (or the offline command's --option KEY=VALUE)."""

from __future__ import annotations

import tomllib
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, ValidationError

from server.analysis.paper import AnalysisOptions
from server.study.config import AnalysisSection

Include = Literal["pilot"]


class AnalysisQuery(BaseModel):
    """The analysis page's and analysis.json's query parameters; each given one overrides the
    study config's [analysis] default (docs/analysis.md)."""

    exclude_first: bool | None = None
    outlier_sd: Annotated[float | None, Field(ge=0, le=100)] = None  # 0 = the RT rule off
    reflex: bool | None = None
    reflex_ms: Annotated[float | None, Field(gt=0, le=10_000)] = None
    reflex_share: Annotated[float | None, Field(ge=0, le=1)] = None
    hidden: bool | None = None
    hidden_share: Annotated[float | None, Field(ge=0, le=1)] = None
    manual: bool | None = None
    include: Include | None = None  # "pilot": pilot sessions too
    mixed_models: bool | None = None


def options_from_config(
    defaults: AnalysisSection, query: AnalysisQuery | None = None
) -> AnalysisOptions:
    """Query parameters over a config's [analysis] table (validated at startup)."""
    q = query or AnalysisQuery()

    def pick(value: Any, default: Any) -> Any:
        return default if value is None else value

    k = float(pick(q.outlier_sd, defaults.outlier_sd))
    return AnalysisOptions(
        exclude_first_step=pick(q.exclude_first, defaults.exclude_first_step),
        outlier_sd=None if k <= 0 else k,
        reflex_rule=pick(q.reflex, defaults.reflex_rule),
        reflex_ms=float(pick(q.reflex_ms, defaults.reflex_ms)),
        reflex_share=float(pick(q.reflex_share, defaults.reflex_share)),
        hidden_rule=pick(q.hidden, defaults.hidden_rule),
        hidden_share=float(pick(q.hidden_share, defaults.hidden_share)),
        manual_rule=pick(q.manual, defaults.manual_rule),
        questionnaire_rules=tuple(defaults.questionnaire_rules),
        include_pilot=q.include == "pilot",
        mixed_models=pick(q.mixed_models, defaults.mixed_models),
        bootstrap_seed=defaults.bootstrap_seed,
    )


def config_analysis(config_text: str) -> AnalysisSection:
    """The [analysis] table of a stored study config (another study's defaults, for the
    exports' exclusion flags); the defaults when the text does not parse."""
    try:
        return AnalysisSection.model_validate(tomllib.loads(config_text).get("analysis", {}))
    except (tomllib.TOMLDecodeError, ValidationError, AttributeError):
        return AnalysisSection()
