"""The study files of APP_STUDY_CONFIG: one `.toml` file, or a folder of them (each a study,
registered at startup); which of them is the default study served at / (APP_DEFAULT_STUDY, else
the first file by name)."""

from __future__ import annotations

from pathlib import Path

from server.study.config import ConfigError, LoadedConfig, load_config


def config_files(path: Path) -> list[Path]:
    """The file itself, or a folder's `*.toml` files sorted by name."""
    if not path.is_dir():
        return [path]
    files = sorted(p for p in path.glob("*.toml") if p.is_file())
    if not files:
        raise ConfigError(path, "", "the folder holds no .toml study config")
    return files


def load_study_files(
    path: Path, default_study: str = ""
) -> tuple[LoadedConfig, list[LoadedConfig]]:
    """(the default study, the other files' studies), each validated; a study.id given twice or
    a default that names none of them is refused."""
    loaded = [load_config(f) for f in config_files(path)]
    seen: dict[str, Path] = {}
    for lc in loaded:
        if lc.config_id in seen:
            raise ConfigError(
                lc.path,
                "study.id",
                f"{lc.config_id!r} is also the study.id of {seen[lc.config_id]}",
            )
        seen[lc.config_id] = lc.path
    if not default_study:
        return loaded[0], loaded[1:]
    for lc in loaded:
        if lc.config_id == default_study:
            return lc, [other for other in loaded if other is not lc]
    ids = ", ".join(sorted(seen))
    raise ConfigError(
        path, "", f"APP_DEFAULT_STUDY = {default_study!r} is none of its studies ({ids})"
    )
