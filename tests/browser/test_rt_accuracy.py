"""RT accuracy: the stored RT against a truth measured by an independent in-page harness.

The harness is a test-only init script (it runs before the page's own scripts):
- onset truth: the timestamp of the first animation frame in which the robot's element sits in
  its new cell. It watches the robot's DOM position (not the page's data-* hooks nor its onset
  variable): before and after every rAF callback of the page, in a microtask after it, and in its
  own rAF loop, so a change made outside any frame callback is seen in the next frame, the one
  that paints it;
- key truth: a capture-phase keydown listener registered before the page's, taking event.timeStamp.
Real key presses (CDP Input.dispatchKeyEvent through page.keyboard) are injected at known delays
after the onset. An onset taken one frame late shifts every error by a frame (~16.7 ms at 60 Hz);
an onset from performance.now() in a setTimeout lands between frames (errors spread over 0..16 ms).
Both fail the targets below (median |error| < 2 ms, p99 < 8 ms).

`PL_WRITE_BENCHMARKS=1` writes the figures into the "## RT accuracy" section of docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os
import random
import statistics
import time
import uuid
from pathlib import Path
from typing import Any

import pytest

from tests.browser.driver import ARROWS, Driver, read_prompt, stored_predictions

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "docs" / "benchmarks.md"
MIN_SAMPLES = int(os.environ.get("PL_RT_MIN_SAMPLES", "200"))
DELAYS_MS = (20.0, 400.0)  # intended key delay after the onset, uniform
MEDIAN_TARGET_MS = 2.0
P99_TARGET_MS = 8.0

BENCHMARK_TEXT = """## RT accuracy

Stored `rt_ms` against the truth of an independent in-page harness (the first frame in
which the robot's element sits in its new cell; a capture-phase keydown listener's
`event.timeStamp`), real key presses injected through CDP at uniform delays of
{lo:.0f}–{hi:.0f} ms after the onset, headless Debian Chromium, study_configs/short.toml.

| N | median abs error (ms) | p95 (ms) | p99 (ms) | max (ms) | mean error (ms) | frame (ms) |
|---|---|---|---|---|---|---|
| {n} | {median:.3f} | {p95:.3f} | {p99:.3f} | {max:.3f} | {mean:+.3f} | {frame:.2f} |

Targets: median < 2 ms, p99 < 8 ms. What this does and does not cover: docs/timing.md.
The error is 0 because the page and the harness read the same frame timestamp and the
same event timestamp; the test is there to catch the wrong frame or the wrong clock.
Sensitivity (input.js mutated by hand, not committed; N≈55 each): onset one frame late
→ median |e| 16.7 ms, p99 16.8 ms (fails); onset = performance.now() in a setTimeout
→ median |e| 6.1 ms, p99 13.8 ms (fails).

Command: `PL_WRITE_BENCHMARKS=1 .venv/bin/python -m pytest tests/browser/test_rt_accuracy.py -s`

"""

HARNESS = r"""
(() => {
  const h = { detections: [], keys: [], frameTs: [] };
  window.__rtHarness = h;
  let last = null;
  const check = (ts, where) => {
    const robot = document.querySelector('[data-testid=robot]');
    const cell = robot && robot.parentElement && robot.parentElement.dataset.cell;
    const maze = robot && robot.closest('[data-testid=maze]');
    if (!cell || !maze) { last = null; return; }
    if (!last || last.maze !== maze || last.cell !== cell) {
      last = { maze, cell };
      const block = Number(maze.dataset.block);
      h.detections.push({ ts, cell, where, block, maze: maze.dataset.maze });
    }
  };
  const nativeRaf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => nativeRaf((ts) => {
    check(ts, 'before');
    try { cb(ts); } finally {
      check(ts, 'after');
      queueMicrotask(() => check(ts, 'microtask'));
    }
  });
  const loop = (ts) => {
    h.frameTs.push(ts);
    if (h.frameTs.length > 600) h.frameTs.shift();
    check(ts, 'loop');
    nativeRaf(loop);
  };
  nativeRaf(loop);
  window.addEventListener('keydown', (e) => {
    if (e.key.startsWith('Arrow')) h.keys.push({ ts: e.timeStamp, key: e.key, repeat: e.repeat });
  }, { capture: true });
})();
"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def timed_press(page: Any, rng: random.Random, intended: list[float]) -> None:
    """Presses an arrow `delay` ms after the harness's onset of the current prompt."""
    delay = rng.uniform(*DELAYS_MS)
    onset, now = page.evaluate("() => [window.__rtHarness.detections.at(-1).ts, performance.now()]")
    wait_ms = delay - (now - onset)
    if wait_ms > 0:
        time.sleep(wait_ms / 1000)
    page.keyboard.press(ARROWS[rng.choice(list(ARROWS))])
    intended.append(delay)


