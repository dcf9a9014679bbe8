"""The robots' colours and markers are checked at config load (issue 10 item 5): each robot
colour has >= 3:1 contrast with the floor and the goal, and each robot has its own marker."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.study.config import ConfigError, contrast_ratio, load_config
from tests.participant.conftest import SHORT


def load(tmp_path: Path, text: str) -> None:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    load_config(path)


def test_contrast_ratio_is_wcag_2() -> None:
    assert contrast_ratio("#000000", "#ffffff") == pytest.approx(21.0)
    assert contrast_ratio("#ffffff", "#ffffff") == pytest.approx(1.0)
    assert contrast_ratio("#767676", "#ffffff") == pytest.approx(4.54, abs=0.01)  # WCAG's example


def test_a_pale_robot_is_refused_naming_colour_and_ratio(tmp_path: Path) -> None:
    text = SHORT.read_text(encoding="utf-8").replace('orange = "#D55E00"', 'orange = "#ff7f0e"')
    with pytest.raises(ConfigError) as info:
        load(tmp_path, text)
    message = str(info.value)
    assert "[study.colors.orange]" in message and "#ff7f0e" in message
    assert "2.38:1" in message and "floor_color" in message and "3:1" in message


def test_a_goal_too_close_to_a_robot_is_refused(tmp_path: Path) -> None:
    # The goal painted in the green robot's own colour.
    text = SHORT.read_text(encoding="utf-8").replace(
        "[study]\n", '[study]\ngoal_color = "#009E73"\n', 1
    )
    with pytest.raises(ConfigError) as info:
        load(tmp_path, text)
    assert "goal_color" in str(info.value)


def test_two_robots_with_one_marker_are_refused(tmp_path: Path) -> None:
    text = SHORT.read_text(encoding="utf-8").replace('orange = "▲"', 'orange = "●"')
    with pytest.raises(ConfigError) as info:
        load(tmp_path, text)
    assert "[study.markers]" in str(info.value) and "own marker" in str(info.value)


def test_the_shipped_configs_pass_and_every_robot_has_a_marker() -> None:
    for name in ("short.toml", "paper.toml"):
        study = load_config(SHORT.parent / name).config.study
        markers = study.robot_markers
        robots = [*study.robot_colors, study.practice.robot_color]
        assert len({markers[c] for c in robots}) == len(robots)
