"""Analysis time: the server's path (database -> Dataset -> pipeline) side by side with the
offline command's (bundle -> Dataset -> pipeline), on simulated participants of the paper's study.

    .venv/bin/python benchmarks/analysis_time.py                  # 200 participants, 5 runs
    .venv/bin/python benchmarks/analysis_time.py --participants 50 --runs 3

The rows are generated directly (no HTTP): each session drawn by the server's own assignment
(server/study/assignment.py `plan`, trajectories sampled from the solved policies), each
prediction by the paper's model observer (uniform over mdp_s's epsilon-optimal actions), RTs
lognormal around 450 ms, and written to a SQLite database with the app's schema. The bundle is
the export's own (server/admin/export.py `stream_bundle`). Figures are medians of the runs: the
machine is a shared 2-core box; the solve of the study (the server does it once at startup, the
offline command once per run) is timed apart.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import insert

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.admin import export, service  # noqa: E402
from server.analysis import pipeline  # noqa: E402
from server.analysis.bundle import read_dataset, solve_study  # noqa: E402
from server.clock import utcnow  # noqa: E402
from server.db.engine import create_tables, make_engine, make_sessionmakers  # noqa: E402
from server.db.models import (  # noqa: E402
    Assignment,
    FinalQuestionnaire,
    Participant,
    ParticipantSession,
    Prediction,
    QuestionnaireResponse,
    Trial,
)
from server.settings import ROOT  # noqa: E402
from server.study.assignment import plan  # noqa: E402
from server.study.config import LoadedConfig, load_config  # noqa: E402
from server.study.registry import record_study, solver_version  # noqa: E402
from server.study.runtime import StudyRuntime, build_runtime, solve_all  # noqa: E402

PAPER = ROOT / "study_configs" / "paper.toml"


def populate(db_url: str, runtime: StudyRuntime, n: int, seed: int) -> int:
    """n completed sessions of the paper's study; returns the number of predictions written."""
    engine = make_engine(db_url)
    create_tables(engine)
    write, _ = make_sessionmakers(engine)
    rng = np.random.default_rng(seed)
    study = runtime.config.study
    psi_cache: dict[str, dict[str, list[str]]] = {}
    n_predictions = 0
    with write() as db:
        for i in range(n):
            part = Participant(study_id=runtime.study_id, external_id=f"sim-{i:04d}")
            db.add(part)
            db.flush()
            sess = ParticipantSession(
                public_id=str(uuid.UUID(int=int(rng.integers(2**63)) << 64 | i)),
                participant_id=part.id,
                token_hash=uuid.uuid4().hex,
                status="completed",
                consented_at=utcnow(),
                completed_at=utcnow(),
            )
            db.add(sess)
            db.flush()
            p = plan(
                seed=int(rng.integers(2**62)),
                order_counts=[0] * len(runtime.policy_orders),
                policy_orders=runtime.policy_orders,
                test_mazes=runtime.test_mazes,
                fixed_positions=study.fixed_positions,
                robot_colors=study.robot_colors,
                shuffle_colors=study.shuffle_colors,
                bias_orders=runtime.bias_orders,
                bias_sampling=study.bias_sampling,
                solutions=runtime.solutions,
                max_moves=study.max_moves,
                practice=None,
            )
            db.add(
                Assignment(
                    session_id=sess.id,
                    order_index=p.order_index,
                    policy_order=p.policy_order,
                    maze_orders=p.maze_orders,
                    robot_colors=p.robot_colors,
                    seed=p.seed,
                )
            )
            rows = []
            for t in p.trials:
                trial = Trial(
                    session_id=sess.id,
                    phase=t.phase,
                    block=t.block,
                    maze_position=t.maze_position,
                    maze=t.maze,
                    policy=t.policy,
                    bias_order=t.bias_order,
                    robot_color=t.robot_color,
                    cells=t.cells,
                    actions=t.actions,
                )
                db.add(trial)
                db.flush()
                psi = psi_cache.setdefault(
                    t.maze, dict(runtime.solutions[(t.maze, "mdp_s")].observer_psi)
                )
                for step, action in enumerate(t.actions):
                    options = psi[t.cells[step]]
                    key = options[int(rng.integers(len(options)))]
                    rt = float(rng.lognormal(np.log(450.0), 0.35))
                    rows.append(
                        {
                            "client_id": str(uuid.uuid4()),
                            "session_id": sess.id,
                            "trajectory_id": trial.id,
                            "step": step,
                            "cell": t.cells[step],
                            "predicted_action": key,
                            "robot_action": action,
                            "correct": key == action,
                            "rt_ms": rt,
                            "onset_ts": 1000.0 * step,
                            "key_ts": 1000.0 * step + rt,
                            "time_origin": 1.7e12,
                            "early_presses": 0,
                            "payload_hash": "x",
                            "received_at": utcnow(),
                        }
                    )
            db.execute(insert(Prediction), rows)
            n_predictions += len(rows)
            for b, policy in enumerate(p.policy_order, start=1):
                db.add(
                    QuestionnaireResponse(
                        client_id=str(uuid.uuid4()),
                        session_id=sess.id,
                        block=b,
                        policy=policy,
                        robot_color=p.robot_colors[b - 1],
                        anticipation=int(rng.integers(1, 8)),
                        logic=int(rng.integers(1, 8)),
                        surprise=int(rng.integers(1, 8)),
                        payload_hash="x",
                    )
                )
            ranking = list(rng.permutation(p.robot_colors))
            db.add(
                FinalQuestionnaire(
                    client_id=str(uuid.uuid4()),
                    session_id=sess.id,
                    age=int(rng.integers(18, 70)),
                    gender="female",
                    rank_anticipation=ranking,
                    rank_logic=ranking[::-1],
                    payload_hash="x",
                )
            )
        db.commit()
    engine.dispose()
    return n_predictions


