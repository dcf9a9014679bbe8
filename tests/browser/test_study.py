"""The participant's study in headless Chromium: whole runs, reload, offline, keys."""

from __future__ import annotations

import json
import time
import uuid
from typing import Any

import pytest

from tests.browser.conftest import SHORT_CONFIG
from tests.browser.driver import (
    AWAITING,
    MAZE,
    Driver,
    assert_one_prediction_per_step,
    expected_steps,
    read_prompt,
    stored_predictions,
)

pytestmark = pytest.mark.browser


def participant(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def open_study(page: Any, server: Any, pid: str) -> None:
    page.goto(f"{server.base_url}/?participant={pid}")


def saving_visible(page: Any) -> bool:
    return bool(page.is_visible("[data-testid=saving]"))


def outbox_pending(page: Any) -> int:
    return int(page.evaluate("() => window.__study ? window.__study.outbox.pending : -1"))


def check_completed(server: Any, pid: str, driver: Driver) -> None:
    session_pk = server.session_pk(pid)
    n = assert_one_prediction_per_step(server, session_pk)
    assert n == len(driver.pressed), (n, len(driver.pressed))
    stored = {
        (r["block"], r["maze"], r["step"]): r["predicted_action"]
        for r in stored_predictions(server, session_pk)
    }
    for block, maze, step, key in driver.pressed:
        assert stored[(block, maze, step)] == key
    blocks = {b for (b, _m) in expected_steps(server, session_pk) if b > 0}
    q = server.query(
        "SELECT block FROM questionnaire_responses WHERE session_id = ?", (session_pk,)
    )
    assert sorted(r["block"] for r in q) == sorted(blocks)
    final = server.query(
        "SELECT rank_anticipation, rank_logic FROM final_questionnaires WHERE session_id = ?",
        (session_pk,),
    )
    assert len(final) == 1
    assert len(json.loads(final[0]["rank_anticipation"])) == len(blocks)
    status = server.query(
        "SELECT status, completion_code FROM sessions WHERE id = ?", (session_pk,)
    )
    assert status[0]["status"] == "completed"
    assert status[0]["completion_code"]


CSP_WATCH = """
window.__cspViolations = [];
document.addEventListener('securitypolicyviolation',
  (e) => window.__cspViolations.push(e.violatedDirective + ' ' + e.blockedURI));
"""


def test_whole_short_study_with_the_keyboard(page: Any, short_server: Any) -> None:
    pid = participant("full-short")
    page.add_init_script(script=CSP_WATCH)
    open_study(page, short_server, pid)
    driver = Driver(page)
    assert driver.run_until() == "complete"
    code = page.text_content("[data-testid=complete]")
    assert code and code.strip()
    assert page.get_attribute("[data-testid=progress]", "aria-valuenow") == "100"
    assert page.evaluate("() => window.__cspViolations") == []
    csp = page.evaluate("""async () => (await fetch('/')).headers.get('content-security-policy')""")
    assert csp and "script-src 'self'" in csp
    for needed in ("consent-accept", "continue", "maze", "questionnaire", "age"):
        assert needed in driver.screens
    page.wait_for_selector("[data-testid=saving]", state="hidden")
    check_completed(short_server, pid, driver)
    code_db = short_server.query(
        "SELECT completion_code FROM sessions WHERE id = ?", (short_server.session_pk(pid),)
    )[0]["completion_code"]
    assert code.strip() == code_db
    phases = {r["block"] for r in stored_predictions(short_server, short_server.session_pk(pid))}
    assert 0 in phases, "the practice maze was not answered"
    # Coming back after completion shows the code again, never a second run.
    open_study(page, short_server, pid)
    assert page.text_content("[data-testid=complete]").strip() == code_db
    assert not page.js_errors


@pytest.mark.slow
def test_whole_paper_study(page: Any, paper_server: Any) -> None:
    """All 3 x 7 mazes of the paper's config, pressing as soon as each prompt shows."""
    pid = participant("full-paper")
    open_study(page, paper_server, pid)
    driver = Driver(page)
    started = time.monotonic()
    assert driver.run_until(max_seconds=900) == "complete"
    elapsed = time.monotonic() - started
    page.wait_for_selector("[data-testid=saving]", state="hidden")
    check_completed(paper_server, pid, driver)
    steps = expected_steps(paper_server, paper_server.session_pk(pid))
    assert sum(1 for (b, _m) in steps if b > 0) == 21
    print(f"paper run: {len(driver.pressed)} predictions in {elapsed:.0f} s")
    assert not page.js_errors


def _wait_for_test_phase(driver: Driver) -> None:
    while True:
        what = driver.current()
        if what == "maze" and read_prompt(driver.page).phase == "test":
            return
        driver.step()


def test_reload_mid_maze_resumes_at_the_exact_step(page: Any, short_server: Any) -> None:
    pid = participant("reload")
    open_study(page, short_server, pid)
    driver = Driver(page)
    _wait_for_test_phase(driver)
    driver.run_predictions(3)
    # Reload straight after a key press: the response may still be in the outbox (localStorage).
    page.wait_for_selector(AWAITING)
    last = driver.predict()
    page.reload()
    page.wait_for_selector(AWAITING)
    resumed = read_prompt(page)
    assert (resumed.block, resumed.maze) == (last.block, last.maze)
    assert resumed.step == last.step + 1, f"resumed at step {resumed.step} after {last.step}"
    session_pk = short_server.session_pk(pid)
    cells = json.loads(
        short_server.query(
            "SELECT cells FROM trajectories WHERE session_id = ? AND block = ? AND maze = ?",
            (session_pk, resumed.block, resumed.maze),
        )[0]["cells"]
    )
    assert resumed.robot_cell == cells[resumed.step]
    # A second reload while awaiting: same step again, nothing answered in between.
    page.reload()
    page.wait_for_selector(AWAITING)
    assert read_prompt(page).step == resumed.step
    assert driver.run_until() == "complete"
    page.wait_for_selector("[data-testid=saving]", state="hidden")
    check_completed(short_server, pid, driver)
    reloads = short_server.query(
        "SELECT detail FROM page_events WHERE session_id = ? AND kind = 'reload'", (session_pk,)
    )
    assert len(reloads) >= 2
    assert not page.js_errors


@pytest.mark.slow
def test_twenty_seconds_offline_loses_nothing(
    page: Any, browser_context: Any, short_server: Any
) -> None:
    pid = participant("offline")
    open_study(page, short_server, pid)
    driver = Driver(page)
    _wait_for_test_phase(driver)
    driver.run_predictions(2)
    session_pk = short_server.session_pk(pid)
    page.wait_for_selector("[data-testid=saving]", state="hidden")
    before = len(stored_predictions(short_server, session_pk))

    browser_context.set_offline(True)
    offline_until = time.monotonic() + 20
    answered_offline = 0
    saw_saving = False
    while time.monotonic() < offline_until:
        what = driver.current()
        if what in {"age", "complete"}:
            break
        if what == "maze":
            driver.predict()
            answered_offline += 1
            saw_saving = saw_saving or saving_visible(page)
        else:
            driver.step()
    assert answered_offline > 0
    assert saw_saving, "the saving mark did not show while responses were pending"
    assert outbox_pending(page) > 0
    assert len(stored_predictions(short_server, session_pk)) == before
    remaining = offline_until - time.monotonic()
    if remaining > 0:
        page.wait_for_timeout(remaining * 1000)
    assert saving_visible(page)

    browser_context.set_offline(False)
    page.wait_for_selector("[data-testid=saving]", state="hidden", timeout=30_000)
    after = len(stored_predictions(short_server, session_pk))
    assert after == before + answered_offline

    # The study cannot finish while the queue holds anything: go offline again for the final page.
    assert driver.run_until("age") == "age"
    browser_context.set_offline(True)
    driver.fill_final(age=None)
    page.wait_for_timeout(3000)
    assert not page.is_visible("[data-testid=complete]")
    assert saving_visible(page)
    assert not short_server.query(
        "SELECT id FROM final_questionnaires WHERE session_id = ?", (session_pk,)
    )
    browser_context.set_offline(False)
    page.wait_for_selector("[data-testid=complete]", timeout=30_000)
    check_completed(short_server, pid, driver)
    kinds = {
        r["kind"]
        for r in short_server.query(
            "SELECT kind FROM page_events WHERE session_id = ?", (session_pk,)
        )
    }
    assert {"offline", "online"} <= kinds
    assert not page.js_errors


def test_arrow_keys_never_scroll_repeat_ignored_early_press_logged(
    page: Any, short_server: Any
) -> None:
    pid = participant("keys")
    open_study(page, short_server, pid)
    driver = Driver(page)
    _wait_for_test_phase(driver)
    # Make the page taller than the window, so that an unprevented arrow key would scroll it.
    page.evaluate(
        """() => { const s = document.createElement('div'); s.id = 'spacer';
                   s.style.height = '4000px'; document.body.appendChild(s); }"""
    )
    assert page.evaluate("() => document.documentElement.scrollHeight > innerHeight")
    driver.run_predictions(3)
    assert page.evaluate("() => [scrollX, scrollY]") == [0, 0]

    # The rest needs 4 consecutive steps (first..fourth) of one maze.
    session_pk = short_server.session_pk(pid)
    while True:
        if driver.current() != "maze":
            driver.step()
            continue
        prompt = read_prompt(page)
        n_steps = json.loads(
            short_server.query(
                "SELECT actions FROM trajectories WHERE session_id = ? AND block = ? AND maze = ?",
                (session_pk, prompt.block, prompt.maze),
            )[0]["actions"]
        )
        if len(n_steps) - prompt.step >= 4:
            break
        driver.predict()

    # Key repeat: the held key's auto-repeat is neither a prediction nor an early press.
    page.wait_for_selector(AWAITING)
    first = read_prompt(page)
    page.keyboard.down("ArrowLeft")  # taken for `first`
    page.keyboard.down("ArrowLeft")  # repeat during the move delay
    page.wait_for_selector(AWAITING)
    second = read_prompt(page)
    assert second.step == first.step + 1
    page.keyboard.down("ArrowLeft")  # repeat while awaiting: ignored
    page.wait_for_timeout(150)
    assert page.get_attribute(MAZE, "data-awaiting") == "true"
    assert read_prompt(page).step == second.step
    page.keyboard.up("ArrowLeft")
    page.keyboard.press("ArrowUp")  # the prediction for `second`
    # Early press: during the move delay, before the next position is painted.
    page.keyboard.press("ArrowRight")
    page.wait_for_selector(AWAITING)
    third = read_prompt(page)
    assert third.step == second.step + 1
    page.keyboard.press("ArrowDown")
    # Other keys are ignored.
    page.wait_for_selector(AWAITING)
    fourth = read_prompt(page)
    page.keyboard.press("a")
    page.keyboard.press("Space")
    page.wait_for_timeout(100)
    assert read_prompt(page).step == fourth.step
    assert page.get_attribute(MAZE, "data-awaiting") == "true"
    assert page.evaluate("() => [scrollX, scrollY]") == [0, 0]
    page.wait_for_selector("[data-testid=saving]", state="hidden")

    rows = {
        r["step"]: r
        for r in stored_predictions(short_server, session_pk)
        if (r["block"], r["maze"]) == (first.block, first.maze)
    }
    assert rows[first.step]["predicted_action"] == "left"
    assert rows[first.step]["early_presses"] == 0
    assert rows[second.step]["predicted_action"] == "up"
    assert rows[second.step]["early_presses"] == 0, "a key repeat was counted"
    assert rows[third.step]["predicted_action"] == "down"
    assert rows[third.step]["early_presses"] == 1
    assert rows[third.step]["rt_ms"] >= 0
    early = short_server.query(
        "SELECT step, detail FROM page_events WHERE session_id = ? AND kind = 'early_press'",
        (session_pk,),
    )
    assert [r["step"] for r in early] == [third.step]
    assert not page.js_errors


@pytest.fixture
def fullscreen_redirect_server(live_servers: Any, tmp_path_factory: Any) -> Any:
    """short.toml with full screen offered and a Prolific-style completion redirect."""
    text = SHORT_CONFIG.read_text()
    for old, new in (
        ("fullscreen = false", "fullscreen = true"),
        ('completion_redirect = ""', f'completion_redirect = "{REDIRECT_BASE}?cc={{code}}"'),
    ):
        assert old in text, old
        text = text.replace(old, new)
    config = tmp_path_factory.mktemp("configs") / "short-fullscreen-redirect.toml"
    config.write_text(text)
    return live_servers(config)


REDIRECT_BASE = "https://panel.example.org/complete"


def test_page_events_are_logged_and_completion_redirects(
    page: Any, fullscreen_redirect_server: Any
) -> None:
    """Full screen entered and left, blur/focus and hidden/visible are stored as page events;
    after completion the page sends the participant on to the redirect URL with the code."""
    server = fullscreen_redirect_server
    landed: list[str] = []

    def panel(route: Any) -> None:
        landed.append(route.request.url)
        route.fulfill(status=200, content_type="text/html", body="<p>back at the panel</p>")

    page.route(f"{REDIRECT_BASE}*", panel)
    pid = participant("events")
    open_study(page, server, pid)
    # Page events are a session's: there is none before consent, so agree first.
    driver = Driver(page)
    assert driver.step() == "consent-accept"
    page.wait_for_selector("[data-testid=continue]")
    page.click("[data-testid=fullscreen]")
    page.wait_for_function("() => document.fullscreenElement !== null")
    page.evaluate("() => document.exitFullscreen()")
    page.wait_for_function("() => document.fullscreenElement === null")
    # The race CI once met: entered and left so fast that both changes were handled after the
    # exit, when document.fullscreenElement was already null. Two change events handled in that
    # state must still read as one enter and one exit.
    page.evaluate(
        """() => {
        document.dispatchEvent(new Event('fullscreenchange'));
        document.dispatchEvent(new Event('fullscreenchange'));
      }"""
    )
    # Headless Chromium never loses focus or visibility by itself: the browser's own events are
    # dispatched, and the page must log each of them.
    page.evaluate(
        """() => {
        window.dispatchEvent(new Event('blur'));
        window.dispatchEvent(new Event('focus'));
        for (const state of ['hidden', 'visible']) {
          Object.defineProperty(document, 'visibilityState', {value: state, configurable: true});
          document.dispatchEvent(new Event('visibilitychange'));
        }
      }"""
    )
    assert driver.run_until() == "complete"
    code = page.text_content("[data-testid=complete]").strip()
    assert page.get_attribute("[data-testid=redirect]", "href") == f"{REDIRECT_BASE}?cc={code}"
    page.wait_for_url(f"{REDIRECT_BASE}?cc={code}", timeout=15_000)
    assert landed == [f"{REDIRECT_BASE}?cc={code}"]
    kinds = [
        r["kind"]
        for r in server.query(
            "SELECT kind FROM page_events WHERE session_id = ? ORDER BY id",
            (server.session_pk(pid),),
        )
    ]
    for kind in (
        "fullscreen_enter",
        "fullscreen_exit",
        "blur",
        "focus",
        "visibility_hidden",
        "visibility_visible",
    ):
        assert kind in kinds, (kind, kinds)
    fullscreen = [kind for kind in kinds if kind.startswith("fullscreen_")]
    assert fullscreen == ["fullscreen_enter", "fullscreen_exit"] * 2, kinds
    assert kinds.index("visibility_hidden") < kinds.index("visibility_visible")
    assert not page.js_errors