def errors_for(server: Any, pid: str, harness: dict[str, Any]) -> tuple[list[float], list[float]]:
    """(stored - truth) RT errors and the truths, for the steps where the robot moved."""
    session_pk = server.session_pk(pid)
    cells = {
        (r["block"], r["maze"]): json.loads(r["cells"])
        for r in server.query(
            "SELECT block, maze, cells FROM trajectories WHERE session_id = ?", (session_pk,)
        )
    }
    detections = harness["detections"]
    keys = [k for k in harness["keys"] if not k["repeat"]]
    errors, truths = [], []
    for row in stored_predictions(server, session_pk):
        path = cells[(row["block"], row["maze"])]
        step = row["step"]
        if step > 0 and path[step] == path[step - 1]:
            continue  # the robot did not move: no new position to paint
        before = [
            d
            for d in detections
            if d["block"] == row["block"] and d["maze"] == row["maze"] and d["ts"] <= row["key_ts"]
        ]
        assert before, f"no onset seen for {dict(row)}"
        onset = before[-1]
        assert onset["cell"] == row["cell"] == path[step], (onset, dict(row))
        key = next(k for k in keys if k["ts"] >= onset["ts"])
        truth = key["ts"] - onset["ts"]
        errors.append(row["rt_ms"] - truth)
        truths.append(truth)
    return errors, truths


def write_benchmark_section(text: str) -> None:
    current = BENCHMARKS.read_text() if BENCHMARKS.exists() else "# Benchmarks\n"
    lines = current.splitlines(keepends=True)
    out, skipping, replaced = [], False, False
    for line in lines:
        if line.startswith("## "):
            if line.strip() == "## RT accuracy":
                skipping, replaced = True, True
                out.append(text)
                continue
            skipping = False
        if not skipping:
            out.append(line)
    if not replaced:
        if out and not out[-1].endswith("\n"):
            out.append("\n")
        out.append("\n" + text)
    BENCHMARKS.write_text("".join(out))


@pytest.mark.slow
def test_rt_matches_the_painted_frame(browser_context: Any, short_server: Any) -> None:
    browser_context.add_init_script(script=HARNESS)
    rng = random.Random(20261213)
    errors: list[float] = []
    truths: list[float] = []
    intended: list[float] = []
    frame_intervals: list[float] = []
    runs = 0
    while len(errors) < MIN_SAMPLES and runs < 12:
        runs += 1
        pid = f"rt-{uuid.uuid4().hex[:10]}"
        page = browser_context.new_page()
        page.goto(f"{short_server.base_url}/?participant={pid}")
        driver = Driver(page, rng=rng)
        while True:
            what = driver.current()
            if what == "complete":
                break
            if what == "maze":
                read_prompt(page)
                timed_press(page, rng, intended)
            else:
                driver.step()
        page.wait_for_selector("[data-testid=saving]", state="hidden")
        harness = page.evaluate("() => window.__rtHarness")
        e, t = errors_for(short_server, pid, harness)
        errors += e
        truths += t
        frames = harness["frameTs"]
        frame_intervals += [b - a for a, b in zip(frames, frames[1:], strict=False)]
        page.close()

    abs_err = [abs(x) for x in errors]
    n = len(errors)
    median, p95, p99 = (percentile(abs_err, q) for q in (0.5, 0.95, 0.99))
    frame = statistics.median(frame_intervals)
    jitter = [t - d for t, d in zip(truths, intended, strict=False)]
    report = (
        f"RT error (stored - truth), N={n}: median |e| {median:.3f} ms, p95 {p95:.3f} ms,"
        f" p99 {p99:.3f} ms, max {max(abs_err):.3f} ms, mean e {statistics.fmean(errors):+.3f} ms;"
        f" frame interval median {frame:.2f} ms; injection (truth - intended) median"
        f" {statistics.median(jitter):+.1f} ms"
    )
    print(report)
    if os.environ.get("PL_WRITE_BENCHMARKS") == "1":
        write_benchmark_section(
            BENCHMARK_TEXT.format(
                lo=DELAYS_MS[0],
                hi=DELAYS_MS[1],
                n=n,
                median=median,
                p95=p95,
                p99=p99,
                max=max(abs_err),
                mean=statistics.fmean(errors),
                frame=frame,
            )
        )
    assert n >= MIN_SAMPLES, f"only {n} samples"
    assert median < MEDIAN_TARGET_MS, report
    assert p99 < P99_TARGET_MS, report
