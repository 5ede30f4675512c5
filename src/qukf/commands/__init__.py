"""The ``qukf`` command line's verbs, one module each (:mod:`qukf.cli` dispatches to them).

Each module ``qukf.commands.<verb>`` has ``add_parser(sub)``, which adds the verb's
subcommand to the subparsers ``sub``, and ``command(args) -> int``, which runs it and returns
the exit status. This package itself imports nothing, so that :mod:`qukf.cli` starts without
loading a verb it does not run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse
    from collections.abc import Callable

DEFAULT_OUT = "results"
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    """A usage error to report in one line (exit status 2)."""


def run_verb(command: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``command(args)``, accepting implausible vehicles when ``args`` asks for it
    (``--allow-implausible``)."""
    if not getattr(args, "allow_implausible", False):
        return command(args)
    from qukf.vehicles.model import implausible_vehicles_allowed

    with implausible_vehicles_allowed():
        return command(args)

