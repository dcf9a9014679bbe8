"""Settings from the environment (prefix APP_): database, study config, admin secrets, and what
the server trusts of its network (proxies, header bounds; docs/operations.md, Threat model)."""

from __future__ import annotations

import ipaddress
import logging
import os
import secrets
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
"""The repository root: templates/, static/ and study_configs/ are found from here."""

# Values people paste from examples; refused outside debug so a deployment never runs on them.
PLACEHOLDER_SECRETS = frozenset(
    {
        "",
        "changeme",
        "change-me",
        "change_me",
        "changethis",
        "secret",
        "password",
        "admin",
        "test",
        "xxx",
        "todo",
        "placeholder",
        "default",
    }
)


# Below these lengths a secret can be guessed online (outside debug, startup refuses it).
MIN_TOKEN_LENGTH = 32
MIN_PASSWORD_LENGTH = 12


class Settings(BaseSettings):
    """One place for every deployment setting; tests build their own instance on a temp dir."""

    model_config = SettingsConfigDict(env_prefix="APP_", frozen=True, extra="ignore")

    data_dir: Path = ROOT / "data"
    database_url: str = ""  # empty -> sqlite:///<data_dir>/predictability.sqlite3
    study_config: Path = ROOT / "study_configs" / "paper.toml"  # a .toml file or a folder of them
    default_study: str = ""  # the study.id served at / (a folder's first file when empty)
    admin_password: SecretStr | None = None
    admin_token: SecretStr | None = None
    secret_key: SecretStr | None = None  # unset -> generated once, kept in <data_dir>/secret_key
    debug: bool = False
    sqlite_busy_timeout_ms: int = 10_000
    # Entries (GET /, and consents that create a session) per client address, in `limits`'
    # notation ("30/minute"); a pilot link's lifetime (docs/study.md "Entry", "Pilot runs").
    entry_rate: str = "30/minute"
    pilot_link_days: float = 7.0
    templates_dir: Path = ROOT / "templates"
    static_dir: Path = ROOT / "static"
    # Addresses (or networks) whose X-Forwarded-For / X-Forwarded-Proto are believed, e.g.
    # "127.0.0.1,::1" for an nginx on the same machine; empty: nobody's (the socket's peer is the
    # client).
    trusted_proxies: str = ""
    # A `limits` storage URI ("redis://host:6379") for the admin throttles; empty: the database.
    rate_limit_storage: str = ""
    # A request's line and headers together, in bytes: over it, 431 and the connection closed.
    max_header_bytes: Annotated[int, Field(ge=1024, le=1024 * 1024)] = 16 * 1024
    # From a connection's first byte (or a request's) to the end of its headers, in seconds.
    header_timeout_s: Annotated[float, Field(gt=0, le=600)] = 10.0
    # An idle keep-alive connection is closed after this many seconds (uvicorn's own).
    keep_alive_timeout_s: Annotated[int, Field(ge=1, le=600)] = 5

    @model_validator(mode="after")
    def _fill_and_check(self) -> Settings:
        if not self.database_url:
            object.__setattr__(
                self, "database_url", f"sqlite:///{self.data_dir / 'predictability.sqlite3'}"
            )
        if self.secret_key is None:
            object.__setattr__(self, "secret_key", SecretStr(_stored_secret(self.data_dir)))
        if not self.debug:
            for name in ("admin_password", "admin_token", "secret_key"):
                value: SecretStr | None = getattr(self, name)
                if (
                    value is not None
                    and value.get_secret_value().strip().lower() in PLACEHOLDER_SECRETS
                ):
                    raise ValueError(
                        f"APP_{name.upper()} is a placeholder value; set a real secret "
                        "(or APP_DEBUG=1 for local development)"
                    )
            for name, minimum in (
                ("admin_token", MIN_TOKEN_LENGTH),
                ("admin_password", MIN_PASSWORD_LENGTH),
            ):
                value = getattr(self, name)
                if value is not None and len(value.get_secret_value()) < minimum:
                    raise ValueError(
                        f"APP_{name.upper()} is shorter than {minimum} characters; use a longer "
                        "one, e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))' "
                        "(or APP_DEBUG=1 for local development)"
                    )
        self.trusted_proxy_list  # noqa: B018 - refuses a malformed entry now, not per request
        return self

    @property
    def trusted_proxy_list(self) -> list[str]:
        """APP_TRUSTED_PROXIES as a list of addresses and networks; a malformed entry is refused."""
        entries = [e.strip() for e in self.trusted_proxies.split(",") if e.strip()]
        for entry in entries:
            try:
                ipaddress.ip_network(entry, strict=False)
            except ValueError:
                raise ValueError(
                    f"APP_TRUSTED_PROXIES: {entry!r} is not an IP address or network"
                ) from None
        return entries

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")


def _stored_secret(data_dir: Path) -> str:
    """The generated secret key kept on disk (mode 0600), created on first use."""
    path = data_dir / "secret_key"
    if path.exists():
        return path.read_text(encoding="utf-8").strip()
    data_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_urlsafe(48)
    # O_EXCL: two processes starting at once must agree on one key, not overwrite each other's.
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return path.read_text(encoding="utf-8").strip()
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(key + "\n")
    log.info("generated a new secret key in %s", path)
    return key
