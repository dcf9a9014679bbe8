"""The studies page and the designer in Chromium, on one live server for the module (short.toml,
one simulated participant): the list and its actions (open, pause, close, copy the participant
link, a new draft from text, duplicate), painting a maze rewrites its layout lines and, once
saved, the arrows; an error typed into the text is shown beside its line; a trajectory plays;
"preview as participant" opens the pilot's study page in a new tab."""

from __future__ import annotations

import re
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import update

from server.app import create_app
from server.clock import utcnow
from server.db.models import ParticipantSession
from server.study.config import load_config_text
from tests.admin.conftest import BEARER, SHORT, LiveStudy, ThreadServer, make_settings

pytestmark = pytest.mark.browser

SHORT_TEXT = SHORT.read_text(encoding="utf-8")
FILE_STUDY = "short-v1"
ORIENTED = SHORT.parent / "oriented.toml"


@pytest.fixture(scope="module")
def live_study(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveStudy]:
    """This module's server: short.toml and one participant through (its counts on the list)."""
    from server import simulate

    tmp = tmp_path_factory.mktemp("studies-pages")
    app = create_app(make_settings(tmp, SHORT))
    with ThreadServer(app) as server:
        report = simulate.run(server.base_url, 1, observer="model", seed=5, timeout_s=300)
        assert report.completed == 1, [p.error for p in report.participants if not p.ok]
        study = LiveStudy(server, tmp / "admin.sqlite3", report)
        study.app = app  # type: ignore[attr-defined]
        yield study


def api(study: LiveStudy) -> httpx.Client:
    return httpx.Client(base_url=study.base_url, headers=BEARER, timeout=60)


def make_draft(study: LiveStudy, slug: str) -> str:
    text = SHORT_TEXT.replace(f'id = "{FILE_STUDY}"', f'id = "{slug}"', 1)
    with api(study) as c:
        r = c.post("/api/admin/studies", json={"config_toml": text})
        assert r.status_code == 201, r.text
    return text


def left_midway_long_ago(study: LiveStudy, participant: str) -> None:
    """A real session of the file study, consented and then not seen for 61 minutes."""
    with httpx.Client(base_url=study.base_url, timeout=60) as c:
        assert c.get("/", params={"participant": participant}).status_code == 200
        assert c.post("/api/consent", json={}).status_code == 200
        session_id = c.get("/api/session").json()["session_id"]
    app = study.app  # type: ignore[attr-defined]
    with app.state.services.sessionmaker() as db:
        db.execute(
            update(ParticipantSession)
            .where(ParticipantSession.public_id == session_id)
            .values(last_seen_at=utcnow() - timedelta(minutes=61))
        )
        db.commit()


def unexpected(page: Any, *allowed: str) -> list[str]:
    """page.problems less the refusals a test provokes (`allowed`: substrings of "STATUS URL")."""
    return [p for p in page.problems if not any(a in p for a in allowed)]


def no_sideways_scroll(page: Any) -> None:
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 1280, f"{page.url} is {width} px wide"


def row(page: Any, slug: str) -> Any:
    return page.locator(f"tr[data-slug='{slug}']")


def wait_status(page: Any, slug: str, status: str) -> None:
    page.wait_for_selector(f"tr[data-slug='{slug}'][data-status='{status}']")


