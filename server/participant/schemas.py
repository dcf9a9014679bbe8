"""Participant request bodies: extra="forbid", strict types, bounded fields (docs/api.md).

Free text carries `Storable`: a NUL character (PostgreSQL cannot store one) or an unpaired
surrogate (no UTF-8 form, so no backend can) is refused with a 422 naming the field, the same on
both backends, before anything reaches the database.
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Annotated, Any, Literal, TypeVar

from fastapi.exceptions import RequestValidationError
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    create_model,
    model_validator,
)

from server.jsonbody import refuse_repeated_keys, require_json_content_type

_UNSTORABLE = re.compile("[\x00\ud800-\udfff]")


def storable(value: str) -> str:
    """`value`, if every backend can store it (no NUL, no unpaired surrogate)."""
    found = _UNSTORABLE.search(value)
    if found is not None:
        what = "NUL (\\u0000)" if found.group() == "\x00" else "an unpaired surrogate"
        raise ValueError(f"contains {what}, which cannot be stored; remove it")
    return value


# On every free-text field, after its length bound.
Storable = AfterValidator(storable)


ClientId = Annotated[
    str,
    StringConstraints(
        pattern=r"^[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}$"
    ),
]
# The arrow keys' moves, and the oriented robot's ↑ ← → (forward, turn left, turn right); which
# of them a trial takes is its grid kind's (checked against the session: a 422 either way).
Key = Literal["up", "down", "left", "right", "forward", "turn_left", "turn_right"]
Block = Annotated[int, Field(ge=0, le=100)]
Position = Annotated[int, Field(ge=0, le=1000)]
Step = Annotated[int, Field(ge=0, le=100_000)]
Timestamp = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Likert = Annotated[int, Field(ge=1, le=7)]
Color = Annotated[str, StringConstraints(max_length=50), Storable]
EVENT_KINDS = (
    "blur",
    "focus",
    "visibility_hidden",
    "visibility_visible",
    "fullscreen_enter",
    "fullscreen_exit",
    "reload",
    "early_press",
    "offline",
    "online",
)


class Body(BaseModel):
    # strict: "12" is not a number and true is not 1; a typed client never sends either.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class ConsentIn(Body):
    pass


class CompleteIn(Body):
    pass


class PredictionIn(Body):
    client_id: ClientId
    block: Block
    maze_position: Position
    step: Step
    key: Key
    rt_ms: Annotated[float, Field(ge=0, le=600_000, allow_inf_nan=False)]
    onset_ts: Timestamp
    key_ts: Timestamp
    time_origin: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    early_presses: Annotated[int, Field(ge=0, le=1000)] = 0


class EventIn(Body):
    client_id: ClientId
    kind: Literal[EVENT_KINDS]  # type: ignore[valid-type]
    block: Block | None = None
    maze_position: Position | None = None
    step: Step | None = None
    client_ts: Timestamp | None = None
    detail: Annotated[str, StringConstraints(max_length=500), Storable] | None = None


class QuestionnaireIn(Body):
    """The paper's questionnaire; a study's own items get their own model (questionnaire_model),
    with the same two fields and one Likert field per item, in the config's order."""

    client_id: ClientId
    block: Annotated[int, Field(ge=1, le=100)]
    anticipation: Likert
    logic: Likert
    surprise: Likert


@lru_cache(maxsize=16)
def questionnaire_model(items: tuple[str, ...]) -> type[Body]:
    """The body of POST /api/questionnaire for these item names: {client_id, block, item: 1..7
    for each item}, strict and extra="forbid" like every body (the paper's items: QuestionnaireIn
    itself). Names are snake_case identifiers (study/config.py refuses others)."""
    if items == ("anticipation", "logic", "surprise"):
        return QuestionnaireIn
    fields: dict[str, Any] = {name: (Likert, ...) for name in items}
    return create_model(
        "QuestionnaireIn",
        __base__=Body,
        client_id=(ClientId, ...),
        block=(Annotated[int, Field(ge=1, le=100)], ...),
        **fields,
    )


class FinalIn(Body):
    client_id: ClientId
    age: Annotated[int, Field(ge=18, le=120)] | None
    age_declined: bool = False
    gender: Annotated[str, StringConstraints(min_length=1, max_length=30), Storable]
    gender_self_description: Annotated[str, StringConstraints(max_length=200), Storable] | None = (
        None
    )
    rank_anticipation: Annotated[list[Color], Field(min_length=1, max_length=10)]
    rank_logic: Annotated[list[Color], Field(min_length=1, max_length=10)]
    comments: Annotated[str, StringConstraints(max_length=5000), Storable] | None = None

    @model_validator(mode="after")
    def _age_or_declined(self) -> FinalIn:
        if self.age_declined and self.age is not None:
            raise ValueError("age: give an age or age_declined=true, not both")
        if not self.age_declined and self.age is None:
            raise ValueError("age: an integer 18..120, or null with age_declined=true")
        return self


B = TypeVar("B", bound=Body)


def parse_json_body(model: type[B], raw: bytes, content_type: str | None = None) -> B:
    """`raw` parsed and validated in one pass; errors as FastAPI's own body errors (loc "body").
    As for FastAPI's body parameters, a body without a JSON Content-Type is refused, and so is
    an object with a repeated key (server/jsonbody.py)."""
    require_json_content_type(content_type)
    try:
        body = model.model_validate_json(raw)
    except ValidationError as e:
        errors = [{**err, "loc": ("body", *err["loc"])} for err in e.errors(include_url=False)]
        raise RequestValidationError(errors) from None
    refuse_repeated_keys(raw, len(body.model_fields_set))
    return body
