"""Value-iteration benchmark: this solver side by side with pymdptoolbox on two maze families.

    .venv/bin/python benchmarks/solver_bench.py          # sides 32..1000 (several minutes)
    .venv/bin/python benchmarks/solver_bench.py --quick  # sides 32..316, fewer repeats (< 1 min)
    .venv/bin/python benchmarks/solver_bench.py --precompute  # only the maze vs oriented precompute

Prints, per family and side: states, sweeps, ms per sweep, total seconds, the peer's figures, the
ratio per sweep, and the share of this machine's single-core read bandwidth measured in the same
run; then the whole predictability pipeline (observer VI, psi, pred_action pOAMDP, three policy
evaluations) per family; and a server-style precompute of the paper's mazes M1-M5 as the maze
robot and as the oriented robot, side by side. Figures are medians of several runs: the machine is a
shared 2-core box.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mdptoolbox  # noqa: E402
import mdptoolbox.mdp  # noqa: E402
import mdptoolbox.util  # noqa: E402

from benchmarks.maze_families import family_mdp  # noqa: E402
from solver import (  # noqa: E402
    Condition,
    config_orders,
    kernels,
    parse_grid,
    solve_conditions,
    solve_options,
)
from solver.errors import NotConvergedError  # noqa: E402
from solver.models import build_model  # noqa: E402
from solver.sparse import SparseMDP  # noqa: E402
from solver.value_iteration import _prepare, policy_evaluation, value_iteration  # noqa: E402

ETA = 1e-6
EPSILON = 1e-3
# Where the toolbox's own validity check (dense S x S per action) still fits comfortably.
SHIPPED_MAX_STATES = 7_000
# Values of two solvers that both stop at residual < eta differ by up to eta x (steps to the goal).
ANSWER_TOL = 1e-4


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


_PROBE = np.ones(0)


def bw_probe() -> float:
    """One quick read-bandwidth sample (sum of a 0.5 GiB array), taken next to each measurement."""
    global _PROBE
    if _PROBE.size == 0:
        _PROBE = np.ones(2**26)
        _PROBE.sum()
    t = time.perf_counter()
    _PROBE.sum()
    return _PROBE.nbytes / (time.perf_counter() - t)


def read_bandwidth(gib: float, repeats: int) -> float:
    """Bytes per second numpy reads summing a gib-GiB float64 array on one core (median)."""
    a = np.ones(int(gib * 2**30) // 8)
    a.sum()
    t, _ = median_time(a.sum, repeats)
    return a.nbytes / t


def to_toolbox(mdp: SparseMDP) -> tuple[list[sp.csr_matrix], np.ndarray]:
    """pymdptoolbox's form: A sparse S x S matrices, R (S, A); terminals as 0-reward self-loops."""
    S, A, K = mdp.succ.shape
    rows = np.repeat(np.arange(S), K)
    term = mdp.terminal
    P = []
    for a in range(A):
        succ = mdp.succ[:, a, :].copy()
        prob = mdp.prob[:, a, :].copy()
        succ[term] = np.arange(S)[term, None]
        prob[term] = 0.0
        prob[term, 0] = 1.0
        m = sp.csr_matrix((prob.ravel(), (rows, succ.ravel())), shape=(S, S))
        m.eliminate_zeros()
        P.append(m)
    R = np.einsum("sak,sak->sa", mdp.prob, mdp.reward)
    R[term] = 0.0
    return P, R


def build_peer(P: list, R: np.ndarray, *, checked: bool) -> mdptoolbox.mdp.ValueIteration:
    """The toolbox's ValueIteration object, with its validity check or with the check skipped."""
    quiet = contextlib.redirect_stdout(io.StringIO())  # it prints a warning for discount 1
    if checked:
        with quiet:
            return mdptoolbox.mdp.ValueIteration(P, R, 1.0, epsilon=ETA)
    original = mdptoolbox.util.check
    mdptoolbox.util.check = lambda P, R: None
    try:
        with quiet:
            return mdptoolbox.mdp.ValueIteration(P, R, 1.0, epsilon=ETA)
    finally:
        mdptoolbox.util.check = original