def test_studies_page_lists_studies_and_changes_status(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    make_draft(live_study, "list-a-v1")
    # One participant left midway long ago: counted in progress, and shown as abandoned.
    left_midway_long_ago(live_study, "left-long-ago")
    page.goto(f"{live_study.base_url}/admin/studies")
    page.wait_for_selector("#studies[data-ready]")
    no_sideways_scroll(page)
    slugs = page.locator("tr[data-slug]").evaluate_all("rs => rs.map(r => r.dataset.slug)")
    assert slugs[:1] == [FILE_STUDY] and "list-a-v1" in slugs
    file_row = row(page, FILE_STUDY)
    assert file_row.locator("[data-testid=study-link]").get_attribute("href") == (
        f"/admin/studies/{FILE_STUDY}"
    )
    assert file_row.locator("[data-testid=dashboard-link]").get_attribute("href") == (
        f"/admin/studies/{FILE_STUDY}/dashboard"
    )
    assert file_row.get_attribute("data-status") == "open"
    counts = file_row.locator("td.counts").inner_text()
    assert "1 in progress (1 abandoned)" in counts and "1 completed" in counts, counts
    time = file_row.locator("time")
    created = live_study.query(
        "SELECT created_at FROM study_registry WHERE slug = ?", (FILE_STUDY,)
    )
    utc = str(created[0]["created_at"]).replace("T", " ")[:19]
    assert time.get_attribute("title").startswith(f"{utc} UTC · local ")  # the exact UTC on hover
    assert re.match(r"^(just now|\d+ min ago)$", time.inner_text())

    # Its TOML downloads as the stored text, byte for byte.
    with page.expect_download() as download:
        file_row.locator(f"[data-testid=toml-{FILE_STUDY}]").click()
    assert download.value.suggested_filename == f"{FILE_STUDY}.toml"
    assert Path(download.value.path()).read_text(encoding="utf-8") == SHORT_TEXT

    # A draft: only "Open"; open: pause and close; paused: open again and close; closed: none.
    draft = row(page, "list-a-v1")
    assert draft.locator("button[data-action]").evaluate_all(
        "bs => bs.map(b => b.dataset.action)"
    ) == ["open"]
    draft.locator("[data-action=open]").click()
    wait_status(page, "list-a-v1", "open")
    assert row(page, "list-a-v1").locator("output").inner_text() == "Now open."
    assert row(page, "list-a-v1").locator("button[data-action]").evaluate_all(
        "bs => bs.map(b => b.dataset.action)"
    ) == ["pause", "close"]
    row(page, "list-a-v1").locator("[data-action=pause]").click()
    wait_status(page, "list-a-v1", "paused")
    close = row(page, "list-a-v1").locator("[data-action=close]")
    close.click()  # the first click asks: closing is final
    assert "click again" in row(page, "list-a-v1").locator("output").inner_text()
    assert row(page, "list-a-v1").get_attribute("data-status") == "paused"
    close.click()
    wait_status(page, "list-a-v1", "closed")
    assert row(page, "list-a-v1").locator("button[data-action]").count() == 0
    with api(live_study) as c:
        assert c.get("/api/admin/studies/list-a-v1").json()["status"] == "closed"

    # The participant link's copy button copies the full per-study link.
    copy = row(page, "list-a-v1").locator("td.links button.copy")
    copy.click()
    page.wait_for_function("(b) => b.dataset.copied !== undefined", arg=copy.element_handle())
    assert copy.get_attribute("data-copied") == f"{live_study.base_url}/s/list-a-v1/?participant="
    assert unexpected(page) == []


def test_new_study_from_text_and_its_refusal(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    page.goto(f"{live_study.base_url}/admin/studies")
    page.wait_for_selector("#studies[data-ready]")
    page.fill("#new-text", SHORT_TEXT)  # the file study's own id: 409
    page.click("[data-testid=create-study]")
    out = page.locator("[data-testid=create-outcome]")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=create-outcome]').textContent"
    )
    assert out.inner_text().startswith("Not created:") and FILE_STUDY in out.inner_text()
    page.fill("#new-text", SHORT_TEXT.replace(f'id = "{FILE_STUDY}"', 'id = "pasted-v1"', 1))
    page.click("[data-testid=create-study]")
    page.wait_for_selector("tr[data-slug='pasted-v1'][data-status='draft']")
    assert out.inner_text().startswith("Draft pasted-v1 made.")
    assert out.locator("a").get_attribute("href") == "/admin/studies/pasted-v1"
    # a draft may be deleted (it asks twice); an open study offers no delete
    assert row(page, FILE_STUDY).locator(f"[data-testid=delete-{FILE_STUDY}]").count() == 0
    delete = row(page, "pasted-v1").locator("[data-testid=delete-pasted-v1]")
    delete.click()
    assert "click again" in row(page, "pasted-v1").locator("output").inner_text()
    delete.click()
    page.wait_for_selector("tr[data-slug='pasted-v1']", state="detached")
    assert page.inner_text("[data-testid=deleted]") == "Draft pasted-v1 deleted."
    with api(live_study) as c:
        assert c.get("/api/admin/studies/pasted-v1").status_code == 404
    assert unexpected(page, "409 ") == []


