"""What a sensor unit is, and how a set of them makes one measurement.

A sensor unit (one file each in :mod:`qukf.sensors`) is a subclass of :class:`SensorUnit`:
its name, the size of its measurement and residual, its quaternion block if it has one, its
default noise and gate, the block of the state it measures directly (for a reset), the dtype
of its record (the offsets of the blocks it reads), and four compiled functions registered with
:mod:`qukf.dispatch`: its measurement function ``h``, its Jacobian ``H`` for the EKF, and its
simulated measurement of the truth with noise. The residual ``y ⊖ h(x)`` is ``⊖`` on a
quaternion unit's measurement and ``-`` on the others (the filter core applies it, by the
quaternion blocks leading ``y``).

A :class:`SensorSet` composes units for one state layout: the measurement vector (quaternion
units first), the record the compiled code reads, the noise ``R``, one measurement group and
one chi-square gate per unit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from qukf._chi2 import chi2_quantile
from qukf.dispatch import record, register_sensor, sensor_set_dtype
from qukf.layout import PHYSICAL, Block, StateLayout
from qukf.sensors.direct import H_direct, h_direct, simulate_direct

Array = NDArray[np.float64]
Fn = Any

# Default gate of each unit: the 99.9 % quantile of chi-square with the unit's residual
# dimension (16.27 for 3).
DEFAULT_GATE_PROBABILITY = 0.999


class SensorUnit:
    """A sensor: class attributes describe it, the compiled functions implement it.

    name : the unit's name in configurations, tables and the CLI (``"position"``).
    ny, m, nqy : numbers in its measurement, in its residual, quaternion blocks (0 or 1,
        leading its measurement).
    noise_dim : standard-normal draws per simulated sample.
    unit : the unit of its residual (``"m"``); variance : its default noise variance per
        residual component (``unit^2``), the filter's ``R`` and the simulation's noise.
    measures : the block of the state it measures directly (reset and initialisation), or None.
    reads : the blocks of the model state it reads (each must be in the layout it is used with).
    dtype : its record: for each block ``B`` it reads, ``B`` (offset in the state), ``B_err``
        (in the error state) and ``B_true`` (in the truth, :data:`qukf.layout.PHYSICAL`).
    h, H, simulate : its compiled functions (see :mod:`qukf.dispatch`).
    imu : True for a unit of the IMU (sampled at the IMU's rate, not at the sample time T).
    bias_blocks : the random-walk blocks (its biases) a model that uses the unit must carry
        (:mod:`qukf.sensors.imu`); ``reads`` includes them.
    requires : the blocks of the model's own state the unit needs (a model without one of them
        cannot use the unit: the paper model has no ``F_h`` for an accelerometer).
    tail_affine : True when ``h`` is affine in the blocks of a model's linear tail (those after
        the kinematic ones: the wrench, the observer state, the biases), with the others held,
        so that ``H``'s columns there are exact; a UKF then updates those directions in closed
        form (:mod:`qukf.dispatch`). False (the default) keeps every sigma point.
    """

    name: ClassVar[str]
    ny: ClassVar[int]
    m: ClassVar[int]
    nqy: ClassVar[int] = 0
    noise_dim: ClassVar[int]
    unit: ClassVar[str]
    variance: ClassVar[tuple[float, ...]]
    measures: ClassVar[str | None] = None
    reads: ClassVar[tuple[str, ...]]
    dtype: ClassVar[np.dtype[Any]]
    h: ClassVar[Fn]
    H: ClassVar[Fn]
    simulate: ClassVar[Fn]
    imu: ClassVar[bool] = False
    bias_blocks: ClassVar[tuple[Block, ...]] = ()
    requires: ClassVar[tuple[str, ...]] = ()
    tail_affine: ClassVar[bool] = False

    @classmethod
    def usable_on(cls, layout: StateLayout) -> bool:
        """Whether a model of ``layout`` (before its bias blocks are added) can use the unit."""
        return all(b in layout for b in cls.requires)

    @classmethod
    def fields(cls, layout: StateLayout, truth: StateLayout = PHYSICAL) -> dict[str, int]:
        """The record's values for a model of ``layout`` measured from a truth of ``truth``."""
        values: dict[str, int] = {}
        for b in cls.reads:
            if b not in layout:
                raise ValueError(f"sensor {cls.name}: the {layout.name} state has no block {b!r} to measure")
            values[b] = layout.offset(b)
            values[f"{b}_err"] = layout.error_offset(b)
            values[f"{b}_true"] = truth.offset_or(b)
        return values

    @classmethod
    def register(cls) -> None:
        """Register the unit's functions with :mod:`qukf.dispatch` (once, at import)."""
        register_sensor(cls.name, cls.dtype, cls.ny, cls.m, cls.noise_dim, cls.h, cls.H, cls.simulate,
                        cls.tail_affine)


class DirectSensor(SensorUnit):
    """A sensor of one 3-vector block of the state, ``y = x[block] + n``
    (:mod:`qukf.sensors.direct`): a subclass declares its name, unit, variance and block
    (``measures``, its only ``reads``), and its ``dtype`` (:func:`qukf.sensors.direct.direct_dtype`)."""

    ny, m, noise_dim = 3, 3, 3
    h = h_direct
    H = H_direct
    simulate = simulate_direct
    tail_affine = True  # y = x[block]: linear in everything

    @classmethod
    def fields(cls, layout: StateLayout, truth: StateLayout = PHYSICAL) -> dict[str, int]:
        """The record's offsets ``i``, ``e``, ``t`` of the measured block."""
        b = cls.reads[0]
        if b not in layout:
            raise ValueError(f"sensor {cls.name}: the {layout.name} state has no block {b!r} to measure")
        return {"i": layout.offset(b), "e": layout.error_offset(b), "t": truth.offset_or(b)}


