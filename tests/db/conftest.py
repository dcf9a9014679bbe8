"""The participant harness (an app on a fresh database, both backends) for the writer's tests."""

from tests.participant.conftest import harness, make_harness  # noqa: F401
