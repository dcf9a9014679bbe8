"""Read an export bundle (the zip, or the folder it unzips to) back into a Dataset and the solved
study it was collected with: the offline half of `python -m server.analysis`.

CSV cells are parsed by the codebook's types, so every value is the one the server's own
Dataset holds (the exports write numbers with Python's repr, which reads back exactly). A text
cell that the writer defused against spreadsheet formulas ("'=...") gets its apostrophe back off.
"""

from __future__ import annotations

import csv
import io
import json
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.analysis import psychds
from server.analysis.codebook import column_types
from server.analysis.dataset import Dataset, Row
from server.study.config import ConfigError, load_config
from server.study.runtime import StudyRuntime, build_runtime, solve_all

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")
TABLE_FIELDS = {
    "sessions": "sessions",
    "trajectories": "trajectories",
    "predictions": "predictions",
    "questionnaires": "questionnaires",
    "final": "finals",
    "events": "events",
    "exclusions": "exclusions",
}


class BundleError(Exception):
    """An unreadable bundle: what is missing or wrong, and where."""


@dataclass(frozen=True)
class BundleStudy:
    config_id: str
    content_hash: str
    files: dict[str, str]  # table -> member name
    config: str  # member name of its study config


class _Source:
    """A zip file or a directory, read by member name."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.zip = zipfile.ZipFile(path) if path.is_file() else None
        if self.zip is None and not path.is_dir():
            raise BundleError(f"{path}: no such bundle (a .zip file or its unzipped folder)")

    def names(self) -> list[str]:
        if self.zip is not None:
            return self.zip.namelist()
        return [str(p.relative_to(self.path)) for p in self.path.rglob("*") if p.is_file()]

    def read(self, name: str) -> bytes:
        try:
            if self.zip is not None:
                return self.zip.read(name)
            return (self.path / name).read_bytes()
        except (KeyError, OSError) as e:
            raise BundleError(f"{self.path}: {name} is missing") from e


def parse_cell(text: str, typ: str) -> Any:
    """A CSV cell as the value it was exported from."""
    if text == "":
        return None
    if typ == "integer":
        return int(text)
    if typ == "number":
        return float(text)
    if typ == "boolean":
        if text not in ("true", "false"):
            raise ValueError(f"not a boolean: {text!r}")
        return text == "true"
    if typ == "string" and text.startswith("'") and text[1:].startswith(FORMULA_PREFIXES):
        return text[1:]
    return text


def parse_csv(data: bytes, table: str, name: str = "") -> list[Row]:
    types = column_types(table)
    reader = csv.DictReader(io.StringIO(data.decode("utf-8"), newline=""))
    missing = [c for c in types if c not in (reader.fieldnames or [])]
    if missing:
        raise BundleError(f"{name or table}: columns missing: {', '.join(missing)}")
    rows = []
    for i, raw in enumerate(reader, start=2):
        try:
            rows.append({c: parse_cell(raw[c], t) for c, t in types.items()})
        except ValueError as e:
            raise BundleError(f"{name or table}: line {i}: {e}") from e
    return rows


def studies(source: _Source) -> tuple[list[BundleStudy], BundleStudy]:
    """The bundle's studies and the one the server was running when it exported."""
    manifest = json.loads(source.read("manifest.json"))
    listed = [
        BundleStudy(s["config_id"], s["content_hash"], dict(s["files"]), s["config"])
        for s in manifest.get("studies", [])
    ]
    if not listed:
        raise BundleError(f"{source.path}: manifest.json lists no study")
    current = manifest.get("current_study") or {}
    chosen = next(
        (
            s
            for s in listed
            if (s.config_id, s.content_hash)
            == (current.get("config_id"), current.get("content_hash"))
        ),
        listed[0],
    )
    return listed, chosen


def pick_study(listed: list[BundleStudy], default: BundleStudy, wanted: str | None) -> BundleStudy:
    """--study: a config id, or the start of a content hash; default the exporting server's."""
    if not wanted:
        return default
    found = [s for s in listed if wanted in (s.config_id,) or s.content_hash.startswith(wanted)]
    if len(found) != 1:
        known = ", ".join(f"{s.config_id} ({s.content_hash[:12]})" for s in listed)
        raise BundleError(
            f"--study {wanted!r} matches {len(found)} studies; the bundle has: {known}"
        )
    return found[0]


def read_dataset(path: Path | str, study: str | None = None) -> tuple[Dataset, BundleStudy]:
    """The Dataset of one study of the bundle (default: the one the exporting server ran)."""
    source = _Source(Path(path))
    listed, default = studies(source)
    chosen = pick_study(listed, default, study)
    dataset = Dataset(config_text=source.read(chosen.config).decode("utf-8"))
    for table in psychds.DATA_TABLES:
        name = chosen.files[table]
        setattr(dataset, TABLE_FIELDS[table], parse_csv(source.read(name), table, name))
    return dataset, chosen


def solve_study(config_text: str, name: str = "study config") -> StudyRuntime:
    """The bundle's study config solved exactly as the server does at startup."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "study.toml"
        path.write_bytes(config_text.encode("utf-8"))
        try:
            loaded = load_config(path)
        except ConfigError as e:
            raise BundleError(f"{name}: [{e.key}] {e.message}") from e
        return build_runtime(loaded, solve_all(loaded), study_id=0)