def peer_loop(vi, V: np.ndarray, max_sweeps: int, budget_s: float) -> tuple[np.ndarray, int, bool]:
    """The toolbox's run() loop with our stopping rule: max |V_k+1 - V_k| < eta, not its span."""
    t0 = time.perf_counter()
    for sweep in range(1, max_sweeps + 1):
        Vprev = V.copy()
        _, V = vi._bellmanOperator(V)
        if np.max(np.abs(V - Vprev)) < ETA:
            return V, sweep, True
        if time.perf_counter() - t0 > budget_s:
            break
    return V, sweep, False


def peer_sweep_seconds(vi, n: int) -> float:
    """Seconds per sweep of the toolbox's loop body, exactly n sweeps (no early stop)."""
    V = np.zeros(vi.S)
    t = time.perf_counter()
    for _ in range(n):
        Vprev = V.copy()
        _, V = vi._bellmanOperator(V)
        np.max(np.abs(V - Vprev))
    return (time.perf_counter() - t) / n


def our_sweep_seconds(arr, n: int) -> float:
    """Seconds per fused Jacobi sweep (the kernel alone: arrays prepared, JIT warm)."""
    S = arr.terminal.size
    V, W = np.zeros(S), np.empty(S)
    args = arr.kernel_args()
    t = time.perf_counter()
    for _ in range(n):
        kernels.jacobi_sweep(*args, arr.gamma, V, W)
        V, W = W, V
    return (time.perf_counter() - t) / n


def fresh(mdp: SparseMDP) -> SparseMDP:
    """The same MDP on new arrays: value_iteration remembers sweep orders per array object, and
    every timed solve here must be a first solve on its dynamics."""
    return SparseMDP(mdp.succ.copy(), mdp.prob.copy(), mdp.reward, mdp.terminal, mdp.gamma)


def psi_sets(Q: np.ndarray, V: np.ndarray) -> np.ndarray:
    """psi (S, A): the epsilon-optimal actions Q >= V - 2 epsilon."""
    return Q >= V[:, None] - 2 * EPSILON


def uniform(psi: np.ndarray) -> np.ndarray:
    return psi / psi.sum(axis=1, keepdims=True)


def pipeline(mdp: SparseMDP) -> dict[str, float]:
    """Observer MDP, psi, action-predictability pOAMDP, err_p of mdp_s, mdp_b(urdl), pred_action."""
    times: dict[str, float] = {}
    t = time.perf_counter()
    obs = value_iteration(mdp, eta=ETA)
    times["observer"] = time.perf_counter() - t
    t = time.perf_counter()
    psi = psi_sets(obs.Q, obs.V)
    mdp_s = uniform(psi)
    # R_pred(s, a, s') = pred(a | s) - 1, the observer predicting uniformly over psi; 0 in terminals
    r_pred = np.repeat((mdp_s - 1.0)[:, :, None], mdp.succ.shape[2], axis=2)
    r_pred[mdp.terminal] = 0.0
    pomdp = mdp.with_reward(r_pred, gamma=1.0)
    times["psi+reward"] = time.perf_counter() - t
    t = time.perf_counter()
    pred = value_iteration(pomdp, eta=ETA)
    times["pOAMDP"] = time.perf_counter() - t
    mdp_b = np.eye(mdp.n_actions)[
        np.argmax(psi, axis=1)
    ]  # first psi action in the order u, r, d, l
    policies = {"mdp_s": mdp_s, "mdp_b": mdp_b, "pred_action": uniform(psi_sets(pred.Q, pred.V))}
    t = time.perf_counter()
    for name, policy in policies.items():
        V = policy_evaluation(pomdp, policy, eta=ETA)
        times[f"err_p {name}"] = float(-V.min())
    times["evaluate x3"] = time.perf_counter() - t
    times["sweeps observer"] = obs.sweeps
    times["sweeps pOAMDP"] = pred.sweeps
    times["total"] = sum(times[k] for k in ("observer", "psi+reward", "pOAMDP", "evaluate x3"))
    return times


