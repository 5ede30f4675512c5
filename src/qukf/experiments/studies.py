"""What the studies of the paper's claims share (issue 13): the glue to the estimators, the
Euler-angle UKF baseline, a paired bootstrap, the outputs, and the ``qukf study`` command.

* :func:`build_estimator` and :func:`feed` are the *only* places where the studies touch the
  estimator API (``make_estimator(name, params, config, x0)``, ``predict(u)``,
  ``update_all(y, present)``, ``q_wb``, ``wrench``, ``health``): when that API changes, these
  two functions (and :func:`read_estimate`) are what to adapt.
* :class:`EulerUKF` is a standard UKF (no quaternion blocks) on the registered Euler-angle
  model of :mod:`qukf.models.euler` (:meth:`qukf.filters.ukf.UKF.from_model`: cached compiled
  steps), with the same ``Q``, ``R``, ``P0``, gates and resets as the coupled QUKF. Its
  attitude measurement is the sensor's quaternion converted to
  ZYX angles; the attitude innovation is wrapped to [-pi, pi) (the measurement is moved by a
  multiple of 2 pi to the branch nearest the prediction before the update), nothing more.
* :func:`bootstrap_mean_ci` is a small local percentile bootstrap of a mean (seeded): another
  helper is writing ``qukf.experiments.stats``; this one can give way to it.

``qukf study attitude`` is :mod:`qukf.experiments.attitude` (claim C4, all-attitude
estimation); ``qukf study regimes`` is :mod:`qukf.experiments.regimes` (where the QUKF beats
the EKF).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf import quaternion as qt
from qukf.configio import ConfigError
from qukf.estimators import make_estimator, sensor_set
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
from qukf.models.rigid_body import U_FORCE, U_TORQUE
from qukf.sensors import SENSOR_SETS, Position, Rate, SensorSet, units_of

Array = NDArray[np.float64]

EULER_UKF = "euler-ukf"
# Where the studies' truths (the physical layout, :data:`qukf.layout.PHYSICAL`; the plant's state
# is its first part) keep their blocks, and the parts of the input ``u = [F_b, M_b]`` (6,).
Q_SLICE = PHYSICAL.slice("q_wb")
R_SLICE = PHYSICAL.slice("r_w")
OMEGA_SLICE = PHYSICAL.slice("omega_b")
WRENCH_TRUE_SLICE = slice(PHYSICAL.offset("F_h"), PHYSICAL.slice("M_h").stop)
U_FORCE_SLICE = slice(U_FORCE, U_FORCE + 3)
U_TORQUE_SLICE = slice(U_TORQUE, U_TORQUE + 3)
# Confidence of every interval the studies report.
CONFIDENCE = 0.95
# Bootstrap resamples: the Monte Carlo error of a 95 % percentile bound is then about 0.1 % of
# the spread of the resampled means, well below the digits reported.
BOOTSTRAP_RESAMPLES = 10_000


# --- the glue to the estimator API ---------------------------------------------------------
class StudyEstimator(Protocol):
    """What the studies read of an estimator (today's :class:`~qukf.estimators.WrenchEstimator`
    API; :class:`EulerUKF` has the same)."""

    @property
    def q_wb(self) -> Array: ...

    @property
    def wrench(self) -> Array: ...

    @property
    def health(self) -> dict[str, Any]: ...

    def predict(self, u: ArrayLike) -> None: ...

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None: ...


def build_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> StudyEstimator:
    """The estimator ``name`` (one of :data:`~qukf.estimators.ESTIMATOR_NAMES` or
    :data:`EULER_UKF`) assuming ``params``, tuned by ``config``, started at the physical state
    ``x0 = [q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,)."""
    if name == EULER_UKF:
        return EulerUKF(params, config, x0)
    return make_estimator(name, params, config, x0)


def feed(est: StudyEstimator, u: Array, y: Array | None, present: NDArray[np.bool_] | None = None) -> None:
    """One sample: ``predict(u)`` over the step just flown, with the rotors' body wrench
    ``u = [F_b (3, N), M_b (3, N m)]`` (6,), then ``update(y, present)`` with
    ``y = [q_wb, r_w (m), omega_b (rad/s)]`` (10,); ``y = None`` is prediction only (no sensor
    this step), ``present`` (3,) the groups (:data:`~qukf.models.params.GROUP_NAMES`) ``y``
    holds (None: all)."""
    est.predict(u)
    est.update_all(y, present)


def read_estimate(est: StudyEstimator) -> tuple[Array, Array]:
    """``(q_wb (4,), wrench [F_h (N, world), M_h (N m, body)] (6,))`` of an estimator."""
    return est.q_wb, est.wrench


# --- the Euler-angle UKF ---------------------------------------------------------------------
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
            np.diag(lay.q_density(noise.q) * params.T), s.R, config.alpha, config.beta, config.kappa, 0, 0,
            groups=s.groups, gates=s.gates, strict=True, input_dim=NU_EULER)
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


# --- errors and statistics -------------------------------------------------------------------
def attitude_error_deg(q_hat: ArrayLike, q_true: ArrayLike) -> Array:
    """The angle (deg) of the rotation between estimated and true attitudes, (...,) of (..., 4):
    ``|q_hat ⊖ q_true|``, in [0, 180]; NaN where ``q_hat`` is not finite."""
    qh, qtr = np.asarray(q_hat, dtype=np.float64), np.asarray(q_true, dtype=np.float64)
    ok = np.all(np.isfinite(qh), axis=-1)
    out = np.full(qh.shape[:-1], np.nan)
    if np.any(ok):
        qn = qh[ok] / np.linalg.norm(qh[ok], axis=-1, keepdims=True)
        out[ok] = np.degrees(np.linalg.norm(qt.boxminus(qn, qtr[ok]), axis=-1))
    return out


def rms(a: ArrayLike, axis: int | None = None) -> Array:
    """Root mean square of ``a`` (over ``axis``; NaN if any entry is NaN)."""
    return np.asarray(np.sqrt(np.mean(np.square(np.asarray(a, dtype=np.float64)), axis=axis)))


def bootstrap_mean_ci(values: ArrayLike, rng: np.random.Generator, confidence: float = CONFIDENCE,
                      resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float, float]:
    """``(mean, lower, upper)``: the mean of ``values`` (n,) and the percentile-bootstrap
    ``confidence`` interval of the mean (``resamples`` resamples of n with replacement, from
    ``rng``). For one value the interval is that value; for none, NaN."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(np.mean(v))
    if v.size == 1:
        return mean, mean, mean
    idx = rng.integers(0, v.size, size=(resamples, v.size))
    means = v[idx].mean(axis=1)
    a = 0.5 * (1.0 - confidence)
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return mean, float(lo), float(hi)


