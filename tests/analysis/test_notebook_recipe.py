"""The pandas recipe of docs/analysis.md ("In a notebook, with pandas") runs on a real bundle and
gives Table 1's #Err.h and time/step."""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import pytest

from server.settings import ROOT


def recipe() -> str:
    text = (ROOT / "docs" / "analysis.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    found = [b for b in blocks if "import pandas" in b]
    assert len(found) == 1, "docs/analysis.md should hold one pandas recipe"
    return found[0]


def test_pandas_recipe_matches_table1(bundle: Path) -> None:
    pytest.importorskip("pandas")
    scope: dict[str, object] = {}
    exec(recipe().replace('"bundle.zip"', repr(str(bundle))), scope)  # noqa: S102
    err_h = scope["table1_err_h"]
    rt = scope["rt"].mean()  # type: ignore[attr-defined]
    analysis = json.loads(zipfile.ZipFile(bundle).read("results/analysis.json"))
    checked = 0
    for row in analysis["table1"]:
        if row["maze"] == "⊕" or row["n"] == 0:
            continue
        key = (row["policy"], row["maze"])
        assert err_h.loc[key, "mean"] == pytest.approx(row["err_h"]), key  # type: ignore[attr-defined]
        assert rt.loc[key] == pytest.approx(row["rt_ms"]), key
        checked += 1
    assert checked == 6
