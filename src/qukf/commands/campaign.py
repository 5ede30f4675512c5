"""``qukf campaign``: many seeded runs on Dask, their statistics and the paper's claims tested."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from qukf.configio import ConfigError
from qukf.evaluation.campaign import (
    DEFAULT_OUT,
    DEFAULT_RUNS,
    DEFAULT_SEED,
    ESTIMATORS,
    IN_LOOP_CHOICES,
    CampaignError,
    CampaignSpec,
    claims_markdown,
    run_campaign,
    stored_runs,
    with_campaign_vehicle,
)
from qukf.runs.run import (
    DEFAULT_IN_LOOP,
    RunConfig,
    load_run_config,
    scenario_or_default,
    with_sensors,
)
from qukf.sensors import SENSOR_SETS

# --------------------------------------------------------------------------------------------
# The command line.
# --------------------------------------------------------------------------------------------


def add_parser(sub: Any) -> None:
    """Add the ``campaign`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("campaign", help="many seeded runs on Dask: statistics and the paper's claims tested")
    p.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"number of runs (default {DEFAULT_RUNS})")
    p.add_argument("--estimators", default=",".join(ESTIMATORS),
                   help=f"comma-separated estimators beside the one in the loop (default: {','.join(ESTIMATORS)})")
    p.add_argument("--in-loop", default=DEFAULT_IN_LOOP,
                   help=f"estimator feeding the controllers (default {DEFAULT_IN_LOOP}), one of: "
                   f"{', '.join(IN_LOOP_CHOICES)}")
    p.add_argument("--sensors", help=f"sensor set, one of {', '.join(SENSOR_SETS)} (default: the configuration's, "
                   "paper)")
    p.add_argument("--vehicle", help="vehicle: a preset name (see qukf vehicles) or a vehicle file (default: the "
                   "configuration's, transport); without --scenario the default scenario is scaled to it")
    p.add_argument("--config", type=Path, help="run configuration (TOML), as for qukf simulate; default: built-in")
    p.add_argument("--duration", type=float, help="seconds of the scenario per run (default: the configuration's)")
    p.add_argument("--scenario", type=Path, help="human-guidance scenario (TOML); default: built-in")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: a local cluster of this "
                   "machine's cores)")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"run i draws from default_rng([seed, i]) (default {DEFAULT_SEED})")
    p.add_argument("--attitude", type=Path, help="attitude.json of qukf study attitude, for claim C4")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument("--resume", action="store_true", help="complete the campaign in --out: run only the missing runs")
    p.add_argument("--repair", action="store_true", help="with --resume: compute damaged run files again and start a "
                   "damaged sessions.json over")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def spec_from_args(args: argparse.Namespace) -> CampaignSpec:
    """The :class:`CampaignSpec` of the command line's options."""
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0.0):
            raise CampaignError(f"--duration: must be a positive number of seconds, got {args.duration}")
        config = dataclasses.replace(config, duration_s=args.duration)
    try:
        config = with_sensors(with_campaign_vehicle(config, args.vehicle), args.sensors)
    except ConfigError as exc:
        raise CampaignError(f"--sensors: {exc}") from None
    estimators = tuple(n.strip() for n in args.estimators.split(",") if n.strip())
    return CampaignSpec(runs=args.runs, seed=args.seed, estimators=estimators, in_loop=args.in_loop,
                        config=config, scenario=scenario_or_default(args.scenario, config))


def command(args: argparse.Namespace) -> int:
    """``qukf campaign``: run, summarize, print the claims and the files written."""
    import sys

    spec = spec_from_args(args)
    try:
        summary, paths = run_campaign(spec, args.out, args.scheduler, args.resume, args.attitude,
                                      progress=not args.no_progress, repair=args.repair)
    except KeyboardInterrupt:
        n = len(stored_runs(args.out, spec.runs))
        print(f"qukf: interrupted: {n} of {spec.runs} runs stored in {args.out}; the same command with --resume "
              "completes the campaign", file=sys.stderr)
        return 130
    print(claims_markdown(summary))
    per_run = summary["per_run_s"]
    last = summary["sessions"][-1] if summary["runs_this_session"] else None
    print(f"{summary['runs_this_session']} runs this time" + (
        f" in {last['wall_s']:.1f} s on {last['workers']} workers" if last else "") + f"; the campaign's "
        f"{summary['completed']} runs took {summary['wall_s']:.1f} s" +
        (f" ({per_run:.3f} s per run)" if per_run is not None else ""))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
