"""``qukf study attitude|regimes``: the all-attitude study and the regimes where the QUKF and the EKF
differ.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qukf.commands import DEFAULT_OUT
from qukf.configio import ConfigError


def check_study_args(runs: int, seed: int) -> None:
    """A :class:`~qukf.configio.ConfigError` naming a bad ``runs`` or ``seed``."""
    if runs < 1:
        raise ConfigError(f"--runs: must be at least 1, got {runs}")
    if seed < 0:
        raise ConfigError(f"--seed: must be >= 0, got {seed}")


# --- the command line: ``qukf study attitude|regimes`` ----------------------------------------
DEFAULT_SEED = 0


def add_parser(sub: Any) -> None:
    """Add the ``study`` subcommand (with ``attitude`` and ``regimes``) to the subparsers of
    :mod:`qukf.cli`."""
    from qukf.studies import attitude, regimes

    p = sub.add_parser("study", help="Monte Carlo studies of the paper's claims: all-attitude estimation "
                       "(attitude), where the QUKF beats the EKF (regimes)")
    studies = p.add_subparsers(dest="study", required=True)
    for name, module, help_text in (
            ("attitude", attitude, "QUKF, EKF and an Euler-angle UKF on a free rigid body looping through "
             "pitch +-90 deg (claim C4)"),
            ("regimes", regimes, "paired QUKF - EKF differences over regimes: large initial attitude "
             "errors, no attitude sensor, low sensor rates, fast manoeuvres")):
        s = studies.add_parser(name, help=help_text)
        s.add_argument("--runs", type=int, required=True, help="Monte Carlo runs")
        s.add_argument("--seed", type=int, default=DEFAULT_SEED,
                       help=f"run i draws from default_rng([seed, i]) (default {DEFAULT_SEED})")
        s.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help=f"output directory (default {DEFAULT_OUT})")
        s.add_argument("--duration", type=float, default=None,
                       help=f"seconds of each run's truth (default {module.DEFAULT_DURATION_S:g})")
        s.add_argument("--vehicle", help="vehicle: a preset name (see qukf vehicles) or a vehicle file "
                       "(default: transport)")
        s.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def command(args: argparse.Namespace) -> int:
    """``qukf study attitude|regimes``: run, print the summary, write the JSON and the figure."""
    from qukf.studies import attitude, regimes

    module = attitude if args.study == "attitude" else regimes
    check_study_args(args.runs, args.seed)
    duration = module.DEFAULT_DURATION_S if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration: must be a positive number of seconds, got {duration}")
    from qukf.runs.run import RunConfig
    from qukf.sim.config import with_vehicle

    try:
        config = with_vehicle(RunConfig(), args.vehicle)
    except ConfigError as exc:
        raise ConfigError(f"--vehicle: {exc}") from None
    paths: Sequence[Path]
    summary, paths = module.run_and_write(args.runs, args.seed, args.out, duration, progress=not args.no_progress,
                                          config=config)
    print(summary)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
