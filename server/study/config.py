"""The study config: one TOML file (tomllib); [study] and [analysis] validated with Pydantic at
startup, the solver's tables by the solver's own readers (solver/config.py).

Every error names the file, the table/key and what is wrong: `file: [table] key: message`.
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from itertools import permutations
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
)

from solver import (
    GRID_TABLES,
    POLICY_NAMES,
    Grid,
    LayoutError,
    SolverConfigError,
    config_grid,
    config_orders,
    parse_grid,
    solve_options,
)

T = TypeVar("T")

Name = Annotated[str, StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_\-]{0,49}$")]
Html = Annotated[str, StringConstraints(max_length=20_000)]


class ConfigError(Exception):
    """An unusable study config: `file: [table] key: message`."""

    def __init__(self, path: Path | str, key: str, message: str) -> None:
        self.path, self.key, self.message = str(path), key, message
        where = f" [{key}]" if key else ""
        super().__init__(f"{path}:{where} {message}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class Item(_Strict):
    name: Name
    text: Annotated[str, StringConstraints(min_length=1, max_length=500)]


class Choice(_Strict):
    value: Name
    label: Annotated[str, StringConstraints(min_length=1, max_length=200)]


class Practice(_Strict):
    """The learning phase: one maze, a (random) policy, cut after max_moves (about a minute)."""

    enabled: bool = True
    maze: Name = "P1"
    layout: str | None = None  # its own layout, else the maze of that name in [mazes]
    start: str | None = None
    policy: str = "random"
    max_moves: Annotated[int, Field(ge=1, le=1000)] = 40
    robot_color: Name = "gray"


class Texts(_Strict):
    """Screen texts (HTML, trusted: they come from the experimenter's file). {color} (the robot's
    color name) and {marker} (its marker) are filled in by the page in the block and
    questionnaire texts; block 1 shows first_block_intro_html when it is set (it should not
    speak of "the previous robot"), every later block block_intro_html."""

    consent_html: Html
    instructions_html: Html
    practice_intro_html: Html = ""
    test_intro_html: Html = ""
    first_block_intro_html: Html = ""
    block_intro_html: Html = ""
    questionnaire_intro_html: Html = ""
    final_intro_html: Html = ""
    completion_html: Html = ""
    # The consent page: who to contact, the ethics approval, how to withdraw (each shown when set),
    # and the page shown after "No, I do not agree".
    consent_contact_html: Html = ""
    consent_ethics_html: Html = ""
    consent_withdraw_html: Html = ""
    declined_html: Html = (
        "<p>You chose not to take part. Thank you for your time; you can close this page.</p>"
    )


class Questionnaire(_Strict):
    """The Likert items after each block; the schema fixes the names anticipation/logic/surprise."""

    likert_labels: list[Annotated[str, StringConstraints(min_length=1, max_length=100)]]
    items: list[Item]

    @model_validator(mode="after")
    def _check(self) -> Questionnaire:
        if len(self.likert_labels) != 7:
            raise ValueError(
                f"likert_labels: 7 labels needed (a 7-point scale), got {len(self.likert_labels)}"
            )
        names = [i.name for i in self.items]
        if sorted(names) != ["anticipation", "logic", "surprise"]:
            raise ValueError(
                f"items: anticipation, logic, surprise needed (each once), got {names}"
            )
        return self


class Final(_Strict):
    age_min: int = Field(18, ge=0, le=150)
    age_max: int = Field(120, ge=0, le=150)
    genders: list[Choice]
    self_describe_value: str | None = "self_describe"  # the gender value that asks for a text
    rank_anticipation_prompt: str = "Rank the robots from easiest to most difficult to anticipate."
    rank_logic_prompt: str = "Rank the robots from most logical to most unexpected."

    @model_validator(mode="after")
    def _check(self) -> Final:
        if self.age_min > self.age_max:
            raise ValueError(f"age_min: {self.age_min} > age_max {self.age_max}")
        values = [g.value for g in self.genders]
        if not values or len(set(values)) != len(values):
            raise ValueError(f"genders: non-empty with distinct values needed, got {values}")
        return self


def relative_luminance(color: str) -> float:
    """WCAG 2 relative luminance of "#rrggbb"."""
    channels = [int(color[i : i + 2], 16) / 255 for i in (1, 3, 5)]
    linear = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in channels]
    return 0.2126 * linear[0] + 0.7152 * linear[1] + 0.0722 * linear[2]


def contrast_ratio(a: str, b: str) -> float:
    """WCAG 2 contrast ratio of two "#rrggbb" colors (1..21)."""
    high, low = sorted((relative_luminance(a), relative_luminance(b)), reverse=True)
    return (high + 0.05) / (low + 0.05)


MIN_ROBOT_CONTRAST = 3.0  # WCAG 2.1 1.4.11, non-text contrast: every robot vs the floor and goal
# Shapes, not letters: a letter would read as a word ("G" for goal, "B" for blue in one language).
DEFAULT_MARKERS = ("●", "▲", "■", "◆", "★", "✚", "⬟", "✖")
HexColor = Annotated[str, StringConstraints(pattern=r"^#[0-9a-fA-F]{6}$")]


class StudySection(_Strict):
    """[study]: every protocol setting; paper.toml carries the paper's values."""

    id: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}$")]
    title: Annotated[str, StringConstraints(min_length=1, max_length=200)]
    policies: list[str]  # one per block
    policy_orders: list[list[str]] = []  # empty -> every permutation of policies
    # How sessions count when picking the least-used policy order: every session ("all"), only
    # completed ones ("completed"), or completed + in progress seen within abandon_after_minutes.
    order_balance: Literal["all", "completed", "completed_or_active"] = "completed_or_active"
    abandon_after_minutes: int = Field(60, ge=1, le=100_000)
    # The recruitment target (completed, non-pilot sessions): the dashboard shows progress against
    # it and reaching it closes the study (docs/studies.md); unset: none.
    max_participants: int | None = Field(None, ge=1, le=1_000_000)
    test_mazes: list[Name]
    fixed_positions: dict[str, int] = {}  # maze -> 1-based position in every block
    bias_sampling: Literal["uniform", "balanced"] = "balanced"
    robot_colors: list[Name]
    shuffle_colors: bool = True
    colors: dict[str, HexColor]
    # A marker per robot color (one or two characters), shown in the maze, the questionnaires and
    # the rankings so that robots are told apart without color vision; unset colors get a shape.
    markers: dict[str, Annotated[str, StringConstraints(min_length=1, max_length=2)]] = {}
    floor_color: HexColor = "#faf8f2"
    goal_color: HexColor = "#fff3b0"
    max_moves: int = Field(500, ge=1, le=100_000)  # safety cap on a sampled test trajectory
    move_delay_ms: int = Field(300, ge=0, le=10_000)
    # When the robot's moves reach the page: one at a time in the acknowledgement of each stored
    # prediction ("after_prediction"), or the whole trajectory in GET /api/session ("upfront": the
    # page never waits for the network, but the answer key is in the page; docs/timing.md).
    reveal: Literal["after_prediction", "upfront"] = "after_prediction"
    # The chosen arrow shown for key_feedback_ms after a press (never whether it was right).
    key_feedback: bool = True
    key_feedback_ms: int = Field(150, ge=0, le=2_000)
    # The device check before consent: the smallest window (CSS pixels) the task fits in.
    min_window_width: int = Field(1000, ge=200, le=10_000)
    min_window_height: int = Field(600, ge=200, le=10_000)
    feedback: bool = False
    fullscreen: bool = True
    resume_by_participant_id: bool = True
    allow_repeat: bool = False
    require_participant_id: bool = False
    # Fixed code (Prolific's study-wide code), or empty for a random code per session.
    completion_code: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_\-]{0,64}$")] = ""
    completion_redirect: Annotated[str, StringConstraints(max_length=500)] = (
        ""  # "{code}" filled in
    )
    # Where the page for a paused or closed study links to (e.g. Prolific's "return" URL); unset:
    # the page has no link (docs/studies.md).
    unavailable_redirect: Annotated[str, StringConstraints(max_length=500)] = ""
    practice: Practice = Practice()
    texts: Texts
    questionnaire: Questionnaire
    final: Final

    @model_validator(mode="after")
    def _check(self) -> StudySection:
        if not self.policies:
            raise ValueError("policies: at least one block policy is needed")
        for p in self.policies:
            if p not in POLICY_NAMES:
                raise ValueError(
                    f"policies: unknown policy {p!r}; expected one of {', '.join(POLICY_NAMES)}"
                )
        if len(set(self.policies)) != len(self.policies):
            raise ValueError(f"policies: each policy once per participant, got {self.policies}")
        for i, order in enumerate(self.policy_orders):
            if sorted(order) != sorted(self.policies):
                raise ValueError(
                    f"policy_orders[{i}]: {order} is not a permutation of {self.policies}"
                )
        if not self.test_mazes or len(set(self.test_mazes)) != len(self.test_mazes):
            raise ValueError(
                f"test_mazes: non-empty, no maze twice in a block, got {self.test_mazes}"
            )
        n = len(self.test_mazes)
        seen: dict[int, str] = {}
        for maze, pos in self.fixed_positions.items():
            if maze not in self.test_mazes:
                raise ValueError(f"fixed_positions: {maze} is not one of test_mazes")
            if not 1 <= pos <= n:
                raise ValueError(f"fixed_positions: {maze} = {pos} is outside 1..{n}")
            if pos in seen:
                raise ValueError(f"fixed_positions: {seen[pos]} and {maze} both at position {pos}")
            seen[pos] = maze
        if len(self.robot_colors) < len(self.policies) or len(set(self.robot_colors)) != len(
            self.robot_colors
        ):
            raise ValueError(
                f"robot_colors: {len(self.policies)} distinct colors needed (one per block), "
                f"got {self.robot_colors}"
            )
        robots = [*self.robot_colors, self.practice.robot_color]
        for c in robots:
            if c not in self.colors:
                raise ValueError(f"colors: no CSS color for robot color {c!r}")
        for c in dict.fromkeys(robots):
            for what, other in (("floor_color", self.floor_color), ("goal_color", self.goal_color)):
                ratio = contrast_ratio(self.colors[c], other)
                if ratio < MIN_ROBOT_CONTRAST:
                    raise ValueError(
                        f"colors.{c}: {self.colors[c]} has a contrast of {ratio:.2f}:1 with "
                        f"{what} {other}; at least {MIN_ROBOT_CONTRAST:.0f}:1 is needed"
                    )
        markers = self.robot_markers
        shown = [markers[c] for c in dict.fromkeys(robots)]
        if len(set(shown)) != len(shown):
            raise ValueError(f"markers: each robot needs its own marker, got {shown}")
        if self.practice.policy.split(":")[0] not in POLICY_NAMES:
            raise ValueError(f"practice.policy: unknown policy {self.practice.policy!r}")
        if self.completion_redirect and not self.completion_redirect.startswith(
            ("https://", "http://")
        ):
            raise ValueError("completion_redirect: must be an http(s) URL template with {code}")
        if self.unavailable_redirect and not self.unavailable_redirect.startswith(
            ("https://", "http://")
        ):
            raise ValueError("unavailable_redirect: must be an http(s) URL")
        return self

    @property
    def robot_markers(self) -> dict[str, str]:
        """Every color's marker: the configured one, else the next unused default shape."""
        out = dict(self.markers)
        free = [m for m in DEFAULT_MARKERS if m not in out.values()]
        for c in self.colors:
            if c not in out:
                out[c] = free.pop(0) if free else c[:1].upper()
        return out

    @property
    def orders(self) -> list[tuple[str, ...]]:
        """The balanced policy orders (explicit, or every permutation in a stable order)."""
        if self.policy_orders:
            return [tuple(o) for o in self.policy_orders]
        return list(permutations(self.policies))