def offsets_dtype(*blocks: str) -> np.dtype[Any]:
    """The record dtype of a unit reading ``blocks``: ``B``, ``B_err``, ``B_true`` per block."""
    return np.dtype([(f"{b}{suffix}", np.int64) for b in blocks for suffix in ("", "_err", "_true")])


class SensorSet:
    """Sensor units measuring a state of ``layout`` together, as one measurement.

    units : the units; quaternion units are put first (the filter core's convention), the
        others keep their order. ``variance`` (optional): the filter's noise variance per unit
        name, overriding the unit's default; ``gate_probability``: the gate per unit name
        (default :data:`DEFAULT_GATE_PROBABILITY`; 1.0 turns a gate off).

    Attributes: ``names``, ``ny``, ``my``, ``nqy``, ``record`` (the one-element structured
    array the compiled code reads), ``R`` (my, my), ``groups`` (my,) one group per unit,
    ``gates`` (G,), ``y_slices`` and ``residual_slices`` per unit name.
    """

    def __init__(self, units: Sequence[type[SensorUnit]], layout: StateLayout,
                 variance: Mapping[str, Sequence[float]] | None = None,
                 gate_probability: Mapping[str, float] | None = None, truth: StateLayout = PHYSICAL) -> None:
        if not units:
            raise ValueError("a sensor set needs at least one sensor")
        names = [u.name for u in units]
        if len(set(names)) != len(names):
            raise ValueError(f"a sensor set has each sensor once, got {names}")
        self.units: tuple[type[SensorUnit], ...] = (tuple(u for u in units if u.nqy)
                                                    + tuple(u for u in units if not u.nqy))
        self.layout = layout
        self.names = tuple(u.name for u in self.units)
        variance = dict(variance or {})
        gate_probability = dict(gate_probability or {})
        for what, given in (("variance", variance), ("gate_probability", gate_probability)):
            unknown = sorted(set(given) - set(self.names))
            if unknown:
                raise ValueError(f"{what}.{unknown[0]}: no such sensor in the set {list(self.names)}")
        self.dtype = sensor_set_dtype([(u.name, u.dtype) for u in self.units])
        self.record = record(self.dtype)
        for u in self.units:
            for field_name, value in u.fields(layout, truth).items():
                self.record[0][u.name][field_name] = value
        self.nqy = sum(u.nqy for u in self.units)
        self.ny = sum(u.ny for u in self.units)
        self.my = sum(u.m for u in self.units)
        self.noise_dim = sum(u.noise_dim for u in self.units)
        r: list[float] = []
        groups: list[int] = []
        gates: list[float] = []
        probabilities: list[float] = []
        self.y_slices: dict[str, slice] = {}
        self.residual_slices: dict[str, slice] = {}
        self.noise_slices: dict[str, slice] = {}
        o = e = k = 0
        for g, u in enumerate(self.units):
            var = tuple(float(v) for v in variance.get(u.name, u.variance))
            if len(var) != u.m or not all(np.isfinite(v) and v > 0.0 for v in var):
                raise ValueError(f"variance.{u.name}: must be {u.m} finite numbers > 0 ({u.unit}^2), got {var}")
            p = float(gate_probability.get(u.name, DEFAULT_GATE_PROBABILITY))
            if not (np.isfinite(p) and 0.0 < p <= 1.0):
                raise ValueError(f"gate_probability.{u.name}: must lie in (0, 1] (1: no gate), got {p!r}")
            r.extend(var)
            groups.extend([g] * u.m)
            probabilities.append(p)
            gates.append(chi2_quantile(p, u.m))
            self.y_slices[u.name] = slice(o, o + u.ny)
            self.residual_slices[u.name] = slice(e, e + u.m)
            self.noise_slices[u.name] = slice(k, k + u.noise_dim)
            o, e, k = o + u.ny, e + u.m, k + u.noise_dim
        self.R = np.diag(np.asarray(r, dtype=np.float64))
        self.groups = np.asarray(groups, dtype=np.int64)
        self.gates = np.asarray(gates, dtype=np.float64)
        self.gate_probabilities = tuple(probabilities)

    def __repr__(self) -> str:
        return f"SensorSet({list(self.names)}, layout={self.layout.name})"

    def index(self, name: str) -> int:
        """The group (position in the set) of the unit ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no sensor {name!r} in the set {list(self.names)}") from None

    def unit(self, name: str) -> type[SensorUnit]:
        """The unit called ``name``."""
        return self.units[self.index(name)]

    def subset(self, names: Sequence[str]) -> SensorSet:
        """The set of the units ``names`` (with this set's noise and gates)."""
        units = [self.unit(n) for n in names]
        var = {u.name: tuple(np.diag(self.R)[self.residual_slices[u.name]]) for u in units}
        gates = {u.name: self.gate_probabilities[self.index(u.name)] for u in units}
        return SensorSet(units, self.layout, var, gates)

    def simulation_std(self, variance: Mapping[str, Sequence[float]] | None = None) -> Array:
        """The standard deviation (noise_dim,) of each noise draw of a simulated sample: the
        square root of each unit's variance (``variance`` overrides by unit name)."""
        variance = dict(variance or {})
        out = np.empty(self.noise_dim)
        for u in self.units:
            var = np.asarray(variance.get(u.name, u.variance), dtype=np.float64)
            out[self.noise_slices[u.name]] = np.sqrt(var)
        return out
