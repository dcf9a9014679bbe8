"""The one error of an unusable study config, shared by its readers (config.py, config_grids.py)."""

from __future__ import annotations

from pathlib import Path


class ConfigError(Exception):
    """An unusable study config: `file: [table] key: message`."""

    def __init__(self, path: Path | str, key: str, message: str) -> None:
        self.path, self.key, self.message = str(path), key, message
        where = f" [{key}]" if key else ""
        super().__init__(f"{path}:{where} {message}")
