"""``qukf bench``: the time per update of our filters and of FilterPy's, side by side.

Every time is the median, over ``--updates`` (default 5000) predict+update pairs after
:data:`WARMUP_UPDATES` of warm-up, of the wall time of one predict and one update, timed one
pair at a time with ``time.perf_counter_ns`` on one core (the process is pinned to one CPU;
at these sizes BLAS runs single-threaded); for our compiled filters, the estimator layer,
FilterPy (its updates split over the rounds) and the scaling sizes, the lowest of
:data:`REPEATS` such medians, taken in rounds spread over the run (:func:`best_of_rounds`).
Our filters are timed both ways a caller can run a sample: ``step(u, y)``, the predict and the
update in one compiled call (what the estimators and the simulation run), and ``predict(u)``
followed by ``update(y)``, two calls (the ``*_two_calls_us`` rows; the difference is the cost
of one more call from Python). The rows:

* ``qukf_us`` / ``qukf_coupled_us``: our QUKF (:class:`~qukf.filters.ukf.UKF`) on the
  19-state transport model in the paper and the coupled mode, compiled, exactly as the
  estimators build it (the model-bound cached steps, the three measurement groups and their
  chi-square gates), through ``step``; the QUKF's predictions take the model's linear tail in
  closed form (``[estimator] sigma = "reduced"``, the default);
* ``qukf_full_us`` / ``qukf_coupled_full_us``: the same, with every sigma point through the
  model (``sigma = "full"``, the reference form): the same filter to round-off, so that the
  saving is a ratio from one run;
* ``qukf_python_us``: the same filter with ``NUMBA_DISABLE_JIT=1`` (every kernel as plain
  Python: the same source), in a child process;
* ``ekf_us`` / ``ekf_coupled_us``: our error-state EKF on the same model, through ``step``;
* ``filterpy_us``: FilterPy's ``UnscentedKalmanFilter`` on the same 19-state model written
  as a user would, a NumPy function (:func:`numpy_transport_fx`, checked against our
  compiled model), with the quaternion as 4 plain numbers (19 x 19 covariance);
  ``ratio_filterpy_over_qukf = filterpy_us / qukf_us``. FilterPy is in the ``bench`` extra;
  without it the row is skipped (``null``) and the command says so;
* ``scaling``: our compiled UKF on a state of one quaternion and ``n`` numbers
  (:func:`scaling_model`), ``n`` up to 100, and the exponent ``p`` of the least-squares fit
  ``time ∝ (n + 3)^p`` over the larger sizes (:data:`SCALING_FIT_MIN_N`), plotted;
* ``simulate_s``: the wall time of the 65 s closed-loop run (6500 steps, plant with RK4 at
  T/10, controllers, all four estimators), compilation excluded by a short warm-up run, the
  lowest of :data:`SIMULATE_RUNS` runs;
* ``peak_rss_mb``: the peak resident memory of this process (``getrusage``), MiB; with a cold
  numba cache it includes the compilation (about twice as much);
* with the IMU (``--sensors paper+imu``, the models with the IMU's bias blocks):
  ``imu_predict_us``, per estimator, one prediction over 1 ms (``predict(u)`` of the filter as
  the estimator builds it, on its model with the biases: 25 numbers, error state 24, for the
  coupled mode); ``imu_predict_full_us``, the same for the QUKF estimators with
  ``sigma = "full"`` (the EKF has no sigma points, one form); ``imu_sample_us``, one IMU
  sample (a 1 ms prediction and the update with the accelerometer and the gyro, or the gyro
  alone in the paper mode) through ``Estimator.run`` with the ten samples of a 100 Hz step
  per call (the simulation's path);
  ``simulate_imu_s``, the 65 s closed-loop run with ``--sensors paper+imu`` (four filters at
  1 kHz, 65 000 IMU samples each), compilation excluded, the lowest of
  :data:`SIMULATE_RUNS` runs.

The two simulation rows run as ``qukf simulate`` does, on every core the process was given
(the pin to one core is lifted for them): with the IMU the loop steps half of the filters on a
second thread (:func:`qukf.sim.loop.simulate`).

The printed table also shows, for reference, the time through the estimator layer
(:class:`~qukf.estimators.Estimator`, with its own input checks and fault
handling), which is what the simulation records per estimator.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from qukf import quaternion as qt
from qukf._io import write_atomic_with
from qukf._jit import jit
from qukf.estimators import Estimator, make_estimator
from qukf.filters.ekf import EKF
from qukf.filters.records import InplaceModel
from qukf.filters.ukf import UKF
from qukf.layout import PHYSICAL
from qukf.models import MODELS
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.quaternion._kernels import exp3, mul4
from qukf.sim.sensors import measured_set

Array = NDArray[np.float64]

DEFAULT_UPDATES = 5000
# Our compiled rows take a few tens of milliseconds each, so that a stretch of other load on a
# shared machine can shift a whole median: each is timed in REPEATS rounds spread over the run
# and the lowest median is reported (as timeit reports the best of its repeats: the slower
# ones measure the machine's other load).
REPEATS = 5
# The simulate row (0.6 s a run) is the lowest of this many runs.
SIMULATE_RUNS = 3
WARMUP_UPDATES = 300
# The scaling study: the number of Euclidean states beside the quaternion, and how many
# updates each size is timed over (the large sizes take a while; medians settle quickly).
SCALING_N = (3, 6, 12, 25, 50, 75, 100)
SCALING_UPDATES = 1000
SCALING_FIT_MIN_N = 25
SEED = 5
# The measurement of the y stream: measurement noise standard deviations (rad, m, rad/s), as
# the default sensors, around a hover at 1 m.
STREAM_NOISE = (0.01, 0.01, 0.03)
HOVER_R_M = (0.0, 0.0, 1.0)

JSON_KEYS = ("qukf_us", "qukf_coupled_us", "qukf_python_us", "ekf_us", "ekf_coupled_us", "filterpy_us",
             "ratio_filterpy_over_qukf", "scaling", "scaling_exponent", "simulate_s", "peak_rss_mb",
             "qukf_two_calls_us", "qukf_coupled_two_calls_us", "ekf_two_calls_us", "ekf_coupled_two_calls_us",
             "imu_predict_us", "imu_sample_us", "simulate_imu_s", "simulate_cores", "qukf_full_us",
             "qukf_coupled_full_us", "imu_predict_full_us")
# The IMU rows: the IMU's sample interval (s), the samples per call of Estimator.run (one 100 Hz
# step's), and the speed target (s per 65 s run with four filters).
IMU_DT_S = 1e-3
IMU_BLOCK = 10
SIMULATE_IMU_TARGET_S = 3.0
QUKF_NAMES = ("qukf-paper", "qukf-coupled")


@dataclass
class BenchResult:
    """What ``qukf bench`` measures; :meth:`to_json` is what ``--json`` writes."""

    qukf_us: float
    qukf_coupled_us: float
    qukf_python_us: float
    ekf_us: float
    ekf_coupled_us: float
    filterpy_us: float | None
    ratio_filterpy_over_qukf: float | None
    scaling: list[dict[str, float]]
    scaling_exponent: float
    simulate_s: float
    peak_rss_mb: float
    qukf_two_calls_us: float
    qukf_coupled_two_calls_us: float
    ekf_two_calls_us: float
    ekf_coupled_two_calls_us: float
    # The IMU rows.
    imu_predict_us: dict[str, float] = field(default_factory=dict)
    imu_predict_full_us: dict[str, float] = field(default_factory=dict)
    imu_sample_us: dict[str, float] = field(default_factory=dict)
    simulate_imu_s: float = math.nan
    # The cores the two simulation rows ran on (the pin to one core is lifted for them).
    simulate_cores: int = 1
    # The QUKF rows with every sigma point through the model (sigma = "full").
    qukf_full_us: float = math.nan
    qukf_coupled_full_us: float = math.nan
    # For the table only: the estimator layer's time, the machine, the counts.
    estimator_us: dict[str, float] = field(default_factory=dict)
    machine: str = ""
    updates: int = DEFAULT_UPDATES
    cpu: int = -1

    def to_json(self) -> dict[str, Any]:
        """The JSON of ``qukf bench --json``: these fields, their keys and the two-call rows."""
        d = asdict(self)
        return {k: d[k] for k in JSON_KEYS}


# --- the workload ---------------------------------------------------------------------------
# What every row's filter assumes, built once: the transport's parameters (ModelParams'
# defaults, its vehicle file) and the default tuning.
PARAMS = ModelParams()
CONFIG = EstimatorConfig()


def hover_state() -> Array:
    """The physical state (19,) of a hover at :data:`HOVER_R_M`: level, at rest, no wrench."""
    x = np.zeros(PHYSICAL.nx)
    x[PHYSICAL.slice("q_wb")] = qt.identity()
    x[PHYSICAL.slice("r_w")] = HOVER_R_M
    return x


def measurement_stream(n: int, seed: int = SEED) -> tuple[Array, Array]:
    """``(u, ys)``: the hover input (6,) and ``n`` measurements (n, 10) of the hover with noise,
    by the paper's sensor set."""
    rng = np.random.default_rng(seed)
    x = hover_state()
    s_att, s_pos, s_rate = STREAM_NOISE
    sensors = measured_set("paper")
    att, pos, rate = (sensors.y_slices[name] for name in ("attitude", "position", "rate"))
    ys = np.empty((n, sensors.ny))
    for k in range(n):
        ys[k, att] = qt.boxplus(x[PHYSICAL.slice("q_wb")], s_att * rng.normal(size=3))
        ys[k, pos] = x[PHYSICAL.slice("r_w")] + s_pos * rng.normal(size=3)
        ys[k, rate] = x[PHYSICAL.slice("omega_b")] + s_rate * rng.normal(size=3)
    return np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0]), ys


