"""The shared fixtures themselves: a real PostgreSQL server, isolated databases, Chromium found."""

import os

import pytest
from sqlalchemy import create_engine, text

pytestmark = pytest.mark.postgres


def test_postgres_url_is_a_live_server(postgres_url: str) -> None:
    engine = create_engine(postgres_url)
    with engine.connect() as conn:
        assert conn.execute(text("select current_database()")).scalar() == "pl_test"
    engine.dispose()


def test_each_test_gets_an_empty_database(postgres_db_url: str) -> None:
    engine = create_engine(postgres_db_url)
    with engine.begin() as conn:
        tables = conn.execute(text("select count(*) from pg_tables where schemaname='public'"))
        assert tables.scalar() == 0
        conn.execute(text("create table leftover (x int)"))
    engine.dispose()


def test_and_the_next_one_too(postgres_db_url: str) -> None:
    test_each_test_gets_an_empty_database(postgres_db_url)


@pytest.mark.browser
def test_chromium_found(chromium_path: str) -> None:
    assert os.access(chromium_path, os.X_OK)
