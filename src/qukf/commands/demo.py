"""``qukf demo``: ``qukf simulate`` on the default scenario, into ``results/``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from qukf.commands import DEFAULT_OUT
from qukf.runs.run import DEFAULT_IN_LOOP


def add_parser(sub: Any) -> None:
    """Add the ``demo`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    sub.add_parser("demo", help=f"simulate the default scenario with {DEFAULT_IN_LOOP} in the loop into {DEFAULT_OUT}/")


def command(args: argparse.Namespace) -> int:
    """``qukf demo``: the default run, its report and the files written."""
    from qukf.commands.simulate import print_report, run_simulation
    from qukf.runs.run import RunConfig

    print(f"qukf demo: the default human-guidance scenario, {DEFAULT_IN_LOOP} in the loop, all four "
          f"estimators beside it, seed {RunConfig().seed}")
    _, metrics, paths = run_simulation(None, None, None, DEFAULT_IN_LOOP, Path(DEFAULT_OUT))
    print_report(metrics, paths)
    return 0
