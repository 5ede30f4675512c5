"""The ``qukf`` command line: it parses the arguments and dispatches to the verb's module,
``qukf.commands.<verb>`` (its ``add_parser`` and ``command``).

* ``qukf simulate [--config FILE] [--vehicle NAME|FILE] [--scenario FILE] [--seed N] [--in-loop
  NAME] [--sensors paper|paper+imu] [--out DIR]`` runs the human-guidance scenario with one
  estimator in the loop and all four QUKF/EKF estimators beside it, prints Table III and the
  convergence times, and writes ``timeseries.npz``, ``metrics.json``, ``table.md`` and
  Figures 3-6 into ``DIR`` (:mod:`qukf.commands.simulate`); ``qukf demo`` runs the default one;
* ``qukf consistency`` measures NEES and NIS over Monte Carlo runs
  (:mod:`qukf.evaluation.consistency`);
* ``qukf campaign`` runs N seeded runs on Dask and tests the paper's claims
  (:mod:`qukf.evaluation.campaign`); ``qukf study attitude|regimes`` the all-attitude study and
  the regimes where the QUKF and the EKF differ (:mod:`qukf.studies`);
* ``qukf bound`` the linear accuracy reference (:mod:`qukf.evaluation.bound`);
* ``qukf vehicles [NAME|FILE]`` lists the vehicle presets, or shows one vehicle (a preset or a
  vehicle file, which it validates) in full;
* ``qukf bench`` times the filters (:mod:`qukf.evaluation.bench`);
* ``qukf replay LOG`` runs the estimators on a flight log, with calibration
  (:mod:`qukf.replay`); ``qukf simulate --export-csv FILE`` writes a run as such a log.

Bad input (a missing file, an invalid configuration) prints one line to stderr and exits with
status 2.

A verb's module is imported only when that verb runs (or when the full help is asked for), so
that the command starts without loading the estimators, matplotlib or scipy it does not need.
"""

from __future__ import annotations

import argparse
import gc
import sys
from collections.abc import Callable, Sequence
from typing import Any

from qukf.commands import DEFAULT_OUT, EXIT_BAD_INPUT, BadInput
from qukf.configio import ConfigError

__all__ = ["COMMANDS", "DEFAULT_OUT", "DESCRIPTION", "EXIT_BAD_INPUT", "PARSERS", "BadInput", "main"]

DESCRIPTION = ("Quaternion UKF estimation of the state and the human wrench of a two-quadrotor "
               "payload transport, or any multirotor from a vehicle file: simulate, demo, consistency "
               "study, campaign, benchmark, vehicles.")


def _add_simulate(sub: Any) -> None:
    from qukf.commands import simulate

    simulate.add_parser(sub)


def _add_demo(sub: Any) -> None:
    from qukf.commands import demo

    demo.add_parser(sub)


def _add_consistency(sub: Any) -> None:
    from qukf.commands import consistency

    consistency.add_parser(sub)


def _add_campaign(sub: Any) -> None:
    from qukf.commands import campaign

    campaign.add_parser(sub)


def _add_bench(sub: Any) -> None:
    from qukf.commands import bench

    bench.add_parser(sub)


def _add_vehicles(sub: Any) -> None:
    from qukf.commands import vehicles

    vehicles.add_parser(sub)


def _add_bound(sub: Any) -> None:
    from qukf.commands import bound

    bound.add_parser(sub)


def _add_study(sub: Any) -> None:
    from qukf.commands import study

    study.add_parser(sub)


def _add_replay(sub: Any) -> None:
    from qukf.commands import replay

    replay.add_parser(sub)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from qukf.commands import simulate

    return simulate.command(args)


def _cmd_demo(args: argparse.Namespace) -> int:
    from qukf.commands import demo

    return demo.command(args)


def _cmd_consistency(args: argparse.Namespace) -> int:
    from qukf.commands import consistency

    return consistency.command(args)


def _cmd_campaign(args: argparse.Namespace) -> int:
    from qukf.commands import campaign

    return campaign.command(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from qukf.commands import bench

    return bench.command(args)


def _cmd_vehicles(args: argparse.Namespace) -> int:
    from qukf.commands import vehicles

    return vehicles.command(args)


def _cmd_bound(args: argparse.Namespace) -> int:
    from qukf.commands import bound

    return bound.command(args)


def _cmd_study(args: argparse.Namespace) -> int:
    from qukf.commands import study

    return study.command(args)


def _cmd_replay(args: argparse.Namespace) -> int:
    from qukf.commands import replay

    return replay.command(args)


# Each subcommand's parser and command, in the order of the help; each imports its module
# (qukf.commands.<verb>) when called.
PARSERS: dict[str, Callable[[Any], None]] = {"simulate": _add_simulate, "demo": _add_demo,
                                             "consistency": _add_consistency, "campaign": _add_campaign,
                                             "bench": _add_bench, "vehicles": _add_vehicles, "bound": _add_bound,
                                             "study": _add_study, "replay": _add_replay}
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {"simulate": _cmd_simulate, "demo": _cmd_demo,
                                                            "consistency": _cmd_consistency,
                                                            "campaign": _cmd_campaign, "bench": _cmd_bench,
                                                            "vehicles": _cmd_vehicles, "bound": _cmd_bound,
                                                            "study": _cmd_study, "replay": _cmd_replay}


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
