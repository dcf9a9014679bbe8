"""Layout parsing: paper cell names and every LayoutError, each naming the problem and the cell."""

from __future__ import annotations

import pytest

from solver import LayoutError, parse_grid
from solver.grid import cell_name, column_index, column_letters, parse_cell_name

from ._paper import grid

GOOD = """\
#####
#S..#
#.#.#
#..G#
#####"""


def test_m1_names_as_the_paper():
    g = grid("M1")
    assert (g.width, g.height) == (11, 12)
    assert g.start == "C1" and g.goals == ["J10"]
    assert g.rows[0] == "###########" and g.rows[10] == "##S########"
    assert g.cell_name(2, 1) == "C1"
    assert "C1" in g.open_cells and "A0" not in g.open_cells
    assert g.kind == "maze" and g.name == "M1"


def test_column_letters_roundtrip():
    assert [column_letters(i) for i in (0, 25, 26, 27, 51, 52, 701, 702)] == [
        "A",
        "Z",
        "AA",
        "AB",
        "AZ",
        "BA",
        "ZZ",
        "AAA",
    ]
    for i in range(800):
        assert column_index(column_letters(i)) == i
    assert parse_cell_name("AB12") == (27, 12)
    assert cell_name(27, 12) == "AB12"


def test_a_good_layout():
    g = parse_grid(GOOD)
    assert g.start == "B3" and g.goals == ["D1"]
    assert sorted(g.open_cells) == sorted(["B3", "C3", "D3", "B2", "D2", "B1", "C1", "D1"])


@pytest.mark.parametrize(
    "text,kwargs,message",
    [
        (GOOD.replace("#.#.#", "#.x.#"), {}, "line 3, cell C2: unknown character 'x'"),
        (GOOD.replace("#.#.#", "#.#.##"), {}, "line 3: ragged rows"),
        (GOOD.replace("S", "."), {}, "missing start"),
        (GOOD.replace("#S..#", "#S.S#"), {}, "cell D3: duplicate start"),
        (GOOD.replace("G", "."), {}, "no goal"),
        (GOOD.replace("#..G#", "#.#G#").replace("#.#.#", "#.###"), {}, "cell D1: goal unreachable"),
        (GOOD.replace("S", "."), {"start": "C2"}, "line 3, cell C2: start inside a wall"),
        (GOOD.replace("S", "."), {"start": "Q9"}, "start cell Q9: outside"),
        (GOOD.replace("#S..#", ".S..#"), {}, "line 2, cell A3: open border"),
        (GOOD.replace("#####\n#S", "##.##\n#S", 1), {}, "line 1, cell C4: open border"),
        (GOOD, {"kind": "firefighter"}, "line 4, cell D1: unknown character 'G'"),
        (
            "######\n#S..G#\n##.###\n#.####\n######",
            {},
            "line 4, cell B1: open cell unreachable from the start B3",
        ),
        ("", {}, "empty layout"),
    ],
)
def test_layout_errors_name_problem_and_cell(text, kwargs, message):
    with pytest.raises(LayoutError) as info:
        parse_grid(text, **kwargs)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_start_override_replaces_the_mark():
    g = parse_grid(GOOD, start="D3")
    assert g.start == "D3"


def test_error_names_the_grid():
    with pytest.raises(LayoutError, match=r"^M9: line 3, cell C2"):
        parse_grid(GOOD.replace("#.#.#", "#.x.#"), name="M9")


def test_firefighter_needs_fire_and_water():
    ff = GOOD.replace("G", "F")
    with pytest.raises(LayoutError, match="no water source"):
        parse_grid(ff, kind="firefighter")
    g = parse_grid(ff.replace("#S..#", "#SW.#"), kind="firefighter")
    assert g.goals == ["D1"] and g.waters == ["C3"] and g.fires == ["D1"]
    with pytest.raises(LayoutError, match="unknown grid kind"):
        parse_grid(GOOD, kind="chess")


def test_cells_behind_a_goal_are_unreachable():
    """The agent stops on entering a terminal: what lies only behind it is a pocket too."""
    with pytest.raises(LayoutError, match="line 2, cell E1: open cell unreachable"):
        parse_grid("######\n#S.G.#\n######")
