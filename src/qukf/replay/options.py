"""The values of ``qukf replay``'s options that are parsed and checked before the log is read:
here, apart from the numerics, so that a bad value is told at once and the command forks its
figures' helper before it imports numba."""

from __future__ import annotations

import math

from qukf.logs import LogError
from qukf.names import REPLAY_SENSORS

__all__ = ["parse_sensors", "parse_window"]


def parse_window(text: str, option: str) -> tuple[float, float]:
    """``"T0:T1"`` -> ``(T0, T1)`` in s, ``T0 < T1``; :class:`LogError` naming the option."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise LogError(f"{option}: expected T0:T1 in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise LogError(f"{option}: expected T0:T1 with T0 < T1, got {text!r}")
    return a, b


def parse_sensors(text: str) -> tuple[str, ...]:
    """``--sensors LIST``: comma-separated names of :data:`REPLAY_SENSORS`, each once, at least one;
    :class:`LogError` naming what is wrong."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise LogError(f"--sensors: give at least one sensor (from: {', '.join(REPLAY_SENSORS)})")
    for n in names:
        if n not in REPLAY_SENSORS:
            raise LogError(f"--sensors: unknown sensor {n!r} (choose from: {', '.join(REPLAY_SENSORS)})")
    if len(set(names)) != len(names):
        raise LogError(f"--sensors: a sensor is named twice in {','.join(names)}")
    return names
