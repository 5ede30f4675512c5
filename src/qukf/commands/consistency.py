"""``qukf consistency``: NEES and NIS over seeded Monte Carlo runs, against chi-square bounds."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from qukf.commands import DEFAULT_OUT
from qukf.configio import ConfigError
from qukf.evaluation.consistency import (
    CONSISTENCY_ESTIMATORS,
    DEFAULT_ESTIMATOR,
    DEFAULT_RUNS,
    DEFAULT_SEED,
    DEFAULT_TRUTH,
    output_stem,
    plot_consistency,
    run_consistency,
    summary_text,
    write_json,
)
from qukf.models.params import TUNINGS
from qukf.runs.run import RunConfig, load_run_config
from qukf.sim.config import with_vehicle


# --- the command line: ``qukf consistency`` --------------------------------------------------
def add_parser(sub: Any) -> None:
    """Add the ``consistency`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("consistency", help="NEES and NIS over seeded Monte Carlo runs, against 95 %% "
                       "chi-square bounds")
    p.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"Monte Carlo runs (default {DEFAULT_RUNS})")
    p.add_argument("--estimator", default=DEFAULT_ESTIMATOR,
                   help=f"one of: {', '.join(CONSISTENCY_ESTIMATORS)} (default {DEFAULT_ESTIMATOR})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"run i draws its noise from default_rng([seed, i]) (default {DEFAULT_SEED})")
    p.add_argument("--tuning", default="paper", help=f"noise tuning, one of: {', '.join(TUNINGS)} (default paper)")
    p.add_argument("--truth", default=DEFAULT_TRUTH,
                   help="scenario: the default scenario flown by the plant (default); model: the truth drawn from "
                   "the estimator's own stochastic model, its Q and R (the positive control)")

    p.add_argument("--config", type=Path, help="run configuration (TOML); default: built-in")
    p.add_argument("--vehicle", help="vehicle: a preset name (see `qukf vehicles`) or a vehicle file (TOML); "
                   "overrides the config's (default transport)")
    p.add_argument("--duration", type=float, help="seconds of the scenario to use (default: all of it)")
    p.add_argument("--json", type=Path, help="summary file (default: OUT/consistency-ESTIMATOR-TUNING.json)")
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="output directory of the plot")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def command(args: argparse.Namespace) -> int:
    """``qukf consistency``: run, print the summary, write the JSON and the plot."""
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    if args.vehicle is not None:
        try:
            config = with_vehicle(config, args.vehicle)
        except ConfigError as exc:
            raise ConfigError(f"--vehicle: {exc}") from None
    if args.duration is not None:
        config = dataclasses.replace(config, duration_s=args.duration)
    result = run_consistency(args.runs, args.estimator, args.seed, args.tuning, config=config,
                             progress=not args.no_progress, truth=args.truth)
    stem = output_stem(args.estimator, args.tuning, args.truth)
    json_path = write_json(result.summary, args.json if args.json is not None else args.out / f"{stem}.json")
    png_path = plot_consistency(result, args.out / f"{stem}.png")
    print(summary_text(result.summary))
    print(f"wrote {json_path}, {png_path}")
    return 0
