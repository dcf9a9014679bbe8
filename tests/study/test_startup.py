"""Startup: config validation errors name file and key, versions, pragmas, settings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from server.app import create_app
from server.db.engine import make_engine, sqlite_pragmas
from server.db.models import Participant, Study
from server.settings import Settings
from server.study.config import ConfigError, load_config
from tests.participant.conftest import SHORT, config_text, seven_maze_config


def _settings(tmp_path: Path, config: str, **kw: Any) -> Settings:
    path = tmp_path / "study.toml"
    path.write_text(config, encoding="utf-8")
    return Settings(data_dir=tmp_path / "data", study_config=path, debug=True, **kw)


@pytest.mark.parametrize(
    ("change", "key", "words"),
    [
        ({"policies": '["mdp_s", "greedy", "pred_action"]'}, "study.policies", "greedy"),
        ({"test_mazes": '["S2", "S9"]'}, "study.test_mazes", "S9"),
        ({"fixed_positions": "{ S2 = 3 }"}, "study.fixed_positions", "outside 1..2"),
        ({"fixed_positions": "{ S7 = 1 }"}, "study.fixed_positions", "S7"),
        ({"robot_colors": '["blue", "blue", "green"]'}, "study.robot_colors", "distinct"),
        (
            {"policy_orders": '[["mdp_s", "mdp_s", "mdp_b"]]'},
            "study.policy_orders[0]",
            "permutation",
        ),
        ({"move_delay_ms": "-5"}, "study.move_delay_ms", "greater than or equal"),
        ({"order_balance": '"sometimes"'}, "study.order_balance", "all"),
        ({"bias_sampling": '"clever"'}, "study.bias_sampling", "uniform"),
        ({"surprise_me": "true"}, "study.surprise_me", "Extra inputs"),
        ({"completion_redirect": '"ftp://x/{code}"'}, "study.completion_redirect", "http"),
    ],
)
def test_invalid_config_stops_create_app(
    tmp_path: Path, change: dict[str, str], key: str, words: str
) -> None:
    settings = _settings(tmp_path, config_text(**change))
    with pytest.raises(ConfigError) as info:
        create_app(settings)
    message = str(info.value)
    assert message.startswith(str(settings.study_config)), message
    assert f"[{key}]" in message and words in message, message


def test_invalid_layouts_and_tables(tmp_path: Path) -> None:
    cases = [
        (SHORT.read_text().replace("#S..G#", "#S..X#"), "mazes.S2"),
        (
            SHORT.read_text().replace(
                'orders = ["urdl", "rudl", "drul", "lurd"]', 'orders = ["uurd"]'
            ),
            "mdp_b.orders",
        ),
        (
            SHORT.read_text().replace('"strongly agree"]', '"strongly agree", "extra"]'),
            "study.questionnaire.likert_labels",
        ),
        (SHORT.read_text().replace("[solver]\n", "[solver]\nturbo = true\n"), "solver.turbo"),
        (
            SHORT.read_text().replace("[study.texts]\n", "[study.texts]\nfooter_html = 1\n"),
            "study.texts.footer_html",
        ),
        ("[study\nid = 1", ""),
    ]
    for text, key in cases:
        path = tmp_path / "bad.toml"
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError) as info:
            load_config(path)
        assert str(path) in str(info.value)
        assert f"[{key}]" in str(info.value) if key else "TOML" in str(info.value), str(info.value)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_paper_shape_config_loads(tmp_path: Path) -> None:
    path = tmp_path / "seven.toml"
    path.write_text(seven_maze_config(), encoding="utf-8")
    loaded = load_config(path)
    assert loaded.config.study.fixed_positions == {"M6": 4}
    assert len(loaded.config.study.orders) == 6
    assert loaded.bias_orders == ("urdl", "rudl", "drul", "lurd")


def test_changed_config_with_participants_needs_a_new_version(
    tmp_path: Path, database_url: str
) -> None:
    from fastapi.testclient import TestClient

    settings = _settings(tmp_path, config_text(), database_url=database_url)
    with TestClient(create_app(settings)) as c:
        assert c.get("/", params={"participant": "v1-person"}).status_code == 200
        assert c.post("/api/consent", json={}).status_code == 200
        runtime = c.app.state.services.runtime  # type: ignore[attr-defined]
        assert runtime.config_id == "short-v1" and len(runtime.content_hash) == 64
    # the same file again: the same studies row
    with TestClient(create_app(settings)) as c:
        assert c.app.state.services.runtime.study_id == runtime.study_id  # type: ignore[attr-defined]
    edited = _settings(tmp_path, config_text(move_delay_ms="250"), database_url=database_url)
    with pytest.raises(Exception, match="bump its version"):
        with TestClient(create_app(edited)):
            pass
    bumped = _settings(
        tmp_path, config_text(move_delay_ms="250", id='"short-v2"'), database_url=database_url
    )
    with TestClient(create_app(bumped)) as c:
        engine = c.app.state.services.engine  # type: ignore[attr-defined]
        with c.app.state.services.sessionmaker() as db:  # type: ignore[attr-defined]
            studies = {s.config_id: s for s in db.scalars(select(Study))}
            assert set(studies) == {"short-v1", "short-v2"}
            assert studies["short-v1"].config_text == config_text()
            n = db.scalars(
                select(Participant).where(Participant.study_id == studies["short-v1"].id)
            ).all()
            assert len(n) == 1
        assert engine is not None


def test_sqlite_pragmas(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}", busy_timeout_ms=7000)
    assert sqlite_pragmas(engine) == {
        "journal_mode": "wal",
        "synchronous": 2,
        "foreign_keys": 1,
        "busy_timeout": 7000,
    }
    engine.dispose()


def test_settings_secret_key_and_placeholders(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("APP_SECRET_KEY", raising=False)
    a = Settings(data_dir=tmp_path)
    b = Settings(data_dir=tmp_path)
    assert a.secret_key is not None and b.secret_key is not None
    assert a.secret_key.get_secret_value() == b.secret_key.get_secret_value()
    assert len(a.secret_key.get_secret_value()) >= 32
    assert (tmp_path / "secret_key").stat().st_mode & 0o077 == 0
    assert a.database_url == f"sqlite:///{tmp_path / 'predictability.sqlite3'}"
    with pytest.raises(ValueError, match="APP_ADMIN_PASSWORD is a placeholder"):
        Settings(data_dir=tmp_path, admin_password="changeme")
    with pytest.raises(ValueError, match="APP_SECRET_KEY"):
        Settings(data_dir=tmp_path, secret_key="secret")
    assert Settings(data_dir=tmp_path, admin_password="changeme", debug=True).debug
    monkeypatch.setenv("APP_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("APP_STUDY_CONFIG", str(SHORT))
    env = Settings(data_dir=tmp_path)
    assert env.database_url == "postgresql+psycopg://u@h/db" and env.study_config == SHORT


def test_paper_config_has_the_papers_protocol() -> None:
    from server.settings import ROOT

    loaded = load_config(ROOT / "study_configs" / "paper.toml")
    study = loaded.config.study
    assert study.policies == ["mdp_s", "mdp_b", "pred_action"] and len(study.orders) == 6
    assert study.test_mazes == [f"M{i}" for i in range(1, 8)] and study.fixed_positions == {"M6": 4}
    assert len(loaded.bias_orders) == 4 and study.practice.policy == "random"
    assert study.feedback is False and len(study.robot_colors) == 3
    assert study.questionnaire.likert_labels[0] == "strongly disagree"
    assert study.questionnaire.likert_labels[-1] == "strongly agree"
    texts = {i.name: i.text for i in study.questionnaire.items}
    assert texts["anticipation"] == "This robot was easy to anticipate."
    assert "behaviour changes with each robot color" in study.texts.instructions_html
