"""``qukf bound``: the linear accuracy reference of the wrench estimate for a scenario and a
sensor set.

What it is: for each force axis (``Fx Fy Fz``, world frame) and for ``Mz`` (body frame), the
channel written as an *exact linear-Gaussian model* in which the true attitude, the rotors'
true body force and torque, and (for ``Mz``) the true gyroscopic term are known; the human's
wrench component is a random walk of intensity ``q``. On that model the Kalman filter is the
best causal linear estimator and the Rauch-Tung-Striebel smoother the best one that sees the
whole run. ``q`` is chosen by a search over a log-spaced grid on the run's own truth (the best
``q`` for the filter and, separately, for the smoother). The result is **the best estimator of
this family that knows the true attitude and thrust**, a reference to compare the nonlinear
estimators against: not a theorem. An estimator that models the wrench differently (a
ramp-aware or adaptive model, say) can beat it; one that must estimate the attitude and
thrust as well will usually not reach it.

The run: the scenario is simulated once (the coupled QUKF in the loop, every estimator beside
it); each estimator's wrench RMSE (:func:`qukf.runs.metrics.rmse`) is compared with the
reference, ``ratio = estimator RMSE / reference_causal`` (the goal: ``ratio <= 1.1``, :data:`GOAL_RATIO`).

The models (``m`` the mass, ``J`` the inertia, ``T`` the 100 Hz sample time, ``h = T / n_sub``
the plant's RK4 substep, 1 ms by default):

* **The truth between samples.** The plant's own substeps are replayed from the recorded true
  state at each sample with the recorded applied input (:func:`replay_substeps`, the plant's
  RK4 kernel: it lands on the next recorded sample to rounding). Every known input below is
  taken at these 1 ms nodes and held linear between them (a first-order hold, discretised
  exactly); within a 100 Hz step the rotors' body force and torque are constant (the plant's
  zero-order hold), so the only interpolation is of the attitude and rate over 1 ms.
* **Force axis i** (``Fx Fy Fz``, world frame, N): state ``[r_i (m), v_i (m/s), F_i (N)]``,
  ``r_i' = v_i``, ``v_i' = a_i(t) + F_i / m``, ``F_i' = w``, ``E[w w] = q delta`` (N^2/s), with
  the known acceleration ``a_i(t) = (R(q_true(t)) F_b)_i / m - g delta_iz`` (``F_b`` the rotors'
  body force, ``[0, 0, F_th]`` today). Measured: the position ``y_meas`` at 100 Hz with the
  configured variance (``sensors.position_var_m2``). Exact: this *is* the plant's translational
  dynamics once the attitude and thrust are known.
* **Mz** (body frame, N m): state ``[theta (rad), omega_z (rad/s), M_z (N m)]``,
  ``omega_z' = c(t) + (J^-1)_zz M_z``, ``M_z' = w`` (intensity ``q``, (N m)^2/s), with the known
  ``c(t) = [J^-1 (U_tau - omega x J omega)]_z`` from the truth (control torque and gyroscopic
  term; for a ``J`` with products of inertia also the share of the true ``M_x, M_y``, zero for
  the default diagonal ``J``), and ``theta' = omega_z``. Measured at 100 Hz: the body rate
  ``omega_z`` (``sensors.rate_var_rad2_s2``) and the attitude's rotation about the body z axis,
  ``theta_true + n_par`` (``sensors.attitude_var_rad2``), where ``theta_true`` is the integral
  of the true ``omega_z`` (Hermite quadrature over the 1 ms nodes) and ``n_par = (R(q_true)
  e_z) . n`` the run's own attitude-noise draw along the body z axis
  (``n = log(q_meas ⊗ q_true^-1)``, exactly the sensor model). Approximation: the attitude
  measurement informs the yaw channel only through that component, and an error in
  ``omega_z`` moves the attitude about the body z axis only (first order in the attitude error,
  neglecting ``omega x`` terms of order ``|omega_xy| |delta theta|``); the roll and pitch rates
  are taken as known.
* **With ``--sensors paper+imu``** the run is a ``qukf simulate --sensors paper+imu`` (its
  estimators fuse the IMU) and the reference reads the simulator's own IMU samples
  (:attr:`qukf.sim.loop.SimResult.imu`, one IMU model: :mod:`qukf.sim.sensors`,
  :mod:`qukf.sensors.imu`). The force channels see the accelerometer at ``rate_hz`` (a divisor
  of the substep rate; default 1 kHz): its body reading is the true specific force
  ``R^T (R F_b + F_h) / m`` (the input held over the interval that ends at the sample) plus a
  bias ``b`` (a constant drawn per run, ``N(0, bias0^2 I)``, plus a random walk of density
  ``bias_rw``) plus white noise. The filter runs at the IMU rate with state
  ``[r_i, v_i, F_i, b_x, b_y, b_z]`` (the *body* bias, three random walks) and measures the
  reading rotated into the world by the true attitude, less the known thrust:
  ``(R a_meas)_i - (R F_b)_i / m = F_i / m + (R b)_i + (R n)_i``. This is exact: no small-tilt
  approximation (``R n`` is white with the same variance on every world axis). Each axis's
  filter estimates the three bias components from its own channel only (it does not pool the
  other axes' information on ``b``), so the joint best estimator could do slightly better.
  The ``Mz`` channel also sees the gyro's z axis at the IMU rate, ``omega_z + b_gz + n`` (its
  bias a random walk, state ``[theta, omega_z, M_z, b_gz]``), exact for the body z axis.

The filters start from the first measurement as the estimators do (position, rate and attitude
from ``y_0``, velocity, wrench and bias 0), with the estimators' ``P0``
(``[estimator.coupled]``) and the bias prior ``bias0^2``. RMSE over every 100 Hz sample,
estimate after the sample's measurements, as :func:`qukf.runs.metrics.rmse`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

import qukf
from qukf import quaternion as qt
from qukf._io import write_atomic, write_atomic_with
from qukf._jit import jit
from qukf.configio import ConfigError, jsonable
from qukf.filters import linear
from qukf.runs import metrics as mx
from qukf.runs.run import (
    DEFAULT_IN_LOOP,
    RunConfig,
    run_scenario,
    with_sensors,
)
from qukf.sim.config import ImuConfig, PlantConfig, imu_substeps
from qukf.sim.loop import SimResult
from qukf.sim.plant import N_STATE, X_Q, X_W, PlantParams, integrate_zoh, plant_params
from qukf.sim.scenario import Scenario
from qukf.sim.sensors import measured_set

Array = NDArray[np.float64]

SENSOR_SETS = ("paper", "paper+imu")
# A zero bias random walk or turn-on bias is simulated as given, but the estimators' Q and P0
# must stay positive definite: they are floored at these (the square of 1e-6 m/s^2 per sqrt(s),
# and 1e-6 m/s^2).
MIN_BIAS_Q = 1e-12
MIN_BIAS_SIGMA0 = 1e-6
AXES = ("Fx", "Fy", "Fz", "Mz")
AXIS_UNITS = {"Fx": "N", "Fy": "N", "Fz": "N", "Mz": "N m"}
Q_UNITS = {"Fx": "N^2/s", "Fy": "N^2/s", "Fz": "N^2/s", "Mz": "(N m)^2/s"}
# The goal: each coupled estimator within this factor of the causal reference.
GOAL_RATIO = 1.1
# The grids of the wrench's random-walk intensity q (log-spaced, inclusive): wide enough that
# the best q of the default scenario lies well inside (the search reports when it does not).
Q_GRID_FORCE = (1e-4, 1e3)  # N^2/s
Q_GRID_TORQUE = (1e-7, 1e0)  # (N m)^2/s
Q_PER_DECADE = 6
# When a curve's best q lies at an end of the grid (a vehicle far from the transport in size, a
# scenario of other forces), the grid is extended past that end by this many decades, at most
# this many times; a best q still at an end is reported (best_q_at_edge) and warned of.
GRID_EXTENSION_DECADES = 3
MAX_GRID_EXTENSIONS = 4
# Lags of the fixed-lag smoother (s), reported as extra information.
FIXED_LAGS_S = (0.1, 0.25, 0.5)
# A requested IMU rate counts as a divisor of the substep rate when the ratio is within this of
# an integer (floating-point rates such as 1000.0 / 3 are refused).
RATE_RTOL = 1e-9
# A passed IMU sample time counts as on the grid when within this (s) of a grid node.
IMU_TIME_TOL_S = 1e-9
DPI = 110


# --- the glue to the simulator's records (the one place that knows their layout) ------------
def body_input(u_applied: Array) -> Array:
    """The rotors' body force and torque ``[F_b (3, N), M_b (3, N m)]`` (N, 6) from a run's
    ``u_applied``: today (N, 4) ``[F_th, U_tau]`` -> ``[0, 0, F_th, U_tau]``; a 6-column input
    is already in that form."""
    u = np.asarray(u_applied, dtype=float)
    if u.ndim == 2 and u.shape[1] == 6:
        return u.copy()
    if u.ndim != 2 or u.shape[1] != 4:
        raise ValueError(f"u_applied: expected (N, 4) [F_th, U_tau] or (N, 6) [F_b, M_b], got {u.shape}")
    out = np.zeros((u.shape[0], 6))
    out[:, 2] = u[:, 0]
    out[:, 3:] = u[:, 1:]
    return out


def estimators_saw_imu(result: SimResult) -> bool:
    """Whether the run's estimators had IMU samples (the simulator records them, with the
    sensor set, when the set has an IMU)."""
    return result.imu is not None


def simulated_variance(config: RunConfig, sensor: str) -> Array:
    """The simulated noise variance (3,) of ``sensor`` (the configured one, else the unit's default)."""
    from qukf.sensors import UNITS

    return np.asarray(config.sensors.variance.get(sensor, UNITS[sensor].variance), dtype=float)


def initial_variance(config: RunConfig, block: str) -> Array:
    """The coupled estimators' initial variance (3,) of ``block`` (its sigma0 squared)."""
    from qukf.models import COUPLED

    lay = COUPLED.layout
    return np.asarray(lay.sigma0(config.estimator.coupled.sigma0)[lay.error_slice(block)] ** 2)


def true_states(result: SimResult) -> Array:
    """The plant's state ``[q_wb, r_w, v_w, omega_b]`` (N, 13) at every sample of a run."""
    return np.concatenate([result.q_true, result.r_true, result.v_true, result.omega_true], axis=1)


@jit
def _replay_into(x_true: Array, u_plant: Array, T: float, n_sub: int, table: Array, ramp: float, pp: PlantParams,
                 nodes: Array) -> None:
    h = T / n_sub
    x = np.empty(N_STATE)
    for k in range(x_true.shape[0]):
        x[:] = x_true[k]
        nodes[k, 0] = x
        for j in range(n_sub):
            integrate_zoh(x, u_plant[k], k * T + j * h, h, 1, table, ramp, pp)
            nodes[k, j + 1] = x


def replay_substeps(result: SimResult, config: RunConfig, scenario: Scenario) -> Array:
    """The true state at the plant's RK4 substeps: (N, n_sub + 1, 13), row ``[k, j]`` at
    ``t_k + j h`` (``h = T / n_sub``), replayed from the recorded state at ``t_k`` with the
    recorded applied input by the plant's own kernel; ``[k, n_sub]`` equals sample ``k + 1``
    to rounding (the plant evaluates the same arithmetic)."""
    plant = config.plant
    n_sub = plant.rk4_substeps
    x_true = np.ascontiguousarray(true_states(result))
    nodes = np.empty((x_true.shape[0], n_sub + 1, N_STATE))
    _replay_into(x_true, np.ascontiguousarray(result.u_applied, dtype=float), plant.sample_time_s, n_sub,
                 scenario.table(), scenario.ramp_s, plant_params(config.vehicle, plant), nodes)
    return nodes


@dataclass(frozen=True)
class FineTruth:
    """The truth at the plant's substep nodes (see :func:`fine_truth`)."""

    t: Array  # (N, n_sub + 1) s, node times t_k + j h
    x: Array  # (N, n_sub + 1, 13) plant state
    R: Array  # (N, n_sub + 1, 3, 3) R(q_wb) at the nodes
    u_body: Array  # (N, 6) [F_b, M_b] held over [t_k, t_k + T]
    wrench: Array  # (N, n_sub + 1, 6) human wrench at the nodes (F_h world N, M_h body N m)
    h: float  # substep (s)
    n_sub: int


def fine_truth(result: SimResult, config: RunConfig, scenario: Scenario) -> FineTruth:
    """The replayed truth (:func:`replay_substeps`) with its node times, attitude matrices,
    the held body input and the scenario's wrench at the nodes."""
    plant = config.plant
    T, n_sub = plant.sample_time_s, plant.rk4_substeps
    h = T / n_sub
    x = replay_substeps(result, config, scenario)
    N = x.shape[0]
    t = np.arange(N)[:, None] * T + np.arange(n_sub + 1)[None, :] * h
    R = qt.to_matrix(x[..., X_Q : X_Q + 4])
    return FineTruth(t=t, x=x, R=R, u_body=body_input(result.u_applied), wrench=scenario.wrench(t), h=h,
                     n_sub=n_sub)


# --- the IMU: the simulator's samples as the reference reads them --------------------------------
@dataclass(frozen=True)
class ImuSpec:
    """What the reference assumes of the simulated IMU: the run's configuration
    (:class:`qukf.sim.config.ImuConfig` and each unit's noise), read by :meth:`of`."""

    rate_hz: float  # sample rate (Hz)
    accel_noise_m_s2: float  # white noise per sample and axis (m/s^2)
    accel_bias_rw_m_s3: float  # bias random walk (m/s^3/sqrt(Hz)): Var db = bias_rw^2 dt
    accel_bias0_m_s2: float  # the turn-on bias per axis, N(0, bias0^2) (m/s^2)
    gyro_noise_rad_s: float  # white noise per sample and axis (rad/s)
    gyro_bias_rw_rad_s2: float  # bias random walk (rad/s^2/sqrt(Hz))
    gyro_bias0_rad_s: float  # turn-on bias per axis (rad/s)

    @classmethod
    def of(cls, config: RunConfig) -> ImuSpec:
        """The simulated IMU of ``config`` (isotropic white noise: the z axis's variance)."""
        imu = config.sensors.imu
        return cls(rate_hz=imu.rate_hz, accel_noise_m_s2=math.sqrt(simulated_variance(config, "accelerometer")[2]),
                   accel_bias_rw_m_s3=imu.accel_bias_rw_m_s3, accel_bias0_m_s2=imu.accel_bias0_m_s2,
                   gyro_noise_rad_s=math.sqrt(simulated_variance(config, "gyro")[2]),
                   gyro_bias_rw_rad_s2=imu.gyro_bias_rw_rad_s2, gyro_bias0_rad_s=imu.gyro_bias0_rad_s)


@dataclass(frozen=True)
class ImuSamples:
    """IMU readings: ``t_s`` (M,) sample times (s), ``accel_b`` (M, 3) the specific force (m/s^2)
    and ``gyro_b`` (M, 3) the rate (rad/s) measured in the body frame, with the noise model
    ``spec``. The times must lie on the IMU grid ``l / rate_hz`` and cover ``(0, t_{N-1}]``."""

    t_s: Array
    accel_b: Array
    gyro_b: Array
    spec: ImuSpec


def imu_samples(result: SimResult, config: RunConfig) -> ImuSamples:
    """The simulator's IMU samples of ``result`` (a run of ``config`` with an IMU), or a
    :class:`ConfigError` when the run had none."""
    rec = result.imu
    if rec is None or "accelerometer" not in rec.names or "gyro" not in rec.names:
        raise ConfigError("--sensors paper+imu: the run has no IMU samples (simulate it with the paper+imu set)")
    return ImuSamples(t_s=rec.t, accel_b=rec.accel_b, gyro_b=rec.gyro_b, spec=ImuSpec.of(config))


def substeps_per_sample(rate_hz: float, h: float, n_sub: int) -> int:
    """Plant substeps (of ``h`` s, ``n_sub`` per sample) per IMU sample at ``rate_hz``
    (:func:`qukf.sim.config.imu_substeps`: the grid must fall on the substeps and the samples)."""
    plant = PlantConfig(sample_time_s=h * n_sub, rk4_substeps=n_sub)
    try:
        return imu_substeps(plant, ImuConfig(rate_hz=rate_hz))
    except ConfigError as exc:
        raise ConfigError(f"sensors.{exc}") from None


def imu_substeps_of(spec: ImuSpec, fine: FineTruth) -> int:
    """:func:`substeps_per_sample` of the IMU ``spec`` for the replayed truth ``fine``."""
    return substeps_per_sample(spec.rate_hz, fine.h, fine.n_sub)


def _imu_nodes(fine: FineTruth, s: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Plant step and node ``(k, j)`` of every IMU grid node ``l = 0..L`` (up to ``t_{N-1}``),
    taken as the end of the substep interval before it (``j`` in ``1..n_sub``; ``(0, 0)`` for
    ``l = 0``): the node whose held input is the one the simulator's IMU sampled under (the
    interval that ends at the sample)."""
    N = fine.x.shape[0]
    L = (N - 1) * fine.n_sub // s
    flat = np.arange(L + 1) * s
    k = np.maximum(flat - 1, 0) // fine.n_sub
    return k, flat - k * fine.n_sub


def specific_force_w(fine: FineTruth, k: NDArray[np.int64], j: NDArray[np.int64], mass_kg: float) -> Array:
    """The true specific force ``(R F_b + F_h) / m`` (M, 3) in the world frame (m/s^2) at nodes
    ``(k, j)`` (no drag: the reference's vehicles have none), with the input held over step ``k``."""
    thrust_w = np.einsum("mab,mb->ma", fine.R[k, j], fine.u_body[k, 0:3])
    return (thrust_w + fine.wrench[k, j, 0:3]) / mass_kg


def imu_on_grid(samples: ImuSamples, fine: FineTruth) -> tuple[Array, Array]:
    """The accelerometer's and the gyro's readings (L + 1, 3) each at the IMU grid nodes
    ``0..L``, checked against the grid: NaN at node 0 (``t = 0``, where the simulator has no
    sample: the estimators start from the first pose measurement), a reading at every other."""
    s = imu_substeps_of(samples.spec, fine)
    k, j = _imu_nodes(fine, s)
    t_grid = fine.t[k, j]
    t_grid[0] = 0.0
    t = np.asarray(samples.t_s, dtype=float)
    out = []
    dt = s * fine.h
    idx = np.rint(t / dt).astype(np.int64)
    on_grid = np.abs(t - idx * dt) <= IMU_TIME_TOL_S
    keep = on_grid & (idx >= 1) & (idx < t_grid.shape[0])
    for name, a in (("accel_b", samples.accel_b), ("gyro_b", samples.gyro_b)):
        a = np.asarray(a, dtype=float)
        if t.ndim != 1 or a.shape != (t.shape[0], 3):
            raise ConfigError(f"imu samples: t_s (M,) and {name} (M, 3) expected, got {t.shape} and {a.shape}")
        grid = np.full((t_grid.shape[0], 3), np.nan)
        grid[idx[keep]] = a[keep]
        missing = np.flatnonzero(~np.all(np.isfinite(grid[1:]), axis=1))
        if missing.size:
            raise ConfigError(f"imu samples: no finite {name} reading at t = {t_grid[missing[0] + 1]:.6f} s (the "
                              f"reference needs one every {dt:g} s from {dt:g} to {t_grid[-1]:g} s)")
        out.append(grid)
    return out[0], out[1]


# --- the linear channels ----------------------------------------------------------------------
@dataclass(frozen=True)
class Channel:
    """One wrench component's linear-Gaussian model on a uniform grid of step ``dt``.

    ``A`` (n, n) continuous dynamics; the wrench component is state ``comp``, a random walk of
    intensity ``q`` (the searched parameter); ``qc_fixed`` (n, n) the continuous noise of the
    other states (bias walks); ``d`` (L, n) the known input of each step (exactly
    discretised); ``H`` (L, m, n), ``R`` (m,), ``z`` (L, m) the measurements (NaN: none);
    ``x0``, ``P0`` the prior; ``out_idx`` (K,) the grid steps of the 100 Hz samples and
    ``truth`` (K,) the true wrench component there.
    """

    name: str
    dt: float
    A: Array
    comp: int
    qc_fixed: Array
    d: Array
    H: Array
    R: Array
    z: Array
    x0: Array
    P0: Array
    out_idx: NDArray[np.int64]
    truth: Array
    states: tuple[str, ...] = ()

    def discrete(self, q: float) -> tuple[Array, Array]:
        """``(Phi, Qd)`` for the wrench intensity ``q``."""
        Qc = self.qc_fixed.copy()
        Qc[self.comp, self.comp] += q
        return linear.discretize(self.A, Qc, self.dt)


def _step_increments(u0: Array, u1: Array, A: Array, B: Array, h: float, group: int) -> Array:
    """Known-input effect (L, n) of each group of ``group`` consecutive substeps: the input
    (scalar, entering through ``B`` (n,)) is ``u0[i] -> u1[i]`` linearly over substep ``i``
    ((M,) each, ``M = L group``)."""
    Phi_h, G0, G1 = linear.foh_input(A, B.reshape(-1, 1), h)
    L = u0.shape[0] // group
    a0 = u0[: L * group].reshape(L, group)
    a1 = u1[: L * group].reshape(L, group)
    d = np.zeros((L, A.shape[0]))
    for j in range(group):
        d = d @ Phi_h.T + np.outer(a0[:, j], G0[:, 0]) + np.outer(a1[:, j], G1[:, 0])
    return d


def _intervals(node_values: Array) -> tuple[Array, Array]:
    """Start and end values (M,) of every substep interval of the steps ``0..N-2`` from values at
    the nodes (N, n_sub + 1)."""
    return node_values[:-1, :-1].reshape(-1), node_values[:-1, 1:].reshape(-1)


def _with_d0(d_steps: Array) -> Array:
    """``d`` of the filter (L + 1, n): row 0 unused (zero), row ``l`` the step ``l - 1 -> l``."""
    return np.concatenate([np.zeros((1, d_steps.shape[1])), d_steps])


def force_channel(axis: int, result: SimResult, config: RunConfig, fine: FineTruth,
                  imu: Array | None = None, spec: ImuSpec | None = None) -> Channel:
    """The force channel of world axis ``axis`` (0, 1, 2; see the module docstring); with
    ``imu`` (L + 1, 3) readings on the grid of ``spec``, the accelerometer-aided one."""
    m, g = config.vehicle.mass_kg, config.plant.gravity_m_s2
    N = result.t.shape[0]
    var_pos = simulated_variance(config, "position")[axis]
    if var_pos <= 0:
        raise ConfigError("sensors.variance.position: the linear reference needs a positive position variance")
    n = 3 if imu is None else 6
    thrust_w = np.einsum("kjab,kb->kja", fine.R, fine.u_body[:, 0:3])[..., axis]  # (N, n_sub + 1) N
    accel_known = thrust_w / m - (g if axis == 2 else 0.0)
    A, s, d, out_idx = _chain(n, 1.0 / m, accel_known, fine, imu, spec, "force_channel: IMU readings", N)
    L1 = d.shape[0]
    qc = np.zeros((n, n))
    x0 = np.zeros(n)
    position = result.y_meas[:, measured_set(result.sensor_set).y_slices["position"]]
    x0[0] = position[0, axis]
    P0 = np.zeros((n, n))
    P0[0, 0], P0[1, 1], P0[2, 2] = (initial_variance(config, "r_w")[axis], initial_variance(config, "v_w")[axis],
                                    initial_variance(config, "F_h")[axis])
    H = np.zeros((L1, 1 if imu is None else 2, n))
    H[:, 0, 0] = 1.0
    z = np.full((L1, H.shape[1]), np.nan)
    z[out_idx[1:], 0] = position[1:, axis]  # y_0 built the prior, as in the estimators
    R = [var_pos]
    if imu is not None:
        assert spec is not None
        k, j = _imu_nodes(fine, s)
        Rn = fine.R[k, j]  # (L + 1, 3, 3)
        a_w = np.einsum("lab,lb->la", Rn, imu)[:, axis]
        z[:, 1] = a_w - thrust_w[k, j] / m
        H[:, 1, 2] = 1.0 / m
        H[:, 1, 3:6] = Rn[:, axis, :]
        R.append(spec.accel_noise_m_s2**2)
        qc[3:6, 3:6] = spec.accel_bias_rw_m_s3**2 * np.eye(3)
        P0[3:6, 3:6] = spec.accel_bias0_m_s2**2 * np.eye(3)
    states = ("r (m)", "v (m/s)", "F (N)") + (() if imu is None else ("b_x (m/s^2)", "b_y (m/s^2)", "b_z (m/s^2)"))
    return Channel(name=AXES[axis], dt=s * fine.h, A=A, comp=2, qc_fixed=qc, d=d, H=H, R=np.array(R), z=z,
                   x0=x0, P0=P0, out_idx=out_idx, truth=result.wrench_true[:, axis].copy(), states=states)


def _chain(n: int, gain: float, known: Array, fine: FineTruth, readings: Array | None, spec: ImuSpec | None,
           what: str, N: int) -> tuple[Array, int, Array, NDArray[np.int64]]:
    """The chain ``[p, p', w, ...]`` (``n`` states) of a channel: ``p'' = known(t) + gain w``,
    ``w`` a random walk, any states after it constant but for their noise. Returns its system
    matrix ``A`` (n, n), the substeps ``s`` per filter step (the IMU's with ``readings``, else a
    whole sample time), the known input's increments ``d`` per filter step and the filter
    steps ``out_idx`` (N,) of the 100 Hz samples. ``known`` (N, n_sub + 1) at the plant's
    nodes; ``what`` names ``readings`` in the error raised when they come without ``spec``."""
    A = np.zeros((n, n))
    A[0, 1] = 1.0
    A[1, 2] = gain
    B = np.zeros(n)
    B[1] = 1.0
    if readings is not None and spec is None:
        raise ValueError(f"{what} need their spec")
    s = fine.n_sub if readings is None or spec is None else imu_substeps_of(spec, fine)
    d = _with_d0(_step_increments(*_intervals(known), A, B, fine.h, s))
    out_idx = np.arange(N, dtype=np.int64) * (fine.n_sub // s)
    return A, s, d, out_idx


def yaw_channel(result: SimResult, config: RunConfig, fine: FineTruth, gyro_b: Array | None = None,
                spec: ImuSpec | None = None) -> Channel:
    """The ``Mz`` channel (see the module docstring), on the 100 Hz grid; with the gyro's
    readings ``gyro_b`` (L + 1, 3) on the grid of ``spec``, the gyro-aided one at the IMU rate."""
    J = np.asarray(config.vehicle.inertia, dtype=float)
    Ji = np.linalg.inv(J)
    a_M = float(Ji[2, 2])
    var_rate, var_att = simulated_variance(config, "rate")[2], simulated_variance(config, "attitude")[2]
    for name, var in (("rate", var_rate), ("attitude", var_att)):
        if var <= 0:
            raise ConfigError(f"sensors.variance.{name}: the linear reference needs a positive variance")
    N = result.t.shape[0]
    w = fine.x[..., X_W : X_W + 3]  # (N, n_sub + 1, 3)
    gyro = np.cross(w, np.einsum("ab,kjb->kja", J, w))
    m_cross = fine.wrench[..., 3:6].copy()
    m_cross[..., 2] = 0.0  # the human's M_x, M_y (known from the truth); M_z is the state
    torque_known = fine.u_body[:, None, 3:6] - gyro + m_cross
    c = np.einsum("b,kjb->kj", Ji[2], torque_known)  # (N, n_sub + 1) rad/s^2
    n = 3 if gyro_b is None else 4
    A, s, d, out_idx = _chain(n, a_M, c, fine, gyro_b, spec, "yaw_channel: gyro readings", N)
    L1 = d.shape[0]
    # theta_true: the integral of the true omega_z (Hermite: exact for cubics in t).
    wz = w[..., 2]
    wz_dot = c + a_M * fine.wrench[..., 5]
    h = fine.h
    dtheta = 0.5 * h * (wz[:, :-1] + wz[:, 1:]) + h * h / 12.0 * (wz_dot[:, :-1] - wz_dot[:, 1:])
    theta_true = np.concatenate([[0.0], np.cumsum(dtheta[:-1].sum(axis=1))])
    y_slices = measured_set(result.sensor_set).y_slices
    gyro_z = result.y_meas[:, y_slices["rate"]][:, 2]  # the measured body rate about z (rad/s)
    n_att = qt.boxminus(result.y_meas[:, y_slices["attitude"]], result.q_true)  # the run's attitude noise (rad, world)
    n_par = np.einsum("ka,ka->k", fine.R[:, 0, :, 2], n_att)  # along the body z axis
    m = 2 if gyro_b is None else 3
    z = np.full((L1, m), np.nan)
    z[out_idx[1:], 0] = gyro_z[1:]
    z[out_idx[1:], 1] = theta_true[1:] + n_par[1:]
    H = np.zeros((L1, m, n))
    H[:, 0, 1] = 1.0
    H[:, 1, 0] = 1.0
    x0 = np.zeros(n)
    x0[0], x0[1] = theta_true[0] + n_par[0], gyro_z[0]
    P0 = np.zeros((n, n))
    P0[0, 0], P0[1, 1], P0[2, 2] = (initial_variance(config, "q_wb")[2], initial_variance(config, "omega_b")[2],
                                    initial_variance(config, "M_h")[2])
    R = [var_rate, var_att]
    qc = np.zeros((n, n))
    states: tuple[str, ...] = ("theta (rad)", "omega_z (rad/s)", "M_z (N m)")
    if gyro_b is not None:
        assert spec is not None
        z[:, 2] = gyro_b[:, 2]  # NaN at node 0: no sample at t = 0
        H[:, 2, 1] = 1.0
        H[:, 2, 3] = 1.0
        R.append(spec.gyro_noise_rad_s**2)
        qc[3, 3] = spec.gyro_bias_rw_rad_s2**2
        P0[3, 3] = spec.gyro_bias0_rad_s**2
        states += ("b_gz (rad/s)",)
    return Channel(name="Mz", dt=s * fine.h, A=A, comp=2, qc_fixed=qc, d=d, H=H, R=np.array(R), z=z, x0=x0,
                   P0=P0, out_idx=out_idx, truth=result.wrench_true[:, 5].copy(), states=states)


# --- the search over q --------------------------------------------------------------------
def q_grid(lo: float, hi: float, per_decade: int = Q_PER_DECADE) -> Array:
    """Log-spaced grid from ``lo`` to ``hi`` (inclusive), ``per_decade`` points per decade."""
    n = round(per_decade * math.log10(hi / lo)) + 1
    return np.logspace(math.log10(lo), math.log10(hi), n)


def rms_error(est: Array, truth: Array) -> float:
    return float(np.sqrt(np.mean((est - truth) ** 2)))


@dataclass
class ChannelScores:
    """RMSE (unit of the wrench component) of one channel at each ``q`` of the grid."""

    q: Array
    causal: Array
    smoother: Array
    fixed_lag: dict[float, Array] = field(default_factory=dict)


def evaluate(ch: Channel, q: float, lags_s: Sequence[float] = FIXED_LAGS_S) -> tuple[float, float, dict[float, float]]:
    """Causal (Kalman filter), RTS-smoother and fixed-lag RMSE of ``ch`` at intensity ``q``."""
    Phi, Qd = ch.discrete(q)
    x_f, P_f, x_p, P_p = linear.kalman_filter(Phi, Qd, ch.d, ch.x0, ch.P0, ch.H, ch.R, ch.z)
    x_s, C = linear.rts_smoother(Phi, x_f, P_f, x_p, P_p)
    causal = rms_error(x_f[ch.out_idx, ch.comp], ch.truth)
    smooth = rms_error(x_s[ch.out_idx, ch.comp], ch.truth)
    lags = {lag: rms_error(linear.fixed_lag(x_f, x_p, C, round(lag / ch.dt), ch.out_idx, ch.comp), ch.truth)
            for lag in lags_s}
    return causal, smooth, lags


def search(ch: Channel, grid: Array, lags_s: Sequence[float] = FIXED_LAGS_S,
           bar: tqdm | None = None) -> ChannelScores:
    """:func:`evaluate` at every ``q`` of ``grid``."""
    causal, smooth = np.empty(grid.size), np.empty(grid.size)
    lag_rmse = {lag: np.empty(grid.size) for lag in lags_s}
    for i, q in enumerate(grid):
        causal[i], smooth[i], lags = evaluate(ch, float(q), lags_s)
        for lag, v in lags.items():
            lag_rmse[lag][i] = v
        if bar is not None:
            bar.update(1)
    return ChannelScores(q=grid.copy(), causal=causal, smoother=smooth, fixed_lag=lag_rmse)


def edges_reached(sc: ChannelScores) -> tuple[bool, bool]:
    """Whether the best q of any curve of ``sc`` (causal, smoother, each fixed lag) lies at the
    low end of its grid, and whether at the high end."""
    low = high = False
    for curve in (sc.causal, sc.smoother, *sc.fixed_lag.values()):
        i = int(np.argmin(curve))
        low, high = low or i == 0, high or i == sc.q.size - 1
    return low, high


def search_extending(ch: Channel, grid: Array, lags_s: Sequence[float] = FIXED_LAGS_S,
                     bar: tqdm | None = None) -> ChannelScores:
    """:func:`search` on ``grid``, extended past an end while a curve's best q lies there (by
    :data:`GRID_EXTENSION_DECADES`, at most :data:`MAX_GRID_EXTENSIONS` times): the scores on the
    whole grid searched, in increasing q."""
    sc = search(ch, grid, lags_s, bar)
    for _ in range(MAX_GRID_EXTENSIONS):
        low, high = edges_reached(sc)
        if not (low or high):
            break
        factor = 10.0**GRID_EXTENSION_DECADES
        parts = ([q_grid(sc.q[0] / factor, sc.q[0])[:-1]] if low else []) + \
                ([q_grid(sc.q[-1], sc.q[-1] * factor)[1:]] if high else [])
        extra = np.concatenate(parts)
        if bar is not None:
            bar.total += extra.size
            bar.refresh()
        more = search(ch, extra, lags_s, bar)
        order = np.argsort(np.concatenate([sc.q, more.q]), kind="stable")
        sc = ChannelScores(q=np.concatenate([sc.q, more.q])[order],
                           causal=np.concatenate([sc.causal, more.causal])[order],
                           smoother=np.concatenate([sc.smoother, more.smoother])[order],
                           fixed_lag={lag: np.concatenate([sc.fixed_lag[lag], more.fixed_lag[lag]])[order]
                                      for lag in sc.fixed_lag})
    return sc


def best(q: Array, rmse: Array) -> tuple[float, float, bool]:
    """``(lowest RMSE, its q, whether that q is at an end of the grid)``."""
    i = int(np.argmin(rmse))
    return float(rmse[i]), float(q[i]), i in (0, q.size - 1)


# --- the whole study ----------------------------------------------------------------------
@dataclass
class BoundResult:
    """The summary (the JSON layout of :func:`to_json`) and the curves behind the figure."""

    summary: dict[str, Any]
    scores: dict[str, ChannelScores]
    estimator_rmse: dict[str, dict[str, float]]


def estimator_rows(result: SimResult) -> dict[str, dict[str, float]]:
    """Each estimator of the run: its wrench RMSE per axis of :data:`AXES`."""
    ts = result.to_arrays()
    return {name: {a: mx.rmse(ts, name)[a] for a in AXES} for name in result.estimates}


def build_channels(result: SimResult, config: RunConfig, scenario: Scenario, sensors: str,
                   imu: ImuSamples | None = None) -> tuple[dict[str, Channel], ImuSamples | None]:
    """The four channels for ``sensors``; for ``paper+imu`` the IMU readings are ``imu``, by
    default the run's own (:func:`imu_samples`)."""
    check_sensors(sensors)
    fine = fine_truth(result, config, scenario)
    accel = gyro = None
    samples = None
    if sensors == "paper+imu":
        samples = imu if imu is not None else imu_samples(result, config)
        accel, gyro = imu_on_grid(samples, fine)
    spec = samples.spec if samples is not None else None
    channels = {AXES[i]: force_channel(i, result, config, fine, accel, spec) for i in range(3)}
    channels["Mz"] = yaw_channel(result, config, fine, gyro, spec)
    return channels, samples


def check_vehicle(config: RunConfig) -> None:
    """A :class:`ConfigError` when ``config``'s vehicle has drag: the reference's channels model
    a vehicle without it (:func:`specific_force_w`, the force chain)."""
    drag = list(config.vehicle.drag_n_per_m_s)
    if any(d != 0.0 for d in drag):
        raise ConfigError(f"{config.vehicle.name} has drag_n_per_m_s = {drag}; "
                          "the linear reference models a vehicle without drag")


def check_sensors(sensors: str) -> None:
    if sensors not in SENSOR_SETS:
        raise ConfigError(f"--sensors: unknown sensor set {sensors!r} (choose from: {', '.join(SENSOR_SETS)})")


def with_imu(config: RunConfig, rate_hz: float | None = None, accel_noise_m_s2: float | None = None,
             accel_bias_rw_m_s3: float | None = None, accel_bias0_m_s2: float | None = None) -> RunConfig:
    """``config`` with the simulated accelerometer changed where given, and the estimators told
    the same (first principles: they believe the noise the simulator has): the noise is the
    simulated variance and the estimators' ``R`` block, the bias random walk and turn-on bias
    the simulation's and the coupled model's ``q`` and ``sigma0`` of ``accel_bias_b``."""
    from qukf.models.params import SensorNoise
    from qukf.sensors.imu import ACCEL_BIAS

    sensors, est = config.sensors, config.estimator
    imu = sensors.imu
    if rate_hz is not None:
        imu = dataclasses.replace(imu, rate_hz=rate_hz)
    variance = dict(sensors.variance)
    est_sensors = dict(est.sensors)
    q, sigma0 = dict(est.coupled.q), dict(est.coupled.sigma0)
    if accel_noise_m_s2 is not None:
        variance["accelerometer"] = (accel_noise_m_s2**2,) * 3
        old = est_sensors.get("accelerometer", SensorNoise())
        est_sensors["accelerometer"] = dataclasses.replace(old, variance=(accel_noise_m_s2**2,) * 3)
    if accel_bias_rw_m_s3 is not None:
        imu = dataclasses.replace(imu, accel_bias_rw_m_s3=accel_bias_rw_m_s3)
        q[ACCEL_BIAS.name] = (max(accel_bias_rw_m_s3**2, MIN_BIAS_Q),) * 3
    if accel_bias0_m_s2 is not None:
        imu = dataclasses.replace(imu, accel_bias0_m_s2=accel_bias0_m_s2)
        sigma0[ACCEL_BIAS.name] = (max(accel_bias0_m_s2, MIN_BIAS_SIGMA0),) * 3
    coupled = dataclasses.replace(est.coupled, q=q, sigma0=sigma0)
    return dataclasses.replace(config, sensors=dataclasses.replace(sensors, imu=imu, variance=variance),
                               estimator=dataclasses.replace(est, sensors=est_sensors, coupled=coupled))


def run_bound(config: RunConfig, scenario: Scenario, sensors: str = "paper", result: SimResult | None = None,
              imu: ImuSamples | None = None, lags_s: Sequence[float] = FIXED_LAGS_S,
              progress: bool = True) -> BoundResult:
    """The linear reference of every axis for ``sensors`` and each estimator's ratio to it.

    ``result``: a run of ``config`` (its sensor set ``sensors``) and ``scenario`` to use
    (default: simulated here, :data:`DEFAULT_IN_LOOP` in the loop, with the set ``sensors``:
    for ``paper+imu`` the estimators fuse the IMU, and the reference reads its samples);
    ``imu``: other IMU readings for the reference (default: the run's).
    """
    check_sensors(sensors)
    check_vehicle(config)
    config = with_sensors(config, sensors)
    t0 = time.perf_counter()
    if result is None:
        result, _ = run_scenario(config, scenario, in_loop=DEFAULT_IN_LOOP, progress=False)
    channels, samples = build_channels(result, config, scenario, sensors, imu)
    grids = {a: q_grid(*(Q_GRID_TORQUE if a == "Mz" else Q_GRID_FORCE)) for a in AXES}
    scores: dict[str, ChannelScores] = {}
    with tqdm(total=sum(g.size for g in grids.values()), disable=not progress, desc="bound", unit="q") as bar:
        for a in AXES:
            scores[a] = search_extending(channels[a], grids[a], lags_s, bar)
    est = estimator_rows(result)
    summary = summarise(scores, est, channels, sensors, config, result,
                        samples.spec if samples is not None else None)
    summary["wall_s"] = time.perf_counter() - t0
    return BoundResult(summary=summary, scores=scores, estimator_rmse=est)


def _lag_key(lag: float) -> str:
    return f"{lag:g}"


def summarise(scores: Mapping[str, ChannelScores], est: Mapping[str, Mapping[str, float]],
              channels: Mapping[str, Channel], sensors: str, config: RunConfig, result: SimResult,
              spec: ImuSpec | None) -> dict[str, Any]:
    """The JSON summary (layout in :func:`to_json`)."""
    axes: dict[str, Any] = {}
    for a, sc in scores.items():
        ref, q_best, edge = best(sc.q, sc.causal)
        ref_s, q_s, edge_s = best(sc.q, sc.smoother)
        lags = {}
        for lag, curve in sc.fixed_lag.items():
            v, q_l, edge_l = best(sc.q, curve)
            lags[_lag_key(lag)] = {"rmse": v, "best_q": q_l, "best_q_at_edge": edge_l}
        ch = channels[a]
        axes[a] = {
            "unit": AXIS_UNITS[a],
            "reference_causal": ref,
            "reference_smoother": ref_s,
            "best_q": q_best,
            "best_q_smoother": q_s,
            "q_unit": Q_UNITS[a],
            "best_q_at_edge": edge or edge_s,
            "fixed_lag": lags,
            "estimators": {name: {"rmse": r[a], "ratio": r[a] / ref if ref > 0 else float("nan"),
                                  "within_goal": bool(r[a] <= GOAL_RATIO * ref)}
                           for name, r in est.items()},
            "model": {"states": list(ch.states), "filter_dt_s": ch.dt,
                      "measurement_variances": ch.R.tolist()},
            "grid": {"q": sc.q.tolist(), "causal": sc.causal.tolist(), "smoother": sc.smoother.tolist(),
                     "fixed_lag": {_lag_key(lag): v.tolist() for lag, v in sc.fixed_lag.items()}},
        }
    return {
        "sensors": sensors,
        "seed": config.seed,
        "vehicle": config.vehicle.name,
        "version": qukf.__version__,
        "in_loop": result.in_loop,
        "goal_ratio": GOAL_RATIO,
        "estimators_saw_imu": estimators_saw_imu(result),
        "duration_s": float(result.t.shape[0] * config.plant.sample_time_s),
        "sample_time_s": config.plant.sample_time_s,
        "sensor_variances": dataclasses.asdict(config.sensors),
        "imu": None if spec is None else dataclasses.asdict(spec),
        "axes": axes,
        "units": {"rmse": AXIS_UNITS, "q": Q_UNITS, "fixed_lag": "s", "ratio": "-",
                  "imu": {"rate_hz": "Hz", "accel_noise_m_s2": "m/s^2 per sample",
                          "accel_bias_rw_m_s3": "m/s^3/sqrt(Hz)", "accel_bias0_m_s2": "m/s^2",
                          "gyro_noise_rad_s": "rad/s per sample", "gyro_bias_rw_rad_s2": "rad/s^2/sqrt(Hz)",
                          "gyro_bias0_rad_s": "rad/s"}},
    }


def to_json(summary: Mapping[str, Any]) -> str:
    """``{"sensors", "seed", "axes": {"Fx": {"reference_causal", "reference_smoother", "best_q",
    "estimators": {NAME: {"rmse", "ratio", "within_goal"}}, "fixed_lag", "grid", ...}, "Fy",
    "Fz", "Mz"}, "units", ...}``; a non-finite number is ``null``."""
    return json.dumps(jsonable(dict(summary)), indent=2) + "\n"


def write_json(summary: Mapping[str, Any], path: Path) -> Path:
    text = to_json(summary)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, text)


# --- outputs ------------------------------------------------------------------------------
def table_text(summary: Mapping[str, Any]) -> str:
    """The printed table: the reference per axis and each estimator's RMSE and ratio."""
    axes = summary["axes"]
    names = list(next(iter(axes.values()))["estimators"])
    lags = list(next(iter(axes.values()))["fixed_lag"])
    head = (["axis (unit)", "KF causal", "best q", "RTS smoother"] + [f"fixed lag {lag} s" for lag in lags]
            + [f"{n} (ratio)" for n in names])
    lines = [f"Linear reference (true attitude and thrust known), sensors {summary['sensors']}, seed "
             f"{summary['seed']}; ratio = estimator RMSE / KF causal, goal <= {summary['goal_ratio']:g}", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a, v in axes.items():
        row = [f"{a} ({v['unit']})", f"{v['reference_causal']:.4g}", f"{v['best_q']:.3g} {v['q_unit']}",
               f"{v['reference_smoother']:.4g}"]
        row += [f"{v['fixed_lag'][lag]['rmse']:.4g}" for lag in lags]
        for n in names:
            e = v["estimators"][n]
            row.append(f"{e['rmse']:.4g} ({e['ratio']:.2f}{'' if e['within_goal'] else ' *'})")
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"* : above the goal of {summary['goal_ratio']:g} x the causal reference")
    if summary["sensors"] == "paper+imu":
        if not summary["estimators_saw_imu"]:
            lines.append("note: the estimators of this run had no IMU: their ratios to the paper+imu reference "
                         "show what the IMU could give, not the goal")
        lines.append("note: the paper-mode estimators fuse the gyro but not the accelerometer (their velocity model "
                     "has no human force)")
    edges = [a for a, v in axes.items() if v["best_q_at_edge"]]
    if edges:
        lines.append(f"warning: the best q lies at an end of the grid for {', '.join(edges)}, even after "
                     f"extending it {MAX_GRID_EXTENSIONS} times by {GRID_EXTENSION_DECADES} decades")
    return "\n".join(lines)


def plot_bound(result: BoundResult, path: Path) -> Path:
    """For each axis: the filter's and the smoothers' RMSE against ``q``, each estimator's RMSE
    as a horizontal line (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary
    fig, axs = plt.subplots(2, 2, figsize=(11, 8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, a in zip(axs.flat, AXES, strict=True):
        sc = result.scores[a]
        v = s["axes"][a]
        ax.loglog(sc.q, sc.causal, "o-", ms=3, color="tab:blue", label="Kalman filter (causal)")
        ax.loglog(sc.q, sc.smoother, "s-", ms=3, color="tab:green", label="RTS smoother")
        for i, (lag, curve) in enumerate(sc.fixed_lag.items()):
            ax.loglog(sc.q, curve, "-", lw=0.8, color=str(0.25 + 0.2 * i), label=f"fixed lag {lag:g} s")
        ax.plot([v["best_q"]], [v["reference_causal"]], "*", ms=12, color="tab:blue")
        ax.plot([v["best_q_smoother"]], [v["reference_smoother"]], "*", ms=12, color="tab:green")
        ax.axhline(GOAL_RATIO * v["reference_causal"], color="tab:blue", ls=":", lw=1,
                   label=f"goal: {GOAL_RATIO:g} x causal")
        for i, (name, e) in enumerate(v["estimators"].items()):
            ax.axhline(e["rmse"], ls="--", lw=1.2, color=colours[(i + 3) % len(colours)],
                       label=f"{name}: {e['rmse']:.3g} ({e['ratio']:.2f}x)")
        ax.set_xlabel(f"wrench random-walk intensity q ({v['q_unit']})")
        ax.set_ylabel(f"RMSE of {a} ({v['unit']})")
        ax.set_title(f"{a}: causal {v['reference_causal']:.3g} {v['unit']}, smoother "
                     f"{v['reference_smoother']:.3g} {v['unit']}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, loc="best")
    fig.suptitle(f"Linear reference, sensors {s['sensors']}, seed {s['seed']} (true attitude and thrust known)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic_with(path, lambda p: fig.savefig(p, dpi=DPI))
    plt.close(fig)
    return path


def output_stem(sensors: str) -> str:
    """``bound-paper``, ``bound-paper+imu``: the default name of the outputs."""
    return f"bound-{sensors}"
