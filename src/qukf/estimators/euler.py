"""The Euler-angle UKF: a standard UKF (no quaternion blocks) on the registered Euler-angle model
of :mod:`qukf.models.euler` (:meth:`qukf.filters.ukf.UKF.from_model`: cached compiled steps),
with the same ``Q``, ``R``, ``P0``, gates and resets as the coupled QUKF: the baseline of the
all-attitude study. Its attitude measurement is the sensor's quaternion converted to ZYX angles;
the attitude innovation is wrapped to [-pi, pi) (the measurement is moved by a multiple of 2 pi to
the branch nearest the prediction before the update), nothing more.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.dispatch import tail_size
from qukf.estimators.estimator import sensor_set
from qukf.filters.ukf import UKF
from qukf.layout import PHYSICAL
from qukf.models import COUPLED
from qukf.models import euler as E
from qukf.models.euler import (
    NU_EULER,
    X_ANGLES,
    EulerAttitude,
    euler_from_quaternion,
    euler_state_from_physical,
    physical_from_euler_state,
    quaternion_from_euler,
    wrap_angle,
)
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.sensors import SENSOR_SETS, Position, Rate, SensorSet, units_of

Array = NDArray[np.float64]

EULER_UKF = "euler-ukf"

# The groups of the paper's sensor set (attitude, position, rate) and, for each, the block of
# the Euler model it measures.
GROUP_NAMES = SENSOR_SETS["paper"]
EULER_BLOCKS = (E.ANGLES, "r_w", "omega_b")
WRENCH_SLICE = slice(E.LAYOUT.offset("F_h"), E.LAYOUT.slice("M_h").stop)
# The paper's sensor set on the physical truth (what the studies' streams hold) and the Euler
# UKF's (the attitude as ZYX angles): their measurement layouts, declared by their units.
PAPER_SENSORS = SensorSet(units_of("paper"), PHYSICAL)
EULER_SENSORS = SensorSet((EulerAttitude, Position, Rate), E.LAYOUT)


def euler_measurement(y: Array, angles_ref: Array, present: NDArray[np.bool_]) -> Array:
    """The Euler UKF's measurement (9,) ``[phi, theta, psi, r_w, omega_b]`` of the sensors'
    ``y = [q_wb, r_w, omega_b]`` (10,): the quaternion as ZYX angles, each moved by a multiple
    of 2 pi to lie within pi of ``angles_ref`` (3,) rad (the predicted angles), so that the
    innovation ``y - h(x)`` of each angle is wrapped to [-pi, pi). An absent attitude group
    (``present[0]`` False) is left as zeros (the filter does not read it)."""
    src, dst = PAPER_SENSORS.y_slices, EULER_SENSORS.y_slices
    out = np.zeros(EULER_SENSORS.ny)
    if present[0]:
        e = euler_from_quaternion(y[src["attitude"]])
        out[dst["euler_attitude"]] = angles_ref + wrap_angle(e - angles_ref)
    for name in ("position", "rate"):
        out[dst[name]] = y[src[name]]
    return out


class EulerUKF:
    """A standard UKF on the Euler-angle model (:mod:`qukf.models.euler`), the all-attitude
    study's baseline, with the estimators' fixed-rate API (``predict(u)`` with
    ``u = [F_b, M_b]`` (6,), ``update_all(y, present)`` with ``y = [q_wb, r_w, omega_b]`` (10,),
    ``q_wb``, ``wrench``, ``health``).

    Tuned like the coupled QUKF: its ``Q``, ``R``, ``P0`` (the rotation's given to roll, pitch
    and yaw: :func:`qukf.models.euler.coupled_overrides`), the sigma-point parameters, and the
    same chi-square gate per sensor. After ``config.faults.reset_after`` consecutive rejections
    of a sensor its states are reset to the measurement (the attitude to the quaternion's ZYX
    angles), their covariance rows and columns to ``R``'s block, as the coupled QUKF does
    (without the QUKF's widening of the velocity after a position reset). A non-finite sample
    raises (the studies' streams have none).
    """

    name = EULER_UKF

    def __init__(self, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> None:
        qukf_sensors = sensor_set(GROUP_NAMES, COUPLED, config)
        att = qukf_sensors.residual_slices["attitude"]
        r = np.diag(qukf_sensors.R)
        variance = {"euler_attitude": tuple(r[att]),
                    **{n: tuple(r[qukf_sensors.residual_slices[n]]) for n in ("position", "rate")}}
        gates = dict(zip(("euler_attitude", "position", "rate"), qukf_sensors.gate_probabilities, strict=True))
        self._sensors = SensorSet((EulerAttitude, Position, Rate), E.LAYOUT, variance, gates)
        noise = E.coupled_overrides(config.coupled)
        lay = E.LAYOUT
        s = self._sensors
        self._filter = UKF.from_model(
            E.record(params), s.record, euler_state_from_physical(x0), lay.p0(noise.sigma0),
            np.diag(lay.q_density(noise.q) * params.sample_time_s), s.R, config.alpha, config.beta, config.kappa, 0, 0,
            groups=s.groups, gates=s.gates, strict=True, input_dim=NU_EULER,
            linear_tail=tail_size(E.PARAMS, lay.n) if config.sigma == "reduced" else 0)
        self._reset_after = config.faults.reset_after
        self._resets = np.zeros(len(GROUP_NAMES), dtype=np.int64)
        self._all = np.ones(len(GROUP_NAMES), dtype=np.bool_)

    def predict(self, u: ArrayLike) -> None:
        """Propagate over one step under the rotors' body wrench ``u = [F_b (N), M_b (N m)]`` (6,)."""
        self._filter.predict(u)

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """Correct with ``y = [q_wb, r_w, omega_b]`` (10,) (None: no measurement), ``present``
        (3,) the sensors it holds (None: all)."""
        if y is None:
            return
        mask = self._all if present is None else np.asarray(present, dtype=np.bool_)
        ya = np.asarray(y, dtype=np.float64)
        ye = euler_measurement(ya, self._filter.live_state()[0][X_ANGLES], mask)
        self._filter.update(ye, mask, u=np.zeros(NU_EULER))
        if self._reset_after:
            self._reset_persistent(ya, ye, mask)

    def _reset_persistent(self, y: Array, ye: Array, present: NDArray[np.bool_]) -> None:
        f = self._filter
        for g in np.flatnonzero((f.consecutive_rejections >= self._reset_after) & present):
            x, P = f.x.copy(), f.P.copy()
            name = self._sensors.names[g]
            s, r = E.LAYOUT.slice(EULER_BLOCKS[g]), self._sensors.residual_slices[name]
            x[s] = euler_from_quaternion(y[PAPER_SENSORS.y_slices["attitude"]]) if g == 0 else ye[r]
            P[s, :] = 0.0
            P[:, s] = 0.0
            P[s, s] = f.R[r, r]
            f.x, f.P = x, P
            f.consecutive_rejections[g] = 0
            self._resets[g] += 1

    @property
    def x(self) -> Array:
        """The filter's state (18,): ``[phi, theta, psi, r_w, v_w, omega_b, F_h, M_h]`` (a copy)."""
        return self._filter.live_state()[0].copy()

    @property
    def q_wb(self) -> Array:
        """Attitude ``q_wb`` (4,) of the estimated Euler angles."""
        return quaternion_from_euler(self._filter.live_state()[0][X_ANGLES])

    @property
    def wrench(self) -> Array:
        """Human wrench estimate ``[F_h (N, world), M_h (N m, body)]`` (6,)."""
        return self._filter.live_state()[0][WRENCH_SLICE].copy()

    def physical_state(self) -> Array:
        """``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,)."""
        return physical_from_euler_state(self._filter.live_state()[0])

    @property
    def health(self) -> dict[str, Any]:
        """Counters since the start: ``rejected`` and ``resets`` per group, ``repairs``."""
        f = self._filter
        return {"rejected": {n: int(v) for n, v in zip(GROUP_NAMES, f.rejected, strict=True)},
                "resets": {n: int(v) for n, v in zip(GROUP_NAMES, self._resets, strict=True)},
                "repairs": int(f.repairs)}
