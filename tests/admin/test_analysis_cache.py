"""The analysis cache: one computation per (options, data); a new response or an exclusion makes
the next request compute anew."""

from __future__ import annotations

import time
import uuid

from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.admin.cache import AnalysisCache
from tests.admin.conftest import BEARER, new_client


def test_lru_keeps_the_newest_entries() -> None:
    cache = AnalysisCache(size=2)
    calls: list[str] = []

    def compute(name: str) -> dict[str, str]:
        calls.append(name)
        return {"name": name}

    assert cache.get_or_compute("a", lambda: compute("a")) == {"name": "a"}
    assert cache.get_or_compute("a", lambda: compute("a")) == {"name": "a"}
    cache.get_or_compute("b", lambda: compute("b"))
    cache.get_or_compute("c", lambda: compute("c"))  # evicts "a", the least recently used
    cache.get_or_compute("a", lambda: compute("a"))
    assert calls == ["a", "b", "c", "a"] and (cache.hits, cache.misses) == (1, 4)


def _predict(app: FastAPI) -> None:
    c = new_client(app)
    assert c.get("/", params={"participant": f"cache-{uuid.uuid4().hex[:8]}"}).status_code == 200
    assert c.post("/api/consent", json={}).status_code == 200
    trial = next(t for t in c.get("/api/session").json()["trials"] if t["phase"] == "test")
    body = {
        "client_id": str(uuid.uuid4()),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": 0,
        "key": "up",
        "rt_ms": 400.0,
        "onset_ts": 1000.0,
        "key_ts": 1400.0,
        "time_origin": time.time() * 1000,
    }
    assert c.post("/api/predictions", json=body).status_code == 200


def test_analysis_json_is_computed_once_per_data(client: TestClient, admin_app: FastAPI) -> None:
    cache = admin_app.state.services.analysis_cache
    first = client.get("/api/admin/analysis.json", headers=BEARER)
    again = client.get("/api/admin/analysis.json", headers=BEARER)
    assert first.status_code == again.status_code == 200
    assert first.json() == again.json() and (cache.hits, cache.misses) == (1, 1)
    other = client.get("/api/admin/analysis.json?exclude_first=false", headers=BEARER)
    assert other.json()["options"]["exclude_first_step"] is False and cache.misses == 2
    _predict(admin_app)
    client.get("/api/admin/analysis.json", headers=BEARER)
    assert (cache.hits, cache.misses) == (1, 3)  # the new prediction changed the fingerprint
