"""The exclusion rules' [analysis] keys are validated at startup and become the defaults."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.analysis.options import AnalysisQuery, config_analysis, options_from_config
from server.settings import ROOT
from server.study.config import ConfigError, load_config

SHORT = (ROOT / "study_configs" / "short.toml").read_text(encoding="utf-8")


def with_analysis(tmp_path: Path, table: str) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(SHORT + "\n[analysis]\n" + table + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("reflex_share = 2.0", "analysis.reflex_share"),
        ("hidden_share = -0.1", "analysis.hidden_share"),
        ("reflex_ms = 0", "analysis.reflex_ms"),
        ('reflex_rule = "yes"', "analysis.reflex_rule"),
        ('questionnaire_rules = ["bots"]', "analysis.questionnaire_rules[0]"),
        ("reflex_limit = 1", "analysis.reflex_limit"),
    ],
)
def test_bad_rule_settings_stop_the_start(tmp_path: Path, line: str, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(with_analysis(tmp_path, line))
    assert err.value.key == key, str(err.value)


def test_config_defaults_and_query_overrides(tmp_path: Path) -> None:
    table = "reflex_ms = 200\nreflex_share = 0.3\nhidden_rule = false\noutlier_sd = 0"
    loaded = load_config(with_analysis(tmp_path, table))
    options = options_from_config(loaded.config.analysis)
    assert (options.reflex_ms, options.reflex_share, options.hidden_rule) == (200.0, 0.3, False)
    assert options.outlier_sd is None and options.manual_rule is True
    assert options.include_pilot is False
    over = options_from_config(
        loaded.config.analysis, AnalysisQuery(hidden=True, reflex_share=0.9, include="pilot")
    )
    assert (over.hidden_rule, over.reflex_share, over.include_pilot) == (True, 0.9, True)
    assert over.reflex_ms == 200.0
    # Another study's stored text: its own table, or the defaults if it does not parse.
    assert config_analysis(loaded.text).reflex_ms == 200.0
    assert config_analysis("not toml [").reflex_ms == 150.0
