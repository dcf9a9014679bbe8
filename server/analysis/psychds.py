"""The export bundle as a Psych-DS dataset (https://psych-ds.github.io, schema 1.5.0): the names of
its files and its dataset_description.json, shared by the writer (server/admin/export.py) and the
reader (server/analysis/bundle.py).

What the specification requires, and how the bundle meets it:
- `dataset_description.json` at the root: JSON-LD with `@context` https://schema.org/, `@type`
  Dataset, `name`, `description` and `variableMeasured`, which must list every column of every
  data file and nothing else (CSV_COLUMN_MISSING_FROM_METADATA, VARIABLE_MISSING_FROM_CSV_COLUMNS).
- a `data/` directory with the tabular files, named by keywords, each `key-value` with a key of
  lowercase letters and a value of letters and digits only, joined by `_`, ending in `_data.csv`
  (regex `([a-z]+-[a-zA-Z0-9]+)(_[a-z]+-[a-zA-Z0-9]+)*_data\\.csv`). We use the official keywords
  `study` (the config id without its non-alphanumerics: paper-v1 -> paperv1) and `description`
  (the table): `data/study-paperv1_description-predictions_data.csv`.
- everything else lives where the specification expects it or is listed in `.psychds-ignore`:
  the codebook in `documentation/`, the study configs in `materials/`, the server's analysis in
  `results/`, how to rerun it in `analysis/`, the JSON copies in `json/`, plus `manifest.json` and
  `SHA256SUMS` at the root.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from server.analysis.codebook import CODEBOOK

SCHEMA_VERSION = "1.5.0"
DATA_FILE_RE = re.compile(r"([a-z]+-[a-zA-Z0-9]+)(_[a-z]+-[a-zA-Z0-9]+)*_data\.csv")
OFFICIAL_KEYWORDS = frozenset(
    {"study", "site", "subject", "session", "task", "condition", "trial", "stimulus", "description"}
)
# Tables of a study's data, in the order the bundle writes them.
DATA_TABLES: tuple[str, ...] = (
    "sessions",
    "trajectories",
    "predictions",
    "questionnaires",
    "final",
    "events",
    "exclusions",
)
CODEBOOK_FILE = "documentation/codebook.csv"
IGNORED = ("json/", "manifest.json", "SHA256SUMS")


def study_slug(config_id: str, content_hash: str, taken: Iterable[str] = ()) -> str:
    """A keyword value for the study: its config id's letters and digits; if another study of the
    bundle already has that value, the first 8 hex digits of its content hash are appended."""
    slug = re.sub(r"[^A-Za-z0-9]", "", config_id) or "study"
    return slug + content_hash[:8] if slug in set(taken) else slug


def data_file(slug: str, table: str) -> str:
    return f"data/study-{slug}_description-{table}_data.csv"


def json_file(slug: str, table: str) -> str:
    return f"json/study-{slug}_description-{table}.json"


def config_file(config_id: str, content_hash: str) -> str:
    return f"materials/study_configs/{config_id}-{content_hash[:12]}.toml"


def variable_measured(tables: Sequence[str] = DATA_TABLES) -> list[dict[str, Any]]:
    """schema.org PropertyValue per column name of the data files, from the codebook. A name used
    by several tables gets one entry; its description says what it means in each."""
    meanings: dict[str, list[tuple[str, str, str, str]]] = {}
    for table in tables:
        for column, (typ, unit, meaning) in CODEBOOK[table].items():
            meanings.setdefault(column, []).append((table, typ, unit, meaning))
    out = []
    for column, uses in meanings.items():
        distinct = {(m, u) for _, _, u, m in uses}
        if len(distinct) == 1:
            description = uses[0][3]
        else:
            description = "; ".join(f"{t}: {m}" for t, _, _, m in uses)
        where = ", ".join(t for t, *_ in uses)
        entry: dict[str, Any] = {
            "@type": "PropertyValue",
            "name": column,
            "description": f"{description} (type {uses[0][1]}; in {where})",
        }
        units = {u for _, _, u, _ in uses if u}
        if len(units) == 1:
            entry["unitText"] = units.pop()
        out.append(entry)
    return out


def dataset_description(
    *,
    title: str,
    studies: Sequence[Mapping[str, str]],
    created_at: str,
    solver_version: str,
) -> dict[str, Any]:
    """The bundle's dataset_description.json (the metadata Psych-DS requires, and some it
    recommends that we know)."""
    ids = ", ".join(f"{s['config_id']} (sha256 {s['content_hash'][:12]})" for s in studies)
    return {
        "@context": "https://schema.org/",
        "@type": "Dataset",
        "name": title,
        "description": (
            "Prediction study data exported by predictability-lab: participants watched a robot "
            "move through grid mazes and pressed an arrow key to predict each next move; the "
            'robot followed MDP and observer-aware MDP policies ("Predictable behaviors"). '
            f"Studies: {ids}. One row per response in the predictions file; the codebook "
            f"({CODEBOOK_FILE}) and variableMeasured define every column; the study configs "
            "(materials/) hold the protocol and the mazes; `python -m server.analysis BUNDLE.zip "
            "--json` recomputes results/analysis.json from these files."
        ),
        "schemaVersion": f"Psych-DS {SCHEMA_VERSION}",
        "dateCreated": created_at,
        "keywords": ["human-robot interaction", "predictability", "MDP", "prediction task"],
        "version": solver_version,
        "variableMeasured": variable_measured(),
    }


def readme(title: str, files: Sequence[str]) -> str:
    listing = "\n".join(f"- `{f}`" for f in files)
    return (
        f"# {title}\n\n"
        "A Psych-DS dataset exported by predictability-lab. `dataset_description.json` is the\n"
        f"metadata, `{CODEBOOK_FILE}` the codebook (type, unit and meaning of every column).\n"
        "Each file of `data/` is one table of one study; `json/` holds the same tables as JSON\n"
        "(text cells verbatim; the CSV files prefix a cell that a spreadsheet would run as a\n"
        "formula with an apostrophe). `manifest.json` and `SHA256SUMS` give row counts and a\n"
        "SHA-256 per file.\n\n"
        "Rerun the analysis offline:\n\n"
        "    python -m server.analysis THIS_BUNDLE.zip --json\n\n"
        f"Files:\n\n{listing}\n"
    )


ANALYSIS_README = """# Analysis

`results/analysis.json` is the server's analysis at the time of the export, with the study
config's [analysis] defaults. The same pipeline runs offline on this bundle, with no server and
no database (predictability-lab installed):

    python -m server.analysis BUNDLE.zip --json          # prints the analysis
    python -m server.analysis BUNDLE.zip --out DIR       # also every figure (SVG) and table (CSV)

See docs/analysis.md in predictability-lab ("The same analysis offline") for loading these files
with pandas.
"""
