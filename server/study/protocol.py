"""The study's protocol screens in the config ([study.practice], [study.texts],
[study.questionnaire], [study.final]) as frozen Pydantic models, and the robots' palette rules
(contrast, markers); validated at startup with the rest of [study] (server/study/config.py)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

Name = Annotated[str, StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_\-]{0,49}$")]
Html = Annotated[str, StringConstraints(max_length=20_000)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


# Item names become request fields, database JSON keys and export columns: snake_case only.
ItemName = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,49}$")]
RESERVED_ITEM_NAMES = ("client_id", "block")
PAPER_ITEMS = ("anticipation", "logic", "surprise")  # the columns questionnaire_responses has


class Item(_Strict):
    name: ItemName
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
    """The Likert items after each block: the study's own, in the order they are asked (the
    paper's anticipation/logic/surprise also fill their own columns)."""

    likert_labels: list[Annotated[str, StringConstraints(min_length=1, max_length=100)]]
    items: list[Item]

    @model_validator(mode="after")
    def _check(self) -> Questionnaire:
        if len(self.likert_labels) != 7:
            raise ValueError(
                f"likert_labels: 7 labels needed (a 7-point scale), got {len(self.likert_labels)}"
            )
        names = [i.name for i in self.items]
        if not 1 <= len(names) <= 20:
            raise ValueError(f"items: 1 to 20 items needed, got {len(names)}")
        twice = [n for i, n in enumerate(names) if n in names[:i]]
        if twice:
            raise ValueError(f"items: {twice[0]!r} is listed twice")
        reserved = [n for n in names if n in RESERVED_ITEM_NAMES]
        if reserved:
            raise ValueError(f"items: {reserved[0]!r} is a field of the request, not an item name")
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
