"""The human-guidance scenario as data: segments of constant wrench with smooth ramps.

A scenario is a list of segments ``[start_s, end_s]`` that do not overlap. Inside each, the
wrench components it names rise over the first ``ramp_s`` seconds by a raised cosine
``(1 - cos(pi tau)) / 2`` (``tau`` from 0 to 1), hold, and fall by the mirror image over its
last ``ramp_s`` seconds; outside every segment the wrench is zero. The raised cosine has zero
slope at both ends, so the wrench is continuous with a continuous first derivative (C1).

A segment may also have its own ``ramp_s`` (instead of the scenario's; ``0`` is a step: the
wrench jumps at the segment's start and end, no longer C1) and a ``frequency_hz``: then its
components are the amplitudes of a sinusoid ``sin(2 pi f (t - start_s))`` under the same
envelope, instead of a held value. Both are left out by default (a held push with the
scenario's ramps).

Components: ``Fx, Fy, Fz`` are the human force ``F_h`` in the world frame (N); ``Mx, My, Mz``
the human torque ``M_h`` in the body frame (N m). The wrench array is ``[F_h (3), M_h (3)]``.

The default scenario is written for the paper's transport system; for another vehicle it is
scaled to it (:func:`default_scenario`, :meth:`Scenario.scaled`): every force by
``m / m_transport``, every torque about body axis ``i`` by ``J_ii / J_transport,ii`` (the
diagonal of the inertia), so that the pushes ask of every vehicle the accelerations they ask
of the transport. A scenario file given by the user (``--scenario``) is used as written.

TOML layout (the default ships as ``qukf/data/default_scenario.toml``)::

    ramp_s = 1.0
    [[segment]]
    name = "push forward"
    start_s = 5.0
    end_s = 13.0
    Fx = 2.0
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qukf._jit import jit
from qukf.configio import load_toml, positive, require

if TYPE_CHECKING:
    from qukf.vehicles import Vehicle

# The vehicle the default scenario is written for: its mass and inertia are the
# reference of the scaling.
SCENARIO_REFERENCE_VEHICLE = "transport"

COMPONENTS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
# Columns of the packed segment table: start, end, the six components, the segment's own ramp
# (s; NaN: the scenario's) and its frequency (Hz; 0: held).
TABLE_COLS = 2 + len(COMPONENTS) + 2
COL_RAMP = 2 + len(COMPONENTS)
COL_FREQUENCY = COL_RAMP + 1


@dataclass(frozen=True)
class Segment:
    """One push or twist: constant wrench components between ``start_s`` and ``end_s`` (s)."""

    name: str = ""
    start_s: float = 0.0
    end_s: float = 0.0
    Fx: float = 0.0  # world-frame force (N)
    Fy: float = 0.0
    Fz: float = 0.0
    Mx: float = 0.0  # body-frame torque (N m)
    My: float = 0.0
    Mz: float = 0.0
    # Its own rise and fall time (s), instead of the scenario's ramp_s; 0: a step.
    ramp_s: float | None = None
    # The components as amplitudes of sin(2 pi f (t - start_s)) at this frequency (Hz); None: held.
    frequency_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("start_s", "end_s", *COMPONENTS):
            v = getattr(self, name)
            require(math.isfinite(v), name, f"must be finite, got {v!r}")
        require(self.start_s >= 0.0, "start_s", f"must be >= 0, got {self.start_s}")
        require(self.end_s >= self.start_s, "end_s",
                f"negative duration: ends at {self.end_s} s before it starts at {self.start_s} s")
        if self.ramp_s is not None:
            require(math.isfinite(self.ramp_s) and self.ramp_s >= 0.0, "ramp_s",
                    f"must be a finite number of seconds >= 0, got {self.ramp_s!r}")
        if self.frequency_hz is not None:
            require(math.isfinite(self.frequency_hz) and self.frequency_hz > 0.0, "frequency_hz",
                    f"must be a finite number of Hz > 0 (leave it out for a held push), got {self.frequency_hz!r}")

    @property
    def wrench(self) -> tuple[float, ...]:
        """The held wrench ``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N m)."""
        return tuple(getattr(self, c) for c in COMPONENTS)


@dataclass(frozen=True)
class Scenario:
    """Segments in time order, each at least two ramps long; no two overlap."""

    ramp_s: float = 1.0
    segment: tuple[Segment, ...] = ()

    def __post_init__(self) -> None:
        positive(self.ramp_s, "ramp_s")
        for i, seg in enumerate(self.segment):
            where = f"segment[{i}]"
            active = any(w != 0.0 for w in seg.wrench)
            length = seg.end_s - seg.start_s
            ramp = self.ramp_of(seg)
            require(not active or length >= 2.0 * ramp, where,
                    f"'{seg.name}' lasts {length:g} s, shorter than its two {ramp:g} s ramps")
            if i > 0:
                prev = self.segment[i - 1]
                require(seg.start_s >= prev.end_s, where,
                        f"'{seg.name}' ({seg.start_s:g}-{seg.end_s:g} s) overlaps or precedes "
                        f"segment[{i - 1}] '{prev.name}' ({prev.start_s:g}-{prev.end_s:g} s)")

    def ramp_of(self, seg: Segment) -> float:
        """The rise and fall time (s) of ``seg``: its own ``ramp_s``, else the scenario's."""
        return self.ramp_s if seg.ramp_s is None else seg.ramp_s

    @property
    def end_s(self) -> float:
        """End of the last segment (s); 0 for an empty scenario."""
        return max((s.end_s for s in self.segment), default=0.0)

    def scaled(self, force_factor: float, torque_factors: tuple[float, float, float]) -> Scenario:
        """Every force component times ``force_factor``, torque ``M_i`` times ``torque_factors[i]``."""
        def seg(s: Segment) -> Segment:
            return dataclasses.replace(s, Fx=s.Fx * force_factor, Fy=s.Fy * force_factor, Fz=s.Fz * force_factor,
                                       Mx=s.Mx * torque_factors[0], My=s.My * torque_factors[1],
                                       Mz=s.Mz * torque_factors[2])

        return dataclasses.replace(self, segment=tuple(seg(s) for s in self.segment))

    def table(self) -> np.ndarray:
        """The segments packed for the compiled evaluator: (n_segments, 10) float64,
        columns ``[start_s, end_s, Fx, Fy, Fz, Mx, My, Mz, ramp_s, frequency_hz]`` (the
        segment's own ramp, NaN for the scenario's; its frequency, 0 for a held push)."""
        tab = np.zeros((len(self.segment), TABLE_COLS))
        for i, seg in enumerate(self.segment):
            tab[i, 0] = seg.start_s
            tab[i, 1] = seg.end_s
            tab[i, 2:COL_RAMP] = seg.wrench
            tab[i, COL_RAMP] = np.nan if seg.ramp_s is None else seg.ramp_s
            tab[i, COL_FREQUENCY] = 0.0 if seg.frequency_hz is None else seg.frequency_hz
        return tab

    def wrench(self, t_s: np.ndarray | float) -> np.ndarray:
        """The wrench ``[F_h world (N), M_h body (N m)]`` at times ``t_s``: shape (..., 6)."""
        t = np.asarray(t_s, dtype=float)
        out = np.empty((*t.shape, 6))
        wrench_series_into(t.reshape(-1), self.table(), self.ramp_s, out.reshape(-1, 6))
        return out


