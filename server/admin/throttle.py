"""The admin throttles: failed logins and failed bearer tokens, counted per client address in a
store every worker process shares, so `--workers N` gives an address 5 tries, not 5 x N.

The rule (moving window): the 5th failure within 60 s locks the address out for 60 s from that
failure, not merely until the oldest failure ages out; only failures count, and the lockout is
tested before the secret. Two stores, one rule:

- DatabaseThrottle (the default): two small tables (`auth_failures`, `auth_lockouts`) in the
  study's database; a failure is one short write transaction.
- LimitsThrottle: the `limits` library's moving windows on the storage of a URI
  (APP_RATE_LIMIT_STORAGE, e.g. `redis://host:6379`, which needs the `redis` package);
  `memory://` keeps them in the process (tests).

Within a process, login attempts are checked one at a time (`serial`), so a burst of parallel
guesses cannot all pass the check before the first failure is counted.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol, cast

from limits import RateLimitItemPerMinute
from limits.errors import ConfigurationError
from limits.storage import MemoryStorage, Storage, storage_from_string
from limits.strategies import MovingWindowRateLimiter
from sqlalchemy import Engine, delete, func, insert, select
from sqlalchemy.dialects import postgresql, sqlite

from server.db.engine import BEGIN_IMMEDIATE
from server.db.models import AuthFailure, AuthLockout

FAILURES = 5  # per address within WINDOW_S
WINDOW_S = 60.0
LOCKOUT_S = 60.0


class Throttle(Protocol):
    """Failures per client address; `scope` keeps logins and tokens apart."""

    serial: threading.Lock

    def allowed(self, address: str) -> bool: ...

    def failed(self, address: str) -> None: ...

    def retry_after(self, address: str) -> int: ...

    def reset(self) -> None: ...


class DatabaseThrottle:
    """The rule on two tables of the study's database (shared by every worker)."""

    def __init__(self, engine: Engine, scope: str, failures: int = FAILURES) -> None:
        # SQLite: the write lock at BEGIN, so a failure's read-then-write never has to upgrade.
        self.engine = engine.execution_options(**{BEGIN_IMMEDIATE: True})
        self.scope = scope
        self.failures = failures
        self.serial = threading.Lock()

    def _locked_until(self, address: str) -> float | None:
        with self.engine.connect() as conn:
            until = conn.scalar(
                select(AuthLockout.until).where(
                    AuthLockout.scope == self.scope, AuthLockout.address == address
                )
            )
        return float(until) if until is not None else None

    def allowed(self, address: str) -> bool:
        until = self._locked_until(address)
        return until is None or until <= time.time()

    def failed(self, address: str) -> None:
        now = time.time()
        with self.engine.begin() as conn:
            conn.execute(insert(AuthFailure).values(scope=self.scope, address=address, at=now))
            conn.execute(delete(AuthFailure).where(AuthFailure.at <= now - WINDOW_S))
            conn.execute(delete(AuthLockout).where(AuthLockout.until <= now))
            recent = conn.scalar(
                select(func.count()).where(
                    AuthFailure.scope == self.scope,
                    AuthFailure.address == address,
                    AuthFailure.at > now - WINDOW_S,
                )
            )
            if recent is not None and recent >= self.failures:
                module = postgresql if conn.dialect.name == "postgresql" else sqlite
                lock = module.insert(AuthLockout.__table__).values(
                    scope=self.scope, address=address, until=now + LOCKOUT_S
                )
                conn.execute(
                    lock.on_conflict_do_update(
                        index_elements=["scope", "address"], set_={"until": lock.excluded.until}
                    )
                )

    def retry_after(self, address: str) -> int:
        until = self._locked_until(address)
        return max(1, math.ceil((until or 0.0) - time.time()))

    def reset(self) -> None:
        """Forget every failure and lockout of this scope (tests; an operator's unlock)."""
        with self.engine.begin() as conn:
            conn.execute(delete(AuthFailure).where(AuthFailure.scope == self.scope))
            conn.execute(delete(AuthLockout).where(AuthLockout.scope == self.scope))


class LimitsThrottle:
    """The rule on `limits` moving windows: in memory by default (one process), or on the storage
    of a URI that every worker reaches (Redis)."""

    def __init__(
        self, failures: int = FAILURES, *, storage_uri: str = "", scope: str = "admin-login"
    ) -> None:
        self.storage = cast(
            Storage, storage_from_string(storage_uri) if storage_uri else MemoryStorage()
        )
        self.limiter = MovingWindowRateLimiter(self.storage)
        self.item = RateLimitItemPerMinute(failures)
        self.lockout = RateLimitItemPerMinute(1)
        self.scope = scope
        self.serial = threading.Lock()

    def allowed(self, address: str) -> bool:
        return bool(self.limiter.test(self.lockout, f"{self.scope}-lockout", address))

    def failed(self, address: str) -> None:
        self.limiter.hit(self.item, self.scope, address)
        if not self.limiter.test(self.item, self.scope, address):
            self.limiter.hit(self.lockout, f"{self.scope}-lockout", address)

    def retry_after(self, address: str) -> int:
        stats = self.limiter.get_window_stats(self.lockout, f"{self.scope}-lockout", address)
        return max(1, int(stats.reset_time - time.time() + 0.999))

    def reset(self) -> None:
        self.storage.reset()


# The name the in-process throttle had before the shared stores.
LoginThrottle = LimitsThrottle


def make_throttles(engine: Engine, storage_uri: str) -> tuple[Throttle, Throttle]:
    """(logins, bearer tokens) on the configured store; a bad URI is refused (ValueError)."""
    if not storage_uri:
        return DatabaseThrottle(engine, "login"), DatabaseThrottle(engine, "token")
    try:
        return (
            LimitsThrottle(storage_uri=storage_uri, scope="admin-login"),
            LimitsThrottle(storage_uri=storage_uri, scope="admin-token"),
        )
    except (ConfigurationError, ValueError) as exc:
        raise ValueError(f"APP_RATE_LIMIT_STORAGE: {exc}") from None