def test_duplicate_and_pilot_link_from_the_list(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    page.goto(f"{live_study.base_url}/admin/studies")
    page.wait_for_selector("#studies[data-ready]")
    before = page.locator("tr[data-slug]").count()
    row(page, FILE_STUDY).locator(f"[data-testid=duplicate-{FILE_STUDY}]").click()
    page.wait_for_function(
        f"() => document.querySelectorAll('tr[data-slug]').length === {before + 1}"
    )
    link = row(page, FILE_STUDY).locator("[data-testid=new-draft-link]")
    made = link.get_attribute("href").rsplit("/", 1)[1]
    wait_status(page, made, "draft")
    with api(live_study) as c:
        text = c.get(f"/api/admin/studies/{made}").json()["config_toml"]
    assert f'id = "{made}"' in text
    # the "New study" form's copy: the chosen study duplicated, the outcome beside that form
    page.select_option("[data-role=copy-of]", FILE_STUDY)
    page.click("[data-testid=duplicate-selected]")
    out = page.locator("[data-testid=copy-outcome]")
    out.locator("[data-testid=new-draft-link]").wait_for()
    second = out.locator("a").get_attribute("href").rsplit("/", 1)[1]
    assert second != made
    wait_status(page, second, "draft")
    row(page, FILE_STUDY).locator(f"[data-testid=pilot-{FILE_STUDY}]").click()
    pilot = row(page, FILE_STUDY).locator("[data-testid=pilot-link]")
    pilot.wait_for()
    assert re.search(r"/\?participant=pilot-[^&]+&pilot=", pilot.get_attribute("href"))
    assert unexpected(page) == []


def test_the_pages_layouts_are_the_loaders_grids(admin_page: Any, live_study: LiveStudy) -> None:
    """static/admin/layouts.js finds every layout the loader parses, row for row, at the text's
    own lines: the shipped configs and the odd shapes a hand-written text has."""
    page = admin_page
    page.goto(f"{live_study.base_url}/admin/studies")
    # literal quotes, a blank first line, the closing quotes on the last row's line
    odd = SHORT_TEXT.replace('layout = """\n#######', "layout = '''\n\n#######", 1)
    odd = odd.replace('##...G#\n#######\n"""', "##...G#\n#######'''", 1)
    assert odd.count("'''") == 2
    texts = [SHORT_TEXT, odd] + [
        (SHORT.parent / name).read_text(encoding="utf-8")
        for name in ("paper.toml", "firefighter.toml", "oriented.toml")
    ]
    for text in texts:
        loaded = load_config_text(text, "x.toml")
        found = page.evaluate(
            "async (t) => (await import('/static/admin/layouts.js')).findLayouts(t)", text
        )
        by_name = {f["name"]: f for f in found}
        lines = text.split("\n")
        assert set(loaded.grids) <= set(by_name)
        for name, grid in loaded.grids.items():
            assert by_name[name]["rows"] == list(grid.rows), name
            assert by_name[name]["kind"] == grid.kind
            for row, at, tail in zip(
                grid.rows, by_name[name]["lines"], by_name[name]["tails"], strict=True
            ):
                assert lines[at] == row + tail
    assert unexpected(page) == []


def grid_actions(page: Any, maze: str, condition: str) -> dict[str, str]:
    figure = page.locator(f"figure.condition[data-maze='{maze}'][data-condition='{condition}']")
    return dict(
        figure.locator("g[data-actions]").evaluate_all(
            "gs => gs.map(g => [g.dataset.cell, g.dataset.actions])"
        )
    )


def open_designer(page: Any, study: LiveStudy, slug: str) -> None:
    page.goto(f"{study.base_url}/admin/studies/{slug}")
    page.wait_for_selector("#designer[data-solved]")
    page.wait_for_selector("[data-testid=validation][data-state=valid]")


def test_painting_a_maze_rewrites_its_layout_and_the_saved_arrows(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    make_draft(live_study, "paint-v1")
    open_designer(page, live_study, "paint-v1")
    no_sideways_scroll(page)
    page.select_option("[data-testid=maze-choice]", "S1")
    grid = page.locator("svg[data-testid=maze-grid][data-maze=S1]")
    assert grid.locator("rect[data-cell=D1]").get_attribute("data-ch") == "."
    before = grid_actions(page, "S1", "mdp_s")
    assert before["D1"] and before["B3"] == "right"

    # Paint a wall on D1 (S1's row "##...G#") and a goal on E3: those layout lines change.
    page.check("[data-testid=tool-wall]")
    grid.locator("rect[data-cell=D1]").click()
    page.check("[data-testid=tool-goal]")
    page.locator("svg[data-testid=maze-grid] rect[data-cell=E3]").click()
    text = page.input_value("[data-testid=config-text]")
    assert "\n#######\n#S.#G.#\n##.~..#\n##.#.G#\n#######\n" in text
    assert text.count("\n") == SHORT_TEXT.count("\n")  # only those lines rewritten
    page.wait_for_selector("[data-testid=validation][data-state=valid]")
    # Nothing is solved again before the save: the arrows are the stored text's.
    assert grid_actions(page, "S1", "mdp_s") == before

    solved = page.get_attribute("#designer", "data-solved")
    page.click("[data-testid=save]")
    page.wait_for_function(
        f"() => document.getElementById('designer').dataset.solved !== '{solved}'"
        " && !document.getElementById('designer').dataset.solving"
    )
    assert page.inner_text("[data-testid=outcome]") == "Saved: version 2."
    after = grid_actions(page, "S1", "mdp_s")
    assert "D1" not in after  # a wall has no arrows
    assert after["E3"] == "down,left,right,up"  # a goal: every action, as the solver CLI
    assert after != before
    with api(live_study) as c:
        detail = c.get("/api/admin/studies/paint-v1").json()
    assert detail["version"] == 2 and detail["config_toml"] == text

    # The other way: editing a layout line in the text redraws the grid.
    page.fill("[data-testid=config-text]", text.replace("\n##.~..#\n", "\n##~~..#\n", 1))
    page.wait_for_selector("svg[data-testid=maze-grid] rect[data-cell=C2][data-ch='~']")
    assert unexpected(page) == []


def test_keyboard_paints_the_grid(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    make_draft(live_study, "keys-v1")
    open_designer(page, live_study, "keys-v1")
    page.select_option("[data-testid=maze-choice]", "S2")
    page.check("[data-testid=tool-slippery]")
    page.focus("svg[data-testid=maze-grid]")  # the cursor starts on B2 (the second row and column)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Space")
    assert "\n#S~.G#\n" in page.input_value("[data-testid=config-text]")
    assert page.evaluate("document.activeElement.dataset.testid") == "maze-grid"
    assert unexpected(page) == []


def test_an_error_is_shown_beside_its_line_and_never_saved(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    text = make_draft(live_study, "error-v1")
    open_designer(page, live_study, "error-v1")
    bad = text.replace("\n##...G#\n", "\n##..XG#\n", 1)
    line = bad.split("\n").index("##..XG#") + 1
    page.fill("[data-testid=config-text]", bad)
    marker = page.locator("[data-testid=error-marker]")
    marker.wait_for()
    assert marker.get_attribute("data-line") == str(line)
    note = page.locator("[data-testid=line-error]")
    assert note.get_attribute("data-line") == str(line)
    assert "S1: line 4, cell E1: unknown character 'X'" in note.inner_text()
    # beside that line: the note's top is the marked line's top, to the right of the text
    page.click("[data-testid=go-to-error]")  # fill() left the caret, and the scroll, at the end
    mb, nb = marker.bounding_box(), note.bounding_box()
    assert (
        page.evaluate(
            "() => { const t = document.querySelector('[data-testid=config-text]');"
            " return t.value.slice(0, t.selectionStart).split('\\n').length; }"
        )
        == line
    )
    tb = page.locator("[data-testid=config-text]").bounding_box()
    assert abs(nb["y"] - mb["y"]) <= 2, (mb, nb)
    assert nb["x"] >= tb["x"] + tb["width"] - 1
    # fixing it clears the marker
    page.fill("[data-testid=config-text]", text)
    page.wait_for_selector("[data-testid=validation][data-state=valid]")
    assert marker.count() == 0 and note.count() == 0
    # a save of invalid text: refused, shown at its line, the stored draft unchanged
    page.fill("[data-testid=config-text]", bad)
    marker.wait_for()
    page.click("[data-testid=save]")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=outcome]').textContent.startsWith('Not saved')"
    )
    assert marker.get_attribute("data-line") == str(line)
    with api(live_study) as c:
        detail = c.get("/api/admin/studies/error-v1").json()
    assert detail["version"] == 1 and detail["config_toml"] == text
    assert unexpected(page, "422 ") == []


def test_a_trajectory_plays_on_request(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    make_draft(live_study, "play-v1")
    open_designer(page, live_study, "play-v1")
    figure = page.locator("figure.condition[data-maze=S2][data-condition=pred_action]")
    figure.locator("[data-testid=play]").click()
    page.wait_for_function(
        "(f) => f.dataset.played === '1'", arg=figure.element_handle(), timeout=20_000
    )
    cells = figure.get_attribute("data-trajectory").split(" ")
    assert cells[0] == "B2" and cells[-1] == "E2"  # S2's start and goal
    assert figure.locator("[data-role=robot]").get_attribute("data-cell") == "E2"
    assert len(figure.locator("polyline.path").get_attribute("points").split(" ")) == len(cells)
    assert unexpected(page) == []


def big_maze_text(slug: str, n: int) -> str:
    """short.toml under `slug` with S1 an n x n room (start top left, goal bottom right)."""
    rows = ["#" * n] + ["#" + "." * (n - 2) + "#" for _ in range(n - 2)] + ["#" * n]
    rows[1], rows[n - 2] = "#S" + "." * (n - 3) + "#", "#" + "." * (n - 3) + "G#"
    layout = '[mazes.S1]\ntest_phase = true\nlayout = """\n' + "\n".join(rows) + '\n"""'
    text = re.sub(
        r'\[mazes\.S1\]\ntest_phase = true\nlayout = """\n.*?"""', layout, SHORT_TEXT, flags=re.S
    )
    return text.replace(f'id = "{FILE_STUDY}"', f'id = "{slug}"', 1)


def test_a_long_solve_shows_progress_and_the_page_stays_usable(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    with api(live_study) as c:
        r = c.post("/api/admin/studies", json={"config_toml": big_maze_text("big-v1", 200)})
        assert r.status_code == 201, r.text
    page.goto(f"{live_study.base_url}/admin/studies/big-v1")
    bar = page.locator("[data-testid=solve-progress]")
    bar.wait_for(state="visible")  # a 200 x 200 maze takes seconds to solve: the bar shows
    assert page.get_attribute("#designer", "data-solving") == "1"
    # meanwhile the text is edited and validated
    box = page.locator("[data-testid=config-text]")
    box.press("Control+End")
    box.type("# a note\n")
    page.wait_for_selector("[data-testid=validation][data-state=valid]")
    assert page.get_attribute("#designer", "data-solving") == "1"  # still solving
    page.wait_for_selector("#designer[data-solved]", timeout=120_000)
    assert bar.is_hidden()
    # a large grid is drawn on a canvas: every condition of S1, a figure each
    assert page.locator("figure.condition[data-maze=S1] canvas").count() == 6
    no_sideways_scroll(page)
    assert unexpected(page) == []


def test_an_oriented_grid_shows_the_arrows_of_a_chosen_heading(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    text = re.sub(
        r'(?m)^id = "[^"]+"', 'id = "heading-v1"', ORIENTED.read_text(encoding="utf-8"), count=1
    )
    with api(live_study) as c:
        assert c.post("/api/admin/studies", json={"config_toml": text}).status_code == 201
        preview = c.get("/api/admin/studies/heading-v1/preview.json").json()
    open_designer(page, live_study, "heading-v1")
    choice = page.locator("[data-testid=state-choice]")
    assert choice.locator("option").all_text_contents() == ["N", "E", "S", "W"]
    maze = next(iter(preview["mazes"]))
    condition = preview["mazes"][maze]["conditions"]["mdp_s"]
    moves = {"N": "up", "E": "right", "S": "down", "W": "left"}

    def expected(heading: str) -> dict[str, str]:
        out = {}
        for key, actions in condition["cells"].items():
            cell, state = key.split(":")
            if state == heading:
                shown = [moves[heading] if a == "forward" else a for a in actions]
                out[cell] = ",".join(sorted(shown))
        return out

    for heading in ("N", "E"):
        choice.select_option(heading)
        assert grid_actions(page, maze, "mdp_s") == expected(heading)
    assert expected("N") != expected("E")
    assert unexpected(page) == []


def test_a_frozen_study_is_read_only_with_its_preview(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    page.goto(f"{live_study.base_url}/admin/studies/{FILE_STUDY}")
    page.wait_for_selector("#designer[data-solved]")
    no_sideways_scroll(page)
    assert page.locator("[data-testid=save]").count() == 0
    assert page.get_attribute("[data-testid=config-text]", "readonly") is not None
    assert page.input_value("[data-testid=config-text]") == SHORT_TEXT  # every byte, as stored
    assert page.locator("figure.condition[data-maze=S1]").count() == 6  # mdp_s, 4 x mdp_b, pred
    assert page.locator("figure.condition[data-maze=P1][data-condition=random]").count() == 1
    resp = page.goto(f"{live_study.base_url}/admin/studies/%3Cb%3Enone-v9")
    assert resp.status == 404
    assert page.inner_text("[data-testid=missing-study]").startswith("No study has that id")
    assert "none-v9" not in page.content()  # the URL's text is not printed back
    page.wait_for_selector("#studies[data-ready]")  # the list below it
    assert unexpected(page, "404 ") == []


def test_preview_as_participant_opens_the_pilot_in_a_new_tab(
    admin_page: Any, live_study: LiveStudy
) -> None:
    page = admin_page
    make_draft(live_study, "pilot-v1")
    open_designer(page, live_study, "pilot-v1")
    with page.context.expect_page() as opened:
        page.click("[data-testid=preview-as-participant]")
    tab = opened.value
    tab.wait_for_url(re.compile(r"/s/pilot-v1/\?participant=pilot-[^&]+&pilot="))
    tab.get_by_text("Test consent.").wait_for()  # the draft's own consent, a pilot's run
    assert page.inner_text("[data-testid=outcome]") == "A pilot session opened in a new tab."
    assert unexpected(page) == []
