"""``qukf simulate``: the human-guidance scenario with one estimator in the loop and all four
QUKF/EKF estimators beside it; prints Table III and the convergence times, and writes
``timeseries.npz``, ``metrics.json``, ``table.md`` and Figures 3-6 into ``--out``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qukf.commands import DEFAULT_OUT, BadInput
from qukf.configio import ConfigError
from qukf.runs.run import DEFAULT_IN_LOOP, RUN_ESTIMATORS

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult

VEHICLE_HELP = ("vehicle: a preset name (see `qukf vehicles`) or a vehicle file (TOML); overrides the "
                "config's (default transport)")


def add_parser(sub: Any) -> None:
    """Add the ``simulate`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    sim = sub.add_parser("simulate", help="run one closed-loop simulation")
    sim.add_argument("--config", type=Path, help="simulation configuration (TOML); default: built-in")
    sim.add_argument("--vehicle", help=VEHICLE_HELP)
    sim.add_argument("--scenario", type=Path, help="human-guidance scenario (TOML), used as written; default: "
                     "the built-in one, scaled to the vehicle's mass and inertia")
    sim.add_argument("--seed", type=int, help="seed of the run's random generator (overrides the config)")
    sim.add_argument("--in-loop", default=DEFAULT_IN_LOOP,
                     help=f"estimator feeding the controllers (default {DEFAULT_IN_LOOP}), "
                     f"one of: {', '.join(RUN_ESTIMATORS)}")
    sim.add_argument("--sensors", help="sensor set: paper (attitude, position, rate at 100 Hz; the default) or "
                     "paper+imu (and an accelerometer and a gyro at the IMU's rate, 1 kHz by default); "
                     "overrides the config's [sensors] set")
    sim.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="output directory")
    sim.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sim.add_argument("--export-csv", type=Path, metavar="FILE", help="also write the run as a flight-log CSV "
                     "(measurements, measured input, true wrench) that `qukf replay` reads")
    sim.add_argument("--force", action="store_true",
                     help="run even when the run's records would not fit in the memory available "
                     "(refused otherwise, with the estimate and the limit)")
    sim.add_argument("--smooth-lag", type=float, metavar="S",
                     help="also report each filter's fixed-lag smoothed estimate, given the samples up to "
                     "t + S seconds, as <estimator>-smoothed (overrides the config's smooth_lag_s)")


def run_simulation(config_path: Path | None, scenario_path: Path | None, seed: int | None, in_loop: str,
                   out_dir: Path, progress: bool = True, vehicle: str | None = None,
                   export_csv: Path | None = None, smooth_lag: float | None = None,
                   sensors: str | None = None, force: bool = False) -> tuple[SimResult, dict[str, Any], list[Path]]:
    """Load the inputs, run, score, and write every output into ``out_dir``.

    ``vehicle`` (``NAME|FILE``) replaces the configuration's vehicle; without ``scenario_path``
    the default scenario is scaled to the vehicle. ``export_csv``: also write the run as a
    flight-log CSV (:func:`qukf.replay.export.export_csv`). ``smooth_lag`` (s) replaces the
    configuration's ``smooth_lag_s``. ``sensors`` names the sensor set (default: the
    configuration's). ``force``: run even when the records would not fit in memory."""
    from qukf._io import check_output_folder
    from qukf.runs.outputs import drawing_pool, write_outputs
    from qukf.runs.run import (
        RunConfig,
        build_metrics,
        load_run_config,
        run_scenario,
        scenario_or_default,
        with_seed,
        with_sensors,
    )
    from qukf.sim.config import with_vehicle
    from qukf.vehicles.text import warn_marginal

    if in_loop not in RUN_ESTIMATORS:
        raise BadInput(f"--in-loop: unknown estimator {in_loop!r} (choose from: {', '.join(RUN_ESTIMATORS)})")
    check_output_folder(out_dir)  # before the work, not after it
    config = load_run_config(config_path) if config_path is not None else RunConfig()
    try:
        config = with_seed(config, seed)
    except ConfigError as exc:
        raise BadInput(f"--seed: {exc}") from None
    try:
        config = with_vehicle(config, vehicle)
    except ConfigError as exc:
        raise BadInput(f"--vehicle: {exc}") from None
    warn_marginal(config.vehicle)
    if smooth_lag is not None:
        try:
            config = dataclasses.replace(config, smooth_lag_s=smooth_lag)
        except ConfigError as exc:
            raise BadInput(f"--smooth-lag: {exc}") from None
    try:
        config = with_sensors(config, sensors)
    except ConfigError as exc:
        raise BadInput(f"--sensors: {exc}") from None
    scenario = scenario_or_default(scenario_path, config)
    health: dict[str, dict[str, Any]] = {}
    smoothing: dict[str, dict[str, Any]] = {}
    # The figures' workers are forked now: they import matplotlib while the run computes.
    with drawing_pool() as pool:
        result, wall_s = run_scenario(config, scenario, in_loop, progress=progress, health_out=health,
                                      smoothing_out=smoothing, force=force)
        metrics = build_metrics(result, config, wall_s, health, smoothing)
        paths = write_outputs(result, metrics, out_dir, pool)
    if export_csv is not None:
        from qukf.logs import LogError
        from qukf.replay.export import export_csv as write_run_csv

        try:
            write_run_csv(result, export_csv)
        except LogError as exc:
            raise BadInput(str(exc)) from None
        paths.append(export_csv)
    return result, metrics, paths


def print_report(metrics: dict[str, Any], paths: list[Path]) -> None:
    """Table III, the convergence times, the closed-loop summary and the files written."""
    from qukf.runs.outputs import report_markdown

    print(report_markdown(metrics))
    print("wrote " + ", ".join(str(p) for p in paths))


def command(args: argparse.Namespace) -> int:
    """``qukf simulate``: run, print the report and the files written."""
    _, metrics, paths = run_simulation(args.config, args.scenario, args.seed, args.in_loop, args.out,
                                       progress=not args.no_progress, vehicle=args.vehicle,
                                       export_csv=args.export_csv, smooth_lag=args.smooth_lag,
                                       sensors=args.sensors, force=args.force)
    print_report(metrics, paths)
    return 0
