"""The designer page in Chromium (/admin/studies/{slug}), side by side with the route it waits
for: opening the page until every maze x condition is drawn, against GET preview.json alone
(the baseline: the solve and its JSON); a painted cell until the text holds it; a keystroke until
the validator's answer is shown (300 ms of it the page's debounce).

    .venv/bin/python benchmarks/designer_time.py    # short, paper, a 200 x 200 maze; medians of 5
    .venv/bin/python benchmarks/designer_time.py --runs 3 --sizes 100,200

Every run opens the page anew in one browser and one server (uvicorn in a thread, SQLite), so
the solver's kernels are warm; the page's solve is preview.json's (no solve-job API) or the job's
once that API is merged. A shared 2-core machine: read the ratios, not the milliseconds.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx  # noqa: E402

from server.app import create_app  # noqa: E402
from server.settings import ROOT  # noqa: E402
from tests.admin.conftest import (  # noqa: E402
    ADMIN_PASSWORD,
    BEARER,
    SHORT,
    ThreadServer,
    make_settings,
)

PAPER = ROOT / "study_configs" / "paper.toml"
CHROMIUM = "/usr/bin/chromium"


def room_maze(n: int) -> str:
    """short.toml with its maze S1 replaced by an n x n grid: walls striped across a room, so
    the path winds (start top left, goal bottom right)."""
    rows = ["#" * n] + ["#" + "." * (n - 2) + "#" for _ in range(n - 2)] + ["#" * n]
    rows[1] = "#S" + "." * (n - 3) + "#"
    rows[n - 2] = "#" + "." * (n - 3) + "G#"
    for i in range(3, n - 3, 6):
        rows[i] = (
            ("#.." + "#" * (n - 6) + "..#") if (i // 6) % 2 else ("#..." + "#" * (n - 6) + ".#")
        )
    text = SHORT.read_text(encoding="utf-8")
    layout = '[mazes.S1]\ntest_phase = true\nlayout = """\n' + "\n".join(rows) + '\n"""'
    text = re.sub(
        r'\[mazes\.S1\]\ntest_phase = true\nlayout = """\n.*?"""', layout, text, flags=re.S
    )
    return text


def median_ms(fn: Callable[[], float], runs: int) -> float:
    return statistics.median(fn() for _ in range(runs)) * 1000


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(
    page: Any, api: httpx.Client, base_url: str, k: int, text: str, runs: int
) -> tuple[float, float, float, float]:
    """(preview.json, the page opened and drawn, a painted cell, a keystroke validated) in ms."""
    slug = f"bench{k}-v1"
    text = re.sub(r'(?m)^id = "[^"]+"', f'id = "{slug}"', text, count=1)
    assert api.post("/api/admin/studies", json={"config_toml": text}).status_code == 201
    url = f"/api/admin/studies/{slug}/preview.json"
    api.get(url).raise_for_status()  # the first request of this text
    route = median_ms(lambda: timed(lambda: api.get(url).raise_for_status()), runs)

    def open_and_draw() -> float:
        return timed(
            lambda: (
                page.goto(f"{base_url}/admin/studies/{slug}"),
                page.wait_for_selector("#designer[data-solved]"),
            )
        )

    drawn = median_ms(open_and_draw, runs)
    maze = page.locator("svg[data-testid=maze-grid]")
    first = maze.get_attribute("data-maze")
    cell = maze.locator("rect[data-ch='.']").first.get_attribute("data-cell")
    target = maze.locator(f"rect[data-cell='{cell}']")
    tools = ["wall", "floor"]

    def paint() -> float:
        tools.reverse()
        page.check(f"[data-testid=tool-{tools[0]}]")
        ch = "#" if tools[0] == "wall" else "."
        done = f"svg[data-maze='{first}'] rect[data-cell='{cell}'][data-ch='{ch}']"
        return timed(lambda: (target.click(), page.wait_for_selector(done)))

    painted = median_ms(paint, runs)
    box = page.locator("[data-testid=config-text]")
    valid = "[data-testid=validation][data-state=valid]"
    page.wait_for_selector(valid)

    def keystroke() -> float:
        box.press("Control+End")
        return timed(lambda: (box.press("Enter"), page.wait_for_selector(valid)))

    return route, drawn, painted, median_ms(keystroke, runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--sizes", default="200", help="generated n x n mazes, comma-separated")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    studies = [("short.toml", SHORT.read_text(encoding="utf-8")), ("paper.toml", PAPER.read_text())]
    studies += [(f"{n} x {n} maze", room_maze(int(n))) for n in args.sizes.split(",") if n]
    with (
        tempfile.TemporaryDirectory() as tmp,
        ThreadServer(create_app(make_settings(Path(tmp), SHORT))) as server,
        sync_playwright() as pw,
    ):
        api = httpx.Client(base_url=server.base_url, headers=BEARER, timeout=600)
        browser = pw.chromium.launch(executable_path=CHROMIUM)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.set_default_timeout(600_000)
        page.on("dialog", lambda d: d.accept())  # leaving an edited draft asks first
        page.goto(f"{server.base_url}/admin/login")
        page.fill("[data-testid=admin-password]", ADMIN_PASSWORD)
        page.click("[data-testid=admin-login]")
        page.wait_for_url(f"{server.base_url}/admin")
        print(f"medians of {args.runs} runs; ms")
        print(
            f"{'study':16} {'preview.json':>12} {'page drawn':>11} {'ratio':>6} {'paint':>7}"
            f" {'validate':>9}"
        )
        for k, (name, text) in enumerate(studies):
            route, drawn, painted, validated = measure(
                page, api, server.base_url, k, text, args.runs
            )
            print(
                f"{name:16} {route:12.0f} {drawn:11.0f} {drawn / route:6.1f} {painted:7.0f}"
                f" {validated:9.0f}",
                flush=True,
            )
        browser.close()


if __name__ == "__main__":
    main()