def median_time(fn: object, runs: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def recorded_runtime(write: Any, loaded: LoadedConfig, solutions: Any) -> StudyRuntime:
    """The study's `studies` row written, and its runtime built on it (what the lifespan does)."""
    with write() as db:
        study_id = record_study(
            db,
            config_id=loaded.config_id,
            content_hash=loaded.content_hash,
            config_text=loaded.text,
            solver_version=solver_version(),
        )
    return build_runtime(loaded, solutions, study_id)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    loaded = load_config(PAPER)
    t0 = time.perf_counter()
    solutions = solve_all(loaded)
    solve_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.sqlite3'}"
        engine = make_engine(url)
        create_tables(engine)
        write, read = make_sessionmakers(engine)
        runtime = recorded_runtime(write, loaded, solutions)
        t0 = time.perf_counter()
        n_pred = populate(url, runtime, args.participants, args.seed)
        print(
            f"{args.participants} participants, {n_pred} predictions written in "
            f"{time.perf_counter() - t0:.1f} s; the paper's study solved in {solve_s:.1f} s"
        )
        options = service.analysis_options(runtime)

        def server_path() -> dict[str, object]:
            with read() as db:
                return service.run_analysis(db, runtime, options)

        bundle = Path(tmp) / "bundle.zip"
        t0 = time.perf_counter()
        with bundle.open("wb") as f:
            for chunk in export.stream_bundle(read, runtime):
                f.write(chunk)
        bundle_s = time.perf_counter() - t0
        bundle_size = bundle.stat().st_size

        def offline_path() -> dict[str, object]:
            dataset, _ = read_dataset(bundle)
            return pipeline.run(dataset, runtime, options)

        def offline_solve() -> None:
            solve_study(loaded.text)

        a = server_path()
        b = offline_path()
        same = {k: v for k, v in a.items() if k != "generated_at"} == {
            k: v for k, v in b.items() if k != "generated_at"
        }
        server_s, server_runs = median_time(server_path, args.runs)
        offline_s, offline_runs = median_time(offline_path, args.runs)
        solve_runs = max(1, min(3, args.runs))
        solve_off_s, _ = median_time(offline_solve, solve_runs)
        engine.dispose()
    print(f"bundle.zip written in {bundle_s:.2f} s ({bundle_size / 1e6:.1f} MB)")
    print(f"server and offline results equal (generated_at aside): {same}")
    print(f"{'path':<44}{'median s':>10}{'runs':>40}")
    print(f"{'server: database -> Dataset -> pipeline':<44}{server_s:>10.3f}   "
          f"{' '.join(f'{x:.3f}' for x in server_runs)}")  # fmt: skip
    print(f"{'offline: bundle CSV -> Dataset -> pipeline':<44}{offline_s:>10.3f}   "
          f"{' '.join(f'{x:.3f}' for x in offline_runs)}")  # fmt: skip
    print(f"{'offline: + solving the bundle config':<44}{offline_s + solve_off_s:>10.3f}   "
          f"(solve alone {solve_off_s:.2f} s, median of {solve_runs})")  # fmt: skip
    print(f"ratio offline / server (analysis only): {offline_s / server_s:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
