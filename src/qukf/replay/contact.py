"""Where the vehicle is in contact: it stands on the ground (or is held), and the external force
estimated there is that contact's, not a person's push (on the ground, its reaction holds up the
vehicle's weight: a force of ``m g`` upwards that no one applied).

The vehicle is in *contact* (:func:`contact_spans`) where

* its rotors *idle*: the logged body force, held from each input sample to the next, is below
  :data:`~qukf.replay.calibration.AUTO_IDLE_WEIGHT_FRACTION` of its weight (the rule by which
  ``--calibrate auto`` finds the ground, :mod:`qukf.replay.calibration`); or
* it stands at its *ground height*: less than :data:`~qukf.replay.calibration.AUTO_AIRBORNE_M`
  above the median height of its first idle stretch of at least
  :data:`~qukf.replay.calibration.AUTO_GROUND_MIN_S` (a flight stack that keeps its rotors
  running after landing: the X8's). A log that starts in the air has no ground height: only
  the first rule applies.

A replay judges its estimates, by default, over the flight without these spans and a margin
around them (:func:`flight_windows`), and warns about a window given with ``--window`` that
holds some (:func:`contact_warnings`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qukf.logs import FlightLog
from qukf.replay.calibration import (
    AUTO_AIRBORNE_M,
    AUTO_GROUND_MIN_S,
    AUTO_IDLE_WEIGHT_FRACTION,
    AUTO_SETTLE_S,
    true_runs,
)

Array = NDArray[np.float64]
Span = tuple[float, float]

# A window holding more than this much contact (s) is warned about: the shortest still, idle
# stretch by which --calibrate auto tells the ground.
CONTACT_REPORT_S = AUTO_GROUND_MIN_S
# A default window is a stretch clear of contact of at least this long (s); shorter ones (a
# hop, a bounce on landing) are left out.
MIN_FLIGHT_WINDOW_S = 1.0
# ... and it keeps this far (s) from a contact span: the vehicle leaves the ground over the
# first second of a take-off and meets it before its rotors idle on landing (the settling time
# --calibrate auto skips after a take-off).
CONTACT_MARGIN_S = AUTO_SETTLE_S
# The ground height is the median of at most this many heights (the first of its idle span):
# a live stream keeps them until the span ends, so its memory stays bounded on the ground.
MAX_GROUND_HEIGHTS = 100_000


def _spans(t: Array, mask: NDArray[np.bool_], t_end: float) -> list[Span]:
    """The spans ``(t0, t1)`` (s) over which ``mask`` holds, each sample held from ``t[i]``
    until ``t[i + 1]`` (the last until ``t_end``)."""
    if t.size == 0:
        return []
    ends = np.append(t[1:], max(float(t_end), float(t[-1])))
    return [(float(t[a]), float(ends[b - 1])) for a, b in true_runs(mask)]


def idle_spans(t: Array, u: Array, weight_n: float, t_end: float) -> list[Span]:
    """The spans (s) over which the rotors idle: the body force ``|F_b|`` of the input ``u``
    (N, 6) ``[F_b (N), M_b (N m)]``, held from ``t[i]`` (s, increasing), below
    ``AUTO_IDLE_WEIGHT_FRACTION * weight_n``."""
    return _spans(t, np.linalg.norm(u[:, :3], axis=1) < AUTO_IDLE_WEIGHT_FRACTION * weight_n, t_end)


def ground_height(log: FlightLog, idle: Sequence[Span]) -> float | None:
    """The ground height (m, world z): the median of the logged heights over the first idle span
    ``(a, b)`` of at least :data:`~qukf.replay.calibration.AUTO_GROUND_MIN_S` holding one (the
    samples in ``[a, b)``, the first :data:`MAX_GROUND_HEIGHTS` of them); None when there is none
    (the log starts in the air, or has no position)."""
    if "position" not in log:
        return None
    t, r = log["position"].valid_samples()
    for a, b in idle:
        if b - a < AUTO_GROUND_MIN_S:
            continue
        k = np.flatnonzero((t >= a) & (t < b))[:MAX_GROUND_HEIGHTS]
        if k.size:
            return float(np.median(r[k, 2]))
    return None


class ContactMonitor:
    """The contact rule of :func:`contact_spans`, applied to samples as they come (a live stream).

    ``weight_n``: the vehicle's weight (N). Give it each input sample (:meth:`input`) and each
    position sample (:meth:`position`) in time order, the input first at a shared instant;
    :attr:`in_contact` is then whether the latest instant is in contact: the rotors idle under
    the latest input, or the latest height is below the ground height plus
    :data:`~qukf.replay.calibration.AUTO_AIRBORNE_M`. The ground height is
    :func:`ground_height`'s, learned when that idle span ends (a take-off from the ground: the
    moment the height rule is needed). From then on the rule says what a replay of the same
    samples says. Before, only the idle rule applies, where a replay, which sees the whole log,
    also applies a ground it learns later (a log that starts in the air and lands).
    """

    def __init__(self, weight_n: float) -> None:
        self.idle_below_n = AUTO_IDLE_WEIGHT_FRACTION * weight_n
        self.ground_m: float | None = None
        self._idle_since: float | None = None  # the start (s) of the idle stretch under way
        self._heights: list[float] = []  # its heights (m), until the ground is known
        self._z: float | None = None

    @property
    def idle(self) -> bool:
        """Whether the rotors idle under the latest input."""
        return self._idle_since is not None

    @property
    def in_contact(self) -> bool:
        """Whether the latest instant is in contact (see the class docstring)."""
        grounded = self.ground_m is not None and self._z is not None and self._z < self.ground_m + AUTO_AIRBORNE_M
        return self.idle or grounded

    def input(self, t_s: float, u: Array) -> None:
        """The input ``u`` (6,) ``[F_b (N), M_b (N m)]`` held from ``t_s`` (s)."""
        if float(np.linalg.norm(u[:3])) >= self.idle_below_n:
            a = self._idle_since
            if a is not None and t_s - a >= AUTO_GROUND_MIN_S and self.ground_m is None and self._heights:
                self.ground_m = float(np.median(self._heights))  # a long enough idle span ends here
            self._idle_since = None
            self._heights.clear()
        elif self._idle_since is None:
            self._idle_since = t_s

    def position(self, t_s: float, z_m: float) -> None:
        """A height sample ``z_m`` (m, world z up) at ``t_s`` (s)."""
        self._z = z_m
        if self.ground_m is None and self._idle_since is not None and len(self._heights) < MAX_GROUND_HEIGHTS:
            self._heights.append(z_m)


def merge(spans: Sequence[Span]) -> list[Span]:
    """The union of ``spans``, as disjoint spans in time order."""
    out: list[Span] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def contact_spans(log: FlightLog, t: Array, u: Array, weight_n: float, t_end: float) -> list[Span]:
    """The spans (s) where the vehicle is in contact (see the module docstring): its rotors
    idle under the input ``u`` (N, 6) held from ``t`` (s), or it stands at its ground height."""
    idle = idle_spans(t, u, weight_n, t_end)
    ground = ground_height(log, idle)
    if ground is None:
        return idle
    tp, r = log["position"].valid_samples()
    return merge(idle + _spans(tp, r[:, 2] < ground + AUTO_AIRBORNE_M, t_end))


def in_contact(t: Array, spans: Sequence[Span], t_end: float) -> NDArray[np.bool_]:
    """Whether each time of ``t`` (s) lies in one of the disjoint ``spans``: each holds from its
    start until its end, the one that ends at the log's end ``t_end`` (s) up to it included."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros(t.shape, dtype=np.bool_)
    for a, b in spans:
        out |= (t >= a) & ((t < b) | ((t == b) & (b == t_end)))
    return out


