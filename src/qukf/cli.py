"""The ``qukf`` command line.

``qukf simulate [--config FILE] [--scenario FILE] [--seed N] [--in-loop NAME] [--out DIR]``
runs one closed-loop simulation and writes ``DIR/timeseries.npz``; ``qukf demo`` runs the
default one. Bad input (a missing file, an invalid configuration) prints one line to stderr and
exits with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from qukf.configio import ConfigError
from qukf.sim.config import SimConfig, load_sim_config
from qukf.sim.loop import Estimator, SimResult, TruthEstimator, simulate
from qukf.sim.scenario import default_scenario, load_scenario

# The estimators the command knows, by name: each factory builds one from the run's config.
# The in-loop one feeds the controllers; every other registered estimator except "truth" runs
# beside it on the same measurement stream.
ESTIMATORS: dict[str, Callable[[SimConfig], Estimator]] = {
    "truth": TruthEstimator,
}
DEFAULT_IN_LOOP = "truth"
DEFAULT_OUT = "results"
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    """A usage error to report in one line (exit status 2)."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="qukf", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="run one closed-loop simulation")
    sim.add_argument("--config", type=Path, help="simulation configuration (TOML); default: built-in")
    sim.add_argument("--scenario", type=Path, help="human-guidance scenario (TOML); default: built-in")
    sim.add_argument("--seed", type=int, help="seed of the run's random generator (overrides the config)")
    sim.add_argument("--in-loop", default=DEFAULT_IN_LOOP,
                     help=f"estimator feeding the controllers, one of: {', '.join(ESTIMATORS)}")
    sim.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="output directory")
    sim.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sub.add_parser("demo", help=f"simulate the default scenario with truth in the loop into {DEFAULT_OUT}/")
    return parser


def run_simulation(config_path: Path | None, scenario_path: Path | None, seed: int | None, in_loop: str,
                   out_dir: Path, progress: bool = True) -> tuple[SimResult, float, Path]:
    """Load the inputs, run, write ``out_dir/timeseries.npz``; returns (result, wall s, path)."""
    if in_loop not in ESTIMATORS:
        raise BadInput(f"--in-loop: unknown estimator {in_loop!r} (choose from: {', '.join(ESTIMATORS)})")
    config = load_sim_config(config_path) if config_path is not None else SimConfig()
    if seed is not None:
        try:
            config = dataclasses.replace(config, seed=seed)
        except ConfigError as exc:
            raise BadInput(f"--seed: {exc}") from None
    scenario = load_scenario(scenario_path) if scenario_path is not None else default_scenario()
    loop_est = ESTIMATORS[in_loop](config)
    beside = tuple(f(config) for name, f in ESTIMATORS.items() if name not in (in_loop, "truth"))
    t0 = time.perf_counter()
    result = simulate(config, scenario, loop_est, beside, progress=progress)
    wall_s = time.perf_counter() - t0
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "timeseries.npz"
    result.save_npz(path)
    return result, wall_s, path


def summary_lines(result: SimResult, wall_s: float) -> list[str]:
    """The printed summary of a run."""
    n = result.t.shape[0]
    dt = float(result.t[1] - result.t[0]) if n > 1 else 0.0
    return [
        f"in the loop: {result.in_loop}; seed {result.seed}; {n * dt:g} s ({n} steps)",
        f"RMS position tracking error: {result.tracking_error_rms_m():.4f} m",
        f"peak rotor thrust: {result.peak_rotor_thrust_n():.2f} N "
        f"(limit u_max/4 = {result.rotor_limit_n:.2f} N)",
        f"rotor saturation: {result.saturation_count} steps ({result.clipped_rotor_count} rotor clips)",
        f"wall time: {wall_s:.2f} s",
    ]


def _cmd_simulate(args: argparse.Namespace) -> int:
    result, wall_s, path = run_simulation(args.config, args.scenario, args.seed, args.in_loop, args.out,
                                          progress=not args.no_progress)
    for line in summary_lines(result, wall_s):
        print(line)
    print(f"wrote {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    result, wall_s, path = run_simulation(None, None, None, DEFAULT_IN_LOOP, Path(DEFAULT_OUT))
    print("qukf demo: the default human-guidance scenario, truth in the loop")
    for line in summary_lines(result, wall_s):
        print(f"  {line}")
    print(f"  wrote {path}")
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {"simulate": _cmd_simulate, "demo": _cmd_demo}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qukf`` command; returns the exit status."""
    parser = _parser()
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
