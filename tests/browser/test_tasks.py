"""The firefighter and the oriented studies, start to finish in headless Chromium: what the page
draws (the robot's cell, heading, tank) is the stored trajectory's state at every step; the
keys are the task's; and every move the robot made is in the epsilon-optimal set of its
condition's policy at that state, as `python -m solver policy` computes it for the same grid."""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import ROOT, LiveServer
from tests.browser.driver import AWAITING, MAZE, Driver, read_prompt
from tests.study.texts import FIREFIGHTER, ORIENTED, example

pytestmark = pytest.mark.browser

ORIENTED_PRESS = {"forward": "ArrowUp", "turn_left": "ArrowLeft", "turn_right": "ArrowRight"}
ARROW_PRESS = {"up": "ArrowUp", "down": "ArrowDown", "left": "ArrowLeft", "right": "ArrowRight"}


@pytest.fixture(scope="module")
def task_configs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The example configs as they are, with a short move delay (the run takes seconds)."""
    out = {}
    directory = tmp_path_factory.mktemp("task-configs")
    for name, path in (("firefighter", FIREFIGHTER), ("oriented", ORIENTED)):
        target = directory / f"{name}.toml"
        target.write_text(example(path, move_delay_ms="20", fullscreen="false"), encoding="utf-8")
        out[name] = target
    return out


def _read(page: Any) -> dict[str, str]:
    return dict(page.eval_on_selector(MAZE, "el => ({...el.dataset})"))


def _shown_state(attrs: dict[str, str]) -> str:
    """The state key the page shows: the cell, with the heading or the tank it draws."""
    if attrs["kind"] == "oriented":
        return f"{attrs['robotCell']}:{attrs['robotHeading']}"
    if attrs["kind"] == "firefighter":
        return f"{attrs['robotCell']}:{attrs['robotTank']}"
    return attrs["robotCell"]


def _check_drawing(page: Any, attrs: dict[str, str]) -> None:
    """The robot's marks are drawn, not only set as attributes."""
    if attrs["kind"] == "oriented":
        transform = page.eval_on_selector(
            "[data-testid=robot] .robot-heading", "el => getComputedStyle(el).transform"
        )
        assert (transform == "none") == (attrs["robotHeading"] == "N"), (attrs, transform)
    if attrs["kind"] == "firefighter":
        visible = page.eval_on_selector(
            "[data-testid=robot] .robot-tank", "el => getComputedStyle(el).visibility"
        )
        assert (visible == "visible") == (attrs["robotTank"] == "full"), (attrs, visible)


def _run(
    page: Any, server: LiveServer, pid: str, kind: str
) -> list[tuple[int, int, int, str, str]]:
    """The whole study with real key presses; returns (block, position, step, state, key)."""
    rng = random.Random(11)
    driver = Driver(page, rng=rng)
    shown: list[tuple[int, int, int, str, str]] = []
    page.goto(f"{server.base_url}/?participant={pid}")
    tried_down = False
    while True:
        what = driver.current(timeout=30_000)
        if what == "complete":
            return shown
        if what != "maze":
            driver.step()
            continue
        page.wait_for_selector(AWAITING)
        attrs = _read(page)
        assert attrs["kind"] == kind
        _check_drawing(page, attrs)
        if kind == "oriented" and not tried_down:
            # ArrowDown is no answer for the oriented robot: the same step is still asked
            tried_down = True
            page.keyboard.press("ArrowDown")
            page.wait_for_timeout(100)
            assert _read(page)["step"] == attrs["step"] and page.query_selector(AWAITING)
        keys = ORIENTED_PRESS if kind == "oriented" else ARROW_PRESS
        key = rng.choice(sorted(keys))
        block, position, step = int(attrs["block"]), int(attrs["mazePosition"]), int(attrs["step"])
        page.keyboard.press(keys[key])
        shown.append((block, position, step, _shown_state(attrs), key))
        page.wait_for_function(
            "([sel, step]) => { const m = document.querySelector(sel);"
            " return !m || m.dataset.step !== String(step) || m.dataset.awaiting !== 'true'; }",
            arg=[MAZE, step],
        )


