"""``qukf compile``: fill numba's on-disk cache with the kernels of the common runs, on every core.

numba compiles one kernel at a time: a fresh installation's first ``qukf demo`` spends a minute
and a half compiling its four filters and the simulation on one core, while the others idle.
Here the work is cut into *units*, each a short run of the real code path (a few sample times
of :func:`qukf.runs.run.run_scenario`, one estimator beside the truth), and the units are
spread over worker processes. Each process writes what it compiles to the cache, so a later run
reads every kernel in a second or so. Nothing here is a second implementation: the units call
the same functions with the same argument types as a full run, which is what makes the cache
entries theirs (``tests/test_precompile.py`` checks that a run after ``qukf compile`` compiles
no cached kernel).

The units are independent, so the schedule only affects the wall time: the slowest first
(:data:`UNIT_ORDER`), one process per core.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, NamedTuple, TextIO

# Each unit runs this many sample times: enough to take every path of a step (the first
# sample initialises, the second predicts and updates), as the simulation's warm-up does.
UNIT_STEPS = 4
# A smoothing unit's lag, and the length of a replay unit's simulated log, in sample times.
SMOOTH_LAG_STEPS = 2
REPLAY_LOG_STEPS = 30


class Unit(NamedTuple):
    """What a unit compiles: one estimator on one sensor set, in one kind of run: ``simulate``
    (beside the truth in the closed loop), ``smooth`` (the same, followed by its fixed-lag
    smoother) or ``replay`` (a replay of a short simulated log, with its smoother)."""

    estimator: str
    sensors: str
    kind: str = "simulate"

    def label(self) -> str:
        run = "" if self.kind == "simulate" else f", {self.kind}"
        return f"{self.estimator} ({self.sensors} sensors{run})"


# What `qukf demo` and `qukf simulate` run by default: the four filters on the paper's sensors,
# the costliest first (the coupled models' Jacobians and sigma points are the largest kernels).
DEMO_UNITS = (Unit("qukf-coupled", "paper"), Unit("ekf-coupled", "paper"), Unit("ekf-paper", "paper"),
              Unit("qukf-paper", "paper"))
# And with the IMU fused at its own rate.
IMU_UNITS = tuple(Unit(u.estimator, "paper+imu") for u in DEMO_UNITS)
# And smoothed, and replayed (what the test suite and `qukf replay` run besides): a log of the
# paper's sensors (a motion capture's, an ACSL flight's), and one with its IMU at its own rate
# (what a PX4 ULog or a ROS bag brings: without this unit, a first replay of one compiled for
# about 25 s an estimator).
SMOOTH_UNITS = tuple(Unit(u.estimator, "paper", "smooth") for u in DEMO_UNITS)
REPLAY_UNITS = tuple(Unit(u.estimator, s, "replay") for s in ("paper", "paper+imu") for u in DEMO_UNITS)
TARGETS: dict[str, tuple[Unit, ...]] = {"demo": DEMO_UNITS,
                                        "all": DEMO_UNITS + IMU_UNITS + SMOOTH_UNITS + REPLAY_UNITS}
UNIT_ORDER = TARGETS["all"]


def run_unit(unit: Unit) -> tuple[Unit, float, int]:
    """Run ``unit`` in this process: ``(unit, seconds spent compiling, kernels compiled)``."""
    from qukf._jit import compile_tally
    from qukf.runs.run import RunConfig, run_scenario, scenario_or_default, with_sensors

    before = compile_tally()
    base = with_sensors(RunConfig(), unit.sensors)
    T = base.plant.sample_time_s
    if unit.kind == "replay":
        _replay_unit(unit, dataclasses.replace(base, duration_s=REPLAY_LOG_STEPS * T), SMOOTH_LAG_STEPS * T)
    else:
        lag = SMOOTH_LAG_STEPS * T if unit.kind == "smooth" else None
        config = dataclasses.replace(base, duration_s=UNIT_STEPS * T, smooth_lag_s=lag)
        run_scenario(config, scenario_or_default(None, config), in_loop="truth", estimators=(unit.estimator,),
                     progress=False)
    after = compile_tally()
    return unit, after.seconds - before.seconds, after.kernels - before.kernels


def _replay_unit(unit: Unit, config: Any, lag_s: float) -> None:
    """A short simulation written as a CSV log and replayed, as ``qukf replay`` does: with its
    fixed-lag smoother, and without (the routine stretches, :mod:`qukf.replay.routine`, which
    a replay with a smoother does not take)."""
    import tempfile

    from qukf.logs import read_log
    from qukf.replay.export import export_csv
    from qukf.replay.run import Recording, replay
    from qukf.replay.stream import replay_vehicle
    from qukf.runs.run import run_scenario, scenario_or_default

    result, _ = run_scenario(config, scenario_or_default(None, config), in_loop="truth", estimators=(),
                             progress=False)
    with tempfile.TemporaryDirectory(prefix="qukf-compile-") as folder:
        path = Path(folder) / "unit.csv"
        export_csv(result, path)
        log = read_log(path)
        for recording in (Recording(lag_s), Recording()):
            replay(log, replay_vehicle(None, log), (unit.estimator,), progress=False, recording=recording)


def precompile(units: Sequence[Unit], jobs: int, stream: TextIO | None = None) -> float:
    """Run ``units`` on ``jobs`` worker processes (1: in this process), printing a line per
    unit and a progress line every :data:`qukf._progress.PROGRESS_EVERY_S`; returns the wall time (s)."""
    from qukf._progress import PROGRESS_EVERY_S, repeating

    out = stream if stream is not None else sys.stderr
    t0 = time.perf_counter()
    done = 0

    def report(unit: Unit, seconds: float, kernels: int) -> None:
        nonlocal done
        done += 1
        print(f"qukf compile: [{done}/{len(units)}] {unit.label()}: {kernels} kernels compiled in {seconds:.1f} s",
              file=out, flush=True)

    with repeating(lambda: f"qukf compile: {done} of {len(units)} units done, {time.perf_counter() - t0:.0f} s so far",
                   PROGRESS_EVERY_S, out):
        if jobs <= 1:
            for unit in units:
                report(*run_unit(unit))
        else:
            # spawn: each worker a fresh interpreter, never a fork of a process holding threads
            with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
                for future in as_completed([pool.submit(run_unit, u) for u in units]):
                    report(*future.result())
    return time.perf_counter() - t0


def add_parser(sub: Any) -> None:
    """Add the ``compile`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    parser = sub.add_parser("compile", help="compile the kernels of the common runs into numba's cache, on every "
                                            "core (once after installing; make demo and make test run it)")
    parser.add_argument("--for", dest="target", choices=sorted(TARGETS), default="demo",
                        help="which runs to compile for: demo (the four filters on the paper's sensors, "
                             "what `qukf demo` and `qukf simulate` run) or all (and with the IMU); default demo")
    parser.add_argument("--jobs", type=int, default=None,
                        help="worker processes (default: one per core; 1 compiles in this process)")
    parser.add_argument("--force", action="store_true",
                        help="run the units even when the cache is marked warm for today's sources")


def command(args: argparse.Namespace) -> int:
    """``qukf compile``: the units of ``--for`` on ``--jobs`` processes, unless the cache is warm."""
    from qukf._cores import local_cores

    jobs = local_cores() if args.jobs is None else args.jobs
    if jobs < 1:
        print(f"qukf compile: --jobs must be at least 1, got {jobs}", file=sys.stderr)
        return 2
    from qukf._jit import is_precompiled, mark_precompiled

    if not args.force and is_precompiled(args.target):
        print(f"qukf compile: the kernels for {args.target} are in numba's cache already", file=sys.stderr)
        return 0
    units = TARGETS[args.target]
    print(f"qukf compile: {len(units)} units for {args.target} on {jobs} processes "
          "(once after installing; later runs read numba's cache)", file=sys.stderr)
    wall = precompile(units, jobs)
    mark_precompiled(args.target)
    if args.target == "all":
        mark_precompiled("demo")  # its units are among all's
    print(f"qukf compile: done in {wall:.1f} s", file=sys.stderr)
    return 0
