"""The offline analysis of an export bundle equals the server's analysis.json for the same data."""

from __future__ import annotations

import csv
import io
import json
import zipfile
from pathlib import Path
from typing import Any

from server.analysis.__main__ import main
from tests.admin.conftest import BEARER


def strip(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "generated_at"}


def offline(path: Path, capsys, *args: str) -> dict[str, Any]:  # noqa: ANN001
    assert main([str(path), "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_offline_equals_server(client, bundle: Path, capsys, tmp_path: Path) -> None:  # noqa: ANN001
    server = client.get("/api/admin/analysis.json", headers=BEARER).json()
    local = offline(bundle, capsys)
    assert local["participants"]["excluded"][0]["rule"] == "manual"
    assert local["participants"]["included"] == 3
    assert strip(local) == strip(server)
    # The same with other options, and from the unzipped folder.
    folder = tmp_path / "unzipped"
    zipfile.ZipFile(bundle).extractall(folder)
    params = {"outlier_sd": "0.5", "manual": "false", "exclude_first": "false"}
    server2 = client.get("/api/admin/analysis.json", headers=BEARER, params=params).json()
    local2 = offline(folder, capsys, *(f"--option={k}={v}" for k, v in params.items()))
    assert strip(local2) == strip(server2)
    assert strip(local2) != strip(local)
    # The server's own analysis travels in the bundle, and agrees too.
    shipped = json.loads(zipfile.ZipFile(bundle).read("results/analysis.json"))
    assert strip(shipped) == strip(server)


def test_out_writes_every_table_and_figure(bundle: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "out"
    assert main([str(bundle), "--out", str(out)]) == 0
    result = json.loads((out / "analysis.json").read_text())
    svgs = sorted((out / "figures").glob("*.svg"))
    # 3 policies x 2 mazes x 4 kinds of heatmap + the questionnaire chart
    assert len(svgs) == 3 * 2 * 4 + 1
    for svg in svgs:
        assert svg.read_text().startswith("<svg")
    table1 = list(csv.DictReader(io.StringIO((out / "tables" / "table1.csv").read_text())))
    assert len(table1) == len(result["table1"]) == 3 * 3
    assert {r["policy"] for r in table1} == {"mdp_s", "mdp_b", "pred_action"}
    for name in ("exclusions", "exclusion_rules", "questionnaire", "heatmap_cells"):
        assert (out / "tables" / f"{name}.csv").exists(), name


def test_bad_bundle_and_options(tmp_path: Path, bundle: Path, capsys) -> None:  # noqa: ANN001
    assert main([str(tmp_path / "missing.zip"), "--json"]) == 1
    assert "no such bundle" in capsys.readouterr().err
    assert main([str(bundle), "--json", "--option", "reflex_share=2"]) == 2
    assert main([str(bundle)]) == 2
    assert main([str(bundle), "--json", "--study", "nope"]) == 1
    assert "matches 0 studies" in capsys.readouterr().err
