"""How long the paper protocol takes a participant: the basis of the consent text's estimate.

    .venv/bin/python benchmarks/session_length.py [--participants 30] [--config CONFIG.toml]

Starts `python -m server` with study_configs/paper.toml (or --config) on SQLite, runs
`python -m server.simulate` (the HTTP client of the participant API) for `--participants`
participants, and reads the stored
trajectories: steps per session (practice and test). The time is then
    steps x (response time + key-to-next-prompt) + the screens' reading and answering time,
with the response time the paper's mean per step (Table 1: 499, 400 and ~380 ms for the three
policies, about 430 ms), the key-to-next-prompt time measured by benchmarks/prompt_latency.py
(~300 ms: the move delay, the acknowledgement arriving within it), and the screens' times stated
below as assumptions. Loopback only, bounded in time.
"""

from __future__ import annotations

import argparse
import sqlite3
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from server.simulate import run  # noqa: E402
from tests.faults.harness import LiveServer  # noqa: E402

RT_S = 0.43  # the paper's mean response time per step, over its three policies (Table 1)
PROMPT_S = 0.30  # key press -> next prompt (benchmarks/prompt_latency.py, median ~298 ms)
# Reading and answering, assumed: consent 90 s, instructions 60 s, practice and test intros
# 10 s each, three block intros 10 s each, three questionnaires 30 s each, final 60 s.
SCREENS_S = 90 + 60 + 10 + 10 + 3 * 10 + 3 * 30 + 60


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=30)
    parser.add_argument(
        "--config", type=Path, default=ROOT / "study_configs" / "paper.toml",
        help="the study config (its screens are assumed to be the paper's)",
    )  # fmt: skip
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="pl-length-") as tmp:
        server = LiveServer(Path(tmp), config=args.config.resolve())
        server.start(timeout=300)
        try:
            report = run(server.url, args.participants, concurrency=10, timeout_s=900)
            assert report.completed == args.participants, report.as_dict()
            conn = sqlite3.connect(server.sqlite_path)
            rows = conn.execute(
                "SELECT session_id, phase, sum(json_array_length(actions))"
                " FROM trajectories GROUP BY session_id, phase"
            ).fetchall()
            conn.close()
        finally:
            server.stop()
    steps: dict[str, list[int]] = {"practice": [], "test": []}
    for _session, phase, n in rows:
        steps[phase].append(int(n))
    minutes = [
        ((p + t) * (RT_S + PROMPT_S) + SCREENS_S) / 60
        for p, t in zip(steps["practice"], steps["test"], strict=True)
    ]
    q = statistics.quantiles(minutes, n=10)
    print("command: benchmarks/session_length.py " + " ".join(sys.argv[1:]))
    print(
        f"{len(minutes)} simulated sessions of {args.config.name}: practice steps median "
        f"{statistics.median(steps['practice'])}, test steps median "
        f"{statistics.median(steps['test'])} (min {min(steps['test'])}, max {max(steps['test'])})"
    )
    print(
        f"estimated time: median {statistics.median(minutes):.1f} min, 10th-90th percentile "
        f"{q[0]:.1f}-{q[-1]:.1f} min (RT {RT_S} s + prompt {PROMPT_S} s per step, "
        f"screens {SCREENS_S / 60:.1f} min)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