@jit
def ramp_profile(t: float, start: float, end: float, ramp: float) -> float:
    """Envelope in [0, 1] of a segment at time ``t`` (s): raised-cosine up, hold, down; C1
    (``ramp`` 0: a step, 1 inside the segment)."""
    if t <= start or t >= end:
        return 0.0
    if ramp <= 0.0:
        return 1.0
    rise = (t - start) / ramp
    fall = (end - t) / ramp
    tau = min(rise, fall, 1.0)
    return 0.5 * (1.0 - math.cos(math.pi * tau))


@jit
def wrench_at_into(t: float, table: np.ndarray, ramp: float, out: np.ndarray) -> None:
    """``out`` (6,) = the scenario wrench at time ``t`` (s); ``table`` from :meth:`Scenario.table`,
    ``ramp`` the scenario's ramp (s), for the segments without their own."""
    for c in range(6):
        out[c] = 0.0
    for i in range(table.shape[0]):
        own = table[i, COL_RAMP]
        a = ramp_profile(t, table[i, 0], table[i, 1], ramp if math.isnan(own) else own)
        f = table[i, COL_FREQUENCY]
        if f > 0.0:
            a *= math.sin(2.0 * math.pi * f * (t - table[i, 0]))
        if a != 0.0:
            for c in range(6):
                out[c] += a * table[i, 2 + c]


@jit
def wrench_series_into(t: np.ndarray, table: np.ndarray, ramp: float, out: np.ndarray) -> None:
    """``out[k]`` (n, 6) = the wrench at ``t[k]`` (n,)."""
    for k in range(t.shape[0]):
        wrench_at_into(t[k], table, ramp, out[k])


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario from a TOML file (clear :class:`~qukf.configio.ConfigError` on bad files)."""
    return load_toml(Scenario, path)


def scenario_scale(vehicle: Vehicle) -> tuple[float, tuple[float, float, float]]:
    """``(m / m_ref, (J_xx / J_ref,xx, J_yy / J_ref,yy, J_zz / J_ref,zz))``: the factors that scale
    the default scenario to ``vehicle`` (the reference: the transport preset). Exactly 1 for
    the transport."""
    from qukf.vehicles import preset

    ref = preset(SCENARIO_REFERENCE_VEHICLE)
    J, J_ref = vehicle.inertia, ref.inertia
    tf = (float(J[0, 0] / J_ref[0, 0]), float(J[1, 1] / J_ref[1, 1]), float(J[2, 2] / J_ref[2, 2]))
    return vehicle.mass_kg / ref.mass_kg, tf


def default_scenario(vehicle: Vehicle | None = None) -> Scenario:
    """The default human-guidance profile (the paper's Section V-B), package data, scaled to
    ``vehicle`` (see the module docstring; default: the transport, as written)."""
    ref = resources.files("qukf") / "data" / "default_scenario.toml"
    with resources.as_file(ref) as p:
        sc = load_scenario(p)
    if vehicle is None:
        return sc
    force, torques = scenario_scale(vehicle)
    return sc.scaled(force, torques)


def hover_scenario() -> Scenario:
    """No human wrench at all."""
    return Scenario(segment=())