def build_estimator(name: str, sensors: str = "paper", sigma: str = CONFIG.sigma) -> Estimator:
    """The estimator ``name`` (e.g. ``"qukf-paper"``) on the hover, with the sensor set
    ``sensors`` (default the paper's) and the QUKF's prediction form ``sigma``
    (:attr:`~qukf.models.params.EstimatorConfig.sigma`, default the default's)."""
    return make_estimator(name, PARAMS, dataclasses.replace(CONFIG, sigma=sigma), hover_state(), sensors=sensors)


def build_filter(name: str, sigma: str = CONFIG.sigma) -> UKF | EKF:
    """The filter of the estimator ``name``, exactly as the estimators build it: the registered
    model's cached compiled steps, the sensor set's three groups and their gates."""
    return build_estimator(name, sigma=sigma)._filter


def time_pairs(predict: Callable[[Array], None], update: Callable[[Array], None], u: Array, ys: Array,
               n: int, warmup: int = WARMUP_UPDATES, tick: Callable[[int], None] | None = None) -> Array:
    """The wall time (µs) of each of ``n`` predict+update pairs after ``warmup`` untimed ones.

    ``ys`` is cycled through. ``tick(k)`` (a progress bar) is called every 250 pairs, outside
    the timed intervals.
    """
    def pair(uu: Array, y: Array) -> None:
        predict(uu)
        update(y)

    return time_steps(pair, u, ys, n, warmup, tick)


