"""The experimenter's pages in Chromium, on one live study (tests/admin/conftest.py `live_study`):
the replay stepped through against the stored rows, the sessions list's state kept across its
refresh and a reload, the downloads (an SVG that parses, a PNG of the stated size, a CSV pandas
reads), the dashboard at a glance and without sideways scrolling at 1280 px, inline errors."""

from __future__ import annotations

import io
import json
import struct
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.admin.conftest import BEARER, TARGET, LiveStudy

pytestmark = pytest.mark.browser

ARROW = {"up": "↑", "down": "↓", "left": "←", "right": "→"}


def no_sideways_scroll(page: Any) -> None:
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 1280, f"{page.url} is {width} px wide"


def png_size_and_ink(data: bytes) -> tuple[int, int, bool]:
    """(width, height, whether any pixel is not white) of an 8-bit RGBA/RGB PNG."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height, depth, color = struct.unpack(">IIBB", data[16:26])
    idat, pos = b"", 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"IDAT":
            idat += data[pos + 8 : pos + 8 + length]
        pos += 12 + length
    raw = zlib.decompress(idat)
    channels = {2: 3, 6: 4}[color]
    stride = width * channels + 1
    # Unfiltered bytes are enough to see ink: any row whose filter is 0 (None) shows its pixels;
    # for filtered rows a non-zero difference means the row is not uniform.
    ink = any(
        any(b not in (0, 255) for b in raw[r * stride + 1 : (r + 1) * stride])
        for r in range(height)
    )
    assert depth == 8
    return width, height, ink


def stored_steps(study: LiveStudy, session_id: str, block: int, position: int) -> list[Any]:
    return study.query(
        "SELECT p.step, p.cell, p.predicted_action, p.robot_action, p.correct, p.rt_ms,"
        " p.early_presses FROM predictions p JOIN trajectories t ON t.id = p.trajectory_id"
        " JOIN sessions s ON s.id = p.session_id WHERE s.public_id = ? AND t.block = ?"
        " AND t.maze_position = ? ORDER BY p.step",
        (session_id, block, position),
    )


def test_replay_steps_through_the_stored_rows(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    sid = live_study.report.participants[1].session_id
    page.goto(f"{live_study.base_url}/admin/sessions/{sid}")
    page.wait_for_selector("#replay[data-ready]")
    no_sideways_scroll(page)
    trial_options = page.locator("[data-testid=replay-trial] option").all_text_contents()
    trials = live_study.query(
        "SELECT t.block, t.maze_position, t.maze, t.cells, t.actions FROM trajectories t"
        " JOIN sessions s ON s.id = t.session_id WHERE s.public_id = ?"
        " ORDER BY t.block, t.maze_position",
        (sid,),
    )
    assert len(trial_options) == len(trials)
    index = next(i for i, t in enumerate(trials) if t["block"] == 2 and t["maze_position"] == 0)
    page.select_option("[data-testid=replay-trial]", str(index))
    trial = trials[index]
    rows = stored_steps(live_study, sid, trial["block"], trial["maze_position"])
    cells, actions = json.loads(trial["cells"]), json.loads(trial["actions"])
    assert len(rows) == len(actions) > 2
    page.click("[data-testid=replay-first]")
    for row in rows:
        k = row["step"]
        page.wait_for_function(f"() => document.getElementById('replay').dataset.step === '{k}'")
        text = lambda name: page.text_content(f"[data-testid=replay-{name}]")  # noqa: E731
        assert text("cell") == row["cell"] == cells[k]
        assert text("key") == f"{ARROW[row['predicted_action']]} {row['predicted_action']}"
        assert text("move") == f"{ARROW[row['robot_action']]} {row['robot_action']}"
        assert row["robot_action"] == actions[k]
        assert text("correct") == ("✓ correct" if row["correct"] else "✗ wrong")
        assert text("rt").startswith(f"{row['rt_ms']:.1f} ms")
        assert text("early") == str(row["early_presses"])
        # the robot is drawn in the cell the row names
        robot = page.locator("[data-role=robot]")
        cell = page.locator(f"svg.replay-maze rect[data-cell='{row['cell']}']")
        rb, cb = robot.bounding_box(), cell.bounding_box()
        centre = (rb["x"] + rb["width"] / 2, rb["y"] + rb["height"] / 2)
        assert cb["x"] <= centre[0] <= cb["x"] + cb["width"], (k, row["cell"])
        assert cb["y"] <= centre[1] <= cb["y"] + cb["height"], (k, row["cell"])
        page.click("[data-testid=replay-next]")
    page.wait_for_function(
        f"() => document.getElementById('replay').dataset.step === '{len(rows)}'"
    )
    assert page.text_content("[data-testid=replay-move]").startswith("–")
    # the time line: one tick per stored key press, coloured by correctness
    presses = page.locator("[data-testid=replay-timeline] rect.press")
    assert presses.count() == len(rows)
    wrong = [r for r in rows if not r["correct"]]
    assert page.locator("rect.press[fill='#c62828']").count() == len(wrong)
    events = live_study.query(
        "SELECT e.kind FROM page_events e JOIN sessions s ON s.id = e.session_id"
        " WHERE s.public_id = ? AND e.block = ? AND e.maze_position = ?",
        (sid, trial["block"], trial["maze_position"]),
    )
    assert page.locator("[data-testid=replay-timeline] path.event").count() == len(events)
    # play runs the steps, pause stops them; back steps one back
    page.click("[data-testid=replay-first]")
    page.select_option("[data-role=speed]", "250")
    page.click("[data-testid=replay-play]")
    page.wait_for_function("() => Number(document.getElementById('replay').dataset.step) >= 2")
    page.click("[data-testid=replay-play]")
    stopped = page.get_attribute("#replay", "data-step")
    page.wait_for_timeout(800)
    assert page.get_attribute("#replay", "data-step") == stopped
    assert page.get_attribute("#replay", "data-playing") is None
    page.click("[data-testid=replay-back]")
    assert page.get_attribute("#replay", "data-step") == str(int(stopped) - 1)
    assert not page.problems, page.problems


def test_sessions_list_keeps_its_state(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    base = live_study.base_url
    page.goto(f"{base}/admin/sessions")
    no_sideways_scroll(page)
    rows = page.locator("[data-testid=session-rows] tr[data-key]")
    assert rows.count() == 5
    page.evaluate("window.__not_reloaded = true")
    # a filter: the URL says it, only the table's parts change
    page.select_option("[data-testid=filter-status]", "completed")
    page.wait_for_url("**status=completed**")
    page.select_option("[data-testid=filter-per_page]", "25")
    page.wait_for_url("**per_page=25**")
    page.wait_for_function(
        "() => document.querySelectorAll('[data-testid=session-rows] tr').length === 5"
    )
    assert page.evaluate("window.__not_reloaded") is True
    # sort by mean RT, ascending: the header link, no reload
    page.click("a[data-sort=mean_rt_ms]")
    page.wait_for_url("**sort=mean_rt_ms**")
    page.wait_for_selector("th[aria-sort=descending] a[data-sort=mean_rt_ms]")
    page.click("a[data-sort=mean_rt_ms]")
    page.wait_for_url("**dir=asc**")
    page.wait_for_function(
        "() => document.querySelector('th[aria-sort]')?.getAttribute('aria-sort') === 'ascending'"
    )
    assert page.evaluate("window.__not_reloaded") is True
    status = httpx.get(f"{base}/api/admin/status.json", headers=BEARER).json()["sessions"]
    by_rt = [s["session_id"] for s in sorted(status, key=lambda s: s["mean_rt_ms"])]
    assert [r.get_attribute("data-key") for r in rows.all()] == by_rt
    # select a participant id's text; the next automatic refresh keeps the selection
    page.evaluate(
        """() => {
        const cell = document.querySelector('[data-testid=session-rows] tr td.pid a');
        const range = document.createRange();
        range.selectNodeContents(cell);
        const sel = window.getSelection(); sel.removeAllRanges(); sel.addRange(range);
        window.__selected = sel.toString();
        window.__row = cell.closest('tr');
        }"""
    )
    stamp = page.get_attribute("[data-part=count] time", "datetime")
    page.wait_for_function(
        "s => document.querySelector('[data-part=count] time').getAttribute('datetime') !== s",
        arg=stamp,
        timeout=25_000,
    )
    assert page.evaluate("window.getSelection().toString()") == page.evaluate("window.__selected")
    assert page.evaluate("window.__row.isConnected") is True  # the row itself was kept
    assert page.evaluate("window.__not_reloaded") is True
    assert page.input_value("[data-testid=filter-status]") == "completed"
    # a reload: the same state from the URL alone
    url = page.url
    page.reload()
    assert page.url == url and page.evaluate("window.__not_reloaded") is None
    assert page.input_value("[data-testid=filter-status]") == "completed"
    assert page.input_value("[data-testid=filter-per_page]") == "25"
    assert [r.get_attribute("data-key") for r in rows.all()] == by_rt
    # pages: two per page, next, then the browser's back button
    page.goto(f"{base}/admin/sessions?per_page=2&sort=mean_rt_ms&dir=asc")
    assert page.text_content("[data-testid=page-of]").strip() == "page 1 of 3"
    first = [r.get_attribute("data-key") for r in rows.all()]
    page.click("[data-testid=next-page]")
    page.wait_for_url("**page=2**")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=page-of]').textContent.trim() === 'page 2 of 3'"
    )
    second = [r.get_attribute("data-key") for r in rows.all()]
    assert second == by_rt[2:4] and first == by_rt[:2]
    page.go_back()
    page.wait_for_function(
        "() => document.querySelector('[data-testid=page-of]').textContent.trim() === 'page 1 of 3'"
    )
    # an unusable filter in the URL: the error on the page, the default list below it
    page.goto(f"{base}/admin/sessions?started_from=yesterday")
    assert "started_from" in page.text_content("[data-testid=filter-error]")
    assert rows.count() == 5
    assert not page.problems, page.problems


def test_downloads(admin_page: Any, live_study: LiveStudy, tmp_path: Path) -> None:
    import pandas as pd

    page = admin_page
    page.goto(f"{live_study.base_url}/admin/analysis")
    no_sideways_scroll(page)
    name = "heatmap_S1_pred_action_error"
    with page.expect_download() as got:
        page.click(f"[data-testid=svg-{name}]")
    svg_path = tmp_path / "figure.svg"
    got.value.save_as(svg_path)
    root = ET.parse(svg_path).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.get("data-maze") == "S1" and root.get("data-policy") == "pred_action"
    assert got.value.suggested_filename == f"{name}.svg"
    # the downloaded file is the figure on the page
    inline = page.evaluate(f"document.querySelector('figure[data-figure={name}] svg').outerHTML")
    assert ET.tostring(ET.fromstring(inline)) == ET.tostring(root)
    # PNG, drawn by the browser at the stated size: 2x the SVG
    page.select_option("[data-testid=png-scale]", "2")
    width, height = int(float(root.get("width"))), int(float(root.get("height")))
    button = page.locator(f"[data-testid=png-{name}]")
    assert button.text_content() == f"PNG {2 * width}×{2 * height}"
    with page.expect_download() as got:
        button.click()
    png = tmp_path / "figure.png"
    got.value.save_as(png)
    assert got.value.suggested_filename == f"{name}.png"
    assert png_size_and_ink(png.read_bytes()) == (2 * width, 2 * height, True)
    # the per-maze graph too, at 3x
    page.select_option("[data-testid=png-scale]", "3")
    with page.expect_download() as got:
        page.click("[data-testid=png-errors_per_maze]")
    chart = page.locator("figure[data-figure=errors_per_maze] svg")
    w, h = (int(float(chart.get_attribute(a))) for a in ("width", "height"))
    assert png_size_and_ink(Path(got.value.path()).read_bytes()) == (3 * w, 3 * h, True)
    # CSV that pandas reads, with Table 1's rows and one label per condition
    with page.expect_download() as got:
        page.click("[data-testid=csv-table1]")
    table = pd.read_csv(io.BytesIO(Path(got.value.path()).read_bytes()))
    analysis = httpx.get(f"{live_study.base_url}/api/admin/analysis.json", headers=BEARER).json()
    assert len(table) == len(analysis["table1"]) == 3 * 3
    assert set(table["label"]) == {"MDP-s", "MDP-b", "pOAMDP"}
    concat = table[(table["policy"] == "mdp_s") & (table["maze"] == "⊕")]
    assert float(concat["err_h"].iloc[0]) == pytest.approx(
        next(r["err_h"] for r in analysis["table1"] if r["policy"] == "mdp_s" and r["maze"] == "⊕")
    )
    with page.expect_download() as got:
        page.click("[data-testid=csv-demographics]")
    demo = pd.read_csv(got.value.path())
    n = demo[(demo["population"] == "all") & (demo["measure"] == "n")]["value"]
    assert int(n.iloc[0]) == 5
    # the kinds switch opens every maze's panel of that kind
    assert page.locator("details.kind[data-kind=rt][open]").count() == 0
    page.check("[data-testid=kind-switch] input[data-kind=rt]")
    assert page.locator("details.kind[data-kind=rt][open]").count() == 2
    # a folded kind's figures arrive when shown; their PNG is drawn from them as well
    lazy = "heatmap_S2_mdp_b_rt"
    page.wait_for_selector(f"figure[data-figure={lazy}] svg.heatmap[data-kind=rt]")
    with page.expect_download() as got:
        page.click(f"[data-testid=png-{lazy}]")
    svg = page.locator(f"figure[data-figure={lazy}] svg")
    w, h = (int(float(svg.get_attribute(a))) for a in ("width", "height"))
    assert png_size_and_ink(Path(got.value.path()).read_bytes()) == (3 * w, 3 * h, True)
    assert not page.problems, page.problems


def test_dashboard_at_a_glance(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    page.context.grant_permissions(["clipboard-read", "clipboard-write"])
    base = live_study.base_url
    no_sideways_scroll(page)
    assert page.text_content("[data-testid=completed-count]") == "5"
    assert page.get_attribute("[data-testid=target-progress]", "max") == str(TARGET)
    assert page.get_attribute("[data-testid=target-progress]", "value") == "5"
    chart = page.locator("[data-testid=completions-chart] svg polyline")
    assert chart.get_attribute("data-count") == "5"
    # times: relative and local, the exact UTC time on hover
    seen = page.locator("#sessions time").first
    assert seen.text_content() in ("just now", "1 min ago", "2 min ago")
    assert "UTC" in seen.get_attribute("title")
    # session ids: shortened, with a copy button that copies the whole id
    first = page.locator("#sessions tbody tr").first
    full = first.get_attribute("data-session")
    assert first.locator("[data-testid=sid] code").text_content() == full[:8]
    first.locator("button.copy").click()
    page.wait_for_function("() => document.querySelector('#sessions button.copy').dataset.copied")
    assert page.evaluate("navigator.clipboard.readText()") == full
    # a selection in the table holds its part while a new participant arrives
    page.evaluate(
        """() => {
        const code = document.querySelector('#sessions [data-testid=sid] code');
        const range = document.createRange(); range.selectNodeContents(code);
        window.getSelection().removeAllRanges(); window.getSelection().addRange(range);
        }"""
    )
    newcomer = httpx.Client(base_url=base)
    assert newcomer.get("/", params={"participant": "arrives-later"}).status_code == 200
    assert newcomer.post("/api/consent", json={}).status_code == 200
    page.wait_for_selector("[data-testid=live-note]:not([hidden])", timeout=15_000)
    assert page.evaluate("window.getSelection().toString()") == full[:8]
    assert page.locator("#sessions td.pid", has_text="arrives-later").count() == 0
    page.evaluate("window.getSelection().removeAllRanges()")
    page.wait_for_selector("#sessions td.pid:has-text('arrives-later')", timeout=15_000)
    assert page.is_hidden("[data-testid=live-note]")
    assert page.text_content("[data-total=in_progress]") == "1"
    for path in ("/admin/sessions", "/admin/analysis"):
        page.goto(base + path)
        no_sideways_scroll(page)
    assert not page.problems, page.problems


def test_inline_errors(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    base = live_study.base_url
    # a mistyped id in the withdraw form: the dashboard again, the error beside that form
    page.fill("[data-testid=withdraw-form] input[name=target_id]", "sim-3-typo")
    page.click("[data-testid=withdraw]")
    page.wait_for_selector("[data-testid=withdraw-error]")
    assert "sim-3-typo" in page.text_content("[data-testid=withdraw-error]")
    assert page.url == f"{base}/admin#withdraw" and page.locator("#live").count() == 1
    page.fill("[data-testid=find-form] input[name=id]", "nobody-here")
    page.click("[data-testid=find-form] button")
    page.wait_for_selector("[data-testid=find-error]")
    assert "nobody-here" in page.text_content("[data-testid=find-error]")
    page.fill("[data-testid=exclusion-form] input[name=session_id]", "not-a-session")
    page.fill("[data-testid=exclusion-form] input[name=reason]", "typo")
    page.click("[data-testid=exclude]")
    assert "no session with id" in page.text_content("[data-testid=exclusion-error]")
    # the participant page: found by its participant id, an exclusion without a reason refused
    pid = live_study.report.participants[4].participant_id
    page.fill("[data-testid=find-form] input[name=id]", pid)
    page.click("[data-testid=find-form] button")
    page.wait_for_selector("[data-testid=participant-id]")
    assert page.text_content("[data-testid=participant-id]") == pid
    page.click("[data-testid=exclusion-form] [data-testid=exclude]")
    page.wait_for_selector("[data-testid=exclusion-error]")
    assert "reason" in page.text_content("[data-testid=exclusion-error]")
    assert page.url.startswith(f"{base}/admin/sessions/")
    assert not page.problems, page.problems
