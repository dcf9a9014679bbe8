"""The study config: one TOML file (tomllib); [study] and [analysis] validated with Pydantic at
startup (the protocol screens' tables in server/study/protocol.py), the solver's tables by the
solver's own readers (solver/config.py).

Every error names the file, the table/key and what is wrong: `file: [table] key: message`.
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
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

from server.study.config_error import ConfigError
from server.study.config_grids import read_conditions, read_grids, solver_call
from server.study.design import Arm, design_arms
from server.study.protocol import (
    DEFAULT_MARKERS,
    MIN_ROBOT_CONTRAST,
    PAPER_ITEMS,
    RESERVED_ITEM_NAMES,
    Choice,
    Final,
    HexColor,
    Item,
    Name,
    Practice,
    Questionnaire,
    Texts,
    _Strict,
    contrast_ratio,
)
from solver import (
    POLICY_NAMES,
    Condition,
    Grid,
    solve_options,
)
from solver.conditions import DEFAULT_CONDITIONS

T = TypeVar("T")

CONDITION_NAME_MAX = 30  # trajectories.policy and questionnaire_responses.policy are String(30)


class StudySection(_Strict):
    """[study]: every protocol setting; paper.toml carries the paper's values."""

    id: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}$")]
    title: Annotated[str, StringConstraints(min_length=1, max_length=200)]
    # The study's conditions ([conditions.NAME] tables or bare policy names); `policies` is the
    # paper's key for the same list. Neither: the paper's mdp_s, mdp_b, pred_action.
    conditions: list[str] | None = None
    policies: list[str] | None = None
    design: Literal["within", "between", "mixed"] = "within"
    groups: list[list[str]] = []  # mixed: the groups of conditions, one group per participant
    blocks: int | None = Field(None, ge=1, le=20)  # between: blocks per participant (default 1)
    policy_orders: list[list[str]] = []  # within: empty -> every permutation of the conditions
    # How sessions count when picking the least-used arm: every session ("all"), only
    # completed ones ("completed"), or completed + in progress seen within abandon_after_minutes.
    order_balance: Literal["all", "completed", "completed_or_active"] = "completed_or_active"
    abandon_after_minutes: int = Field(60, ge=1, le=100_000)
    # The recruitment target (completed, non-pilot sessions): the dashboard shows progress against
    # it and reaching it closes the study (docs/studies.md); unset: none.
    max_participants: int | None = Field(None, ge=1, le=1_000_000)
    test_mazes: list[Name]
    fixed_positions: dict[str, int] = {}  # maze -> 1-based position in every block
    maze_order: Literal["shuffle", "fixed", "latin"] = "shuffle"  # within a block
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
    # A firefighter trajectory's length: the domain has no terminal state.
    firefighter_moves: int = Field(30, ge=1, le=10_000)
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

    @property
    def condition_field(self) -> str:
        """The key the condition names come from: "conditions" or "policies"."""
        return "policies" if self.conditions is None and self.policies is not None else "conditions"

    @property
    def condition_names(self) -> list[str]:
        """The study's conditions, in the config's order (the paper's three by default)."""
        if self.conditions is not None:
            return list(self.conditions)
        if self.policies is not None:
            return list(self.policies)
        return list(DEFAULT_CONDITIONS)

    @property
    def arms(self) -> tuple[Arm, ...]:
        """The design's arms (server/study/design.py); order_index indexes this."""
        return design_arms(
            self.design,
            self.condition_names,
            groups=self.groups,
            blocks=self.blocks or 1,
            orders=self.policy_orders,
        )

    @property
    def orders(self) -> list[tuple[str, ...]]:
        """The balanced condition sequences, one per arm (within: the policy orders)."""
        return [a.conditions for a in self.arms]

    @property
    def blocks_needed(self) -> int:
        """The most blocks a session has with distinct robots (one robot in between)."""
        if self.design == "between":
            return 1
        if self.design == "mixed":
            return max((len(g) for g in self.groups), default=1)
        return len(self.condition_names)

    @model_validator(mode="after")
    def _check(self) -> StudySection:
        if self.conditions is not None and self.policies is not None:
            raise ValueError("conditions: give conditions or policies (the same list), not both")
        names = self.condition_names
        where = self.condition_field
        if not names:
            raise ValueError(f"{where}: at least one condition is needed")
        for name in names:
            if len(name) > CONDITION_NAME_MAX:
                raise ValueError(
                    f"{where}: {name!r} is longer than {CONDITION_NAME_MAX} characters (stored"
                    " with every trial)"
                )
        self._check_design(names, where)
        if not self.test_mazes or len(set(self.test_mazes)) != len(self.test_mazes):
            raise ValueError(
                f"test_mazes: non-empty, no maze twice in a block, got {self.test_mazes}"
            )
        n = len(self.test_mazes)
        seen: dict[int, str] = {}
        if self.fixed_positions and self.maze_order == "fixed":
            raise ValueError(
                'fixed_positions: not with maze_order = "fixed" (the test_mazes order is every'
                " block's order)"
            )
        for maze, pos in self.fixed_positions.items():
            if maze not in self.test_mazes:
                raise ValueError(f"fixed_positions: {maze} is not one of test_mazes")
            if not 1 <= pos <= n:
                raise ValueError(f"fixed_positions: {maze} = {pos} is outside 1..{n}")
            if pos in seen:
                raise ValueError(f"fixed_positions: {seen[pos]} and {maze} both at position {pos}")
            seen[pos] = maze
        needed = self.blocks_needed
        if len(self.robot_colors) < needed or len(set(self.robot_colors)) != len(self.robot_colors):
            raise ValueError(
                f"robot_colors: {needed} distinct colors needed (one per block), "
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

    def _check_design(self, names: list[str], where: str) -> None:
        """The design's own keys: policy_orders (within), blocks (between), groups (mixed)."""
        if self.design != "within" and self.policy_orders:
            raise ValueError(f'policy_orders: only for design = "within" (this is {self.design})')
        if self.design != "between" and self.blocks is not None:
            raise ValueError(f'blocks: only for design = "between" (this is {self.design})')
        if self.design != "mixed" and self.groups:
            raise ValueError(f'groups: only for design = "mixed" (this is {self.design})')
        if self.design == "within":
            if len(set(names)) != len(names):
                raise ValueError(f"{where}: each condition once per participant, got {names}")
            for i, order in enumerate(self.policy_orders):
                if sorted(order) != sorted(names):
                    raise ValueError(f"policy_orders[{i}]: {order} is not a permutation of {names}")
        if self.design == "mixed":
            if len(self.groups) < 2:
                raise ValueError(
                    'groups: at least 2 groups for design = "mixed" (one group is "within")'
                )
            seen: list[frozenset[str]] = []
            for i, group in enumerate(self.groups):
                if not group or len(set(group)) != len(group):
                    raise ValueError(f"groups[{i}]: non-empty, each condition once, got {group}")
                unknown = [c for c in group if c not in names]
                if unknown:
                    raise ValueError(f"groups[{i}]: {unknown[0]!r} is not one of {where} {names}")
                if frozenset(group) in seen:
                    raise ValueError(f"groups[{i}]: {group} is already a group")
                seen.append(frozenset(group))
            unused = [c for c in names if not any(c in g for g in self.groups)]
            if unused:
                raise ValueError(f"groups: {unused[0]!r} is in no group")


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
    """A validated config: its text and hash, the model, parsed grids, the conditions and their
    mdp_b orders."""

    path: Path
    text: str
    content_hash: str
    config: StudyConfig
    grids: Mapping[str, Grid]  # test mazes + the practice maze
    bias_orders: tuple[str, ...]  # every mdp_b ordering the study's conditions use, in order
    solve_options: Mapping[str, Any]  # keyword arguments of solve_policy for the study's grids
    conditions: tuple[Condition, ...] = ()  # the study's conditions, in the config's order
    kind: str = "maze"  # the grid kind of every test maze and the practice: maze, firefighter...
    condition_orders: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # mdp_b only
    condition_tables: frozenset[str] = frozenset()  # conditions with a [conditions.NAME] table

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

    grids, kind = read_grids(path, data, config.study.test_mazes, config.study.practice)
    conditions, condition_orders = read_conditions(path, data, config.mdp_b, kind)
    bias_orders = tuple(dict.fromkeys(o for orders in condition_orders.values() for o in orders))

    return LoadedConfig(
        path=path,
        text=text,
        content_hash=hashlib.sha256(raw).hexdigest(),
        config=config,
        grids=grids,
        bias_orders=bias_orders,
        solve_options=solver_call(path, solve_options, data, kind),
        conditions=conditions,
        kind=kind,
        condition_orders=condition_orders,
        condition_tables=frozenset(data.get("conditions") or {}),
    )


__all__ = [
    "PAPER_ITEMS",
    "RESERVED_ITEM_NAMES",
    "AnalysisSection",
    "Choice",
    "ConfigError",
    "Final",
    "Item",
    "LoadedConfig",
    "Practice",
    "Questionnaire",
    "StudyConfig",
    "StudySection",
    "Texts",
    "contrast_ratio",
    "load_config",
]