EXCLUSION_RULES = ("manual", "reflex", "hidden", "rt_outlier")


class AnalysisSection(_Strict):
    """[analysis]: the defaults of the analysis page and analysis.json (query parameters win).
    The exclusion rules are defined in docs/analysis.md ("Exclusion rules")."""

    exclude_first_step: bool = True  # the paper: "the first response of each maze was removed"
    # participant mean RT > overall mean + outlier_sd SD is excluded; 0 turns the rule off
    outlier_sd: Annotated[float, Field(ge=0, le=100)] = 3.0
    # reflex: excluded when more than reflex_share of the test responses are faster than reflex_ms
    reflex_rule: bool = True
    reflex_ms: Annotated[float, Field(gt=0, le=10_000)] = 150.0
    reflex_share: Annotated[float, Field(ge=0, le=1)] = 0.5
    # hidden: excluded when more than hidden_share of the test responses were answered while the
    # page was hidden or had lost the focus
    hidden_rule: bool = True
    hidden_share: Annotated[float, Field(ge=0, le=1)] = 0.1
    # manual: the researcher's audited exclude/include per session (POST .../participants/exclude)
    manual_rule: bool = True
    # Rules whose exclusions also drop the participant's questionnaires and rankings; the paper's
    # RT rule is about response times only, so by default it does not.
    questionnaire_rules: list[Literal["manual", "reflex", "hidden", "rt_outlier"]] = [
        "manual",
        "reflex",
        "hidden",
    ]
    # The two mixed-effects models are the slow part of the statistics (about 30 s at 200
    # participants); false leaves them out (analysis.json?mixed_models=false does it per request).
    mixed_models: bool = True
    bootstrap_seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0  # written into the output


