"""Drives the participant page through its test hooks (issue 2) with real key presses."""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from typing import Any

ARROWS = {"up": "ArrowUp", "down": "ArrowDown", "left": "ArrowLeft", "right": "ArrowRight"}
MAZE = "[data-testid=maze]"
AWAITING = '[data-testid=maze][data-awaiting="true"]'
# The move waits for the prediction's acknowledgement; after ~1 s without it the maze says so.
LATE = '[data-testid=maze][data-late="true"]'
ANY_SCREEN = ", ".join(
    [
        "[data-testid=consent-accept]",
        "[data-testid=continue]",
        AWAITING,
        LATE,
        "input[name=anticipation]",
        "[data-testid=age]",
        "[data-testid=complete]",
    ]
)


@dataclass
class Prompt:
    """What the maze asks right now (read from its data-* hooks)."""

    phase: str
    block: int
    maze: str
    step: int
    robot_cell: str

    @property
    def key(self) -> tuple[int, str, int]:
        return (self.block, self.maze, self.step)


def read_prompt(page: Any) -> Prompt:
    attrs = page.eval_on_selector(MAZE, "el => ({...el.dataset})")
    return Prompt(
        phase=attrs["phase"],
        block=int(attrs["block"]),
        maze=attrs["maze"],
        step=int(attrs["step"]),
        robot_cell=attrs["robotCell"],
    )


@dataclass
class Driver:
    """Walks the study. Records every prediction it made as (block, maze, step, key)."""

    page: Any
    rng: random.Random = field(default_factory=lambda: random.Random(7))
    pressed: list[tuple[int, str, int, str]] = field(default_factory=list)
    screens: list[str] = field(default_factory=list)

    def current(self, timeout: float = 15_000) -> str:
        handle = self.page.wait_for_selector(ANY_SCREEN, timeout=timeout)
        testid = handle.get_attribute("data-testid")
        if testid == "maze":
            return "maze" if handle.get_attribute("data-awaiting") == "true" else "waiting"
        if testid in {"consent-accept", "continue", "age", "complete"}:
            return str(testid)
        return "questionnaire"

    def predict(self, key: str | None = None) -> Prompt:
        prompt = read_prompt(self.page)
        key = key or self.rng.choice(list(ARROWS))
        self.page.keyboard.press(ARROWS[key])
        self.pressed.append((prompt.block, prompt.maze, prompt.step, key))
        return prompt

    def step(self, *, final_age: int | None = 30) -> str:
        """Acts on the current screen once; returns what it was."""
        what = self.current()
        self.screens.append(what)
        page = self.page
        if what == "consent-accept":
            button = page.locator("[data-testid=consent-accept]")
            button.press("Enter")
            button.wait_for(state="detached")
        elif what == "continue":
            button = page.locator("[data-testid=continue]")
            handle = button.element_handle()
            page.keyboard.press("Enter")  # the button has focus; Enter continues everywhere
            handle.wait_for_element_state("hidden")
        elif what == "maze":
            self.predict()
        elif what == "questionnaire":
            self.fill_questionnaire()
        elif what == "age":
            self.fill_final(age=final_age)
        elif what == "waiting":
            page.wait_for_timeout(200)  # the acknowledgement is late: the page goes on by itself
        return what

    def fill_questionnaire(self) -> None:
        page = self.page
        form = page.locator("form.questionnaire").element_handle()
        for name in ("anticipation", "logic", "surprise"):
            page.check(f"input[name={name}][value='{self.rng.randint(1, 7)}']")
        page.click("[data-testid=submit]")
        form.wait_for_element_state("hidden")

    def robot_colors(self) -> list[str]:
        return self.page.eval_on_selector_all(
            "select[name=rank_anticipation_1] option",
            "els => els.map(e => e.value).filter(v => v)",
        )

    def fill_final(self, age: int | None = 30, submit: bool = True) -> None:
        page = self.page
        if age is None:
            page.check("[data-testid=age-declined]")
        else:
            page.fill("[data-testid=age]", str(age))
        options = page.eval_on_selector_all(
            "[data-testid=gender] option", "els => els.map(e => e.value).filter(v => v)"
        )
        page.select_option("[data-testid=gender]", options[0])
        colors = self.robot_colors()
        for kind in ("anticipation", "logic"):
            order = colors[:]
            self.rng.shuffle(order)
            for rank, color in enumerate(order, start=1):
                page.select_option(f"select[name=rank_{kind}_{rank}]", color)
        if submit:
            page.click("[data-testid=submit]")

    def run_until(self, stop: str | None = None, *, max_seconds: float = 600) -> str:
        """Steps until `stop` is on screen (not acted on) or the completion code shows."""
        deadline = time.monotonic() + max_seconds
        while time.monotonic() < deadline:
            what = self.current()
            if what == stop or what == "complete":
                return what
            self.step()
        recent = self.screens[-10:]
        raise AssertionError(f"study not finished within {max_seconds} s; screens {recent}")

    def run_predictions(self, n: int) -> list[Prompt]:
        """Answers n prompts (going through any screens between them)."""
        prompts = []
        while len(prompts) < n:
            what = self.current()
            if what == "maze":
                prompts.append(self.predict())
            elif what == "complete":
                break
            else:
                self.step()
        return prompts


def expected_steps(server: Any, session_pk: int) -> dict[tuple[int, int], int]:
    """(block, maze_position) -> number of steps of the stored trajectory."""
    import json

    rows = server.query(
        "SELECT block, maze_position, actions FROM trajectories WHERE session_id = ?", (session_pk,)
    )
    return {(r["block"], r["maze_position"]): len(json.loads(r["actions"])) for r in rows}


def stored_predictions(server: Any, session_pk: int) -> list[Any]:
    return server.query(
        "SELECT t.block, t.maze_position, t.maze, p.step, p.predicted_action, p.rt_ms, p.onset_ts,"
        " p.key_ts, p.time_origin, p.early_presses, p.client_id, p.cell"
        " FROM predictions p JOIN trajectories t ON t.id = p.trajectory_id"
        " WHERE p.session_id = ? ORDER BY t.block, t.maze_position, p.step",
        (session_pk,),
    )


def assert_one_prediction_per_step(server: Any, session_pk: int) -> int:
    steps = expected_steps(server, session_pk)
    rows = stored_predictions(server, session_pk)
    seen: dict[tuple[int, int, int], int] = {}
    for r in rows:
        key = (r["block"], r["maze_position"], r["step"])
        seen[key] = seen.get(key, 0) + 1
    expected = {(b, m, s) for (b, m), n in steps.items() for s in range(n)}
    duplicates = {k: v for k, v in seen.items() if v > 1}
    missing = sorted(expected - set(seen))
    extra = sorted(set(seen) - expected)
    assert not duplicates, f"duplicated predictions: {duplicates}"
    assert not missing, f"{len(missing)} steps without a prediction, e.g. {missing[:10]}"
    assert not extra, f"predictions outside the trajectories: {extra[:10]}"
    assert len({r["client_id"] for r in rows}) == len(rows)
    return len(rows)