def jit_warmup() -> tuple[float, str]:
    """Seconds of the first calls (numba compile, or its on-disk cache), kept out of the timings.

    Every specialisation a timed run can meet: K = 1 and 2, int16 and int32 offsets (relabelled
    large mazes can need int32)."""
    t = time.perf_counter()
    for mdp in (family_mdp("rooms", 12), family_mdp("perfect", 13)):
        res = value_iteration(mdp, eta=ETA)
        value_iteration(mdp, eta=ETA, method="jacobi")
        policy = uniform(psi_sets(res.Q, res.V))
        policy_evaluation(mdp, policy, eta=ETA)
        policy_evaluation(mdp, policy, eta=ETA, method="jacobi")
        arr = _prepare(mdp)
        wide = dataclasses.replace(arr, offset=arr.offset.astype(np.int32))
        S, A = arr.rcode.shape
        V, W = np.zeros(S), np.empty(S)
        for a in (wide, wide.relabelled(np.arange(S, dtype=np.int32))):
            kernels.jacobi_sweep(*a.kernel_args(), 1.0, V, W)
            kernels.jacobi_policy_sweep(*a.kernel_args(), 1.0, policy, V, W)
            kernels.gauss_seidel_first_pass(*a.kernel_args(), 1.0, V)
            kernels.gauss_seidel_sweep(*a.kernel_args(), 1.0, V)
            kernels.gauss_seidel_policy_sweep(*a.kernel_args(), 1.0, policy, V)
            kernels.q_table_rbar(*a.kernel_args(), 1.0, V)
            kernels.reverse_bfs_order(a.offset, a.pcode, a.ptab, policy > 0, a.terminal)
    seconds = time.perf_counter() - t
    hits = sum(
        sum(k.stats.cache_hits.values()) for k in (kernels.jacobi_sweep, kernels.gauss_seidel_sweep)
    )
    return seconds, "loaded from numba's cache" if hits else "compiled"


