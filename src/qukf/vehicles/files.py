"""Vehicle files (TOML) and the presets shipped in the package.

Layout of a vehicle file (every key but ``drag_n_per_m_s``, ``pwm_min_us``, ``pwm_max_us``,
``control`` and a rotor's ``uav`` is required; unknown keys are refused)::

    name = "my-hexa"
    mass_kg = 2.4
    inertia_kg_m2 = [[0.035, 0.0, 0.0], [0.0, 0.035, 0.0], [0.0, 0.0, 0.062]]
    drag_n_per_m_s = [0.0, 0.0, 0.0]        # optional, N per m/s along each body axis
    pwm_min_us = 1000.0                     # optional: a motor output's pulse width at command 0
    pwm_max_us = 2000.0                     # optional: ... at command 1 (qukf stream)
    [[rotor]]                               # one table per rotor
    position_m = [0.25, 0.0, 0.0]           # body frame (FLU), from the centre of mass
    axis = [0.0, 0.0, 1.0]                  # unit thrust direction
    spin = 1                                # +1 or -1
    torque_per_thrust_m = 0.016
    thrust_min_n = 0.0
    thrust_max_n = 10.0
    # uav = 1                               # optional, on every rotor or none (eq. (23))
    [control]                               # optional: controller gains (qukf.control.ControlConfig)

A vehicle is named on the command line and in a run configuration as ``NAME|FILE``: a preset
name (:func:`preset_names`) or the path of a vehicle file.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from qukf.configio import ConfigError, from_mapping, read_toml
from qukf.vehicles.model import Rotor, Vehicle

# The paper's transport system (two quadrotors carrying a beam): the default vehicle, and the
# vehicle the estimation models' default parameters and the controllers' default gains are for.
TRANSPORT = "transport"
DEFAULT_VEHICLE = TRANSPORT


def _required(cls: type, data: Mapping[str, Any], where: str) -> None:
    """Refuse a table that lacks one of the keys ``cls`` has no default for."""
    prefix = f"{where}." if where else ""
    for f in dataclasses.fields(cls):
        if (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                and f.name not in data):
            raise ConfigError(f"{prefix}{f.name}: missing (a required key of {where or 'a vehicle file'})")


def vehicle_from_mapping(data: Mapping[str, Any]) -> Vehicle:
    """Build a :class:`Vehicle` from the tables of a vehicle file (errors name the field)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"vehicle: must be a table, got {type(data).__name__}")
    _required(Vehicle, data, "")
    rotors = data["rotor"]
    if not isinstance(rotors, list) or not all(isinstance(r, Mapping) for r in rotors):
        raise ConfigError("rotor: must be an array of tables, one [[rotor]] per rotor")
    for i, r in enumerate(rotors):
        _required(Rotor, r, f"rotor[{i}]")
    if "control" in data and not isinstance(data["control"], Mapping):
        raise ConfigError(f"control: must be a table, got {type(data['control']).__name__}")
    return from_mapping(Vehicle, data)


def load_vehicle(path: str | Path) -> Vehicle:
    """Read a vehicle file; a bad file gives a one-line :class:`ConfigError` naming the file and field."""
    p = Path(path)
    data = read_toml(p, "vehicle file")
    try:
        return vehicle_from_mapping(data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def _presets_dir() -> Any:
    return resources.files("qukf.vehicles") / "presets"


def preset_names() -> tuple[str, ...]:
    """The names of the shipped presets, sorted."""
    return tuple(sorted(p.name[: -len(".toml")] for p in _presets_dir().iterdir() if p.name.endswith(".toml")))


@functools.cache
def preset(name: str) -> Vehicle:
    """The shipped preset ``name`` (cached: presets do not change while running)."""
    if name not in preset_names():
        raise ConfigError(f"vehicle: unknown preset {name!r} (presets: {', '.join(preset_names())})")
    with resources.as_file(_presets_dir() / f"{name}.toml") as p:
        return load_vehicle(p)


def resolve_vehicle(spec: str, base_dir: str | Path | None = None) -> Vehicle:
    """The vehicle ``spec`` names: a preset name, else the path of a vehicle file (relative
    paths from ``base_dir``, default the working directory)."""
    if spec in preset_names():
        return preset(spec)
    p = Path(spec)
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    if not p.exists():
        raise ConfigError(f"{spec}: no such preset or file (presets: {', '.join(preset_names())}; "
                          "or the path of a vehicle file)")
    return load_vehicle(p)