def mean_ci_json(values: ArrayLike, rng: np.random.Generator) -> dict[str, Any]:
    """``{"mean", "ci95": [lo, hi], "n"}`` of :func:`bootstrap_mean_ci` (NaN -> null)."""
    v = np.asarray(values, dtype=np.float64)
    mean, lo, hi = bootstrap_mean_ci(v, rng)
    return {"mean": finite_or_none(mean), "ci95": [finite_or_none(lo), finite_or_none(hi)], "n": int(v.size)}


def finite_or_none(v: float) -> float | None:
    """``v``, or None (JSON null) when it is not finite."""
    return float(v) if math.isfinite(v) else None


# --- outputs ---------------------------------------------------------------------------------
def write_json_atomic(data: Any, path: Path) -> Path:
    """Write ``data`` as JSON to ``path``: to a hidden file beside it first, then moved into
    place (a reader never sees half a file; a failed write leaves no ``path``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def save_figure_atomic(fig: Any, path: Path, dpi: int) -> Path:
    """Save the matplotlib figure ``fig`` as PNG to ``path``, written aside then moved."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    fig.savefig(tmp, dpi=dpi, format="png")
    os.replace(tmp, path)
    return path


def check_study_args(runs: int, seed: int) -> None:
    """A :class:`~qukf.configio.ConfigError` naming a bad ``runs`` or ``seed``."""
    if runs < 1:
        raise ConfigError(f"--runs: must be at least 1, got {runs}")
    if seed < 0:
        raise ConfigError(f"--seed: must be >= 0, got {seed}")


# --- the command line: ``qukf study attitude|regimes`` ----------------------------------------
DEFAULT_SEED = 0
DEFAULT_OUT = "results"


def add_parser(sub: Any) -> None:
    """Add the ``study`` subcommand (with ``attitude`` and ``regimes``) to the subparsers of
    :mod:`qukf.cli`."""
    from qukf.experiments import attitude, regimes

    p = sub.add_parser("study", help="Monte Carlo studies of the paper's claims: all-attitude estimation "
                       "(attitude), where the QUKF beats the EKF (regimes)")
    studies = p.add_subparsers(dest="study", required=True)
    for name, module, help_text in (
            ("attitude", attitude, "QUKF, EKF and an Euler-angle UKF on a free rigid body looping through "
             "pitch +-90 deg (claim C4)"),
            ("regimes", regimes, "paired QUKF - EKF differences over regimes: large initial attitude "
             "errors, no attitude sensor, low sensor rates, fast manoeuvres")):
        s = studies.add_parser(name, help=help_text)
        s.add_argument("--runs", type=int, required=True, help="Monte Carlo runs")
        s.add_argument("--seed", type=int, default=DEFAULT_SEED,
                       help=f"run i draws from default_rng([seed, i]) (default {DEFAULT_SEED})")
        s.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help=f"output directory (default {DEFAULT_OUT})")
        s.add_argument("--duration", type=float, default=None,
                       help=f"seconds of each run's truth (default {module.DEFAULT_DURATION_S:g})")
        s.add_argument("--vehicle", help="vehicle: a preset name (see qukf vehicles) or a vehicle file "
                       "(default: transport)")
        s.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def command(args: argparse.Namespace) -> int:
    """``qukf study attitude|regimes``: run, print the summary, write the JSON and the figure."""
    from qukf.experiments import attitude, regimes

    module = attitude if args.study == "attitude" else regimes
    check_study_args(args.runs, args.seed)
    duration = module.DEFAULT_DURATION_S if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration: must be a positive number of seconds, got {duration}")
    from qukf.experiments.run import RunConfig
    from qukf.sim.config import with_vehicle

    try:
        config = with_vehicle(RunConfig(), args.vehicle)
    except ConfigError as exc:
        raise ConfigError(f"--vehicle: {exc}") from None
    paths: Sequence[Path]
    summary, paths = module.run_and_write(args.runs, args.seed, args.out, duration, progress=not args.no_progress,
                                          config=config)
    print(summary)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
