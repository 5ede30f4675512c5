"""The ``qukf`` command line.

* ``qukf simulate [--config FILE] [--vehicle NAME|FILE] [--scenario FILE] [--seed N] [--in-loop
  NAME] [--sensors paper|paper+imu] [--out DIR]`` runs the human-guidance scenario with one
  estimator in the loop and all four QUKF/EKF estimators beside it, prints Table III and the
  convergence times, and writes ``timeseries.npz``, ``metrics.json``, ``table.md`` and
  Figures 3-6 into ``DIR``; ``qukf demo`` runs the default one;
* ``qukf consistency`` measures NEES and NIS over Monte Carlo runs
  (:mod:`qukf.experiments.consistency`);
* ``qukf campaign`` runs N seeded runs on Dask and tests the paper's claims
  (:mod:`qukf.experiments.campaign`); ``qukf study attitude|regimes`` the all-attitude study and
  the regimes where the QUKF and the EKF differ (:mod:`qukf.experiments.studies`);
* ``qukf bound`` the linear accuracy reference (:mod:`qukf.experiments.bound`);
* ``qukf vehicles [NAME|FILE]`` lists the vehicle presets, or shows one vehicle (a preset or a
  vehicle file, which it validates) in full;
* ``qukf bench`` times the filters (:mod:`qukf.experiments.bench`);
* ``qukf replay LOG`` runs the estimators on a flight log, with calibration
  (:mod:`qukf.experiments.replay`); ``qukf simulate --export-csv FILE`` writes a run as such a log.

Bad input (a missing file, an invalid configuration) prints one line to stderr and exits with
status 2.

A subcommand's module is imported only when that subcommand runs (or when the full help is
asked for), so that the command starts without loading the estimators, matplotlib or scipy it
does not need.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qukf.configio import ConfigError

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult

DEFAULT_OUT = "results"
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    """A usage error to report in one line (exit status 2)."""


DESCRIPTION = ("Quaternion UKF estimation of the state and the human wrench of a two-quadrotor "
               "payload transport, or any multirotor from a vehicle file: simulate, demo, consistency "
               "study, campaign, benchmark, vehicles.")
VEHICLE_HELP = ("vehicle: a preset name (see `qukf vehicles`) or a vehicle file (TOML); overrides the "
                "config's (default transport)")


def _add_simulate(sub: Any) -> None:
    from qukf.experiments.run import DEFAULT_IN_LOOP, RUN_ESTIMATORS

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
    sim.add_argument("--smooth-lag", type=float, metavar="S",
                     help="also report each filter's fixed-lag smoothed estimate, given the samples up to "
                     "t + S seconds, as <estimator>-smoothed (overrides the config's smooth_lag_s)")


def _add_demo(sub: Any) -> None:
    from qukf.experiments.run import DEFAULT_IN_LOOP

    sub.add_parser("demo", help=f"simulate the default scenario with {DEFAULT_IN_LOOP} in the loop into {DEFAULT_OUT}/")


def _add_consistency(sub: Any) -> None:
    from qukf.experiments import consistency

    consistency.add_parser(sub, DEFAULT_OUT)


def _add_campaign(sub: Any) -> None:
    from qukf.experiments import campaign

    campaign.add_parser(sub)


def _add_bench(sub: Any) -> None:
    from qukf.experiments import bench

    bench.add_parser(sub)


def _add_vehicles(sub: Any) -> None:
    p = sub.add_parser("vehicles", help="list the vehicle presets, or show (and check) one vehicle in full")
    p.add_argument("vehicle", nargs="?", help="a preset name or a vehicle file (TOML) to show")


def _add_bound(sub: Any) -> None:
    from qukf.experiments import bound

    bound.add_parser(sub, DEFAULT_OUT)


def _add_study(sub: Any) -> None:
    from qukf.experiments import studies

    studies.add_parser(sub)


def _add_replay(sub: Any) -> None:
    from qukf.experiments import replay

    replay.add_parser(sub)


def _add_compile(sub: Any) -> None:
    from qukf import precompile

    p = sub.add_parser("compile", help="compile the kernels of the common runs into numba's cache, on every core "
                                       "(once after installing; make demo and make test run it)")
    precompile.add_arguments(p)


# Each subcommand's parser, in the order of the help; each imports its module when called.
PARSERS: dict[str, Callable[[Any], None]] = {"simulate": _add_simulate, "demo": _add_demo,
                                             "consistency": _add_consistency, "campaign": _add_campaign,
                                             "bench": _add_bench, "vehicles": _add_vehicles, "bound": _add_bound,
                                             "study": _add_study, "replay": _add_replay,
                                             "compile": _add_compile}


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of the ``qukf`` command: with ``command``, only that subcommand's options are
    built (the others are bare placeholders, so that nothing else is imported); without, all of
    them (for the help and usage errors)."""
    parser = argparse.ArgumentParser(prog="qukf", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, add in PARSERS.items():
        if command is None or name == command:
            add(sub)
        else:
            sub.add_parser(name)
    return parser


def run_simulation(config_path: Path | None, scenario_path: Path | None, seed: int | None, in_loop: str,
                   out_dir: Path, progress: bool = True, vehicle: str | None = None,
                   export_csv: Path | None = None, smooth_lag: float | None = None,
                   sensors: str | None = None) -> tuple[SimResult, dict[str, Any], list[Path]]:
    """Load the inputs, run, score, and write every output into ``out_dir``.

    ``vehicle`` (``NAME|FILE``) replaces the configuration's vehicle; without ``scenario_path``
    the default scenario is scaled to the vehicle. ``export_csv``: also write the run as a
    flight-log CSV (:func:`qukf.experiments.replay.export_csv`). ``smooth_lag`` (s) replaces the
    configuration's ``smooth_lag_s``. ``sensors`` names the sensor set (default: the
    configuration's)."""
    from qukf.experiments.run import (
        RUN_ESTIMATORS,
        RunConfig,
        build_metrics,
        load_run_config,
        run_scenario,
        scenario_or_default,
        with_seed,
        with_sensors,
        write_outputs,
    )
    from qukf.sim.config import with_vehicle

    if in_loop not in RUN_ESTIMATORS:
        raise BadInput(f"--in-loop: unknown estimator {in_loop!r} (choose from: {', '.join(RUN_ESTIMATORS)})")
    config = load_run_config(config_path) if config_path is not None else RunConfig()
    try:
        config = with_seed(config, seed)
    except ConfigError as exc:
        raise BadInput(f"--seed: {exc}") from None
    try:
        config = with_vehicle(config, vehicle)
    except ConfigError as exc:
        raise BadInput(f"--vehicle: {exc}") from None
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
    result, wall_s = run_scenario(config, scenario, in_loop, progress=progress, health_out=health,
                                  smoothing_out=smoothing)
    metrics = build_metrics(result, config, wall_s, health, smoothing)
    paths = write_outputs(result, metrics, out_dir)
    if export_csv is not None:
        from qukf.experiments.replay import export_csv as write_run_csv
        from qukf.logs import LogError

        try:
            write_run_csv(result, export_csv)
        except LogError as exc:
            raise BadInput(str(exc)) from None
        paths.append(export_csv)
    return result, metrics, paths


def print_report(metrics: dict[str, Any], paths: list[Path]) -> None:
    """Table III, the convergence times, the closed-loop summary and the files written."""
    from qukf.experiments.run import report_markdown

    print(report_markdown(metrics))
    print("wrote " + ", ".join(str(p) for p in paths))


def _cmd_simulate(args: argparse.Namespace) -> int:
    _, metrics, paths = run_simulation(args.config, args.scenario, args.seed, args.in_loop, args.out,
                                       progress=not args.no_progress, vehicle=args.vehicle,
                                       export_csv=args.export_csv, smooth_lag=args.smooth_lag,
                                       sensors=args.sensors)
    print_report(metrics, paths)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from qukf.experiments.run import DEFAULT_IN_LOOP, RunConfig

    print(f"qukf demo: the default human-guidance scenario, {DEFAULT_IN_LOOP} in the loop, all four "
          f"estimators beside it, seed {RunConfig().seed}")
    _, metrics, paths = run_simulation(None, None, None, DEFAULT_IN_LOOP, Path(DEFAULT_OUT))
    print_report(metrics, paths)
    return 0


def _cmd_consistency(args: argparse.Namespace) -> int:
    from qukf.experiments import consistency

    return consistency.command(args)


def _cmd_campaign(args: argparse.Namespace) -> int:
    from qukf.experiments import campaign

    return campaign.command(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from qukf.experiments import bench

    return bench.command(args)


def _cmd_vehicles(args: argparse.Namespace) -> int:
    from qukf.vehicles import preset, preset_names, resolve_vehicle
    from qukf.vehicles.text import preset_table, vehicle_text

    if args.vehicle is None:
        print(preset_table([preset(n) for n in preset_names()]), end="")
        print("Show one in full (or check a vehicle file): qukf vehicles NAME|FILE")
        return 0
    from qukf.sim.config import vehicle_control  # the controllers' gains check the [control] table

    v = resolve_vehicle(args.vehicle)
    is_preset = args.vehicle in preset_names()
    try:
        vehicle_control(v)
    except ConfigError as exc:
        raise BadInput(f"{args.vehicle}: {exc}") from None
    print(vehicle_text(v, "preset" if is_preset else f"file {args.vehicle}"), end="")
    return 0


def _cmd_bound(args: argparse.Namespace) -> int:
    from qukf.experiments import bound

    return bound.command(args)


def _cmd_study(args: argparse.Namespace) -> int:
    from qukf.experiments import studies

    return studies.command(args)


def _cmd_replay(args: argparse.Namespace) -> int:
    from qukf.experiments import replay

    return replay.command(args)


def _cmd_compile(args: argparse.Namespace) -> int:
    from qukf import precompile

    return precompile.command(args)


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {"simulate": _cmd_simulate, "demo": _cmd_demo,
                                                              "consistency": _cmd_consistency,
                                                              "campaign": _cmd_campaign, "bench": _cmd_bench,
                                                              "vehicles": _cmd_vehicles, "bound": _cmd_bound,
                                                              "study": _cmd_study, "replay": _cmd_replay,
                                                              "compile": _cmd_compile}


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` starts with, if it is one (``qukf -h simulate`` is not: its help
    lists every subcommand)."""
    return argv[0] if argv and argv[0] in PARSERS else None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qukf`` command; returns the exit status.

    Called as the program (``argv`` None: the ``qukf`` script, ``python -m qukf.cli``), it
    freezes the objects left (:func:`gc.freeze`) before returning: the interpreter's shutdown
    then does not garbage-collect them (the process's memory is released as a whole anyway),
    which took ~0.3 s after a simulation.
    """
    try:
        return _run(sys.argv[1:] if argv is None else list(argv))
    finally:
        if argv is None:
            gc.freeze()


def _run(argv: list[str]) -> int:
    parser = _parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has printed its message
        code: Any = exc.code
        return code if isinstance(code, int) else EXIT_BAD_INPUT
    try:
        return COMMANDS[args.command](args)
    except (BadInput, ConfigError, OSError) as exc:
        print(f"qukf: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
