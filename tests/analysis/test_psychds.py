"""The export bundle is a Psych-DS dataset: the specification's required fields and file naming,
checked on a real bundle. The rules are those of the Psych-DS schema 1.5.0
(schema_model/versions/1.5.0/rules/: files/common/core.yaml, files/tabular_data/data.yaml,
compiled_metadata.yaml, errors.yaml), restated here."""

from __future__ import annotations

import csv
import io
import json
import re
import zipfile
from pathlib import Path

# rules/files/tabular_data/data.yaml `fileRegex`, and objects/common_principles.yaml keywords.
DATA_FILE = re.compile(r"([a-z]+-[a-zA-Z0-9]+)(_[a-z]+-[a-zA-Z0-9]+)*_data\.csv")
KEYWORDS = {"study", "site", "subject", "session", "task", "condition", "trial", "stimulus",
            "description"}  # fmt: skip
REQUIRED = ("name", "description", "variableMeasured")  # compiled_metadata.yaml, "required"


def test_bundle_is_a_psych_ds_dataset(bundle: Path) -> None:
    zf = zipfile.ZipFile(bundle)
    names = zf.namelist()
    # dataset_description.json at the root (MISSING_DATASET_DESCRIPTION), valid JSON-LD of type
    # Dataset with the schema.org context (INCORRECT_DATASET_TYPE) and the required fields.
    description = json.loads(zf.read("dataset_description.json").decode("utf-8"))
    assert description["@context"].rstrip("/") == "https://schema.org"
    assert description["@type"] in ("Dataset", "https://schema.org/Dataset")
    for key in REQUIRED:
        assert description.get(key), key
    assert isinstance(description["name"], str) and isinstance(description["description"], str)
    # Data files: under data/ (MISSING_DATA_DIRECTORY), CSV, keyword names ending in _data.csv.
    data = [n for n in names if n.startswith("data/") and not n.endswith("/")]
    assert data, "no data file"
    columns: set[str] = set()
    for name in data:
        base = name.rsplit("/", 1)[-1]
        assert DATA_FILE.fullmatch(base), name  # FILENAME_KEYWORD_FORMATTING_ERROR
        keys = [kw.split("-", 1)[0] for kw in base.removesuffix("_data.csv").split("_")]
        assert set(keys) <= KEYWORDS, name  # FILENAME_UNOFFICIAL_KEYWORD_WARNING
        assert not name.endswith(".json"), f"{name} would be read as a sidecar"
        rows = list(csv.reader(io.StringIO(zf.read(name).decode("utf-8"), newline="")))
        header = rows[0]
        assert header and len(set(header)) == len(header), name  # CSV_HEADER_REPEATED
        assert all(len(r) == len(header) for r in rows[1:]), name  # CSV_HEADER_LENGTH_MISMATCH
        assert "row_id" not in header
        columns |= set(header)
    # variableMeasured lists every column of every data file and nothing else
    # (CSV_COLUMN_MISSING_FROM_METADATA, VARIABLE_MISSING_FROM_CSV_COLUMNS).
    measured = description["variableMeasured"]
    assert all(v["@type"] == "PropertyValue" and v["description"] for v in measured)
    assert {v["name"] for v in measured} == columns
    assert "rt_ms" in columns and any(v.get("unitText", "").startswith("ms") for v in measured)
    # The files Psych-DS does not cover are listed in .psychds-ignore (FILE_NOT_CHECKED).
    ignored = zf.read(".psychds-ignore").decode().split()
    core = ("dataset_description.json", "README.md", ".psychds-ignore")
    dirs = ("data/", "documentation/", "materials/", "results/", "analysis/")
    for name in names:
        if name in core or name.startswith(dirs):
            continue
        assert any(name == i or (i.endswith("/") and name.startswith(i)) for i in ignored), name


def test_study_slug_is_a_keyword_value() -> None:
    from server.analysis.psychds import data_file, study_slug

    assert study_slug("paper-v1", "ab" * 32) == "paperv1"
    assert study_slug("paper.v1", "cd" * 32, taken=["paperv1"]) == "paperv1cdcdcdcd"
    assert study_slug("---", "ef" * 32) == "study"
    name = data_file(study_slug("paper-v1", "ab" * 32), "predictions")
    assert name == "data/study-paperv1_description-predictions_data.csv"
    assert DATA_FILE.fullmatch(name.removeprefix("data/"))
