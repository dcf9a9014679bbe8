"""Settings from the environment (prefix APP_): database, study config, admin secrets."""

from __future__ import annotations

import logging
import os
import secrets
from pathlib import Path

from pydantic import SecretStr, model_validator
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


class Settings(BaseSettings):
    """One place for every deployment setting; tests build their own instance on a temp dir."""

    model_config = SettingsConfigDict(env_prefix="APP_", frozen=True, extra="ignore")

    data_dir: Path = ROOT / "data"
    database_url: str = ""  # empty -> sqlite:///<data_dir>/predictability.sqlite3
    study_config: Path = ROOT / "study_configs" / "paper.toml"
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
        return self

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
