"""Where the rotors idle: the vehicle stands on the ground (or is held), and the external force
estimated there is that contact's, not a person's push (on the ground, its reaction holds up
the vehicle's weight: a force of ``m g`` upwards that no one applied).

The rotors *idle* where the logged body force, held from each input sample to the next, is
below :data:`~qukf.replay.calibration.AUTO_IDLE_WEIGHT_FRACTION` of the vehicle's weight: the
rule by which ``--calibrate auto`` finds the ground (:mod:`qukf.replay.calibration`). A replay
judges its estimates, by default, over the stretches of the flight where the rotors do not
idle (:func:`flight_windows`), and warns about a window given with ``--window`` that holds
an idle stretch (:func:`idle_warnings`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qukf.replay.calibration import AUTO_GROUND_MIN_S, AUTO_IDLE_WEIGHT_FRACTION, AUTO_SETTLE_S

Array = NDArray[np.float64]
Span = tuple[float, float]

# A window holding more than this much idle time (s) is warned about: the shortest still, idle
# stretch by which --calibrate auto tells the ground.
IDLE_REPORT_S = AUTO_GROUND_MIN_S
# A default window is a stretch with the rotors running of at least this long (s); shorter
# ones (a hop, a bounce on landing) are left out.
MIN_FLIGHT_WINDOW_S = 1.0
# ... and it keeps this far (s) from an idle stretch: the vehicle leaves the ground over the
# first second of a take-off and meets it before its rotors idle on landing (the settling time
# --calibrate auto skips after a take-off).
CONTACT_MARGIN_S = AUTO_SETTLE_S


def idle_spans(t: Array, u: Array, weight_n: float, t_end: float) -> list[Span]:
    """The spans ``(t0, t1)`` (s) over which the rotors idle: the body force ``|F_b|`` of the
    input ``u`` (N, 6) ``[F_b (N), M_b (N m)]``, held from ``t[i]`` (s, increasing) until
    ``t[i + 1]`` (the last until ``t_end``), below ``AUTO_IDLE_WEIGHT_FRACTION * weight_n``."""
    if t.size == 0:
        return []
    idle = np.linalg.norm(u[:, :3], axis=1) < AUTO_IDLE_WEIGHT_FRACTION * weight_n
    edges = np.diff(idle.astype(np.int8), prepend=0, append=0)
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # rows [start, stop) idle
    ends = np.append(t[1:], max(float(t_end), float(t[-1])))
    return [(float(t[a]), float(ends[b - 1])) for a, b in zip(starts, stops, strict=True)]


def idle_seconds(spans: Sequence[Span], t0: float, t1: float) -> float:
    """How long (s) the rotors idle within ``[t0, t1]``."""
    return float(sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in spans))


def flight_windows(t0: float, t1: float, spans: Sequence[Span]) -> list[Span]:
    """``[t0, t1]`` without the idle ``spans``, each widened by :data:`CONTACT_MARGIN_S` on
    either side: the stretches with the rotors running and the vehicle clear of the contact,
    each at least :data:`MIN_FLIGHT_WINDOW_S` long, in time order (none when there is no such
    stretch)."""
    out: list[Span] = []
    a = t0
    for s0, s1 in sorted((s0 - CONTACT_MARGIN_S, s1 + CONTACT_MARGIN_S) for s0, s1 in spans):
        if s1 <= a:
            continue
        if s0 >= t1:
            break
        if s0 - a >= MIN_FLIGHT_WINDOW_S:
            out.append((a, s0))
        a = max(a, s1)
    if t1 - a >= MIN_FLIGHT_WINDOW_S:
        out.append((a, t1))
    return out


def idle_warnings(spans: Sequence[Span], windows: Sequence[Span]) -> list[str]:
    """One line for each window that holds more than :data:`IDLE_REPORT_S` of idle rotors."""
    out = []
    for a, b in windows:
        s = idle_seconds(spans, a, b)
        if s > IDLE_REPORT_S:
            first = next(max(s0, a) for s0, s1 in sorted(spans) if s1 > a and s0 < b)
            out.append(f"{a:.2f}..{b:.2f} s: the rotors idle for {s:.2f} s of the window (from {first:.2f} s): the "
                       f"vehicle stands on the ground or is held there, and the force estimated there is that "
                       f"contact's (on the ground, its reaction holds up the weight), not a push; a --window in "
                       f"the air leaves it out")
    return out