class StudyConfig(BaseModel):
    """The whole file: [study] and [analysis] strictly here; the solver's tables ([mazes.NAME],
    [mdp_b], [solver], [firefighter.NAME], [oriented.NAME], [conditions.NAME]) are read and
    validated by the solver's own readers (solver/config.py) in load_config."""

    model_config = ConfigDict(extra="allow", frozen=True)
    study: StudySection
    analysis: AnalysisSection = AnalysisSection()
    mazes: dict[str, dict[str, Any]] = {}
    mdp_b: dict[str, Any] = {}
    solver: dict[str, Any] = {}


@dataclass(frozen=True)
class LoadedConfig:
    """A validated config: its text and hash, the model, parsed grids, the mdp_b orders."""

    path: Path
    text: str
    content_hash: str
    config: StudyConfig
    grids: Mapping[str, Grid]  # test mazes + the practice maze
    bias_orders: tuple[str, ...]
    solve_options: Mapping[str, Any]  # keyword arguments of solve_policy for maze grids

    @property
    def config_id(self) -> str:
        return self.config.study.id


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def load_config(path: Path | str) -> LoadedConfig:
    """Read, parse and validate a study config; raises ConfigError naming file, key and problem."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(path, "", f"cannot read the study config: {e.strerror}") from e
    return parse_config(raw, path)


def load_config_text(text: str, name: str) -> LoadedConfig:
    """A config given as text (an admin-made study): validated exactly as a file, `name` standing
    for the file in its errors; nothing is solved."""
    try:
        raw = text.encode("utf-8")
    except UnicodeEncodeError as e:  # a lone surrogate ("\ud800" in JSON) is no UTF-8 text
        raise ConfigError(name, "", f"character {e.start + 1}: not UTF-8 text") from e
    return parse_config(raw, Path(name))


def parse_config(raw: bytes, path: Path) -> LoadedConfig:
    """The config of `raw` (the file's bytes), validated; `path` names it in errors."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        # Refused, not replaced: a U+FFFD shown to participants is worse than a stopped start.
        line = raw[: e.start].count(b"\n") + 1
        column = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise ConfigError(
            path, "", f"line {line}, column {column}: not UTF-8 (byte 0x{raw[e.start]:02x})"
        ) from e
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", f"invalid TOML: {e}") from e
    try:
        config = StudyConfig.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        more = f" (and {e.error_count() - 1} more)" if e.error_count() > 1 else ""
        msg = err["msg"].removeprefix("Value error, ")
        key = _loc(err["loc"])
        # A model validator's message starts with the key it is about: move it into the location.
        m = re.match(r"^([a-z_]+(?:\.[a-z_]+)*(?:\[\d+\])?): (.*)$", msg, re.S)
        if m:
            key, msg = f"{key}.{m.group(1)}" if key else m.group(1), m.group(2)
        raise ConfigError(path, key, f"{msg}{more}") from e
    study = config.study

    # Every grid of the file is parsed, used by a phase or not: a typo in a maze kept for a
    # later version is found now, not when that version starts.
    for table in GRID_TABLES:
        section = data.get(table, {})
        for name in list(section) if isinstance(section, dict) else []:
            _solver_call(path, config_grid, data, name)

    grids: dict[str, Grid] = {}
    for name in study.test_mazes:
        if name not in config.mazes:
            known = ", ".join(sorted(config.mazes)) or "none"
            raise ConfigError(
                path, "study.test_mazes", f"no [mazes.{name}] table (the file has {known})"
            )
        grids[name] = _solver_call(path, config_grid, data, name)
    if study.practice.enabled:
        p = study.practice
        if p.layout is not None:
            grids[p.maze] = _practice_grid(path, p.layout, p.start, p.maze)
        elif p.maze in config.mazes:
            grids[p.maze] = _solver_call(path, config_grid, data, p.maze)
            if p.start is not None:  # the practice's own start overrides the table's
                layout = config.mazes[p.maze]["layout"]
                grids[p.maze] = _practice_grid(path, layout, p.start, p.maze)
        else:
            raise ConfigError(
                path, "study.practice", f"maze {p.maze} has no layout and no [mazes.{p.maze}]"
            )
        if p.maze in study.test_mazes:
            raise ConfigError(path, "study.practice.maze", f"{p.maze} is also a test maze")

    bias_orders: tuple[str, ...] = ()
    if "mdp_b" in study.policies:
        if not config.mdp_b.get("orders"):
            raise ConfigError(
                path, "mdp_b.orders", "mdp_b is a block policy but no orderings are given"
            )
        bias_orders = _solver_call(path, config_orders, data)
        # A study rule, beyond the solver's: balanced sampling draws each ordering equally.
        if len(set(bias_orders)) != len(bias_orders):
            raise ConfigError(path, "mdp_b.orders", f"an ordering is listed twice: {bias_orders}")

    return LoadedConfig(
        path=path,
        text=text,
        content_hash=hashlib.sha256(raw).hexdigest(),
        config=config,
        grids=grids,
        bias_orders=bias_orders,
        solve_options=_solver_call(path, solve_options, data, "maze"),
    )


def _solver_call(path: Path, reader: Callable[..., T], *args: Any) -> T:
    """A solver config reader, its SolverConfigError as this file's ConfigError: a flat table's
    option joins the key ([solver.turbo]); a grid's error keeps its table ([mazes.M1]) and says
    the line and cell as the layout parser does ("M1: line 2, cell F10: ...")."""
    try:
        return reader(*args)
    except SolverConfigError as e:
        if isinstance(e.__cause__, LayoutError):
            raise ConfigError(path, e.key, str(e.__cause__)) from e
        key, message = e.key, e.message
        option, sep, rest = message.partition(": ")
        if "." not in key and sep and re.fullmatch(r"[a-z_]+", option):
            key, message = f"{key}.{option}", rest
        raise ConfigError(path, key, message) from e


def _practice_grid(path: Path, layout: str, start: str | None, name: str) -> Grid:
    """The practice maze's own layout ([study.practice] layout/start: not a solver table)."""
    try:
        return parse_grid(layout, kind="maze", start=start, name=name)
    except (LayoutError, ValueError) as e:
        raise ConfigError(path, "study.practice.layout", str(e)) from e
