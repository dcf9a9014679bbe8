"""The analysis cache: a finished analysis kept until the data or the options change.

The statistics' mixed models take tens of seconds at a few hundred participants; the analysis
page, analysis.json and the downloads ask for the same result again and again between two data
changes. The key is (study row, options, data fingerprint: admin/store.py data_fingerprint), so a
new prediction, a completion, a withdrawal or an exclusion makes the next request compute anew.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any


class AnalysisCache:
    """A small LRU of finished analyses (each a JSON-ready dict, shared read-only)."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._entries: OrderedDict[Hashable, dict[str, Any]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get_or_compute(
        self, key: Hashable, compute: Callable[[], dict[str, Any]]
    ) -> dict[str, Any]:
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                self.hits += 1
                return self._entries[key]
        result = compute()  # outside the lock: two first requests may both compute; both correct
        with self._lock:
            self.misses += 1
            self._entries[key] = result
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return result
