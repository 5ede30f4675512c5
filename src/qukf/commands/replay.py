"""``qukf replay LOG``: the options, and the command that reads, calibrates, runs and writes."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from qukf._figure_workers import POOL_MAX_BYTES, DrawingPool
from qukf.configio import ConfigError
from qukf.filters.errors import FilterInputError
from qukf.logs import FlightLog, LogError, check_log, read_log
from qukf.names import DEFAULT_ESTIMATORS, ESTIMATOR_NAMES, FROM_LOG, REPLAY_SENSORS, TUNE_MODES
from qukf.replay.drawing import drawing_pool
from qukf.replay.options import parse_sensors, parse_window
from qukf.vehicles import DEFAULT_VEHICLE

if TYPE_CHECKING:  # the numerics, imported only once the figures' helper is forked
    from qukf.replay.calibration import Calibration
    from qukf.replay.run import ReplayResult
    from qukf.runs.config import RunConfig


# --- the command line ---------------------------------------------------------------------------
def add_parser(sub: Any) -> None:
    """Add the ``replay`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("replay", help="run the estimators on a flight log (ACSL, CSV, PX4 ULog, ROS bag), with "
                       "calibration",
                       description="Replay a flight log through the estimators on the log's own time line. Times are "
                       "in seconds from the log's first sample.")
    p.add_argument("log", type=Path, help="the flight log (ACSL controller log, qukf CSV, PX4 ULog, or a ROS bag: a "
                   "rosbag2 folder, a .db3 or .mcap file, a ROS 1 .bag)")
    p.add_argument("--format", help="the log's format: acsl, csv, ulog or bag (default: told from the content)")
    p.add_argument("--vehicle", help=f"a preset (see `qukf vehicles`), a vehicle file, or {FROM_LOG} (a ULog's "
                   f"CA_ROTOR* parameters, with --mass-kg); default acsl-x8 for ACSL logs, {DEFAULT_VEHICLE} for CSV, "
                   "none for a ULog or a bag")
    p.add_argument("--mass-kg", type=float, help=f"the vehicle's mass (kg): needed with {FROM_LOG}, replaces a "
                   "preset's otherwise")
    p.add_argument("--inertia-kg-m2", help="diagonal inertia JXX,JYY,JZZ (kg m^2, body); default with "
                   f"{FROM_LOG}: a uniform disc of the rotors' radius")
    p.add_argument("--mocap", type=Path, help="the ACSL mocap log of the flight, merged by time stamp")
    p.add_argument("--topics", type=Path, metavar="FILE", help="a ROS bag's topic map (TOML, see docs/ros2.md); "
                   "default: PX4's /fmu/out topics, else one topic per role by message type")
    p.add_argument("--stamps", choices=("header", "receive"), default="header",
                   help="a ROS bag's sample times: the messages' header stamps (PX4's messages: their timestamp "
                   "fields) or the bag's receive times (default header)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--calibrate", metavar="T0:T1|auto", help="fit thrust scale, drag and offsets over this "
                   "contact-free window (or the first steady hover after take-off) and apply them")
    g.add_argument("--calibration", type=Path, metavar="FILE", help="apply a calibration.json of another flight "
                   "of the same vehicle")
    p.add_argument("--tune", choices=TUNE_MODES,
                   help="auto: fit a scale on each sensor's R on the calibration window, so that its NIS follows its "
                        "chi-square law; full: the wrench's random walk too, by the innovation likelihood (a "
                        "contact-free window favours a slow one); off: the configuration's and the defaults' values "
                        "(default: auto with --calibrate, else off)")
    p.add_argument("--defaults", choices=("flight", "vehicle", "simulation"), default="flight",
                   help="the values --config leaves out: flight (default): the wrench's noise from the vehicle's "
                        "weight and inertia, each sensor's variance from the log's own samples; vehicle: the "
                        "wrench's only (what qukf stream runs with); simulation: qukf's simulated scenario's tuning")
    p.add_argument("--no-drag", action="store_true", help="with --calibrate: fit no drag (it stays the vehicle's)")
    p.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS),
                   help=f"comma-separated, from: {', '.join(ESTIMATOR_NAMES)} (default {','.join(DEFAULT_ESTIMATORS)})")
    p.add_argument("--sensors", metavar="LIST",
                   help=f"the sensors fused, comma-separated, from: {', '.join(REPLAY_SENSORS)} (the IMU's "
                        "accelerometer and gyro at their own rate, with bias states); default: every one the log has")
    p.add_argument("--window", action="append", default=[], metavar="T0:T1",
                   help="a window of the statistics (repeatable); default: the flight from the start, without "
                        "the stretches on the ground or held (the rotors idle, or the vehicle at its ground height) "
                        "and without the calibration window")
    p.add_argument("--config", type=Path, help="run configuration (TOML) whose [estimator] table tunes the "
                   "estimators and [plant] gives gravity")
    p.add_argument("--smooth-lag", type=float, metavar="S", help="also each estimator's fixed-lag smoothed "
                   "estimate, given the samples up to t + S seconds, as <estimator>-smoothed")
    p.add_argument("--record-every", default="auto", metavar="N|auto",
                   help="timeseries.npz holds one update in N (the statistics see them all); default auto: every "
                        "update while the records fit in 64 MiB (15 minutes at 100 Hz), one in N beyond")
    p.add_argument("--force", action="store_true",
                   help="run even when the records are estimated not to fit in the memory available")
    p.add_argument("--out", type=Path, help="output directory (default results/replay-<log name>)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--export-mcap", type=Path, metavar="FILE", help="also write the estimates as an MCAP file of "
                   "ROS 2 messages (wrench, covariance, odometry, NIS), for Foxglove and PlotJuggler; needs the bags "
                   "extra")


def _inertia(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise LogError(f"--inertia-kg-m2: expected JXX,JYY,JZZ in kg m^2, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
        raise LogError(f"--inertia-kg-m2: expected three numbers > 0, got {text!r}")
    return vals[0], vals[1], vals[2]


def command(args: argparse.Namespace) -> int:
    """``qukf replay``: read, check, calibrate, run, write, print. Bad input is a
    :class:`~qukf.configio.ConfigError` naming it (the CLI prints it in one line).

    The options and the log's header are checked first; then the figures' helper is forked,
    *before* this process imports numba and the estimators (about a third of a second): it
    reads a small log meanwhile, then imports matplotlib while the replay runs. Only
    ``--config``, ``--calibration`` and ``--export-mcap`` need the numerics to be checked, and
    import them before the fork.
    """
    from qukf._io import check_output_file

    try:
        config = _load_config(args.config) if args.config is not None else None
        estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
        windows = [parse_window(w, "--window") for w in args.window]
        sensors = parse_sensors(args.sensors) if args.sensors is not None else None
        calibrate: str | tuple[float, float] | None = None
        if args.calibrate is not None:
            calibrate = "auto" if args.calibrate == "auto" else parse_window(args.calibrate, "--calibrate")
        elif args.no_drag:
            raise LogError("--no-drag: goes with --calibrate T0:T1|auto")
        record_every = _record_every(args.record_every)  # a bad value is told before the log is read
        calibration = _load_calibration(args.calibration) if args.calibration is not None else None
        opts = _Options(config, estimators, windows, sensors, calibrate, record_every, calibration,
                        _inertia(args.inertia_kg_m2))
        if args.mass_kg is not None and not (math.isfinite(args.mass_kg) and args.mass_kg > 0):
            raise LogError(f"--mass-kg: must be > 0, got {args.mass_kg!r}")
        if args.export_mcap is not None:  # before the log is read: the extra, then the file
            from qukf.replay.mcap_export import check_bags

            check_bags()
            check_output_file(args.export_mcap, "--export-mcap")
        reader = partial(_read_log_timed, args.log, args.format, args.mocap, args.topics, args.stamps)
        ahead = _read_ahead(args.log, args.mocap)
        if ahead:  # what the reader would tell before any sample, told here at once
            check_log(args.log, args.format, args.mocap, args.topics, args.stamps)
        with drawing_pool(not args.no_figures, first=reader if ahead else None) as pool:
            result, info, paths = _replay(args, opts, pool, reader, ahead)
    except (LogError, FilterInputError) as exc:
        raise ConfigError(str(exc)) from None
    from qukf.replay.outputs import log_name, report_text

    for w in info["warnings"]:
        print(f"qukf: warning: {log_name(result.log)}: {w}", file=sys.stderr)
    print(report_text(result, info))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


class _Options(NamedTuple):
    """The options of ``qukf replay`` that :func:`command` parses and checks before the fork."""

    config: RunConfig | None  # --config (None: the defaults, built after the fork)
    estimators: list[str]
    windows: list[tuple[float, float]]  # s
    sensors: tuple[str, ...] | None
    calibrate: str | tuple[float, float] | None  # "auto", a window (s), or none
    record_every: int | None
    calibration: Calibration | None  # --calibration's file, read
    inertia: tuple[float, float, float] | None  # kg m^2, body


def _replay(args: argparse.Namespace, opts: _Options, pool: DrawingPool, reader: Callable[[], tuple[FlightLog, float]],
            ahead: bool) -> tuple[ReplayResult, dict[str, Any], list[Path]]:
    """The work of :func:`command` once its helper is forked (``pool``): import the numerics,
    load the compiler while the helper reads the log (``ahead``; else ``reader`` reads it
    here), run, write; ``(result, info, paths)``."""
    from qukf._io import check_output_folder
    from qukf._jit import load_compiler
    from qukf._memory import release_free_memory
    from qukf.replay.outputs import log_name, summary, write_outputs
    from qukf.replay.run import Fitting, Recording, replay
    from qukf.replay.stream import replay_vehicle
    from qukf.runs.config import RunConfig
    from qukf.vehicles.text import warn_marginal

    if ahead:
        load_compiler()
        log, parse_s = pool.first_result()
    else:
        log, parse_s = reader()
    config = RunConfig() if opts.config is None else opts.config
    out = args.out if args.out is not None else Path("results") / f"replay-{Path(log_name(log)).stem}"
    check_output_folder(out)  # before the work, not after it
    vehicle = replay_vehicle(args.vehicle, log, args.mass_kg, opts.inertia)
    warn_marginal(vehicle)
    result = replay(log, vehicle, opts.estimators, opts.calibrate, opts.calibration, opts.windows, config.estimator,
                    gravity_m_s2=config.plant.gravity_m_s2, sample_time_s=config.plant.sample_time_s,
                    progress=not args.no_progress,
                    fitting=Fitting(not args.no_drag, args.tune, opts.sensors, args.defaults),
                    recording=Recording(args.smooth_lag, opts.record_every, args.force))
    result.parse_s = parse_s
    info = summary(result)
    release_free_memory()  # the statistics' temporaries, before the outputs' own
    paths = write_outputs(result, out, figures=not args.no_figures, info=info, pool=pool)
    if args.export_mcap is not None:
        from qukf.replay.mcap_export import export_mcap

        paths.append(export_mcap(result, args.export_mcap, progress=not args.no_progress))
    return result, info, paths


def _load_config(path: Path) -> RunConfig:
    """``--config``: the run configuration (:func:`qukf.runs.config.load_run_config`)."""
    from qukf.runs.config import load_run_config

    return load_run_config(path)


def _load_calibration(path: Path) -> Calibration:
    """``--calibration``: a calibration.json (:func:`qukf.replay.calibration.load_calibration`)."""
    from qukf.replay.calibration import load_calibration

    return load_calibration(path)


# A log of at most this many bytes (a folder's files summed, with its mocap log) is read in the
# figures' helper, while this process loads its compiler; its arrays come back pickled, so a
# larger one is read here.
READ_AHEAD_MAX_BYTES = POOL_MAX_BYTES


def _read_log_timed(path: Path, format: str | None, mocap: Path | None, topics: Path | None,
                    stamps: str) -> tuple[FlightLog, float]:
    """:func:`~qukf.logs.read_log` and the seconds it took (a task of the figures' helper)."""
    t0 = time.perf_counter()
    log = read_log(path, format=format, mocap=mocap, topics=topics, stamps=stamps)
    return log, time.perf_counter() - t0


def _read_ahead(*paths: Path | None) -> bool:
    """Whether to read the log in the figures' helper: each of ``paths`` (None: not given) is a
    regular file or a folder (a rosbag2, its regular files counted) and together they hold at
    most :data:`READ_AHEAD_MAX_BYTES`. A log that is missing or not a file is read here, so
    that the reader's one line comes at once."""
    import stat

    total = 0
    try:
        for path in paths:
            if path is None:
                continue
            st = path.stat()
            if stat.S_ISDIR(st.st_mode):
                total += sum(p.stat().st_size for p in path.iterdir() if p.is_file())
            elif stat.S_ISREG(st.st_mode):
                total += st.st_size
            else:
                return False
    except OSError:
        return False
    return total <= READ_AHEAD_MAX_BYTES


def _record_every(text: str) -> int | None:
    """``--record-every``: ``auto`` -> None, else a whole number >= 1 (:class:`LogError` otherwise)."""
    if text == "auto":
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise LogError(f"--record-every: expected a whole number >= 1 or auto, got {text!r}")
    return n
