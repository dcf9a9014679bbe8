"""[conditions.NAME], study.conditions, designs and the task's grids in the study config: what
loads, and every refusal as `file: [table] key: message`, ill-defined conditions at startup."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ROOT, Settings
from server.study.config import ConfigError, load_config
from server.study.runtime import build_runtime, solve_all
from tests.study.texts import FIREFIGHTER, ORIENTED, seven, short

SOFT = '[conditions.soft]\npolicy = "pred_action"\nsoftmax_tau = 0.5\nlabel = "Soft observer"\n'
MIXED = '[conditions.mixed]\npolicy = "pred_action"\nmix_lambda = 0.5\n'
BIASED = '[conditions.biased]\npolicy = "mdp_b"\norders = ["urdl", "lurd"]\n'


def _load(tmp_path: Path, text: str) -> object:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return load_config(path)


def _refused(tmp_path: Path, text: str) -> str:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ["), message
    return message


def test_named_conditions_load_with_labels_orders_and_runtime_keys(tmp_path: Path) -> None:
    loaded = _load(tmp_path, short(["mdp_s", "soft", "biased"], SOFT + BIASED))
    assert [c.name for c in loaded.conditions] == ["mdp_s", "soft", "biased"]  # type: ignore[attr-defined]
    assert [c.label for c in loaded.conditions] == ["MDP-s", "Soft observer", "biased"]  # type: ignore[attr-defined]
    assert loaded.condition_orders == {"biased": ("urdl", "lurd")}  # type: ignore[attr-defined]
    runtime = build_runtime(loaded, solve_all(loaded), 1)  # type: ignore[arg-type]
    assert runtime.policy_keys("biased") == ("biased:urdl", "biased:lurd")
    assert runtime.policy_keys("soft") == ("soft",)
    assert {k for m, k in runtime.solutions if m == "S1"} == {
        "mdp_s", "soft", "biased:urdl", "biased:lurd"
    }  # fmt: skip
    assert runtime.labels == {"mdp_s": "MDP-s", "soft": "Soft observer", "biased": "biased"}
    # the softmax observer's pOAMDP is a solution of its own, built with tau = 0.5
    soft = runtime.solutions[("S1", "soft")]
    assert soft.policy == "pred_action" and soft is not runtime.solutions[("S1", "mdp_s")]
    assert len(runtime.policy_orders) == 6  # within: every order of three conditions


def test_paper_config_keeps_its_conditions_and_orders() -> None:
    loaded = load_config(ROOT / "study_configs" / "paper.toml")
    assert [c.name for c in loaded.conditions] == ["mdp_s", "mdp_b", "pred_action"]
    assert [c.label for c in loaded.conditions] == ["MDP-s", "MDP-b", "pOAMDP"]
    assert loaded.condition_orders == {"mdp_b": ("urdl", "rudl", "drul", "lurd")}
    assert loaded.kind == "maze" and loaded.config.study.design == "within"
    assert loaded.config.study.orders[0] == ("mdp_s", "mdp_b", "pred_action")


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        (
            short(["soft"], '[conditions.soft]\npolicy = "mdp_s"\nsoftmax_tau = 0.5\n'),
            "conditions.soft",
            "softmax_tau: does not apply to mdp_s",
        ),
        (
            short(["m"], '[conditions.m]\npolicy = "pred_action"\nmix_lambda = 1.5\n'),
            "conditions.m",
            "mix_lambda: must be a number in [0, 1]",
        ),
        (
            short(["m"], '[conditions.m]\npolicy = "pred_state"\nmix_lambda = -0.1\n'),
            "conditions.m",
            "mix_lambda",
        ),
        (short(["mdp_s", "nosuch"]), "study.conditions", "unknown condition 'nosuch'"),
        (short(["mdp_s", "mdp_s"]), "study.conditions", "each condition once"),
        (
            short(["a" * 31], f'[conditions.{"a" * 31}]\npolicy = "mdp_s"\n'),
            "study.conditions",
            "longer than 30 characters",
        ),
        (
            short(["mdp_s"], policies='["mdp_s"]'),
            "study.conditions",
            "conditions or policies",
        ),
        (short(["mdp_s", "pred_action"], design='"mixed"'), "study.groups", "at least 2 groups"),
        (
            short(["mdp_s", "pred_action"], design='"mixed"', groups='[["mdp_s"], ["mdp_b"]]'),
            "study.groups[1]",
            "'mdp_b' is not one of conditions",
        ),
        (
            short(
                ["mdp_s", "mdp_b", "pred_action"], design='"mixed"', groups='[["mdp_s"], ["mdp_b"]]'
            ),  # fmt: skip
            "study.groups",
            "'pred_action' is in no group",
        ),
        (
            short(
                ["mdp_s", "mdp_b"],
                design='"mixed"',
                groups='[["mdp_s", "mdp_b"], ["mdp_b", "mdp_s"]]',
            ),
            "study.groups[1]",
            "already a group",
        ),
        (
            short(["mdp_s", "pred_action"], blocks="2"),
            "study.blocks",
            'only for design = "between"',
        ),
        (
            short(
                ["mdp_s", "pred_action"],
                design='"between"',
                policy_orders='[["mdp_s", "pred_action"]]',
            ),  # fmt: skip
            "study.policy_orders",
            'only for design = "within"',
        ),
        (
            short(["mdp_s", "mdp_b", "pred_action", "random"], robot_colors='["blue", "green"]'),
            "study.robot_colors",
            "4 distinct colors needed",
        ),
        (short(["mdp_s"], maze_order='"latin!"'), "study.maze_order", "shuffle"),
        (short(["mdp_s"], maze_order='"fixed"'), "study.fixed_positions", 'maze_order = "fixed"'),
        (
            short(["mdp_s"]).replace('{ name = "logic"', '{ name = "block"'),
            "study.questionnaire.items",
            "'block' is a field of the request",
        ),
        (
            short(["mdp_s"]).replace('{ name = "logic"', '{ name = "Logic"'),
            "study.questionnaire.items[1].name",
            "pattern",
        ),
        (
            short(["mdp_s"]).replace('{ name = "logic"', '{ name = "surprise"'),
            "study.questionnaire.items",
            "'surprise' is listed twice",
        ),
    ],
)
def test_invalid_conditions_and_designs(tmp_path: Path, text: str, key: str, words: str) -> None:
    message = _refused(tmp_path, text)
    assert f"[{key}]" in message and words in message, message


def test_one_task_per_study_and_its_practice(tmp_path: Path) -> None:
    ff = FIREFIGHTER.read_text(encoding="utf-8")
    mixed_kinds = ff.replace('test_mazes = ["F1", "F2", "F3"]', 'test_mazes = ["F1", "M1"]') + (
        "\n[mazes.M1]\nlayout = '''\n#####\n#S.G#\n#####\n'''\n"
    )
    message = _refused(tmp_path, mixed_kinds)
    assert "[study.test_mazes]" in message and "firefighter and maze" in message, message
    # a practice that names a maze table in an oriented study teaches another task
    oriented = ORIENTED.read_text(encoding="utf-8")
    practice = _drop_practice_layout(oriented).replace('maze = "P1"', 'maze = "MP"')
    maze_table = "\n[mazes.MP]\nlayout = '''\n#####\n#S.G#\n#####\n'''\n"
    message = _refused(tmp_path, practice + maze_table)
    assert "[study.practice.maze]" in message and "maze grid" in message, message
    # an mdp_b condition whose orderings are all u r d l cannot run the oriented robot
    message = _refused(
        tmp_path,
        oriented.replace('conditions = ["mdp_s", "mdp_b", "pred_action"]', 'conditions = ["b"]')
        + '\n[conditions.b]\npolicy = "mdp_b"\norders = ["urdl"]\n',
    )
    assert "[conditions.b]" in message and "orders: none is a permutation of f l r" in message


def _drop_practice_layout(text: str) -> str:
    """The practice table without its own layout (it then names a grid table)."""
    head, _, rest = text.partition("[study.practice]")
    body, _, tail = rest.partition("[study.texts]")
    lines, skipping = [], False
    for line in body.splitlines(keepends=True):
        if line.startswith("layout = '''"):
            skipping = True
            continue
        if skipping:
            skipping = line.strip() != "'''"
            continue
        lines.append(line)
    return head + "[study.practice]" + "".join(lines) + "[study.texts]" + tail


def test_the_example_tasks_load() -> None:
    ff = load_config(FIREFIGHTER)
    assert ff.kind == "firefighter" and list(ff.grids) == ["F1", "F2", "F3", "FP"]
    assert ff.solve_options["gamma"] == 0.99
    oriented = load_config(ORIENTED)
    assert oriented.kind == "oriented" and oriented.grids["M1"].start_heading == "N"
    assert oriented.condition_orders == {"mdp_b": ("flr", "lrf", "rfl")}
    assert oriented.grids["P1"].kind == "oriented"


def _settings(tmp_path: Path, text: str) -> Settings:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return Settings(data_dir=tmp_path / "data", study_config=path, debug=True)


def test_an_ill_defined_condition_stops_the_start(tmp_path: Path) -> None:
    """A hot softmax observer makes pred_state ill-defined on the corridor mazes (docs/solver.md):
    the start stops with the condition's table, the maze and the options."""
    hot = '[conditions.hot]\npolicy = "pred_state"\nsoftmax_tau = 1.0\n'
    settings = _settings(tmp_path, short(["mdp_s", "hot"], hot))
    app = create_app(settings)  # the file itself is valid: the solve is the startup's
    with pytest.raises(ConfigError) as info, TestClient(app):
        pass
    message = str(info.value)
    assert message.startswith(f"{settings.study_config}: [conditions.hot] policy: pred_state is")
    assert "ill-defined on maze S1" in message and "softmax_tau = 1" in message, message
    # the same observer mixed with the task's reward is well defined: the study starts
    mixed = '[conditions.hot]\npolicy = "pred_state"\nsoftmax_tau = 1.0\nmix_lambda = 0.5\n'
    with TestClient(create_app(_settings(tmp_path, short(["mdp_s", "hot"], mixed)))) as client:
        assert client.get("/", params={"participant": "p1"}).status_code == 200


def test_a_bare_ill_defined_condition_names_the_study_list(tmp_path: Path) -> None:
    text = short(["mdp_s", "pred_state"]).replace("[solver]\n", "[solver]\nsoftmax_tau = 1.0\n")
    loaded = _load(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        solve_all(loaded)  # type: ignore[arg-type]
    assert "[study.conditions] pred_state: pred_state is ill-defined on maze S1" in str(info.value)


def test_seven_maze_latin_study_loads(tmp_path: Path) -> None:
    loaded = _load(tmp_path, seven(["mdp_s", "pred_action"], maze_order='"latin"'))
    assert loaded.config.study.maze_order == "latin"  # type: ignore[attr-defined]
