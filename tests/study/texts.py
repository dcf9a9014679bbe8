"""Study config texts for the tests of conditions, designs and tasks (built from short.toml and
the example configs in study_configs/)."""

from __future__ import annotations

import re

from server.settings import ROOT
from tests.participant.conftest import config_text, seven_maze_config

FIREFIGHTER = ROOT / "study_configs" / "firefighter.toml"
ORIENTED = ROOT / "study_configs" / "oriented.toml"


def with_conditions(text: str, names: list[str], tables: str = "", **study: str) -> str:
    """`text` with [study] conditions = names instead of its policies, [study] keys replaced or
    added (TOML source), and `tables` ([conditions.X] ...) appended."""
    listed = "[" + ", ".join(f'"{n}"' for n in names) + "]"
    text = re.sub(r"^policies = .*$", f"conditions = {listed}", text, count=1, flags=re.M)
    for key, value in study.items():
        pattern = re.compile(rf"^{key} = .*$", re.M)
        if pattern.search(text):
            text = pattern.sub(lambda _m, k=key, v=value: f"{k} = {v}", text, count=1)
        else:
            text = text.replace("[study]\n", f"[study]\n{key} = {value}\n", 1)
    return text + ("\n" + tables if tables else "")


def short(names: list[str], tables: str = "", **study: str) -> str:
    """short.toml (2 mazes, S2 fixed second) with these conditions."""
    return with_conditions(config_text(), names, tables, **study)


def seven(names: list[str], tables: str = "", **study: str) -> str:
    """The paper's shape (7 small mazes, M6 fixed 4th) with these conditions."""
    return with_conditions(seven_maze_config(), names, tables, **study)


def example(path: object, **study: str) -> str:
    """An example config (study_configs/*.toml) with [study] keys replaced (TOML source)."""
    text = ROOT.joinpath(str(path)).read_text(encoding="utf-8")
    for key, value in study.items():
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
        if not n:
            text = text.replace("[study]\n", f"[study]\n{key} = {value}\n", 1)
    return text
