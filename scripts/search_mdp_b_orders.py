"""Which sets of 4 mdp_b orderings reproduce Table 1's MDP-b err_p for M1-M5? (docs/solver.md)

.venv/bin/python scripts/search_mdp_b_orders.py [study_configs/paper.toml]
"""

from __future__ import annotations

import itertools
import json
import sys
import tomllib
from pathlib import Path

from solver import solve_policies
from solver.evaluation import config_grid

REPO = Path(__file__).resolve().parents[1]
TABLE1 = REPO.parent / "shared/paper/table1.json"


def main() -> None:
    config_path = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "study_configs/paper.toml"
    config = tomllib.loads(config_path.read_text())
    target = {
        maze: err
        for pi, maze, _steps, err, *_ in json.loads(TABLE1.read_text())["rows"]
        if pi == "pi_2" and maze in ("M1", "M2", "M3", "M4", "M5")
    }
    orders = ["".join(p) for p in itertools.permutations("urdl")]
    err = {}
    for maze in target:
        sols = solve_policies(config_grid(config, maze), [f"mdp_b:{o}" for o in orders])
        err[maze] = {o: sols[f"mdp_b:{o}"].err_p for o in orders}
    good = [
        c
        for c in itertools.combinations(orders, 4)
        if all(abs(sum(err[m][o] for o in c) / 4 - t) < 1e-9 for m, t in target.items())
    ]
    distinct_first = [c for c in good if len({o[0] for o in c}) == 4]
    print(f"{len(good)} of 10626 sets of 4 orderings reproduce the MDP-b column for M1-M5;")
    print(f"{len(distinct_first)} of them start with 4 different actions, e.g.:")
    for c in distinct_first[:8]:
        print("  ", " ".join(c))
    chosen = tuple(config.get("mdp_b", {}).get("orders", ()))
    verdict = "reproduces" if chosen in good else "DOES NOT reproduce"
    print("configured:", " ".join(chosen), "->", verdict)


if __name__ == "__main__":
    main()