def time_steps(step: Callable[[Array, Array], None], u: Array, ys: Array, n: int, warmup: int = WARMUP_UPDATES,
               tick: Callable[[int], None] | None = None) -> Array:
    """The wall time (µs) of each of ``n`` calls ``step(u, y)`` after ``warmup`` untimed ones
    (``ys`` cycled through; ``tick`` as in :func:`time_pairs`)."""
    m = ys.shape[0]
    for k in range(warmup):
        step(u, ys[k % m])
    out = np.empty(n)
    perf = time.perf_counter_ns
    for k in range(n):
        y = ys[(warmup + k) % m]
        t0 = perf()
        step(u, y)
        out[k] = (perf() - t0) * 1e-3
        if tick is not None and (k + 1) % 250 == 0:
            tick(250)
    if tick is not None:
        tick(n % 250)
    return out


def filter_median_us(name: str, n: int, tick: Callable[[int], None] | None = None, two_calls: bool = False,
                     sigma: str = CONFIG.sigma) -> float:
    """Median µs per predict+update of :func:`build_filter` ``(name, sigma)``: one
    ``step(u, y)``, or ``predict(u)`` then ``update(y)`` when ``two_calls``."""
    f = build_filter(name, sigma)
    u, ys = measurement_stream(1000)
    if two_calls:
        return float(np.median(time_pairs(f.predict, f.update, u, ys, n, tick=tick)))
    return float(np.median(time_steps(f.step, u, ys, n, tick=tick)))


def best_of_rounds(rows: dict[str, Callable[[], float]], rounds: int) -> dict[str, float]:
    """Each row's lowest value over ``rounds`` rounds, every round timing all rows in turn.

    Spread over the run this way, a stretch of other load on a shared machine (it can last
    seconds) slows one round of a row, not all its repeats.
    """
    best = {name: math.inf for name in rows}
    for _ in range(rounds):
        for name, measure in rows.items():
            best[name] = min(best[name], measure())
    return best


def estimator_median_us(name: str, n: int, tick: Callable[[int], None] | None = None) -> float:
    """Median µs per ``step(u, y)`` through the estimator layer (``make_estimator(name)``)."""
    est = build_estimator(name)
    u, ys = measurement_stream(1000)
    return float(np.median(time_steps(est.step, u, ys, n, tick=tick)))


# --- the IMU rows ----------------------------------------------------------------------------


def imu_estimator(name: str, sigma: str = CONFIG.sigma) -> Estimator:
    """The estimator ``name`` on the hover with the ``paper+imu`` set (its model carries the
    IMU's biases) and the prediction form ``sigma``, its step set to the IMU's interval
    :data:`IMU_DT_S`."""
    from qukf.estimators.estimator import to_ns

    est = build_estimator(name, sensors="paper+imu", sigma=sigma)
    est._set_dt(to_ns(IMU_DT_S))
    return est