def contact_seconds(spans: Sequence[Span], t0: float, t1: float) -> float:
    """How long (s) the vehicle is in contact within ``[t0, t1]`` (``spans`` disjoint)."""
    return float(sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in spans))


def flight_windows(t0: float, t1: float, spans: Sequence[Span]) -> list[Span]:
    """``[t0, t1]`` without the contact ``spans``, each widened by :data:`CONTACT_MARGIN_S` on
    either side: the stretches clear of contact, each at least :data:`MIN_FLIGHT_WINDOW_S`
    long, in time order (none when there is no such stretch; :func:`without`)."""
    return without((t0, t1), [(s0 - CONTACT_MARGIN_S, s1 + CONTACT_MARGIN_S) for s0, s1 in spans])


def without(window: Span, spans: Sequence[Span]) -> list[Span]:
    """``window`` without ``spans`` (no margin): its pieces of at least
    :data:`MIN_FLIGHT_WINDOW_S`, in time order."""
    out: list[Span] = []
    a, t1 = window
    for s0, s1 in sorted(spans):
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


def contact_warnings(spans: Sequence[Span], windows: Sequence[Span]) -> list[str]:
    """One line for each window that holds more than :data:`CONTACT_REPORT_S` of contact."""
    out = []
    for a, b in windows:
        s = contact_seconds(spans, a, b)
        if s > CONTACT_REPORT_S:
            first = next(max(s0, a) for s0, s1 in sorted(spans) if s1 > a and s0 < b)
            out.append(f"{a:.2f}..{b:.2f} s: the vehicle is on the ground or held for {s:.2f} s of the window (from "
                       f"{first:.2f} s: its rotors idle, or it stands at its ground height), and the force estimated "
                       f"there is that contact's (on the ground, its reaction holds up the weight), not a push; a "
                       f"--window in the air leaves it out")
    return out
