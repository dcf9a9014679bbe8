"""`python -m server.analysis BUNDLE.zip --json`: the analysis of an export bundle, offline.

No server and no database: the bundle's CSV files become a Dataset, its study config is solved
as the server solves it at startup, and the same pipeline as analysis.json runs on them
(server/analysis/pipeline.py). `--out DIR` also writes every table (CSV) and figure (SVG).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from pydantic import ValidationError

from server.analysis import pipeline
from server.analysis.bundle import BundleError, read_dataset, solve_study
from server.analysis.options import AnalysisQuery, options_from_config
from server.analysis.outputs import dumps, write_all


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m server.analysis", description=__doc__)
    ap.add_argument("bundle", type=Path, help="the export bundle: bundle.zip or its folder")
    ap.add_argument("--json", action="store_true", help="print the analysis as JSON")
    ap.add_argument("--out", type=Path, help="write analysis.json, tables/*.csv, figures/*.svg")
    ap.add_argument(
        "--study", help="a config id or content-hash prefix (default: the exporting server's)"
    )
    ap.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an analysis.json query parameter, e.g. outlier_sd=0, reflex=false, include=pilot",
    )
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.json and args.out is None:
        print("nothing to do: give --json, --out DIR or both", file=sys.stderr)
        return 2
    try:
        query = AnalysisQuery.model_validate(dict(o.split("=", 1) for o in args.option))
    except (ValueError, ValidationError) as e:
        print(f"--option: {e}", file=sys.stderr)
        return 2
    try:
        t0 = time.perf_counter()
        dataset, study = read_dataset(args.bundle, args.study)
        runtime = solve_study(dataset.config_text, study.config)
        t1 = time.perf_counter()
        options = options_from_config(runtime.config.analysis, query)
        result = pipeline.run(dataset, runtime, options)
        t2 = time.perf_counter()
    except BundleError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.out is not None:
        written = write_all(result, args.out)
        print(f"wrote {len(written)} files to {args.out}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps(result))
    print(
        f"read + solved in {t1 - t0:.2f} s, analysed in {t2 - t1:.2f} s "
        f"({study.config_id}, {len(dataset.sessions)} sessions)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
