"""Layout strings -> Grid: walls, slippery cells, goals, start, named as in the paper ("C3")."""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass

from solver.errors import LayoutError

WALL, NORMAL, SLIPPERY, GOAL, START, FIRE, WATER = "#", ".", "~", "G", "S", "F", "W"
KINDS: tuple[str, ...] = ("maze", "firefighter", "oriented")
_LEGEND = {
    "maze": {WALL, NORMAL, SLIPPERY, GOAL, START},
    "firefighter": {WALL, NORMAL, SLIPPERY, START, FIRE, WATER},
    "oriented": {WALL, NORMAL, SLIPPERY, GOAL, START},
}
# Headings of the oriented robot, clockwise from North (the order of the maze's up right down left)
HEADINGS = "NESW"
# North: a fixed heading that says nothing about the way to the goal (the heading of the shortest
# path's first move would make the first prediction free); overridable per grid (start_heading).
DEFAULT_START_HEADING = "N"
_CELL_RE = re.compile(r"^([A-Z]+)([0-9]+)$")


def column_letters(x: int) -> str:
    """Column index 0.. -> paper letters A..Z, AA, AB.. (bijective base 26)."""
    if x < 0:
        raise ValueError(f"negative column {x}")
    letters = ""
    n = x + 1
    while n:
        n, r = divmod(n - 1, 26)
        letters = chr(ord("A") + r) + letters
    return letters


def column_index(letters: str) -> int:
    """Inverse of column_letters: "A" -> 0, "AA" -> 26."""
    n = 0
    for ch in letters:
        n = n * 26 + (ord(ch) - ord("A") + 1)
    return n - 1


def cell_name(x: int, y: int) -> str:
    """Paper name of column x (0 = left) and row y (0 = BOTTOM): (2, 1) -> "C1"."""
    return f"{column_letters(x)}{y}"


