"""The entry rate limit: new arrivals (GET /) and session-creating consents per client address
(`limits`, moving windows, in memory per process), so that a flood of anonymous entries cannot
crowd out the participants already at work (docs/study.md "Entry")."""

from __future__ import annotations

import time

from limits import parse
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter


class EntryLimiter:
    """`rate` in `limits`' notation, e.g. "30/minute"; refused with 429 and Retry-After."""

    def __init__(self, rate: str) -> None:
        self.item = parse(rate)
        self.limiter = MovingWindowRateLimiter(MemoryStorage())

    def allow(self, kind: str, address: str) -> bool:
        """Counts one `kind` ("entry", "consent") from `address`; False once over the rate."""
        return bool(self.limiter.hit(self.item, kind, address))

    def retry_after(self, kind: str, address: str) -> int:
        """Whole seconds until `address` may try `kind` again (at least 1)."""
        stats = self.limiter.get_window_stats(self.item, kind, address)
        return max(1, int(stats.reset_time - time.time() + 0.999))
