"""``qukf bound``: the linear accuracy reference of the wrench estimate and each estimator's ratio to it."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from qukf.commands import DEFAULT_OUT
from qukf.configio import ConfigError
from qukf.evaluation.bound import (
    SENSOR_SETS,
    check_sensors,
    check_vehicle,
    output_stem,
    plot_bound,
    run_bound,
    table_text,
    with_imu,
    write_json,
)
from qukf.runs.run import (
    RunConfig,
    load_run_config,
    scenario_or_default,
    with_seed,
    with_sensors,
)
from qukf.sensors.imu import ACCEL_BIAS0_M_S2, ACCEL_BIAS_RW_M_S3, ACCEL_NOISE_M_S2, IMU_RATE_HZ
from qukf.sim.config import with_vehicle


# --- the command line: ``qukf bound`` ---------------------------------------------------------
def add_parser(sub: Any) -> None:
    """Add the ``bound`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("bound", help="the linear accuracy reference of the wrench estimate (true attitude and "
                       "thrust known) and each estimator's ratio to it")
    p.add_argument("--sensors", default="paper", help=f"sensor set, one of: {', '.join(SENSOR_SETS)} (default paper)")
    p.add_argument("--seed", type=int, help="seed of the run (overrides the config)")
    p.add_argument("--config", type=Path, help="run configuration (TOML); default: built-in")
    p.add_argument("--scenario", type=Path, help="human-guidance scenario (TOML); default: built-in, scaled to "
                   "the vehicle")
    p.add_argument("--vehicle", help="vehicle: a preset name (see qukf vehicles) or a vehicle file, without drag "
                   "(default: the config's, transport)")
    p.add_argument("--json", type=Path, help="summary file (default: OUT/bound-SENSORS.json)")
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="output directory of the figure")
    p.add_argument("--imu-rate", type=float, help=f"IMU rate, Hz (default: the config's, {IMU_RATE_HZ:g})")
    p.add_argument("--accel-noise", type=float, help="accelerometer white noise, m/s^2 per sample, simulated and "
                   f"believed by the estimators (default: the config's, {ACCEL_NOISE_M_S2:g})")
    p.add_argument("--accel-bias-rw", type=float, help="accelerometer bias random walk, m/s^3/sqrt(Hz) (default: "
                   f"the config's, {ACCEL_BIAS_RW_M_S3:g})")
    p.add_argument("--accel-bias0", type=float, help="turn-on accelerometer bias, standard deviation per axis, "
                   f"m/s^2 (default: the config's, {ACCEL_BIAS0_M_S2:g})")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def command(args: argparse.Namespace) -> int:
    """``qukf bound``: run, print the table, write the JSON and the figure."""
    check_sensors(args.sensors)
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    try:
        config = with_seed(config, args.seed)
    except ConfigError as exc:
        raise ConfigError(f"--seed: {exc}") from None
    for flag, value, least in (("--imu-rate", args.imu_rate, "positive"),
                               ("--accel-noise", args.accel_noise, "positive"),
                               ("--accel-bias-rw", args.accel_bias_rw, "non-negative"),
                               ("--accel-bias0", args.accel_bias0, "non-negative")):
        if value is not None and not (math.isfinite(value) and (value > 0 or (value == 0 and least != "positive"))):
            raise ConfigError(f"{flag}: must be a {least} number, got {value!r}")
    if args.sensors == "paper+imu":  # the IMU's options (ignored without an IMU)
        config = with_sensors(config, args.sensors)
        config = with_imu(config, args.imu_rate, args.accel_noise, args.accel_bias_rw, args.accel_bias0)
    try:
        config = with_vehicle(config, args.vehicle)
    except ConfigError as exc:
        raise ConfigError(f"--vehicle: {exc}") from None
    try:
        check_vehicle(config)
    except ConfigError as exc:
        raise ConfigError(f"--vehicle: {exc}") from None
    scenario = scenario_or_default(args.scenario, config)
    res = run_bound(config, scenario, args.sensors, progress=not args.no_progress)
    stem = output_stem(args.sensors)
    json_path = write_json(res.summary, args.json if args.json is not None else args.out / f"{stem}.json")
    png_path = plot_bound(res, args.out / f"{stem}.png")
    print(table_text(res.summary))
    print(f"wrote {json_path}, {png_path}")
    return 0