def cold_jit_seconds() -> float:
    """jit_warmup in a fresh interpreter with an empty numba cache: the real compile time."""
    root = str(Path(__file__).resolve().parents[1])
    code = (
        f"import sys, time; sys.path.insert(0, {root!r}); t = time.perf_counter(); "
        "from benchmarks.solver_bench import jit_warmup; jit_warmup(); "
        "print(time.perf_counter() - t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
    return float(out.stdout.strip().splitlines()[-1])


PRECOMPUTE_MAZES = ("M1", "M2", "M3", "M4", "M5")
PAPER_CONFIG = Path(__file__).resolve().parents[1] / "study_configs" / "paper.toml"


def precompute_seconds(grid, conditions, options) -> float:
    """One server-style precompute of a grid: every condition solved (solve_conditions) and the
    views a study reads at startup (psi, cell_error, visits) built."""
    t = time.perf_counter()
    for sol in solve_conditions(grid, conditions, options).values():
        sol.psi, sol.cell_error, sol.visits  # noqa: B018 - built on first access
    return time.perf_counter() - t


def precompute_table(repeats: int) -> None:
    """Paper mazes M1-M5 as the maze robot and as the oriented robot (same layouts, heading N at
    the start): mdp_s, mdp_b (the paper's 4 orderings; the oriented default's 3), pred_action,
    pred_state, with psi, cell_error and visits. Maze and oriented runs alternate, so load that
    comes and goes hits both; each figure and each ratio is a median over `repeats` runs."""
    import tomllib

    with open(PAPER_CONFIG, "rb") as fh:
        config = tomllib.load(fh)
    families = ("mdp_s", "mdp_b", "pred_action", "pred_state")

    def conditions(kind: str) -> list[Condition]:
        orders = config_orders(config, kind)
        return [Condition(p, p, orders=orders if p == "mdp_b" else ()) for p in families]

    print(
        "\n## precompute: paper mazes, maze robot vs oriented robot (mdp_s, mdp_b x orderings,"
        f" pred_action, pred_state; psi, cell_error, visits; median of {repeats} runs)\n"
    )
    head = (
        "| maze | maze states x actions | maze ms | oriented states x actions | oriented ms "
        "| oriented / maze |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    totals: dict[str, list[float]] = {"maze": [0.0] * repeats, "oriented": [0.0] * repeats}
    for name in PRECOMPUTE_MAZES:
        entry = config["mazes"][name]
        grids = {
            kind: parse_grid(entry["layout"], kind=kind, start=entry.get("start"), name=name)
            for kind in ("maze", "oriented")
        }
        runs: dict[str, list[float]] = {"maze": [], "oriented": []}
        for i in range(repeats):
            for kind, grid in grids.items():
                runs[kind].append(
                    precompute_seconds(grid, conditions(kind), solve_options(config, kind))
                )
                totals[kind][i] += runs[kind][-1]
        size = {k: build_model(g).mdp.succ.shape[:2] for k, g in grids.items()}
        ratio = statistics.median(
            o / m for o, m in zip(runs["oriented"], runs["maze"], strict=True)
        )
        print(
            f"| {name} | {size['maze'][0]} x {size['maze'][1]} "
            f"| {1e3 * statistics.median(runs['maze']):.1f} "
            f"| {size['oriented'][0]} x {size['oriented'][1]} "
            f"| {1e3 * statistics.median(runs['oriented']):.1f} | {ratio:.2f}x |",
            flush=True,
        )
    ratio = statistics.median(
        o / m for o, m in zip(totals["oriented"], totals["maze"], strict=True)
    )
    print(
        f"| M1-M5 | | {1e3 * statistics.median(totals['maze']):.1f} | "
        f"| {1e3 * statistics.median(totals['oriented']):.1f} | {ratio:.2f}x |"
    )


def fmt(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sides 32, 100, 316; fewer repeats")
    ap.add_argument("--sides", type=int, nargs="*", help="override the sides")
    ap.add_argument("--families", nargs="*", default=["rooms", "perfect"])
    ap.add_argument(
        "--precompute", action="store_true", help="only the maze vs oriented robot precompute"
    )
    args = ap.parse_args(argv)
    sides = args.sides or ([32, 100, 316] if args.quick else [32, 100, 316, 1000])
    repeats = 3 if args.quick else 5
    if args.precompute:
        warm, how = jit_warmup()
        print(f"JIT warm-up: {warm:.2f} s ({how}), excluded from every figure below")
        precompute_seconds(  # the oriented model's 3-action kernels compile on first use
            parse_grid("#####\n#S.G#\n#####", kind="oriented"),
            [Condition(p, p) for p in ("mdp_s", "mdp_b", "pred_action", "pred_state")],
            {},
        )
        precompute_table(9)
        return
    peer_budget = 5.0 if args.quick else 200.0  # seconds the peer may take to converge from 0
    jacobi_budget = 3.0 if args.quick else 60.0

    warm, how = jit_warmup()
    bw_gib = 0.5 if args.quick else 1.5
    bw = read_bandwidth(bw_gib, repeats)
    print(f"# solver benchmark  (eta = {ETA:g}, epsilon = {EPSILON:g}; medians of {repeats} runs)")
    print(f"JIT warm-up: {warm:.2f} s ({how}), excluded from every figure below")
    if not args.quick:
        print(
            f"JIT compile from an empty numba cache (imports included): {cold_jit_seconds():.1f} s"
        )
    print(
        f"single-core read bandwidth (numpy sum of {bw_gib:g} GiB): {bw / 1e9:.1f} GB/s; *the "
        "ours-% column divides by a 0.5 GiB sample taken next to each of its measurements, "
        "the peer's by this figure. Ratio: median of paired peer/ours sweep times.\n"
    )
    head = (
        "| family | side | states | ours ms/sweep | % read bw* | peer ms/sweep | peer % bw | ratio "
        "| ours auto sweeps | auto s | ours Jacobi sweeps | Jacobi s | peer sweeps | peer s "
        "| shipped build s | max abs dV | answers |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    pipelines = []
    for family in args.families:
        for side in sides:
            mdp = family_mdp(family, side)
            S = mdp.n_states
            n = max(5, min(2000, int(2e7 // S)))  # ~0.2 s of our sweeps per measurement
            P, R = to_toolbox(mdp)
            shipped_s = None
            if S <= (1_000 if args.quick else SHIPPED_MAX_STATES):
                shipped_s, _ = median_time(lambda P=P, R=R: build_peer(P, R, checked=True), 1)
            vi = build_peer(P, R, checked=False)
            # Bandwidth, ours and the peer's back to back, repeated: the ratio and the share of
            # bandwidth are medians of these triples, so load that comes and goes on this shared
            # machine hits both sides of each figure alike.
            arr = _prepare(mdp)
            nbytes = arr.bytes_per_sweep()
            ours_t, peer_t, ratios, shares = [], [], [], []
            for _ in range(repeats):
                bw_now = bw_probe()
                ours_t.append(our_sweep_seconds(arr, n))
                peer_t.append(peer_sweep_seconds(vi, max(2, n // 5)))
                ratios.append(peer_t[-1] / ours_t[-1])
                shares.append(nbytes / ours_t[-1] / bw_now)
            ours, peer = statistics.median(ours_t), statistics.median(peer_t)
            ratio, share = statistics.median(ratios), statistics.median(shares)
            peer_bytes = sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes for m in P)
            peer_bytes += R.nbytes + 8 * S * (len(P) + 3)
            copies = [fresh(mdp) for _ in range(repeats)]
            auto_s, res = median_time(
                lambda copies=copies: value_iteration(copies.pop(), eta=ETA), repeats
            )
            cap = max(10, int(jacobi_budget / max(ours, 1e-9)))
            try:
                jac_s, jac = median_time(
                    lambda mdp=mdp, cap=cap: value_iteration(
                        mdp, eta=ETA, method="jacobi", max_sweeps=cap
                    ),
                    1,
                )
                jac_sweeps = str(jac.sweeps)
                diff_j = float(np.max(np.abs(jac.V - res.V)))
            except NotConvergedError:
                jac_s, jac_sweeps, diff_j = None, f"> {cap}", 0.0
            # Same stopping rule, same synchronous sweeps: the peer needs exactly our Jacobi's sweep
            # count, so a run that cannot fit the budget is not started.
            needed = jac.sweeps if jac_s is not None else cap
            if needed * peer <= peer_budget:
                peer_run, (V_peer, peer_sweeps, converged) = median_time(
                    lambda vi=vi, S=S: peer_loop(vi, np.zeros(S), 10**7, 2 * peer_budget), 1
                )
            else:
                peer_sweeps, converged = needed, False
            if converged:
                peer_total, peer_sweeps_s = peer_run, str(peer_sweeps)
                how_checked = "equal"
            else:
                # Too slow to finish here: started from our answer, it must stop at once.
                peer_total, peer_sweeps_s = None, f">= {peer_sweeps} (est.)"
                V_peer, k, ok = peer_loop(vi, res.V.copy(), 50, np.inf)
                how_checked = f"peer fixed point ({k} sweeps)" if ok else "PEER DID NOT ACCEPT"
            diff = max(float(np.max(np.abs(V_peer - res.V))), diff_j)
            peer_greedy = vi._bellmanOperator(V_peer)[0]
            in_psi = psi_sets(res.Q, res.V)[np.arange(S), peer_greedy].all()
            ok = diff <= ANSWER_TOL and in_psi
            answers = how_checked + ("" if ok else f" MISMATCH (policy in psi: {in_psi})")
            print(
                f"| {family} | {side} | {S} | {ours * 1e3:.3f} | {100 * share:.0f}% "
                f"| {peer * 1e3:.3f} | {100 * peer_bytes / peer / bw:.0f}% | {ratio:.1f}x "
                f"| {res.sweeps} | {auto_s:.3f} | {jac_sweeps} | {fmt(jac_s, '.2f')} "
                f"| {peer_sweeps_s} | {fmt(peer_total, '.2f')} | {fmt(shipped_s, '.2f')} "
                f"| {diff:.1e} | {answers} |",
                flush=True,
            )
            if side == max(sides):
                pipelines.append((family, side, S, mdp))
    print(
        "\n## pipeline (observer VI, psi, pred_action pOAMDP, evaluate mdp_s, mdp_b, pred_action)\n"
    )
    for family, side, S, mdp in pipelines:
        runs = [pipeline(fresh(mdp)) for _ in range(max(1, repeats - 2))]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        parts = ", ".join(
            f"{k} {med[k]:.2f} s" for k in ("observer", "psi+reward", "pOAMDP", "evaluate x3")
        )
        print(
            f"{family} {side}x{side} ({S} states): total {med['total']:.2f} s  [{parts}; sweeps "
            f"observer {med['sweeps observer']:.0f}, pOAMDP {med['sweeps pOAMDP']:.0f}; "
            f"err_p max over states: "
            f"mdp_s {med['err_p mdp_s']:.3f}, mdp_b {med['err_p mdp_b']:.3f}, "
            f"pred_action {med['err_p pred_action']:.3f}; median of {len(runs)}]",
            flush=True,
        )
    precompute_table(repeats)


if __name__ == "__main__":
    main()
