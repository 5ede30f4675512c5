"""``qukf vehicles [NAME|FILE]``: the vehicle presets, or one vehicle (a preset or a vehicle file,
which it checks) in full."""

from __future__ import annotations

import argparse
from typing import Any

from qukf.commands import BadInput
from qukf.configio import ConfigError


def add_parser(sub: Any) -> None:
    """Add the ``vehicles`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("vehicles", help="list the vehicle presets, or show (and check) one vehicle in full")
    p.add_argument("vehicle", nargs="?", help="a preset name or a vehicle file (TOML) to show")


def command(args: argparse.Namespace) -> int:
    """``qukf vehicles``: print the presets' table, or one vehicle after checking its controllers' gains."""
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