def imu_stream(n: int, names: tuple[str, ...], seed: int = SEED) -> Array:
    """``n`` IMU samples (n, 3 per unit of ``names``) of the hover with the default noise."""
    rng = np.random.default_rng(seed)
    cols = []
    for name in names:
        if name == "accelerometer":
            cols.append(np.array([0.0, 0.0, PARAMS.gravity_m_s2]) + 0.35 * rng.standard_normal((n, 3)))
        else:
            cols.append(0.015 * rng.standard_normal((n, 3)))
    return np.concatenate(cols, axis=1)


def imu_predict_median_us(name: str, n: int, tick: Callable[[int], None] | None = None,
                          sigma: str = CONFIG.sigma) -> float:
    """Median µs of one 1 ms prediction (``predict(u)`` of the filter of :func:`imu_estimator`)."""
    f = imu_estimator(name, sigma)._filter
    u, ys = measurement_stream(1)
    return float(np.median(time_steps(lambda uu, _y: f.predict(uu), u, ys, n, tick=tick)))


def imu_sample_median_us(name: str, n: int, tick: Callable[[int], None] | None = None,
                         sigma: str = CONFIG.sigma) -> float:
    """Median µs per IMU sample (prediction and update) through ``Estimator.run`` taking
    :data:`IMU_BLOCK` samples per call: the call's median time divided by :data:`IMU_BLOCK`."""
    est = imu_estimator(name, sigma)
    names = tuple(u for u in ("accelerometer", "gyro") if u in est.sensors.names)
    stream = imu_stream(IMU_BLOCK * 100, names)
    blocks = stream.reshape(100, IMU_BLOCK, -1)
    u, _ = measurement_stream(1)
    calls = max(n // IMU_BLOCK, 1)
    times = time_steps(lambda uu, k: est.run(names, blocks[int(k[0])], IMU_DT_S, uu), u,
                       np.arange(100, dtype=np.float64)[:, None], calls, warmup=WARMUP_UPDATES // IMU_BLOCK,
                       tick=None)
    if tick is not None:
        tick(n)
    return float(np.median(times)) / IMU_BLOCK


def simulate_imu_wall_s(runs: int = SIMULATE_RUNS) -> float:
    """Wall time (s) of the 65 s closed-loop run with ``--sensors paper+imu`` (four filters at
    1 kHz), after a 0.2 s run that compiles everything: the lowest of ``runs`` runs."""
    import dataclasses

    from qukf.runs.run import RunConfig, run_scenario, with_sensors
    from qukf.sim.scenario import default_scenario

    config = with_sensors(RunConfig(), "paper+imu")
    run_scenario(dataclasses.replace(config, duration_s=0.2), default_scenario(), progress=False)
    return min(run_scenario(config, default_scenario(), progress=False)[1] for _ in range(runs))


# --- FilterPy on the same model, as a user would write it ------------------------------------


def _qmul(p: Array, q: Array) -> Array:
    """Hamilton product of two quaternions [w, x, y, z] (NumPy)."""
    pw, pv, qw, qv = p[0], p[1:], q[0], q[1:]
    return np.r_[pw * qw - pv @ qv, pw * qv + qw * pv + np.cross(pv, qv)]


def _rotmat(q: Array) -> Array:
    """Body-to-world rotation matrix of a unit quaternion (NumPy)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def numpy_transport_fx(x: Array, dt: float, u: Array, p: Any) -> Array:
    """The transport model over one step ``dt``, written plainly with NumPy.

    The same equations as :func:`qukf.models.paper.f_paper` or
    :func:`qukf.models.coupled.f_coupled` (chosen by the parameter record ``p``'s fields), the
    way a FilterPy user would write them: array slices, ``@``, a quaternion product on
    4-vectors, no drag. Returns the new state (19,).
    """
    m, g = float(p["mass_kg"]), float(p["gravity_m_s2"])
    J, Jinv = np.asarray(p["J_kg_m2"]), np.asarray(p["J_inv"])
    coupled = "delta" not in p.dtype.names
    q = x[0:4] / np.linalg.norm(x[0:4])
    r, v, w, wr = x[4:7], x[7:10], x[10:13], x[13:19]
    angle = np.linalg.norm(w) * dt
    dq = np.r_[1.0, 0.5 * w * dt] if angle < 1e-12 else np.r_[np.cos(angle / 2), np.sin(angle / 2) * w * dt / angle]
    q_next = _qmul(q, dq)
    thrust = _rotmat(q) @ u[0:3]
    a = thrust / m - np.array([0.0, 0.0, g])
    torque = u[3:6] - np.cross(w, J @ w)
    if coupled:
        a = a + wr[0:3] / m
        torque = torque + wr[3:6]
        wr_next = wr
    else:
        delta = float(p["delta"])
        eF, EM = float(p["e_force"]), np.asarray(p["e_torque"])
        cF = np.array([0.0, 0.0, m * g]) - thrust - delta * v
        cM = np.cross(w, J @ w) - u[3:6] - delta * w
        wr_next = np.r_[eF * wr[0:3] + (1 - eF) * cF, cM + EM @ (wr[3:6] - cM)]
    return np.r_[q_next / np.linalg.norm(q_next), r + dt * v + 0.5 * dt * dt * a, v + dt * a,
                 w + dt * (Jinv @ torque), wr_next]


def numpy_pose_rate_hx(x: Array) -> Array:
    """The measurement ``[q, r, omega]`` (10,) of the state (19,) (NumPy)."""
    return np.r_[x[0:7], x[10:13]]


def _quaternion_jacobian(q: Array) -> Array:
    """``d (exp(phi) ⊗ q) / d phi`` at ``phi = 0`` (4, 3): how a rotation vector moves ``q``."""
    w, x, y, z = q
    return 0.5 * np.array([[-x, -y, -z], [w, z, -y], [-z, w, x], [y, -x, w]])


def filterpy_filter(mode: str) -> Any:
    """FilterPy's ``UnscentedKalmanFilter`` on :func:`numpy_transport_fx` in ``mode``.

    The quaternion is 4 plain numbers, so the covariances are 19 x 19 (and 10 x 10): ours
    mapped through the Jacobian of ⊕, plus a 1e-9 floor on the quaternion's unobservable norm
    direction. The same sigma-point parameters. Raises ``ImportError`` without FilterPy.
    """
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    est = build_estimator(f"qukf-{mode}")
    p = est.params[0]
    x0 = est.x
    G = np.zeros((19, 18))
    G[0:4, 0:3] = _quaternion_jacobian(x0[0:4])
    G[4:, 3:] = np.eye(15)
    Gy = np.zeros((10, 9))
    Gy[0:4, 0:3] = _quaternion_jacobian(x0[0:4])
    Gy[4:, 3:] = np.eye(6)
    floor = np.zeros(19)
    floor[0:4] = 1e-9
    points = MerweScaledSigmaPoints(19, alpha=CONFIG.alpha, beta=CONFIG.beta, kappa=CONFIG.kappa)
    ukf = UnscentedKalmanFilter(dim_x=19, dim_z=10, dt=PARAMS.sample_time_s, hx=numpy_pose_rate_hx,
                                fx=lambda x, dt, u: numpy_transport_fx(x, dt, u, p), points=points)
    ukf.x = x0.copy()
    ukf.P = G @ est.P @ G.T + np.diag(floor)
    ukf.Q = G @ np.diag(est.q_density * PARAMS.sample_time_s) @ G.T + np.diag(floor)
    ukf.R = Gy @ est.sensors.R @ Gy.T + np.diag(floor[:10])
    return ukf


def check_numpy_model(rng: np.random.Generator) -> float:
    """Largest difference between :func:`numpy_transport_fx` and the compiled model over random
    states of both modes (a guard that FilterPy runs the same model)."""
    worst = 0.0
    for mode in ("paper", "coupled"):
        model = MODELS[mode]
        rec = model.record(PARAMS, PARAMS.sample_time_s, CONFIG.delta)
        for _ in range(20):
            x = np.r_[qt.from_rotvec(rng.normal(size=3)), rng.normal(size=15)]
            u = np.r_[rng.normal(size=2), 34.0, rng.normal(size=3)]
            ref = np.empty(model.layout.nx)
            model.f(x, u, rec[0], ref)
            worst = max(worst, float(np.abs(numpy_transport_fx(x, PARAMS.sample_time_s, u, rec[0]) - ref).max()))
    return worst


def filterpy_median_us(n: int, tick: Callable[[int], None] | None = None) -> float:
    """Median µs per ``predict(u=u); update(z)`` of :func:`filterpy_filter` (paper mode)."""
    ukf = filterpy_filter("paper")
    u, ys = measurement_stream(1000)
    return float(np.median(time_pairs(lambda uu: ukf.predict(u=uu), ukf.update, u, ys, n, tick=tick)))


# --- scaling with the state dimension --------------------------------------------------------


@jit
def _scaling_f(x: np.ndarray, u: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """State ``[q, w (3), e (n - 3)]``: ``q <- q ⊗ exp(w T)`` (T = ``args[0]``), the rest held."""
    T = args[0]
    ew, ex, ey, ez = exp3(x[4] * T, x[5] * T, x[6] * T)
    out[0], out[1], out[2], out[3] = mul4(x[0], x[1], x[2], x[3], ew, ex, ey, ez)
    for i in range(4, x.shape[0]):
        out[i] = x[i]


@jit
def _scaling_h(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """The measurement ``[q, w]`` (7,)."""
    for i in range(7):
        out[i] = x[i]


def scaling_model(n: int) -> UKF:
    """Our compiled UKF on one quaternion and ``n >= 3`` numbers (error state ``n + 3``).

    The model is the simplest that keeps the quaternion moving (:func:`_scaling_f`), so that
    the time is the filter's: sigma points, the model per point, the ⊕/⊖ residuals, the
    moments, the 6-dimensional update (attitude and rate measured).
    """
    d = n + 3
    x0 = np.r_[qt.identity(), 0.1, -0.05, 0.02, np.zeros(n - 3)]
    return UKF.from_inplace(InplaceModel(_scaling_f, _scaling_h, np.array([0.01]), np.zeros(1)), x0, 0.01 * np.eye(d),
                            1e-6 * np.eye(d), 1e-4 * np.eye(6), 1.0, 2.0, 0.0, 1, 1)


def scaling_median_us(n: int, updates: int, tick: Callable[[int], None] | None = None) -> float:
    """Median µs per ``step(u, y)`` (predict+update) of :func:`scaling_model` ``(n)``."""
    f = scaling_model(n)
    rng = np.random.default_rng(SEED)
    ys = np.array([np.r_[qt.boxplus(qt.identity(), 0.01 * rng.normal(size=3)), 0.1, -0.05, 0.02]
                   for _ in range(200)])
    return float(np.median(time_steps(f.step, np.zeros(0), ys, updates, warmup=50, tick=tick)))


def fit_exponent(scaling: list[dict[str, float]], min_n: int = SCALING_FIT_MIN_N) -> float:
    """Slope of ``log(us)`` against ``log(n + 3)`` (the error-state dimension) for ``n >= min_n``."""
    pts = [(math.log(s["n"] + 3), math.log(s["us"])) for s in scaling if s["n"] >= min_n]
    a, b = np.array(pts).T
    return float(np.polyfit(a, b, 1)[0])


def plot_scaling(scaling: list[dict[str, float]], exponent: float, path: Path) -> Path:
    """Log-log plot of the time per update against the error-state dimension, with the fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.array([s["n"] + 3 for s in scaling], dtype=float)
    us = np.array([s["us"] for s in scaling])
    big = d >= SCALING_FIT_MIN_N + 3
    c = math.exp(float(np.mean(np.log(us[big]) - exponent * np.log(d[big]))))
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    ax.loglog(d, us, "o-", label="QUKF predict + update (median)")
    ax.loglog(d[big], c * d[big] ** exponent, "k--", lw=1, label=f"fit: time ∝ N^{exponent:.2f}")
    ax.set_xlabel("error-state dimension N = 3 + n  (one quaternion + n numbers)")
    ax.set_ylabel("time per update (µs)")
    ax.set_title("Compiled QUKF: time per update against state dimension")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


# --- the plain-Python row, in a child process -------------------------------------------------


def _pin_to(cpu: int) -> Callable[[], None]:
    def pin() -> None:
        os.sched_setaffinity(0, {cpu})

    return pin


def python_median_us(name: str, n: int, cpu: int) -> float:
    """Median µs of :func:`filter_median_us` ``(name)`` in a child with ``NUMBA_DISABLE_JIT=1``
    (pinned to ``cpu``)."""
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-m", "qukf.evaluation.bench", "--worker", name, "--updates", str(n)],
                         env=env, check=True, capture_output=True, text=True, preexec_fn=_pin_to(cpu))
    return float(json.loads(out.stdout.strip().splitlines()[-1])["us"])


# --- the whole benchmark ------------------------------------------------------------------------


def machine_description() -> str:
    """CPU model and core count (from ``/proc/cpuinfo`` where there is one)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"


def simulate_wall_s(runs: int = SIMULATE_RUNS) -> float:
    """Wall time (s) of the default 65 s closed-loop run, after a 0.2 s run that loads and
    compiles everything: the lowest of ``runs`` runs (as for the other rows)."""
    import dataclasses

    from qukf.runs.run import RunConfig, run_scenario
    from qukf.sim.scenario import default_scenario

    config = RunConfig()
    run_scenario(dataclasses.replace(config, duration_s=0.2), default_scenario(), progress=False)
    return min(run_scenario(config, default_scenario(), progress=False)[1] for _ in range(runs))


def peak_rss_mb() -> float:
    """Peak resident set size of this process, MB (``ru_maxrss`` is in kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def have_filterpy() -> bool:
    try:
        import filterpy  # noqa: F401
    except ImportError:
        return False
    return True


def run_bench(updates: int = DEFAULT_UPDATES, progress: bool = True,
              log: Callable[[str], None] = print) -> BenchResult:
    """Measure every row (see the module docstring) and return them."""
    cores = os.sched_getaffinity(0)
    cpu = min(cores)
    os.sched_setaffinity(0, {cpu})
    filterpy_ok = have_filterpy()
    if not filterpy_ok:
        log("qukf bench: FilterPy is not installed (pip install 'qukf[bench]'): its row is skipped")
    else:
        err = check_numpy_model(np.random.default_rng(SEED))
        if err > 1e-9:
            raise RuntimeError(f"the NumPy model for FilterPy differs from ours by {err:.3g}")
    n_python = updates
    fp_updates = REPEATS * max(updates // REPEATS, 1) if filterpy_ok else 0
    total = ((9 + len(QUKF_NAMES)) * REPEATS * updates + n_python + fp_updates
             + REPEATS * SCALING_UPDATES * len(SCALING_N) + (8 + len(QUKF_NAMES)) * REPEATS * updates)
    bar = tqdm(total=total, disable=not progress, desc="bench", unit="update", mininterval=0.5)

    def step(label: str) -> Callable[[int], None]:
        bar.set_postfix_str(label)
        return bar.update

    names = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")
    rows: dict[str, Callable[[], float]] = {}
    for name in names:
        rows[name] = partial(filter_median_us, name, updates, bar.update)
        rows[f"{name}, two calls"] = partial(filter_median_us, name, updates, bar.update, two_calls=True)
    for name in QUKF_NAMES:
        rows[f"{name}, full"] = partial(filter_median_us, name, updates, bar.update, sigma="full")
    for name in ("qukf-paper", "ekf-paper"):
        rows[f"{name} (estimator)"] = partial(estimator_median_us, name, updates // 2, bar.update)
    bar.set_postfix_str(f"our filters, {REPEATS} rounds")
    best = best_of_rounds(rows, REPEATS)
    us = {name: best[name] for name in names}
    two = {name: best[f"{name}, two calls"] for name in names}
    est = {name: best[f"{name} (estimator)"] for name in ("qukf-paper", "ekf-paper")}
    bar.set_postfix_str("qukf-paper, NUMBA_DISABLE_JIT=1")
    python_us = python_median_us("qukf-paper", n_python, cpu)
    bar.update(n_python)
    # FilterPy and the scaling sizes get the same best-of-rounds treatment as our rows (FilterPy
    # with its updates split over the rounds, so that the row does not take minutes).
    fp_us = None
    if filterpy_ok:
        bar.set_postfix_str(f"FilterPy, {REPEATS} rounds")
        fp_us = best_of_rounds({"fp": partial(filterpy_median_us, max(updates // REPEATS, 1), bar.update)},
                               REPEATS)["fp"]
    bar.set_postfix_str(f"scaling, {REPEATS} rounds")
    best_scaling = best_of_rounds({str(n): partial(scaling_median_us, n, SCALING_UPDATES, bar.update)
                                   for n in SCALING_N}, REPEATS)
    scaling = [{"n": n, "us": best_scaling[str(n)]} for n in SCALING_N]
    bar.set_postfix_str(f"the IMU rows, {REPEATS} rounds")
    imu_rows: dict[str, Callable[[], float]] = {}
    for name in names:
        imu_rows[f"{name} predict"] = partial(imu_predict_median_us, name, updates, bar.update)
        imu_rows[f"{name} sample"] = partial(imu_sample_median_us, name, updates, bar.update)
    for name in QUKF_NAMES:
        imu_rows[f"{name} predict, full"] = partial(imu_predict_median_us, name, updates, bar.update, sigma="full")
    best_imu = best_of_rounds(imu_rows, REPEATS)
    bar.set_postfix_str("simulate 65 s")
    os.sched_setaffinity(0, cores)  # the simulations run as qukf simulate does, on every core
    sim_s = simulate_wall_s()
    bar.set_postfix_str("simulate 65 s, paper+imu")
    sim_imu_s = simulate_imu_wall_s()
    bar.close()
    return BenchResult(
        qukf_us=us["qukf-paper"], qukf_coupled_us=us["qukf-coupled"], qukf_python_us=python_us,
        ekf_us=us["ekf-paper"], ekf_coupled_us=us["ekf-coupled"], filterpy_us=fp_us,
        ratio_filterpy_over_qukf=None if fp_us is None else fp_us / us["qukf-paper"],
        scaling=scaling, scaling_exponent=fit_exponent(scaling), simulate_s=sim_s, peak_rss_mb=peak_rss_mb(),
        qukf_two_calls_us=two["qukf-paper"], qukf_coupled_two_calls_us=two["qukf-coupled"],
        ekf_two_calls_us=two["ekf-paper"], ekf_coupled_two_calls_us=two["ekf-coupled"],
        imu_predict_us={n: best_imu[f"{n} predict"] for n in names},
        imu_sample_us={n: best_imu[f"{n} sample"] for n in names}, simulate_imu_s=sim_imu_s,
        simulate_cores=len(cores),
        qukf_full_us=best["qukf-paper, full"], qukf_coupled_full_us=best["qukf-coupled, full"],
        imu_predict_full_us={n: best_imu[f"{n} predict, full"] for n in QUKF_NAMES},
        estimator_us=est, machine=machine_description(), updates=updates, cpu=cpu)


def table_text(r: BenchResult) -> str:
    """The printed report: every row with its unit, and the ratios to our QUKF."""
    def row(label: str, value: float | None, unit: str = "µs", ratio: bool = True) -> str:
        if value is None:
            return f"{label:<58} {'skipped (no FilterPy)':>12}"
        rel = f"{value / r.qukf_us:10.2f} x" if ratio else ""
        return f"{label:<58} {value:10.1f} {unit:<3}{rel}"

    lines = [f"qukf bench: median of {r.updates} predict+update pairs after {WARMUP_UPDATES} warm-up (all but the "
             f"plain-Python row: the lowest of {REPEATS} medians, in rounds), one core (CPU {r.cpu}); {r.machine}",
             "the QUKF rows use sigma = reduced (the linear tail in closed form) unless they say sigma = full "
             "(every sigma point through the model: the same filter to round-off)",
             "",
             f"{'filter (19-state transport model, 10 measurements)':<58} {'time':>10}     {'vs QUKF':>8}",
             row("QUKF, paper mode, compiled, step(u, y)", r.qukf_us),
             row("QUKF, coupled mode, compiled, step(u, y)", r.qukf_coupled_us),
             row("QUKF, paper mode, sigma = full, step(u, y)", r.qukf_full_us),
             row("QUKF, coupled mode, sigma = full, step(u, y)", r.qukf_coupled_full_us),
             row("QUKF, paper mode, compiled, predict(u); update(y)", r.qukf_two_calls_us),
             row("QUKF, coupled mode, compiled, predict(u); update(y)", r.qukf_coupled_two_calls_us),
             row("QUKF, paper mode, plain Python (NUMBA_DISABLE_JIT=1)", r.qukf_python_us),
             row("EKF, paper mode, compiled, step(u, y)", r.ekf_us),
             row("EKF, coupled mode, compiled, step(u, y)", r.ekf_coupled_us),
             row("EKF, paper mode, compiled, predict(u); update(y)", r.ekf_two_calls_us),
             row("EKF, coupled mode, compiled, predict(u); update(y)", r.ekf_coupled_two_calls_us),
             row("FilterPy UnscentedKalmanFilter, NumPy model, paper mode", r.filterpy_us)]
    for name, value in r.estimator_us.items():
        lines.append(row(f"  ({name} through the estimator layer, for reference)", value))
    lines += ["", "scaling of the compiled UKF (one quaternion + n numbers; error state N = n + 3):",
              "  " + "  ".join(f"n={s['n']:g}: {s['us']:.1f} µs" for s in r.scaling),
              f"  fitted exponent over n >= {SCALING_FIT_MIN_N}: time ∝ N^{r.scaling_exponent:.2f}",
              "",
              f"closed-loop simulate, 65 s (6500 steps, 4 estimators), compiled code cached: {r.simulate_s:.2f} s wall "
              f"(on {r.simulate_cores} cores, as below)",
              "",
              f"with the IMU (--sensors paper+imu; models with the IMU's biases), per estimator: one 1 ms prediction, "
              f"the same with every sigma point through the model (full) and their ratio / one IMU sample, "
              f"prediction and update, through Estimator.run ({IMU_BLOCK} per call):"]
    for name in r.imu_predict_us:
        p, smp = r.imu_predict_us[name], r.imu_sample_us[name]
        full = r.imu_predict_full_us.get(name)
        vs = f"{full:8.1f} µs full, {p / full:4.2f} x" if full is not None else f"{'(one form)':>26}"
        lines.append(f"  {name:<14} {p:8.1f} µs {vs:<28} {smp:8.1f} µs")
    lines += [f"closed-loop simulate, 65 s with the IMU (65 000 IMU samples, 4 estimators at 1 kHz): "
              f"{r.simulate_imu_s:.2f} s wall on {r.simulate_cores} cores (target <= {SIMULATE_IMU_TARGET_S:g} s)",
              f"peak resident memory of this process: {r.peak_rss_mb:.0f} MB"]
    return "\n".join(lines)


def _worker(argv: list[str]) -> None:
    """``python -m qukf.evaluation.bench --worker NAME --updates N``: prints one JSON line
    ``{"us": median, "compiled": bool}`` (the child of :func:`python_median_us`)."""
    p = argparse.ArgumentParser()
    p.add_argument("--worker", required=True)
    p.add_argument("--updates", type=int, default=DEFAULT_UPDATES)
    a = p.parse_args(argv)
    print(json.dumps({"us": filter_median_us(a.worker, a.updates), "compiled": build_filter(a.worker).compiled}))


if __name__ == "__main__":
    _worker(sys.argv[1:])
