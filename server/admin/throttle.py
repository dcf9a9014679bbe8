"""The login throttle: failed admin logins counted per client address (`limits`, moving windows)."""

from __future__ import annotations

from datetime import UTC, datetime

from limits import RateLimitItemPerMinute
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter

LOGIN_FAILURES = 5  # per address per 60 s


class LoginThrottle:
    """Failed logins per client address (in memory, per process): the 5th failure within 60 s
    locks the address out for 60 s from that failure, not merely until the oldest failure ages
    out."""

    def __init__(self, failures: int = LOGIN_FAILURES) -> None:
        self.storage = MemoryStorage()
        self.limiter = MovingWindowRateLimiter(self.storage)
        self.item = RateLimitItemPerMinute(failures)
        self.lockout = RateLimitItemPerMinute(1)

    def allowed(self, address: str) -> bool:
        return bool(self.limiter.test(self.lockout, "admin-lockout", address))

    def failed(self, address: str) -> None:
        self.limiter.hit(self.item, "admin-login", address)
        if not self.limiter.test(self.item, "admin-login", address):
            self.limiter.hit(self.lockout, "admin-lockout", address)

    def retry_after(self, address: str) -> int:
        stats = self.limiter.get_window_stats(self.lockout, "admin-lockout", address)
        now = datetime.now(UTC).timestamp()
        return max(1, int(stats.reset_time - now + 0.999))
