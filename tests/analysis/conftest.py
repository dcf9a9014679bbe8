"""The admin test fixtures (an app on a temporary SQLite database, a client), reused here."""

from tests.admin.conftest import admin_app, client, live_app  # noqa: F401
