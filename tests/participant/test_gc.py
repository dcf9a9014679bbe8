"""Garbage-collector pauses: startup objects frozen in a serving process, the prediction cache
kept out of the collector's lists (server/app.py freeze_startup_objects,
server/participant/cache.py)."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
import textwrap
from pathlib import Path

from server.participant.cache import HotPathCache

ROOT = Path(__file__).resolve().parents[2]


def test_cached_mazes_leave_the_collectors_lists() -> None:
    cache = HotPathCache()
    rows = [(10 + i, 1, i, ["A1", "A2", "B2"], ["down", "right"]) for i in range(20)]
    cache.remember("token-hash", 7, "pub", rows)
    # The collector untracks a tuple once its items are untracked: nested ones take two passes.
    gc.collect()
    gc.collect()
    cached = cache.targets["token-hash"]
    assert len(cached.mazes) == 20
    assert not any(gc.is_tracked(maze) for maze in cached.mazes.values())
    assert not gc.is_tracked(cached.mazes)
    target = cache.target("token-hash", 1, 3)
    assert target is not None
    assert (target.session_id, target.session_public_id) == (7, "pub")
    assert target.trajectory == (13, ("A1", "A2", "B2"), ("down", "right"), None)
    assert cache.target("token-hash", 2, 0) is None
    assert cache.target("other", 1, 3) is None


def test_python_m_server_freezes_what_startup_made(tmp_path: Path) -> None:
    """In a child process: the app made as `python -m server` makes it, after its startup."""
    script = textwrap.dedent(
        f"""
        import gc, json, sys
        sys.path.insert(0, {str(ROOT)!r})
        from fastapi.testclient import TestClient
        from server.app import create_app
        from server.settings import Settings
        from tests.participant.conftest import SHORT
        settings = Settings(data_dir={str(tmp_path)!r}, study_config=SHORT, debug=True,
                            admin_password="x" * 20)
        out = {{}}
        for freeze in (False, True):
            before = gc.get_freeze_count()
            with TestClient(create_app(settings, freeze_gc=freeze)):
                out[str(freeze)] = [gc.get_freeze_count() - before, len(gc.get_objects())]
        print(json.dumps(out))
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    frozen_without, _ = out["False"]
    frozen_with, left_tracked = out["True"]
    assert frozen_without == 0
    # Most of what is alive once the app serves is frozen: modules, config, solved policies.
    assert frozen_with > 10 * left_tracked > 0
