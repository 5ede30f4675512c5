"""``qukf bench``: time the filters, print the table, write the JSON and the scaling plot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from qukf._io import write_atomic
from qukf.evaluation.bench import DEFAULT_UPDATES, plot_scaling, run_bench, table_text


def add_parser(sub: Any) -> None:
    """Add the ``bench`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("bench", help="time per update of our QUKF and EKF, FilterPy's UKF, scaling, the IMU rows, "
                       "simulate")
    p.add_argument("--json", type=Path, help="write the results as JSON to this file")
    p.add_argument("--plot", type=Path,
                   help="scaling plot (PNG); default: beside --json as *_scaling.png, else results/bench_scaling.png")
    p.add_argument("--updates", type=int, default=DEFAULT_UPDATES,
                   help=f"timed predict+update pairs per row (default {DEFAULT_UPDATES})")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def command(args: argparse.Namespace) -> int:
    """``qukf bench``: measure, print the table, write the JSON and the scaling plot."""
    if args.updates < 1:
        print("qukf: error: --updates must be at least 1", file=sys.stderr)
        return 2
    result = run_bench(args.updates, progress=not args.no_progress)
    print(table_text(result))
    written = []
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.json, json.dumps(result.to_json(), indent=2) + "\n")
        written.append(args.json)
    plot = args.plot or (args.json.with_name(args.json.stem + "_scaling.png") if args.json is not None
                         else Path("results") / "bench_scaling.png")
    written.append(plot_scaling(result.scaling, result.scaling_exponent, plot))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