def parse_cell_name(name: str) -> tuple[int, int]:
    """ "C1" -> (2, 1); raises ValueError on a malformed name."""
    m = _CELL_RE.match(name.strip().upper())
    if not m:
        raise ValueError(
            f"malformed cell name {name!r} (expected column letters then row, e.g. C3)"
        )
    return column_index(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class Grid:
    """A validated grid layout.

    rows:   the layout lines, TOP row first (as written)
    width, height: in cells; x = column (0 = left), y = row (0 = bottom), as the paper names cells
    start:  name of the start cell; goals: terminal cells (maze, oriented) or fires (firefighter)
    waters: water sources (firefighter only; empty otherwise)
    start_heading: the oriented robot's heading at the start, one of N E S W ("" for the others)
    """

    rows: tuple[str, ...]
    kind: str
    name: str
    start: str
    goals: list[str]
    waters: list[str]
    width: int
    height: int
    start_heading: str = ""

    def char_at(self, x: int, y: int) -> str:
        """Layout character of cell (x, y); y counts from the bottom."""
        return self.rows[self.height - 1 - y][x]

    def cell_name(self, x: int, y: int) -> str:
        """Paper name of (x, y), e.g. "C3"."""
        return cell_name(x, y)

    def coords(self, name: str) -> tuple[int, int]:
        """(x, y) of a paper cell name; ValueError if outside the grid."""
        x, y = parse_cell_name(name)
        if not (0 <= x < self.width and 0 <= y < self.height):
            raise ValueError(f"cell {name} is outside the {self.width} x {self.height} grid")
        return x, y

    def is_wall(self, x: int, y: int) -> bool:
        """True outside the grid too, so moves can be checked without bounds tests."""
        if not (0 <= x < self.width and 0 <= y < self.height):
            return True
        return self.char_at(x, y) == WALL

    @property
    def open_coords(self) -> list[tuple[int, int]]:
        """Non-wall cells (x, y), in reading order (top row first, left to right)."""
        return [
            (x, y)
            for y in range(self.height - 1, -1, -1)
            for x in range(self.width)
            if self.char_at(x, y) != WALL
        ]

    @property
    def open_cells(self) -> list[str]:
        """Names of the non-wall cells, in reading order."""
        return [cell_name(x, y) for x, y in self.open_coords]

    @property
    def slippery(self) -> list[str]:
        """Names of the slippery cells, in reading order."""
        return [cell_name(x, y) for x, y in self.open_coords if self.char_at(x, y) == SLIPPERY]

    @property
    def fires(self) -> list[str]:
        """Fire cells (firefighter); empty for mazes."""
        return list(self.goals) if self.kind == "firefighter" else []


def _neighbours(x: int, y: int) -> list[tuple[int, int]]:
    return [(x, y + 1), (x + 1, y), (x, y - 1), (x - 1, y)]


def parse_grid(
    text: str,
    *,
    kind: str = "maze",
    start: str | None = None,
    name: str = "",
    start_heading: str | None = None,
) -> Grid:
    """Parse and validate a layout (first line = TOP row); LayoutError names the problem and cell.

    kind:  "maze" (legend # . ~ G S), "firefighter" (# . ~ S F W) or "oriented" (a maze whose
           robot also has a heading, as the paper's Discussion suggests; legend of the maze)
    start: paper cell name overriding the layout's S (M8 has no S mark; the paper config gives B2)
    start_heading: oriented grids only, N E S or W (default N, DEFAULT_START_HEADING)
    """
    if kind not in KINDS:
        raise LayoutError(f"unknown grid kind {kind!r}; expected one of {', '.join(KINDS)}")
    prefix = f"{name}: " if name else ""
    heading = ""
    if kind == "oriented":
        heading = DEFAULT_START_HEADING if start_heading is None else start_heading
        if not (isinstance(heading, str) and len(heading) == 1 and heading in HEADINGS):
            raise LayoutError(f"{prefix}start heading {heading!r}: expected one of N, E, S, W")
    elif start_heading is not None:
        raise LayoutError(
            f"{prefix}start heading {start_heading!r}: only oriented grids have a heading"
        )
    terminal_goals = kind != "firefighter"  # mazes and oriented mazes stop in a goal
    lines = [line.rstrip("\r") for line in text.strip("\n").split("\n")]
    # Trailing spaces are editing noise, not cells; leading ones would shift columns, so keep them.
    lines = [line.rstrip() for line in lines]
    if not lines or not any(lines):
        raise LayoutError(f"{prefix}empty layout")
    height, width = len(lines), len(lines[0])
    if width == 0:
        raise LayoutError(f"{prefix}line 1: empty row")
    legend = _LEGEND[kind]
    for i, line in enumerate(lines):
        if len(line) != width:
            raise LayoutError(
                f"{prefix}line {i + 1}: ragged rows, {len(line)} cells where line 1 has {width}"
            )
        y = height - 1 - i
        for x, ch in enumerate(line):
            if ch not in legend:
                allowed = " ".join(sorted(legend))
                raise LayoutError(
                    f"{prefix}line {i + 1}, cell {cell_name(x, y)}: unknown character {ch!r}"
                    f" (a {kind} allows {allowed})"
                )
    for i, line in enumerate(lines):
        y = height - 1 - i
        for x, ch in enumerate(line):
            on_border = i in (0, height - 1) or x in (0, width - 1)
            if on_border and ch != WALL:
                raise LayoutError(
                    f"{prefix}line {i + 1}, cell {cell_name(x, y)}: open border"
                    f" ({ch!r} on the outer border; the grid must be enclosed by walls '#')"
                )

    def find(ch: str) -> list[tuple[int, int]]:
        return [
            (x, height - 1 - i)
            for i, line in enumerate(lines)
            for x, c in enumerate(line)
            if c == ch
        ]

    starts = find(START)
    if start is not None:
        try:
            sx, sy = parse_cell_name(start)
        except ValueError as exc:
            raise LayoutError(f"{prefix}start {start!r}: {exc}") from None
        if not (0 <= sx < width and 0 <= sy < height):
            raise LayoutError(f"{prefix}start cell {start}: outside the {width} x {height} grid")
        ch = lines[height - 1 - sy][sx]
        if ch == WALL:
            raise LayoutError(f"{prefix}line {height - sy}, cell {start}: start inside a wall")
        if ch in (GOAL, FIRE, WATER):
            raise LayoutError(
                f"{prefix}line {height - sy}, cell {start}: start on a"
                f" {'goal' if ch == GOAL else 'fire or water'} cell"
            )
        start_xy = (sx, sy)
    else:
        if not starts:
            raise LayoutError(f"{prefix}missing start: no 'S' cell (give an explicit start cell)")
        if len(starts) > 1:
            names = ", ".join(cell_name(x, y) for x, y in starts)
            raise LayoutError(
                f"{prefix}line {height - starts[1][1]}, cell {cell_name(*starts[1])}:"
                f" duplicate start ('S' at {names})"
            )
        start_xy = starts[0]

    goal_ch = GOAL if terminal_goals else FIRE
    goals = find(goal_ch)
    waters = find(WATER) if kind == "firefighter" else []
    if not goals:
        what = "no goal: no 'G' cell" if terminal_goals else "no goal: no fire 'F' cell"
        raise LayoutError(f"{prefix}{what}")
    if kind == "firefighter" and not waters:
        raise LayoutError(f"{prefix}no water source: no 'W' cell")

    # 4-connected reachability from the start; slippery 2-cell moves only skip free cells, so they
    # reach nothing a 1-cell path does not.
    def is_open(x: int, y: int) -> bool:
        return 0 <= x < width and 0 <= y < height and lines[height - 1 - y][x] != WALL

    seen = {start_xy}
    queue = deque([start_xy])
    while queue:
        x, y = queue.popleft()
        if terminal_goals and lines[height - 1 - y][x] == GOAL:
            continue  # the agent stops in a terminal cell
        for nxt in _neighbours(x, y):
            if is_open(*nxt) and nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    targets = goals + waters
    unreachable = [g for g in targets if g not in seen]
    if terminal_goals and len(unreachable) == len(goals):
        g = goals[0]
        raise LayoutError(
            f"{prefix}line {height - g[1]}, cell {cell_name(*g)}: goal unreachable from the start"
            f" {cell_name(*start_xy)}"
        )
    if kind == "firefighter" and unreachable:
        g = unreachable[0]
        what = "fire" if g in goals else "water source"
        raise LayoutError(
            f"{prefix}line {height - g[1]}, cell {cell_name(*g)}: {what} unreachable from the start"
            f" {cell_name(*start_xy)}"
        )
    # An open pocket the agent can never enter has no way to a goal: with gamma = 1 its values
    # diverge, so it is refused like the other malformed layouts (wall it in with '#').
    for i, line in enumerate(lines):
        y = height - 1 - i
        for x, ch in enumerate(line):
            if ch != WALL and (x, y) not in seen:
                raise LayoutError(
                    f"{prefix}line {i + 1}, cell {cell_name(x, y)}: open cell unreachable from the"
                    f" start {cell_name(*start_xy)} (fill the pocket with '#')"
                )
    return Grid(
        rows=tuple(lines),
        kind=kind,
        name=name,
        start=cell_name(*start_xy),
        goals=[cell_name(x, y) for x, y in goals],
        waters=[cell_name(x, y) for x, y in waters],
        width=width,
        height=height,
        start_heading=heading,
    )
