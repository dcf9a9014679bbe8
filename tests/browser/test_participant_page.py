"""The participant's page in real Chromium (issue 10 items 1, 4, 5): the move shown only after its
acknowledgement (and the calm late note with the network cut), the neutral key echo, no layout
shift during a maze, keyboard focus, every text from the config, the device check, the colour
contrast of what is rendered, and declining consent."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

from tests.browser.driver import AWAITING, Driver, read_prompt
from tests.browser.test_study import open_study, participant

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "study_configs" / "short.toml"


def session_rows(server: Any, pid: str) -> list[Any]:
    return server.query(
        "SELECT s.id FROM sessions s JOIN participants p ON p.id = s.participant_id"
        " WHERE p.external_id = ?",
        (pid,),
    )


def trajectory(server: Any, pid: str, block: int, maze: str) -> list[str]:
    row = server.query(
        "SELECT t.cells FROM trajectories t JOIN sessions s ON s.id = t.session_id"
        " JOIN participants p ON p.id = s.participant_id"
        " WHERE p.external_id = ? AND t.block = ? AND t.maze = ?",
        (pid, block, maze),
    )[0]
    return list(json.loads(row["cells"]))


def to_first_maze(page: Any, server: Any, prefix: str) -> tuple[Driver, str]:
    pid = participant(prefix)
    open_study(page, server, pid)
    driver = Driver(page)
    assert driver.run_until("maze") == "maze"
    page.wait_for_selector(AWAITING)
    return driver, pid


# ---- reveal after the acknowledgement ---------------------------------------------------------


def test_the_move_waits_for_its_acknowledgement_with_the_network_cut(
    page: Any, browser_context: Any, short_server: Any
) -> None:
    driver, pid = to_first_maze(page, short_server, "late-ack")
    # Nothing on the page knows the next cell before the prediction is acknowledged.
    prompt = read_prompt(page)
    cells = trajectory(short_server, pid, prompt.block, prompt.maze)
    html = page.content()
    storage = page.evaluate("() => JSON.stringify(Object.assign({}, window.localStorage))")
    state = page.evaluate("async () => (await fetch('/api/session')).text()")
    assert json.dumps(cells) not in html + storage + state
    assert json.loads(state)["trials"][0]["cells"] == cells[: prompt.step + 1]

    browser_context.set_offline(True)
    pressed_at = time.monotonic()
    driver.predict("up")
    page.wait_for_selector("[data-testid=late]:not(.is-hidden)", timeout=3000)
    shown_after = time.monotonic() - pressed_at
    assert 0.9 <= shown_after <= 2.5, shown_after  # ~1 s, not at once and not never
    assert page.get_attribute("[data-testid=late]", "role") == "status"
    time.sleep(max(0.0, 5.0 - (time.monotonic() - pressed_at)))
    # Five seconds offline: still at the same cell, the press kept in the outbox.
    after = read_prompt(page)
    assert (after.step, after.robot_cell) == (prompt.step, prompt.robot_cell)
    assert page.evaluate("() => window.__study.outbox.pending") >= 1
    browser_context.set_offline(False)
    # The task goes on by itself once the acknowledgement arrives.
    page.wait_for_selector(
        f'[data-testid=maze][data-step="{prompt.step + 1}"][data-awaiting="true"]', timeout=15000
    )
    assert read_prompt(page).robot_cell == cells[prompt.step + 1]
    assert page.is_hidden("[data-testid=late]")
    assert not page.js_errors


def test_key_echo_is_neutral_and_brief(page: Any, short_server: Any) -> None:
    driver, _pid = to_first_maze(page, short_server, "echo")
    page.evaluate(
        """() => {
          window.__echo = [];
          const echo = document.querySelector('[data-testid=key-echo]');
          new MutationObserver(() => window.__echo.push(
            [performance.now(), echo.textContent, echo.dataset.key || null,
             document.querySelector('[data-testid=maze]').className])
          ).observe(echo, {childList: true, characterData: true, subtree: true, attributes: true});
        }"""
    )
    t0 = page.evaluate("() => performance.now()")
    driver.predict("left")
    page.wait_for_function("() => window.__echo.some(e => e[1] === '')", timeout=3000)
    log = page.evaluate("() => window.__echo")
    shown = [e for e in log if e[1] == "←"]
    cleared = [e for e in log if e[1] == "" and shown and e[0] > shown[0][0]]
    assert shown and shown[0][2] == "left" and shown[0][0] - t0 < 100
    assert cleared and 100 <= cleared[0][0] - shown[0][0] <= 400  # ~150 ms
    assert all("feedback" not in e[3] for e in log)  # never right or wrong


# ---- layout stability and keyboard ---------------------------------------------------------------

LAYOUT_SHIFTS = """
window.__shifts = [];
new PerformanceObserver((list) => {
  for (const e of list.getEntries()) window.__shifts.push([e.startTime, e.value]);
}).observe({type: 'layout-shift', buffered: true});
"""


def test_no_layout_shift_during_a_maze(page: Any, short_server: Any) -> None:
    page.add_init_script(script=LAYOUT_SHIFTS)
    driver, _pid = to_first_maze(page, short_server, "cls")
    # A test maze, from its first awaited step to its end: every shift there counts, even those
    # right after a key press (which the CLS score itself would forgive).
    while driver.current() != "maze" or read_prompt(page).phase == "practice":
        driver.step()
    page.wait_for_selector(AWAITING)
    start = page.evaluate("() => performance.now()")
    maze = read_prompt(page).maze
    presses = 0
    while True:
        what = driver.current()
        if what != "maze" or read_prompt(page).maze != maze:
            break
        page.wait_for_selector(AWAITING)
        driver.predict()
        presses += 1
        page.wait_for_function(
            "() => { const m = document.querySelector('[data-testid=maze]');"
            " return !m || m.dataset.awaiting === 'true' || m.dataset.done === 'true'; }"
        )
        if page.get_attribute("[data-testid=maze]", "data-done") == "true":
            break
    end = page.evaluate("() => performance.now()")
    shifts = page.evaluate("() => window.__shifts")
    during = [v for t, v in shifts if start <= t <= end]
    assert presses >= 2
    assert sum(during) == 0, during
    # The instrument sees a shift when there is one: push the screen down by 80 px.
    page.evaluate(
        """() => { const d = document.createElement('div'); d.style.height = '80px';
                   document.getElementById('app').prepend(d); }"""
    )
    page.wait_for_function("() => window.__shifts.some(([t, v]) => v > 0)", timeout=5000)


def test_keyboard_focus_on_every_screen(page: Any, short_server: Any) -> None:
    pid = participant("focus")
    open_study(page, short_server, pid)
    driver = Driver(page)
    active = "() => document.activeElement && document.activeElement.dataset.testid"
    page.wait_for_selector("[data-testid=consent-accept]")
    assert page.evaluate(active) == "consent-accept"
    page.keyboard.press("Enter")  # Enter agrees
    page.wait_for_selector("[data-testid=continue]")
    assert page.evaluate(active) == "continue"
    seen = set()
    while (what := driver.current()) not in ("complete",):
        if what == "questionnaire" and "questionnaire" not in seen:
            page.keyboard.press("Tab")
            assert page.evaluate("() => document.activeElement.name") == "anticipation"
            seen.add(what)
        if what == "age" and "age" not in seen:
            page.keyboard.press("Tab")
            assert page.evaluate("() => document.activeElement.id") == "age"
            # An invalid submit marks the field and brings it into view.
            page.click("[data-testid=submit]")
            assert page.get_attribute("[data-testid=age]", "aria-invalid") == "true"
            assert page.evaluate("() => document.activeElement.id") == "age"
            seen.add(what)
        if what == "continue":
            assert page.evaluate(active) == "continue"
        driver.step()
    assert seen == {"questionnaire", "age"}


# ---- every text from the config ----------------------------------------------------------------

TEXTS = {
    "consent_html": "<p>CONSENT-TXT-1</p>",
    "consent_contact_html": "<p>CONTACT-TXT-2</p>",
    "consent_ethics_html": "<p>ETHICS-TXT-3</p>",
    "consent_withdraw_html": "<p>WITHDRAW-TXT-4</p>",
    "declined_html": "<p>DECLINED-TXT-5</p>",
    "instructions_html": "<p>INSTRUCT-TXT-6</p>",
    "practice_intro_html": "<p>PRACTICE-TXT-7</p>",
    "test_intro_html": "<p>TEST-TXT-8</p>",
    "first_block_intro_html": "<p>FIRSTBLOCK-TXT-9 {color} {marker}</p>",
    "block_intro_html": "<p>LATERBLOCK-TXT-10 {color}</p>",
    "questionnaire_intro_html": "<p>QINTRO-TXT-11 {color}</p>",
    "final_intro_html": "<p>FINAL-TXT-12</p>",
    "completion_html": "<p>DONE-TXT-13</p>",
}
FINAL_KEYS = {
    "age_min": "21",
    "age_max": "99",
    "rank_anticipation_prompt": '"RANKA-TXT-14"',
    "rank_logic_prompt": '"RANKL-TXT-15"',
}
LABELS = [f"LIKERT-{i}" for i in range(1, 8)]
ITEMS = {"anticipation": "ITEM-A-16", "logic": "ITEM-L-17", "surprise": "ITEM-S-18"}


def changed_config(tmp: Path) -> Path:
    text = SHORT.read_text(encoding="utf-8")
    texts = "[study.texts]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in TEXTS.items())
    text = re.sub(r"\[study\.texts\]\n(?:[a-z_]+ = .*\n)+", texts, text)
    items = ",\n".join(f'  {{ name = "{k}", text = "{v}" }}' for k, v in ITEMS.items())
    text = re.sub(r"likert_labels = \[.*\]", f"likert_labels = {json.dumps(LABELS)}", text)
    text = re.sub(r"items = \[\n(?:.*\n)*?\]", f"items = [\n{items},\n]", text)
    for key, value in FINAL_KEYS.items():
        text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
        if f"{key} = {value}" not in text:
            text = text.replace("[study.final]\n", f"[study.final]\n{key} = {value}\n")
    text = text.replace('id = "short-v1"', 'id = "short-texts-v1"')
    path = tmp / "texts.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def texts_server(live_servers: Any, tmp_path_factory: Any) -> Any:
    return live_servers(changed_config(tmp_path_factory.mktemp("texts")))


def contrast(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    def lum(rgb: tuple[float, ...]) -> float:
        c = [x / 255 for x in rgb[:3]]
        c = [x / 12.92 if x <= 0.04045 else ((x + 0.055) / 1.055) ** 2.4 for x in c]
        return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]

    hi, lo = sorted((lum(a), lum(b)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)


def rgb(css: str) -> tuple[float, ...]:
    return tuple(float(x) for x in re.findall(r"[\d.]+", css)[:3])


RENDERED_COLORS = """() => {
  const style = (sel) => getComputedStyle(document.querySelector(sel)).backgroundColor;
  return {robot: style('[data-testid=robot]'), floor: style('.cell-floor'),
          goal: style('.cell-goal'),
          marker: document.querySelector('[data-testid=robot]').textContent};
}"""


def test_every_text_comes_from_the_config_once(page: Any, texts_server: Any) -> None:
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text) if m.type == "error" else None)
    pid = participant("texts")
    open_study(page, texts_server, pid)
    driver = Driver(page)
    seen: dict[str, int] = {}
    robots: dict[str, dict[str, str]] = {}
    while True:
        what = driver.current()
        screen = page.inner_text("#app")
        for marker in [*TEXTS.values(), *FINAL_KEYS.values(), *LABELS, *ITEMS.values()]:
            needle = re.sub(r"<[^>]+>|\{[a-z]+\}", "", marker).strip().strip('"')
            if needle and needle in screen:
                seen[needle] = max(seen.get(needle, 0), screen.count(needle))
        for stale in ("previous robot", "About the", "Thank you!", "Your impressions"):
            assert stale not in screen, (stale, what)
        if what == "maze":
            colors = page.evaluate(RENDERED_COLORS)
            robots.setdefault(colors["robot"], colors)
        if what == "age":
            assert page.get_attribute("[data-testid=age]", "min") == "21"
            assert page.get_attribute("[data-testid=age]", "max") == "99"
            page.fill("[data-testid=age]", "20")
            page.click("[data-testid=submit]")
            assert "between 21 and 99" in page.inner_text("[data-testid=form-error]")
            option = page.inner_text("select[name=rank_logic_1] option:nth-child(2)")
            assert option[0] in "●▲■◆"  # the robot's marker in the ranking choices
        if what == "complete":
            break
        driver.step()
    expected = {
        re.sub(r"<[^>]+>|\{[a-z]+\}", "", v).strip().strip('"')
        for v in [*TEXTS.values(), *FINAL_KEYS.values(), *LABELS, *ITEMS.values()]
    } - {"DECLINED-TXT-5", "21", "99"}
    assert expected <= set(seen), expected - set(seen)
    # Each text once on its screen; the Likert labels once per statement (three statements).
    times = {k: (len(ITEMS) if k in LABELS else 1) for k in seen}
    assert seen == times, {k: n for k, n in seen.items() if n != times[k]}
    # Every robot (practice and the three of the test) against the floor and the goal, from the
    # colours Chromium rendered; each has its own marker.
    assert len(robots) == 4, robots
    assert len({c["marker"] for c in robots.values()}) == 4
    for c in robots.values():
        for other in ("floor", "goal"):
            ratio = contrast(rgb(c["robot"]), rgb(c[other]))
            assert ratio >= 3.0, (c, other, ratio)
    icon = page.evaluate("async () => { const r = await fetch('/favicon.ico'); return r.status; }")
    assert icon == 200
    assert console == [] and not page.js_errors


def test_declining_consent_ends_politely_and_stores_nothing(page: Any, texts_server: Any) -> None:
    pid = participant("decline")
    open_study(page, texts_server, pid)
    page.click("[data-testid=consent-decline]")
    page.wait_for_selector("[data-testid=declined]")
    assert "DECLINED-TXT-5" in page.inner_text("#app")
    assert session_rows(texts_server, pid) == []
    assert texts_server.query("SELECT id FROM participants WHERE external_id = ?", (pid,)) == []


# ---- the device check ----------------------------------------------------------------------------


def test_a_touch_only_device_is_asked_to_come_back_on_a_computer(
    pw_browser: Any, short_server: Any
) -> None:
    context = pw_browser.new_context(
        viewport={"width": 390, "height": 844}, has_touch=True, is_mobile=True
    )
    try:
        page = context.new_page()
        pid = participant("phone")
        open_study(page, short_server, pid)
        page.wait_for_selector("[data-testid=device-problems]")
        kinds = page.eval_on_selector_all(
            "[data-problem]", "els => els.map(e => e.dataset.problem)"
        )
        assert "touch" in kinds
        assert "computer" in page.inner_text("[data-problem=touch]")
        assert page.query_selector("[data-testid=consent-accept]") is None
        assert session_rows(short_server, pid) == []
    finally:
        context.close()


def test_a_small_window_is_asked_to_grow_live(pw_browser: Any, short_server: Any) -> None:
    context = pw_browser.new_context(viewport={"width": 900, "height": 560})
    try:
        page = context.new_page()
        pid = participant("small")
        open_study(page, short_server, pid)
        page.wait_for_selector("[data-problem=window]")
        assert "900 × 560" in page.inner_text("[data-problem=window]")
        page.set_viewport_size({"width": 980, "height": 700})
        page.wait_for_function(
            "() => document.querySelector('[data-problem=window]')?.textContent.includes('980')"
        )
        page.set_viewport_size({"width": 1024, "height": 640})
        page.wait_for_selector("[data-testid=consent-accept]")
        assert session_rows(short_server, pid) == []
    finally:
        context.close()


def test_every_screen_fits_1024_by_640(pw_browser: Any, short_server: Any) -> None:
    context = pw_browser.new_context(viewport={"width": 1024, "height": 640})
    try:
        page = context.new_page()
        open_study(page, short_server, participant("fit"))
        driver = Driver(page)
        sizes = (
            "() => [document.documentElement.scrollWidth, document.documentElement.scrollHeight]"
        )
        checked = set()
        while True:
            what = driver.current()
            width, height = page.evaluate(sizes)
            assert width <= 1024 and height <= 640, (what, width, height)  # no scrolling
            checked.add(what)
            if what == "complete":
                break
            driver.step()
        assert {"consent-accept", "continue", "maze", "questionnaire", "age"} <= checked
    finally:
        context.close()


def test_a_pilot_run_skips_mazes_and_blocks_and_completes(page: Any, short_server: Any) -> None:
    import httpx

    made = httpx.post(
        f"{short_server.base_url}/api/admin/pilot-links",
        headers={"Authorization": "Bearer browser-test-admin-token-91c2d"},
    )
    assert made.status_code == 200, made.text
    url = made.json()["url"]
    pid = re.search(r"participant=([^&]+)", url).group(1)  # type: ignore[union-attr]
    page.goto(short_server.base_url + url)
    driver = Driver(page)
    assert driver.step() == "consent-accept"
    page.wait_for_selector("[data-testid=pilot-bar]", state="visible")
    # Practice: skip the maze at once; block 1: skip the whole block from its first maze.
    assert driver.run_until("maze") == "maze"
    assert read_prompt(page).phase == "practice"
    page.click("[data-testid=pilot-skip-maze]")
    assert driver.run_until("maze") == "maze"
    assert read_prompt(page).block == 1
    page.click("[data-testid=pilot-skip-block]")
    assert driver.current() == "questionnaire"  # the block's questionnaire is still asked
    assert driver.run_until() == "complete"
    rows = short_server.query(
        "SELECT s.pilot, s.status, t.block, count(p.id) AS n FROM sessions s"
        " JOIN participants pa ON pa.id = s.participant_id"
        " JOIN trajectories t ON t.session_id = s.id"
        " LEFT JOIN predictions p ON p.trajectory_id = t.id"
        " WHERE pa.external_id = ? GROUP BY t.id",
        (pid,),
    )
    assert {(r["pilot"], r["status"]) for r in rows} == {(1, "completed")}
    by_block: dict[int, int] = {}
    for r in rows:
        by_block[r["block"]] = by_block.get(r["block"], 0) + r["n"]
    assert by_block[0] == 0 and by_block[1] == 0  # skipped
    assert by_block[2] > 0 and by_block[3] > 0  # answered


def test_a_real_participant_has_no_pilot_bar(page: Any, short_server: Any) -> None:
    open_study(page, short_server, participant("no-pilot"))
    Driver(page).step()
    page.wait_for_selector("[data-testid=continue]")
    assert page.is_hidden("[data-testid=pilot-bar]")
