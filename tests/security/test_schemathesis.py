"""schemathesis over the app's OpenAPI schema, 200 examples per operation: never a 5xx.

The calls carry a live participant cookie and the admin bearer token, so the authenticated code
paths are reached, not only the 401s. The schema is taken from app.openapi(): in production
(debug off) /openapi.json is not served.
"""

from __future__ import annotations

import warnings
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode

from tests.security.conftest import ADMIN_TOKEN, participant

pytestmark = pytest.mark.slow


class Identity:
    """The participant whose cookie the calls carry; replaced when an admin call withdrew it."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.token = ""
        self.renewed = 0

    def cookie(self) -> str:
        if not self.token or self._client().get("/api/session").status_code != 200:
            client = participant(self.app)
            client.post("/api/consent", json={})
            self.token = str(client.cookies.get("pl_session"))
            self.renewed += 1
        return self.token

    def _client(self) -> Any:
        from tests.security.conftest import TestClient

        return TestClient(self.app, cookies={"pl_session": self.token})


@pytest.fixture(scope="module")
def api_schema(app: FastAPI) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loaded = schemathesis.openapi.from_dict(app.openapi())
    loaded.app = app
    return loaded


@pytest.fixture(scope="module")
def identity(app: FastAPI) -> Identity:
    return Identity(app)


EXAMPLES_PER_OPERATION = 200


def test_no_server_error_on_any_operation(api_schema: Any, identity: Identity) -> None:
    """Each operation gets 200 cases, positive and negative (schema-violating) mixed."""
    failures: list[str] = []
    calls: dict[str, int] = {}
    for result in api_schema.get_all_operations():
        operation = result.ok()
        label = f"{operation.method.upper()} {operation.path}"
        strategy = st.one_of(
            operation.as_strategy(GenerationMode.POSITIVE),
            operation.as_strategy(GenerationMode.NEGATIVE),
        )
        calls[label] = 0
        run_operation(label, strategy, identity, calls, failures)
    assert len(calls) >= 15, calls
    # An operation without inputs has one distinct case; every other one must be explored.
    spec = api_schema.raw_schema["paths"]
    no_inputs = {
        f"{method.upper()} {path}"
        for path, methods in spec.items()
        for method, op in methods.items()
        if not op.get("parameters") and not op.get("requestBody")
    }
    thin = {label: n for label, n in calls.items() if n < 50 and label not in no_inputs}
    assert thin == {}, calls
    assert failures == [], "\n".join(failures[:20])


def run_operation(
    label: str, strategy: Any, identity: Identity, calls: dict[str, int], failures: list[str]
) -> None:
    @given(case=strategy)
    @settings(
        max_examples=EXAMPLES_PER_OPERATION,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
        phases=[Phase.explicit, Phase.generate],
    )
    def run(case: Any) -> None:
        headers = {
            "Authorization": f"Bearer {ADMIN_TOKEN}",
            "Cookie": f"pl_session={identity.cookie()}",
        }
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            response = case.call(headers={**(case.headers or {}), **headers})
        calls[label] += 1
        if response.status_code >= 500:
            failures.append(
                f"{label} -> {response.status_code}: body={case.body!r:.300} "
                f"query={case.query!r:.200} response={response.text[:300]}"
            )

    run()
