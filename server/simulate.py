"""Simulated participants: an HTTP client of the participant API, nothing more. It imports no
server module and never touches the database; it lives in server/ only so that
`python -m server.simulate` runs wherever the server is installed.

    python -m server.simulate --url http://127.0.0.1:8000 --participants 20 [--observer model]
                              [--tau 0.1] [--seed 0] [--concurrency 10] [--timeout 600]

Each participant has its own cookie jar: GET /?participant=ID, consent (which creates the session),
every step of every trial (the robot's move taken from each prediction's acknowledgement)
(client UUIDs, retried with the same UUID on transport errors and 5xx), the questionnaire after
each block, the final questionnaire, complete. Observers:

- model:  the paper's observer model, uniformly among the argmax of mdp_s: the solver's
          observer_psi for the layout received from GET /api/session (parsed and solved here,
          as the trial's grid kind: maze, firefighter or oriented; keyed by the robot's state,
          its tank or heading included).
- biased: the first observer_psi action in a fixed order (urdl; flr for the oriented robot).
- random: any of the trial's keys (four arrows; forward, turn_left, turn_right when oriented).
- softmax: the Background's Boltzmann observer, a key drawn with p(a) proportional to
          exp(Q(s, a) / tau), Q the task MDP's (the solver's task_q for the trial's grid, at the
          robot's state); --tau in Q units (a move costs 0.04): tau -> 0 is the uniform argmax
          of `model`, a large tau answers nearly at random.

Response times are human-like: lognormal around 450 ms, with ~5 % "reflex" answers < 150 ms.
Timestamps follow a simulated performance clock; nothing sleeps, so a run is bounded by the
server's speed and by `timeout_s`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import httpx
import numpy as np

from solver import parse_grid, solve_policy

ACTION_KEYS = ("up", "right", "down", "left")
ORIENTED_KEYS = ("forward", "turn_left", "turn_right")
ORDER_NAMES = {"u": "up", "r": "right", "d": "down", "l": "left"}
ORIENTED_ORDER_NAMES = {"f": "forward", "l": "turn_left", "r": "turn_right"}
OBSERVERS = ("model", "biased", "random", "softmax")
RETRIES = 8


@dataclass
class ParticipantResult:
    participant_id: str
    session_id: str | None = None
    completion_code: str | None = None
    predictions: int = 0
    errors: int = 0  # against the robot's moves in the acknowledgements (every step)
    ok: bool = False
    error: str | None = None


@dataclass
class SimulationReport:
    participants: list[ParticipantResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def completed(self) -> int:
        return sum(1 for p in self.participants if p.ok)

    def as_dict(self) -> dict[str, Any]:
        return {
            "completed": self.completed,
            "seconds": self.seconds,
            "participants": [asdict(p) for p in self.participants],
        }


@dataclass(frozen=True)
class _Model:
    """The observer's view of one trial's grid: mdp_s's argmax sets and the task's Q, by state."""

    psi: dict[str, list[str]]
    q: dict[str, dict[str, float]]


class Observer:
    """Predicts the robot's next move from the trial (layout, kind) and the robot's state."""

    def __init__(
        self, kind: str, rng: np.random.Generator, order: str = "urdl", tau: float = 0.1
    ) -> None:
        if kind not in OBSERVERS:
            raise ValueError(f"observer must be one of {', '.join(OBSERVERS)}")
        if not (tau > 0 and math.isfinite(tau)):
            raise ValueError(f"tau must be a positive number, got {tau}")
        self.kind = kind
        self.rng = rng
        self.order = [ORDER_NAMES[c] for c in order]
        self.tau = tau
        self._models: dict[tuple[str, ...], _Model | None] = {}

    def model(self, trial: dict[str, Any]) -> _Model | None:
        """The solved grid of a trial (cached per layout, kind and start state)."""
        grid_kind = trial.get("kind", "maze")
        layout = "\n".join(trial["layout"])
        start = trial["states"][0] if trial.get("states") else trial["cells"][0]
        key = (layout, grid_kind, start)
        if key not in self._models:
            try:
                heading = start.split(":")[1] if grid_kind == "oriented" else None
                grid = parse_grid(
                    layout, kind=grid_kind, start=trial["cells"][0], start_heading=heading
                )
                sol = solve_policy(grid, "mdp_s")
                self._models[key] = _Model(sol.observer_psi, sol.task_q)
            except Exception:  # noqa: BLE001 - a layout the solver refuses: fall back to random
                self._models[key] = None
        return self._models[key]

    def predict(self, trial: dict[str, Any], at: str) -> str:
        """The key pressed in `trial` (one entry of GET /api/session `trials`) with the robot at
        `at`: its state key where the trial has states (tank, heading), else its cell."""
        oriented = trial.get("kind") == "oriented"
        keys = ORIENTED_KEYS if oriented else ACTION_KEYS
        if self.kind == "random":
            return keys[int(self.rng.integers(len(keys)))]
        model = self.model(trial)
        if self.kind == "softmax":
            q = model.q.get(at) if model else None
            return self._softmax(q) if q else keys[int(self.rng.integers(len(keys)))]
        options = ((model.psi if model else {}).get(at)) or list(keys)
        if self.kind == "biased":
            order = [ORIENTED_ORDER_NAMES[c] for c in "flr"] if oriented else self.order
            return next((a for a in order if a in options), options[0])
        return options[int(self.rng.integers(len(options)))]

    def _softmax(self, q: dict[str, float]) -> str:
        """A key drawn from the softmax of the task MDP's Q at the robot's state."""
        names = [a for a in (*ACTION_KEYS, *ORIENTED_KEYS) if a in q]  # the model's order
        values = np.array([q[a] for a in names]) / self.tau
        p = np.exp(values - values.max())
        return names[int(self.rng.choice(len(p), p=p / p.sum()))]


def response_time(
    rng: np.random.Generator, median_ms: float = 450.0, sigma: float = 0.35, p_reflex: float = 0.05
) -> float:
    """A human-like RT in ms: lognormal around the median, sometimes a reflex (80-150 ms)."""
    if rng.random() < p_reflex:
        return float(rng.uniform(80.0, 149.0))
    return float(min(600_000.0, rng.lognormal(math.log(median_ms), sigma)))


async def _request(client: httpx.AsyncClient, method: str, url: str, **kw: Any) -> httpx.Response:
    """One call, retried (same body, so the same client_id) on transport errors, 429 and 5xx."""
    delay = 0.05
    last: Exception | None = None
    for _ in range(RETRIES):
        try:
            resp = await client.request(method, url, **kw)
        except httpx.TransportError as exc:
            last = exc
        else:
            if resp.status_code < 500 and resp.status_code != 429:
                return resp
            last = RuntimeError(f"{method} {url}: {resp.status_code} {resp.text[:200]}")
        await asyncio.sleep(delay)
        delay = min(delay * 2, 2.0)
    raise RuntimeError(f"{method} {url} failed after {RETRIES} attempts: {last}")


def _check(resp: httpx.Response, what: str) -> dict[str, Any]:
    if resp.status_code != 200:
        raise RuntimeError(f"{what}: HTTP {resp.status_code}: {resp.text[:300]}")
    return resp.json() if resp.content else {}


async def run_participant(
    base_url: str,
    participant_id: str,
    observer: Observer,
    rng: np.random.Generator,
    *,
    transport: httpx.AsyncBaseTransport | None = None,
    blur_p: float = 0.1,
) -> ParticipantResult:
    """One whole study run through the HTTP API."""
    result = ParticipantResult(participant_id)
    async with httpx.AsyncClient(base_url=base_url, timeout=30.0, transport=transport) as client:
        resp = await _request(client, "GET", "/", params={"participant": participant_id})
        if resp.status_code != 200:
            raise RuntimeError(f"GET /: HTTP {resp.status_code}: {resp.text[:300]}")
        _check(await _request(client, "POST", "/api/consent", json={}), "consent")
        state = _check(await _request(client, "GET", "/api/session"), "session")
        result.session_id = state.get("session_id")
        delay = float(state.get("protocol", {}).get("move_delay_ms", 300))
        time_origin = time.time() * 1000.0
        clock = 1000.0  # performance.now() of the simulated page
        done_q = set(state.get("questionnaires_done", []))
        items = [i["name"] for i in state.get("protocol", {}).get("items", [])] or [
            "anticipation",
            "logic",
            "surprise",
        ]
        trials = state["trials"]
        block_errors: dict[int, list[int]] = {}
        block_color: dict[int, str] = {}
        for i, trial in enumerate(trials):
            block = int(trial["block"])
            block_color[block] = trial["robot_color"]
            answered = set(trial.get("answered", []))
            # The robot's moves arrive one at a time, in each prediction's acknowledgement
            # (study.reveal = "after_prediction"); the state holds cells[0..k] only.
            cells = list(trial["cells"])
            # The state keys (firefighter tank, oriented heading) arrive the same way.
            states = list(trial["states"]) if trial.get("states") is not None else None
            n_steps = int(trial.get("steps", len(trial.get("actions", []))))
            for step in range(n_steps):
                if step in answered:
                    continue
                at = states[step] if states is not None else cells[step]
                key = observer.predict(trial, at)
                rt = response_time(rng)
                clock += delay
                onset = clock
                clock += rt
                body = {
                    "client_id": str(uuid.uuid4()),
                    "block": block,
                    "maze_position": int(trial["maze_position"]),
                    "step": step,
                    "key": key,
                    "rt_ms": rt,
                    "onset_ts": onset,
                    "key_ts": onset + rt,
                    "time_origin": time_origin,
                    "early_presses": 0,
                }
                ack = _check(
                    await _request(client, "POST", "/api/predictions", json=body), "prediction"
                )
                if len(cells) == step + 1:
                    cells.append(ack["next_cell"])
                if states is not None and len(states) == step + 1:
                    states.append(ack["next_state"])
                result.predictions += 1
                wrong = int(key != ack["robot_action"])
                result.errors += wrong
                block_errors.setdefault(block, []).append(wrong)
            if rng.random() < blur_p:
                await _request(
                    client,
                    "POST",
                    "/api/events",
                    json={
                        "client_id": str(uuid.uuid4()),
                        "kind": "blur",
                        "block": block,
                        "maze_position": int(trial["maze_position"]),
                        "client_ts": clock,
                    },
                )
            last_of_block = i + 1 == len(trials) or int(trials[i + 1]["block"]) != block
            if block >= 1 and last_of_block and block not in done_q:
                errs = block_errors.get(block, [0])
                ease = int(np.clip(round(7 - 12 * (sum(errs) / max(1, len(errs)))), 1, 7))
                body = {"client_id": str(uuid.uuid4()), "block": block}
                for item in items:  # the study's own items; the paper's three as always
                    if item == "anticipation":
                        body[item] = ease
                    elif item == "surprise":
                        body[item] = int(np.clip(8 - ease, 1, 7))
                    else:
                        body[item] = int(rng.integers(1, 8))
                _check(
                    await _request(client, "POST", "/api/questionnaire", json=body), "questionnaire"
                )
        if not state.get("final_done"):
            # each robot once (a between-subject session shows one robot in every block)
            colors = list(dict.fromkeys(block_color[b] for b in sorted(block_color) if b >= 1))
            by_ease = sorted(
                colors,
                key=lambda c: (
                    np.mean(block_errors.get(_block_of(block_color, c), [0])),
                    rng.random(),
                ),
            )
            logic = (
                list(by_ease) if rng.random() < 0.7 else [str(c) for c in rng.permutation(colors)]
            )
            genders = state.get("protocol", {}).get("genders") or [{"value": "female"}]
            body = {
                "client_id": str(uuid.uuid4()),
                "age": int(rng.integers(18, 60)),
                "age_declined": False,
                "gender": genders[int(rng.integers(len(genders)))]["value"],
                "rank_anticipation": by_ease,
                "rank_logic": logic,
                "comments": None,
            }
            _check(await _request(client, "POST", "/api/final", json=body), "final")
        done = _check(await _request(client, "POST", "/api/complete", json={}), "complete")
        result.completion_code = done.get("completion_code")
        result.ok = True
    return result


def _block_of(block_color: dict[int, str], color: str) -> int:
    return next(b for b, c in block_color.items() if c == color and b >= 1)


async def simulate(
    base_url: str,
    participants: int,
    *,
    observer: str = "model",
    tau: float = 0.1,
    seed: int = 0,
    concurrency: int | None = None,
    timeout_s: float = 600.0,
    id_prefix: str = "sim",
    transport_factory: Callable[[], httpx.AsyncBaseTransport] | None = None,
) -> SimulationReport:
    """Run `participants` simulated participants, at most `concurrency` at once, within timeout_s.

    A participant that fails is reported with its error; the others go on."""
    Observer(observer, np.random.default_rng(0), tau=tau)  # a bad observer or tau fails here, once
    t0 = time.perf_counter()
    root = np.random.SeedSequence(seed)
    children = root.spawn(participants)
    sem = asyncio.Semaphore(concurrency or min(participants, 20) or 1)
    report = SimulationReport()

    async def one(i: int) -> ParticipantResult:
        rng = np.random.default_rng(children[i])
        pid = f"{id_prefix}-{seed}-{i}"
        async with sem:
            try:
                return await run_participant(
                    base_url,
                    pid,
                    Observer(observer, rng, tau=tau),
                    rng,
                    transport=transport_factory() if transport_factory else None,
                )
            except Exception as exc:  # noqa: BLE001 - reported per participant
                return ParticipantResult(pid, ok=False, error=f"{type(exc).__name__}: {exc}")

    report.participants = list(
        await asyncio.wait_for(asyncio.gather(*(one(i) for i in range(participants))), timeout_s)
    )
    report.seconds = time.perf_counter() - t0
    return report


def run(base_url: str, participants: int, **kw: Any) -> SimulationReport:
    """Synchronous entry point for tests and scripts (see `simulate` for the keywords)."""
    return asyncio.run(simulate(base_url, participants, **kw))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m server.simulate", description=__doc__.split("\n")[0]
    )
    ap.add_argument(
        "--url", required=True, help="base URL of the running study, e.g. http://127.0.0.1:8000"
    )
    ap.add_argument("--participants", type=int, required=True)
    ap.add_argument("--observer", choices=OBSERVERS, default="model")
    ap.add_argument(
        "--tau", type=float, default=0.1, help="softmax observer's temperature (Q units)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--concurrency", type=int, default=None)
    ap.add_argument("--timeout", type=float, default=600.0, help="overall time bound (s)")
    ap.add_argument("--prefix", default="sim", help="participant id prefix")
    args = ap.parse_args(argv)
    if not (args.tau > 0 and math.isfinite(args.tau)):
        ap.error(f"--tau must be a positive number, got {args.tau}")
    report = run(
        args.url,
        args.participants,
        observer=args.observer,
        tau=args.tau,
        seed=args.seed,
        concurrency=args.concurrency,
        timeout_s=args.timeout,
        id_prefix=args.prefix,
    )
    summary = report.as_dict()
    print(json.dumps({k: v for k, v in summary.items() if k != "participants"}))
    for p in report.participants:
        if not p.ok:
            print(json.dumps(asdict(p)))
    return 0 if report.completed == args.participants else 1


if __name__ == "__main__":
    raise SystemExit(main())