def _psi(config: Path, maze: str, policy: str, layout: Path | None, kind: str) -> dict[str, Any]:
    """`python -m solver policy ... --json` for the grid of a config (or a layout file)."""
    where = ["--layout", str(layout), "--kind", kind] if layout else [str(config), "--maze", maze]
    out = subprocess.run(
        [sys.executable, "-m", "solver", "policy", *where, "--policy", policy, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    cells: dict[str, Any] = json.loads(out.stdout)["cells"]
    return cells


def _check_against_solver(
    server: LiveServer,
    pid: str,
    config: Path,
    kind: str,
    shown: list[tuple[int, int, int, str, str]],
) -> None:
    session = server.session_pk(pid)
    trials = server.query(
        "SELECT block, maze_position, maze, phase, policy, bias_order, cells, actions, states"
        " FROM trajectories WHERE session_id = ? ORDER BY block, maze_position",
        (session,),
    )
    stored = {(t["block"], t["maze_position"]): t for t in trials}
    # 1. every state the page drew is the stored trajectory's state at that step
    for block, position, step, state, _key in shown:
        assert json.loads(stored[(block, position)]["states"])[step] == state
    # 2. one stored prediction per step, with the key that was pressed and the state
    rows = server.query(
        "SELECT t.block, t.maze_position, p.step, p.predicted_action, p.state, p.robot_action"
        " FROM predictions p JOIN trajectories t ON t.id = p.trajectory_id"
        " WHERE p.session_id = ?",
        (session,),
    )
    by_step = {(r["block"], r["maze_position"], r["step"]): r for r in rows}
    assert len(by_step) == len(rows) == len(shown)
    assert sum(len(json.loads(t["actions"])) for t in trials) == len(rows)
    for block, position, step, state, key in shown:
        row = by_step[(block, position, step)]
        assert (row["predicted_action"], row["state"]) == (key, state)
    # 3. the robot's every move is epsilon-optimal for its condition's policy at that state
    psi_cache: dict[tuple[str, str], dict[str, Any]] = {}
    layout_dir = config.parent
    for t in trials:
        practice = t["phase"] == "practice"
        policy = f"mdp_b:{t['bias_order']}" if t["bias_order"] else t["policy"]
        layout = None
        if practice:  # the practice's own layout is no grid table: give it as a file
            layout = layout_dir / f"{kind}-practice.txt"
            layout.write_text(_practice_layout(config), encoding="utf-8")
        key = (t["maze"], policy)
        if key not in psi_cache:
            psi_cache[key] = _psi(config, t["maze"], policy, layout, kind)
        psi = psi_cache[key]
        states, actions = json.loads(t["states"]), json.loads(t["actions"])
        assert len(states) == len(actions) + 1
        for state, action in zip(states, actions, strict=False):
            assert action in psi[state], (t["maze"], policy, state, action, psi[state])
    assert {t["policy"] for t in trials if t["phase"] == "test"} == {
        "mdp_s", "mdp_b", "pred_action"
    }  # fmt: skip


def _practice_layout(config: Path) -> str:
    import tomllib

    return str(tomllib.loads(config.read_text(encoding="utf-8"))["study"]["practice"]["layout"])


@pytest.mark.parametrize("kind", ["firefighter", "oriented"])
def test_task_study_start_to_finish(
    page: Any,
    live_servers: Callable[[Path], LiveServer],
    task_configs: dict[str, Path],
    kind: str,
) -> None:
    config = task_configs[kind]
    server = live_servers(config)
    pid = f"{kind}-{uuid.uuid4().hex[:8]}"
    shown = _run(page, server, pid, kind)
    assert not page.js_errors, page.js_errors
    assert shown, "no prediction was asked"
    assert page.inner_text("[data-testid=complete]").strip()  # the completion code is shown
    _check_against_solver(server, pid, config, kind, shown)
    status = server.query(
        "SELECT s.status FROM sessions s JOIN participants p ON p.id = s.participant_id"
        " WHERE p.external_id = ?",
        (pid,),
    )
    assert [r["status"] for r in status] == ["completed"]
    if kind == "firefighter":  # every test trial lasts the configured 40 moves
        lengths = server.query(
            "SELECT actions FROM trajectories t JOIN sessions s ON s.id = t.session_id"
            " JOIN participants p ON p.id = s.participant_id"
            " WHERE p.external_id = ? AND t.phase = 'test'",
            (pid,),
        )
        assert {len(json.loads(r["actions"])) for r in lengths} == {40}


def test_task_captions_explain_the_marks(
    page: Any, live_servers: Callable[[Path], LiveServer], task_configs: dict[str, Path]
) -> None:
    """The legend under the grid names the fire, the water and the tank's drop (firefighter),
    and the three keys and the heading's point (oriented)."""
    expected = {
        "firefighter": ["fire", "water source", "drop on the robot: its tank is full"],
        "oriented": ["forward", "turn left", "turn right", "where the robot faces"],
    }
    for kind, words in expected.items():
        server = live_servers(task_configs[kind])
        driver = Driver(page)
        page.goto(f"{server.base_url}/?participant=caption-{kind}-{uuid.uuid4().hex[:6]}")
        driver.run_until("maze")
        text = page.inner_text("[data-testid=maze-caption]")
        for word in words:
            assert word in text, (kind, word, text)


@pytest.mark.parametrize("kind", ["firefighter", "oriented"])
def test_the_next_state_waits_for_its_acknowledgement_with_the_network_cut(
    page: Any,
    browser_context: Any,
    live_servers: Callable[[Path], LiveServer],
    task_configs: dict[str, Path],
    kind: str,
) -> None:
    """The tank or heading after a move reaches the page only in the prediction's
    acknowledgement (docs/api.md "Reveal"): before the press no page, storage or state holds
    the next states; offline, the robot stays as it was (the late note shown); once back online
    the page draws the stored trajectory's next state by itself."""
    server = live_servers(task_configs[kind])
    pid = f"{kind}-late-{uuid.uuid4().hex[:8]}"
    page.goto(f"{server.base_url}/?participant={pid}")
    driver = Driver(page)
    assert driver.run_until("maze") == "maze"
    page.wait_for_selector(AWAITING)
    prompt = read_prompt(page)
    row = server.query(
        "SELECT t.cells, t.states FROM trajectories t WHERE t.session_id = ? AND t.block = ?"
        " AND t.maze = ?",
        (server.session_pk(pid), prompt.block, prompt.maze),
    )[0]
    states = list(json.loads(row["states"]))
    step = prompt.step
    assert _shown_state(_read(page)) == states[step]
    html = page.content()
    storage = page.evaluate("() => JSON.stringify(Object.assign({}, window.localStorage))")
    state = json.loads(page.evaluate("async () => (await fetch('/api/session')).text()"))
    trial = next(
        t for t in state["trials"] if (t["block"], t["maze"]) == (prompt.block, prompt.maze)
    )
    assert trial["states"] == states[: step + 1]
    assert json.dumps(states[step + 1 :]) not in html + storage + json.dumps(state)

    browser_context.set_offline(True)
    pressed_at = time.monotonic()
    page.keyboard.press("ArrowUp")  # forward (oriented), up (firefighter)
    page.wait_for_selector("[data-testid=late]:not(.is-hidden)", timeout=3000)
    time.sleep(max(0.0, 3.0 - (time.monotonic() - pressed_at)))
    attrs = _read(page)
    assert (int(attrs["step"]), _shown_state(attrs)) == (step, states[step])
    assert page.evaluate("() => window.__study.outbox.pending") >= 1
    browser_context.set_offline(False)
    page.wait_for_selector(
        f'[data-testid=maze][data-step="{step + 1}"][data-awaiting="true"]', timeout=15000
    )
    attrs = _read(page)
    assert _shown_state(attrs) == states[step + 1]
    _check_drawing(page, attrs)
    assert page.is_hidden("[data-testid=late]")
    assert not page.js_errors, page.js_errors
