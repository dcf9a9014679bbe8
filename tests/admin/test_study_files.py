"""APP_STUDY_CONFIG as a folder of study files and APP_DEFAULT_STUDY (docs/studies.md "Where
studies come from"): every file registered and served at /s/{slug}/, the default one at /; a
folder that is empty, a study.id given twice, or a default that names none refused at start."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.study.config import ConfigError
from tests.admin.conftest import BEARER, SHORT, make_settings, new_client
from tests.admin.test_studies_api import variant


def study_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "studies"
    folder.mkdir()
    shutil.copy(SHORT, folder / "a-short.toml")
    (folder / "b-second.toml").write_text(
        variant("short-b-v1", title="The folder's second"), encoding="utf-8"
    )
    (folder / "notes.txt").write_text("not a study", encoding="utf-8")
    return folder


def title_at(c: TestClient, base: str) -> str:
    page = c.get(f"{base}/", params={"participant": f"p-{base.replace('/', '_') or 'root'}"})
    assert page.status_code == 200, page.text
    assert c.post(f"{base}/api/consent", json={}).status_code == 200
    title: str = c.get(f"{base}/api/session").json()["protocol"]["title"]
    return title


def test_every_file_of_the_folder_is_a_study(tmp_path: Path, database_url: str) -> None:
    folder = study_folder(tmp_path)
    app = create_app(make_settings(tmp_path, folder, database_url=database_url))
    with TestClient(app) as admin:
        listed = admin.get("/api/admin/studies", headers=BEARER).json()["studies"]
        assert {(s["slug"], s["status"], s["source"]) for s in listed} == {
            ("short-v1", "open", "file"),
            ("short-b-v1", "open", "file"),
        }
        c = new_client(app)
        assert title_at(c, "") == "Predict the robot (short test)"  # the first file by name
        assert title_at(c, "/s/short-b-v1") == "The folder's second"


def test_the_default_study_named(tmp_path: Path, database_url: str) -> None:
    folder = study_folder(tmp_path)
    settings = make_settings(tmp_path, folder, database_url=database_url)
    app = create_app(settings.model_copy(update={"default_study": "short-b-v1"}))
    with TestClient(app):
        c = new_client(app)
        assert title_at(c, "") == "The folder's second"
        assert title_at(c, "/s/short-v1") == "Predict the robot (short test)"


def test_a_folder_that_cannot_be_served_stops_the_start(tmp_path: Path) -> None:
    folder = study_folder(tmp_path)
    settings = make_settings(tmp_path, folder)
    with pytest.raises(ConfigError, match=r"APP_DEFAULT_STUDY = 'nope' is none of its studies"):
        create_app(settings.model_copy(update={"default_study": "nope"}))
    shutil.copy(SHORT, folder / "c-again.toml")
    with pytest.raises(ConfigError) as info:
        create_app(settings)
    assert str(info.value).startswith(f"{folder / 'c-again.toml'}: [study.id] 'short-v1' is also")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match="the folder holds no .toml study config"):
        create_app(make_settings(tmp_path, empty))


def test_a_file_taken_out_of_the_folder_is_still_served_and_named_at_start(
    tmp_path: Path, database_url: str, caplog: pytest.LogCaptureFixture
) -> None:
    folder = study_folder(tmp_path)
    with TestClient(create_app(make_settings(tmp_path, folder, database_url=database_url))):
        pass
    (folder / "b-second.toml").unlink()
    app = create_app(make_settings(tmp_path, folder, database_url=database_url))
    with caplog.at_level("WARNING", logger="server.app"), TestClient(app):
        # Links already sent keep working: the study is served from its stored text ...
        assert title_at(new_client(app), "/s/short-b-v1") == "The folder's second"
    # ... and every start says so, naming it and how to stop it.
    warned = [r.getMessage() for r in caplog.records if "no longer names" in r.getMessage()]
    assert len(warned) == 1 and warned[0].startswith("study short-b-v1 came from a file"), warned
    assert "still open" in warned[0] and "close it on /admin/studies" in warned[0]
