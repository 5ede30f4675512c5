"""Statistical consistency of the estimators: NEES and NIS over Monte Carlo runs.

The truth is simulated once: the default human-guidance scenario flown with the true state in
the loop (:class:`~qukf.sim.loop.TruthEstimator`), so every run follows the same trajectory.
Each of ``N`` runs then draws fresh sensor noise from its own seeded generator,
``numpy.random.default_rng([seed, run])``, measures the recorded truth with it
(attitude, position, rate, and the input rebuilt from the rotor speeds, exactly as the closed
loop does with that generator) and runs one estimator on that stream. As the test requires
(Bar-Shalom et al., §5.4.2), the initial estimate is drawn from the filter's own prior,
``x_true(0) ⊕ e`` with ``e ~ N(0, P0)`` (the same generator, after the sensor noise): its
``P0`` is then the covariance of its initial error.

Per time step ``k >= 1`` and run ``i`` (Bar-Shalom, Li, Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, §5.4):

* NEES of the full error state, ``e = x_true ⊖ x_hat`` (18,) through the model's ⊖, with
  ``P`` (18, 18); in the paper mode the true ``Upsilon`` is ``tau_true - delta [v, omega]``
  (eq. (32));
* NEES of the wrench, ``e_w = tau_true - tau_hat`` (6,) with ``W P W^T`` (the estimator's
  ``wrench_cov``; in the coupled mode exactly the wrench block of ``P``);
* NIS of the innovation ``nu`` (9,) with its covariance ``S``.

Each is averaged over the runs; a consistent filter keeps the run average of a ``dof``-
dimensional statistic inside the two-sided 95 % bounds ``chi2.ppf([0.025, 0.975], N dof) / N``.
The result is the fraction of time steps inside, per statistic.

**The positive control** (``truth="model"``, ``qukf consistency --truth model``): the truth is
drawn from the estimator's own stochastic model instead of the scenario, so that a consistent
filter must pass. Each run (its own ``default_rng([seed, run])``) draws

* the dynamics through the model's own compiled step (:func:`qukf.dispatch.process`, what the
  filter predicts with) and its process noise exactly as the filter discretises it,
  ``Q_k = diag(q_density dt)`` (:class:`~qukf.estimators.estimator.Estimator`), added on the
  manifold: ``x_k = f(x_{k-1}, u_{k-1}) ⊕ w_k``, ``w_k ~ N(0, Q_k)`` (a left rotation vector on
  the attitude); in the coupled model the wrench is then a random walk with its ``Q``, in the
  paper model ``Upsilon`` follows eq. (35) plus its ``Q``;
* the measurements through the filter's own sensor model (:func:`qukf.dispatch.measure`) and
  its ``R``: ``y_k = h(x_k, u_{k-1}) ⊕ v_k``, ``v_k ~ N(0, R)``;
* the initial estimate from the filter's prior, as for the scenario truth.

The truth starts in a hover at rest at ``r0_m``, level, with a zero wrench. Its input ``u`` is
a **hover-hold** law computed from the measurements alone (:func:`hover_hold_into`): the
weight carried, a stiff PD on the measured attitude and rate for the torque and a soft PD on the
measured position (and an alpha-beta tracker's velocity) for the force. Held open loop, the
hover input lets the model's torque random walk spin the vehicle up to tens of rad/s within
20 s (the explicit step of the rotation then diverges), and no recorded input can answer the
random walks of a fresh draw. Because ``u_k`` is a function of ``y_0 .. y_k``, the data the
filter conditions on, the filter's model of the truth stays exact: the truth is drawn from it.
The draws are, in this order: the process noise (N, n), the measurement noise (N, my), then the
initial error.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from qukf import quaternion as qt
from qukf._chi2 import chi2_quantile
from qukf._io import write_atomic, write_atomic_with
from qukf._jit import jit, jit_inline
from qukf.configio import ConfigError
from qukf.dispatch import argument, measure, process
from qukf.estimators import ESTIMATOR_NAMES, Estimator, make_estimator
from qukf.estimators.over_stream import run_over_stream
from qukf.filters.manifold import state_boxplus
from qukf.layout import PHYSICAL, StateLayout
from qukf.models.params import TUNINGS, EstimatorConfig, Tuning
from qukf.quaternion._kernels import boxminus4, unrotate3
from qukf.runs.run import RunConfig, model_params
from qukf.sim.allocation import N_WRENCH, allocation_arrays
from qukf.sim.loop import SimResult, TruthEstimator, simulate
from qukf.sim.scenario import Scenario, default_scenario
from qukf.sim.sensors import draw_noise, measure_into, measured_input_into, simulated_set

Array = NDArray[np.float64]

DEFAULT_RUNS = 50
DEFAULT_SEED = 0
DEFAULT_ESTIMATOR = "qukf-coupled"
CONSISTENCY_ESTIMATORS = ESTIMATOR_NAMES
# Where the truth comes from: the scenario flown by the plant, or the estimator's own model.
TRUTHS = ("scenario", "model")
DEFAULT_TRUTH = "scenario"
CONFIDENCE = 0.95
# The statistics: the NEES of the full error state, of the wrench (6 dof) and the NIS; their
# degrees of freedom depend on the model and the sensor set (statistics_dof).
STATISTIC_NAMES = ("nees_full", "nees_wrench", "nis")
WRENCH_DOF = 6
DPI = 110


def statistics_dof(est: Estimator) -> dict[str, int]:
    """The degrees of freedom of each statistic for the estimator ``est``."""
    return {"nees_full": est.model.layout.n, "nees_wrench": WRENCH_DOF, "nis": est.sensors.my}


def blocks_of(layout: StateLayout) -> dict[str, slice]:
    """The error-state slice of each block of ``layout``, for the diagnostic NEES per block; in
    the paper model the wrench blocks are Upsilon's halves."""
    return {b.name: layout.error_slice(b.name) for b in layout}


# --- the truth and the measurement streams ------------------------------------------------
def simulate_truth(config: RunConfig, scenario: Scenario) -> SimResult:
    """The scenario flown once with the true state in the loop (no estimator beside it)."""
    return simulate(config, scenario, TruthEstimator(config), (), progress=False)


def true_physical_states(truth: SimResult) -> Array:
    """The physical states (N, 19) of every step of ``truth`` (:data:`qukf.layout.PHYSICAL`)."""
    return np.concatenate([truth.q_true, truth.r_true, truth.v_true, truth.omega_true, truth.wrench_true],
                          axis=1)


@jit
def measure_stream(x_true: Array, f_rotor: Array, noise: Array, s_arr: Array, rotor_noise: int, k_t: float,
                   mix: Array, config: Array, ys: Array, us: Array) -> None:
    """Measurements ``ys`` (N, ny) by the sensor set ``s_arr`` (its record) of the physical
    truth ``x_true`` (N, 19) and estimator inputs ``us`` (N, 6) rebuilt from the measured speeds
    of the rotor thrusts ``f_rotor`` (N, n), with the noise rows ``noise`` (N, ·) of
    :func:`qukf.sim.sensors.draw_noise` (exactly what the closed loop does)."""
    for k in range(x_true.shape[0]):
        measure_into(x_true[k], noise[k], s_arr, ys[k])
        measured_input_into(f_rotor[k], noise[k], rotor_noise, k_t, mix, config, us[k])


def draw_stream(truth: SimResult, config: RunConfig, rng: np.random.Generator) -> tuple[Array, Array]:
    """One run's measurements ``y`` (N, ny) and inputs ``u`` (N, 6) of ``truth``, noise from ``rng``."""
    n = truth.t.shape[0]
    alloc = allocation_arrays(config.vehicle, config.plant)
    sensors = simulated_set(config.sensors)
    noise = draw_noise(rng, n, config.sensors, alloc.n_rotors)
    ys, us = np.empty((n, sensors.ny)), np.empty((n, N_WRENCH))
    x_true = true_physical_states(truth)
    measure_stream(x_true, truth.rotor_thrust, noise, argument(sensors.record), sensors.noise_dim, alloc.k_t, alloc.mix,
                   alloc.config, ys, us)
    return ys, us


# --- the model truth (the positive control) ---------------------------------------------------
# The hover-hold law of the model truth (see hover_hold_into): natural frequencies (rad/s) and
# damping of the attitude and position loops, and the gains of the alpha-beta tracker that
# gives it a velocity from the measured positions. The attitude loop is stiff because the
# model's torque is a random walk on a small inertia (0.061 kg m^2 in pitch for the transport):
# 10 rad/s holds a 0.25 N m torque within 0.04 rad.
HOLD_ATTITUDE_RAD_S = 10.0
HOLD_POSITION_RAD_S = 1.0
HOLD_DAMPING = 1.0
TRACKER_ALPHA = 0.1
TRACKER_BETA = 0.005
# (attitude, position, rate) sensor names the hover-hold law reads.
HOLD_SENSORS = ("attitude", "position", "rate")


@jit
def hover_hold_into(y: np.ndarray, offsets: np.ndarray, r0: np.ndarray, p: Any, dt: float, gains: np.ndarray,
                    tracker: np.ndarray, out: np.ndarray) -> None:
    """The hover-hold input ``out = [F_b, M_b]`` (6,) after the measurement ``y``: a function of
    the measurements alone, so the filter, which conditions on them, keeps its model exact.

    ``offsets`` (3,): where ``y`` holds the attitude (4), the position (3, m, world) and the rate
    (3, rad/s, body); ``r0`` (3,) the point held (m); ``p`` the model's record (``mass_kg``,
    ``gravity_m_s2``, ``J_kg_m2``); ``gains`` ``[w_att, w_pos, zeta, alpha, beta]``; ``tracker`` (6,)
    the alpha-beta tracker's position and velocity (world), advanced here. The law: a world
    force ``m (g e_z - w_pos^2 (r - r0) - 2 zeta w_pos v)`` (``r, v`` the tracker's) into the body
    by the measured attitude, and a torque ``J (-w_att^2 phi - 2 zeta w_att omega) + omega x J omega``
    with ``phi`` the measured attitude's rotation vector from level (body frame) and ``omega``
    the measured rate.
    """
    ia, ip, iw = offsets[0], offsets[1], offsets[2]
    w_att, w_pos, zeta, alpha, beta = gains[0], gains[1], gains[2], gains[3], gains[4]
    q = y[ia : ia + 4]
    for i in range(3):  # the tracker: predict, then correct with the measured position
        tracker[i] += dt * tracker[3 + i]
        e = y[ip + i] - tracker[i]
        tracker[i] += alpha * e
        tracker[3 + i] += beta / dt * e
    m, g = p.mass_kg, p.gravity_m_s2
    fx = m * (-w_pos * w_pos * (tracker[0] - r0[0]) - 2.0 * zeta * w_pos * tracker[3])
    fy = m * (-w_pos * w_pos * (tracker[1] - r0[1]) - 2.0 * zeta * w_pos * tracker[4])
    fz = m * (g - w_pos * w_pos * (tracker[2] - r0[2]) - 2.0 * zeta * w_pos * tracker[5])
    out[0], out[1], out[2] = unrotate3(q, fx, fy, fz)
    px, py, pz = boxminus4(q[0], q[1], q[2], q[3], 1.0, 0.0, 0.0, 0.0)  # world frame
    px, py, pz = unrotate3(q, px, py, pz)  # body frame
    wx, wy, wz = y[iw], y[iw + 1], y[iw + 2]
    J = p.J_kg_m2
    ax = -w_att * w_att * px - 2.0 * zeta * w_att * wx
    ay = -w_att * w_att * py - 2.0 * zeta * w_att * wy
    az = -w_att * w_att * pz - 2.0 * zeta * w_att * wz
    hx = J[0, 0] * wx + J[0, 1] * wy + J[0, 2] * wz
    hy = J[1, 0] * wx + J[1, 1] * wy + J[1, 2] * wz
    hz = J[2, 0] * wx + J[2, 1] * wy + J[2, 2] * wz
    out[3] = J[0, 0] * ax + J[0, 1] * ay + J[0, 2] * az + (wy * hz - wz * hy)
    out[4] = J[1, 0] * ax + J[1, 1] * ay + J[1, 2] * az + (wz * hx - wx * hz)
    out[5] = J[2, 0] * ax + J[2, 1] * ay + J[2, 2] * az + (wx * hy - wy * hx)


@jit_inline
def _lower_matvec_into(L: np.ndarray, z: np.ndarray, out: np.ndarray) -> None:
    """``out = L z`` for a lower-triangular ``L`` (n, n): a draw of ``N(0, L L^T)`` from the
    standard normal ``z`` (n,)."""
    for i in range(L.shape[0]):
        acc = 0.0
        for j in range(i + 1):
            acc += L[i, j] * z[j]
        out[i] = acc


class TruthModel(NamedTuple):
    """The model a truth is drawn from: its parameter record of the step and the sensor set's
    record (:mod:`qukf.dispatch`), and the leading quaternion blocks of the state and of the
    measurement."""

    p_arr: np.ndarray
    s_arr: np.ndarray
    nq: int
    nqy: int


class TruthNoise(NamedTuple):
    """A truth's noise: lower factors ``Lq`` (n, n), ``Lr`` (my, my) of the process and the
    measurement noise covariances, and standard normal draws ``w`` (N, n), ``v`` (N, my)
    (``w[0]`` unused)."""

    Lq: np.ndarray
    Lr: np.ndarray
    w: np.ndarray
    v: np.ndarray


class HoverHold(NamedTuple):
    """The hover-hold input's constants (:func:`hover_hold_into`)."""

    offsets: np.ndarray  # (3,) int64: where y holds the attitude, the position and the rate
    r0: np.ndarray  # (3,) m, world: the point held
    gains: np.ndarray  # [w_att (rad/s), w_pos (rad/s), zeta, alpha, beta]


class TruthRecords(NamedTuple):
    """A drawn truth: the model states ``xs`` (N, nx), measurements ``ys`` (N, ny) and inputs
    ``us`` (N, 6) (``us[N-1]`` unused)."""

    xs: np.ndarray
    ys: np.ndarray
    us: np.ndarray


@jit
def model_truth_into(x0: np.ndarray, model: TruthModel, noise: TruthNoise, hold: HoverHold,
                     out: TruthRecords) -> None:
    """A truth drawn from a model (see the module docstring), with the hover-hold input.

    ``xs[0] = x0`` (nx,); for each step ``k``: ``ys[k] = h(xs[k], u) ⊕ Lr v[k]`` with ``u`` the
    input over the last interval (``us[k-1]``; the hover input at ``k = 0``), then
    ``us[k] = hover_hold(ys[0..k])`` (:func:`hover_hold_into`) and
    ``xs[k+1] = f(xs[k], us[k]) ⊕ Lq w[k+1]``.
    """
    xs, ys, us = out
    Lq, Lr, w, v = noise
    nq, nqy = model.nq, model.nqy
    r0 = hold.r0
    N, nx = xs.shape
    n, my = Lq.shape[0], Lr.shape[0]
    p, s = model.p_arr[0], model.s_arr[0]
    dt = p.dt_s
    f_x, dx, h_y, dy = np.empty(nx), np.empty(n), np.empty(ys.shape[1]), np.empty(my)
    tracker = np.zeros(6)
    for i in range(3):
        tracker[i] = r0[i]
    u = np.zeros(6)
    u[2] = p.mass_kg * p.gravity_m_s2
    xs[0] = x0
    for k in range(N):
        if k > 0:
            process(xs[k - 1], us[k - 1], p, f_x)
            _lower_matvec_into(Lq, w[k], dx)
            state_boxplus(f_x, dx, nq, xs[k])
            u = us[k - 1]
        measure(xs[k], u, p, s, h_y)
        _lower_matvec_into(Lr, v[k], dy)
        state_boxplus(h_y, dy, nqy, ys[k])
        hover_hold_into(ys[k], hold.offsets, r0, p, dt, hold.gains, tracker, us[k])


def hover_state(config: RunConfig) -> Array:
    """The physical state (19,) of a hover at rest, level, at ``config.r0_m``, untouched."""
    x = np.zeros(PHYSICAL.nx)
    x[PHYSICAL.slice("q_wb")] = (1.0, 0.0, 0.0, 0.0)
    x[PHYSICAL.slice("r_w")] = config.r0_m
    return x


def draw_model_truth(probe: Estimator, x0_model: Array, r0: Array, n_steps: int,
                     rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """One run's truth from the model of the estimator ``probe`` (its step, ``Q`` and sensors,
    at its fixed step ``T``), held in a hover at ``r0`` (3,) m by the hover-hold input:
    ``(x_model (N, nx), y (N, ny), u (N, 6))`` for ``N = n_steps``, with the noise from ``rng``
    (the process noise (N, n), then the measurement noise (N, my))."""
    layout, sensors = probe.model.layout, probe.sensors
    missing = [n for n in HOLD_SENSORS if n not in sensors.names]
    if missing:
        raise ConfigError(f"truth: the model truth's hover-hold input reads the {', '.join(HOLD_SENSORS)} "
                          f"sensors; the set has no {missing[0]}")
    offsets = np.array([sensors.y_slices[n].start for n in HOLD_SENSORS], dtype=np.int64)
    dt = float(probe.params[0]["dt_s"])
    Lq = np.diag(np.sqrt(probe.q_density * dt))  # Q_k = diag(q_density dt), as the filter's
    Lr = np.linalg.cholesky(sensors.R)
    w = rng.standard_normal((n_steps, layout.n))
    v = rng.standard_normal((n_steps, sensors.my))
    xs, ys, us = np.empty((n_steps, layout.nx)), np.empty((n_steps, sensors.ny)), np.empty((n_steps, N_WRENCH))
    gains = np.array([HOLD_ATTITUDE_RAD_S, HOLD_POSITION_RAD_S, HOLD_DAMPING, TRACKER_ALPHA, TRACKER_BETA])
    model_truth_into(np.asarray(x0_model, dtype=np.float64),
                     TruthModel(argument(probe.params), argument(sensors.record), layout.nq, sensors.nqy),
                     TruthNoise(Lq, Lr, w, v), HoverHold(offsets, np.asarray(r0, dtype=np.float64), gains),
                     TruthRecords(xs, ys, us))
    return xs, ys, us


# --- one run's statistics -----------------------------------------------------------------
def error_states(x_true: Array, x_hat: Array, layout: StateLayout) -> Array:
    """``x_true ⊖ x_hat`` (N, n) of model states (N, nx) of ``layout``: rotation vectors for the
    quaternion blocks, differences for the rest."""
    parts = []
    for b in layout:
        sl = layout.slice(b.name)
        parts.append(qt.boxminus(x_true[:, sl], x_hat[:, sl]) if b.kind == "quaternion"
                     else x_true[:, sl] - x_hat[:, sl])
    return np.concatenate(parts, axis=1)


def normalised_squares(e: Array, P: Array) -> Array:
    """``e_k^T P_k^-1 e_k`` (N,) for ``e`` (N, d) and ``P`` (N, d, d)."""
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])


@dataclass
class RunStatistics:
    """NEES and NIS of one run, (N,) each (NaN at k = 0, before the first update), the NEES of
    each block of the error state (:func:`blocks_of`), and the estimator's health counters at
    the end."""

    nees_full: Array
    nees_wrench: Array
    nis: Array
    blocks: dict[str, Array]
    health: dict[str, Any]


def initial_estimate(probe: Estimator, x_true_model: Array, rng: np.random.Generator) -> Array:
    """A physical initial estimate (19,) drawn around the true model state: ``x ⊕ e``,
    ``e ~ N(0, P0)`` with ``P0`` the covariance of the estimator ``probe`` as built, so that the
    filter's ``P0`` is the initial error's covariance."""
    layout = probe.model.layout
    P0 = probe.P
    e = np.linalg.cholesky(P0) @ rng.standard_normal(layout.n)
    x = x_true_model.copy()
    for b in layout:
        sl, es = layout.slice(b.name), layout.error_slice(b.name)
        x[sl] = qt.boxplus(x_true_model[sl], e[es]) if b.kind == "quaternion" else x_true_model[sl] + e[es]
    return probe.model.physical_state(x, probe.params)


def run_estimator(name: str, config: RunConfig, x0: Array, x_true_model: Array, ys: Array,
                  us: Array) -> RunStatistics:
    """Run ``name`` from the physical initial state ``x0`` (19,) on one stream and score it.

    ``x_true_model`` (N, nx) true states in the estimator's model layout, ``ys`` (N, ny),
    ``us`` (N, 6): ``us[k - 1]`` acts over step k.
    """
    n = ys.shape[0]
    est = make_estimator(name, model_params(config), config.estimator, x0, sensors=config.sensors.set)
    layout = est.model.layout
    my = est.sensors.my
    xs, Ps = np.empty((n, layout.nx)), np.empty((n, layout.n, layout.n))
    nus, Ss = np.full((n, my), np.nan), np.full((n, my, my), np.nan)
    Ss[0] = np.eye(my)
    xs[0], Ps[0] = est.x, est.P

    def record(k: int) -> None:
        xs[k], Ps[k] = est.x, est.P
        nu, S = est.innovation, est.S
        if nu is not None and S is not None:
            nus[k], Ss[k] = nu, S

    run_over_stream(est, us, ys, record, fused=True, catch=False)
    W = est.model.wrench_jacobian(est.params)
    e = error_states(x_true_model, xs, layout)
    e_w = e @ W.T
    P_w = np.einsum("ij,kjl,ml->kim", W, Ps, W)
    full, wr, nis = normalised_squares(e, Ps), normalised_squares(e_w, P_w), normalised_squares(nus, Ss)
    blocks = {b: normalised_squares(e[:, s], Ps[:, s, s]) for b, s in blocks_of(layout).items()}
    for a in (full, wr, nis, *blocks.values()):
        a[0] = np.nan
    return RunStatistics(full, wr, nis, blocks, est.health)


def model_truth(x_phys: Array, probe: Estimator) -> Array:
    """True states (N, nx) in the model layout of ``probe`` (paper model: ``Upsilon``)."""
    rec = probe.params
    return np.array([probe.model.from_physical(x, rec) for x in x_phys])


# --- bounds and summary --------------------------------------------------------------------
def chi2_bounds(runs: int, dof: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Two-sided bounds of the run average of ``runs`` chi-square(``dof``) statistics."""
    a = 0.5 * (1.0 - confidence)
    return chi2_quantile(a, runs * dof) / runs, chi2_quantile(1.0 - a, runs * dof) / runs


def fraction_inside(mean: Array, bounds: tuple[float, float]) -> float:
    """Fraction of the finite entries of ``mean`` (steps) within ``bounds``."""
    m = mean[np.isfinite(mean)]
    return float(np.mean((m >= bounds[0]) & (m <= bounds[1])))


def ramp_steps(wrench_true: Array) -> NDArray[np.bool_]:
    """(N,) True at the steps where the true wrench (N, 6) is changing (the scenario's ramps)."""
    changing = np.zeros(wrench_true.shape[0], dtype=np.bool_)
    changing[1:] = np.any(np.diff(wrench_true, axis=0) != 0.0, axis=1)
    return changing


def block_means(blocks: dict[str, Array], ramps: NDArray[np.bool_]) -> dict[str, dict[str, float]]:
    """Time means of the run-averaged block NEES (3 dof each): over all steps, the steady ones
    and the ramps."""
    out = {}
    for b, m in blocks.items():
        ok = np.isfinite(m)
        out[b] = {"all": float(np.mean(m[ok])), "steady": float(np.mean(m[ok & ~ramps])),
                  "ramps": float(np.mean(m[ok & ramps])) if np.any(ok & ramps) else float("nan")}
    return out


@dataclass
class ConsistencyResult:
    """Run-averaged NEES/NIS (N,) per statistic, the time axis, the ramp steps, bounds and the
    summary."""

    t: Array
    means: dict[str, Array]
    bounds: dict[str, tuple[float, float]]
    ramps: NDArray[np.bool_]
    summary: dict[str, Any]


def with_tuning(config: RunConfig, tuning: Tuning) -> RunConfig:
    """``config`` with its estimator tuning replaced by the named one (:data:`TUNINGS`)."""
    return dataclasses.replace(config, estimator=EstimatorConfig.tuned(tuning, config.estimator))


def sum_health(healths: list[dict[str, Any]]) -> dict[str, Any]:
    """The health counters of the runs added up (nested dicts of ints)."""
    def add(a: Any, b: Any) -> Any:
        return {k: add(a[k], b[k]) for k in a} if isinstance(a, dict) else a + b

    out = healths[0]
    for h in healths[1:]:
        out = add(out, h)
    return out


def run_consistency(runs: int = DEFAULT_RUNS, estimator: str = DEFAULT_ESTIMATOR, seed: int = DEFAULT_SEED,
                    tuning: Tuning = "paper", config: RunConfig | None = None,
                    scenario: Scenario | None = None, progress: bool = True,
                    truth: str = DEFAULT_TRUTH) -> ConsistencyResult:
    """NEES/NIS of ``estimator`` over ``runs`` Monte Carlo runs (see the module docstring):
    ``truth="scenario"`` flies the scenario, ``"model"`` draws the truth from the estimator's
    own model (the positive control)."""
    if estimator not in CONSISTENCY_ESTIMATORS:
        raise ConfigError(f"estimator: must be one of {list(CONSISTENCY_ESTIMATORS)}, got {estimator!r}")
    if runs < 1:
        raise ConfigError(f"runs: must be >= 1, got {runs}")
    if seed < 0:
        raise ConfigError(f"seed: must be >= 0, got {seed}")
    if tuning not in TUNINGS:
        raise ConfigError(f"tuning: must be one of {list(TUNINGS)}, got {tuning!r}")
    if truth not in TRUTHS:
        raise ConfigError(f"truth: must be one of {list(TRUTHS)}, got {truth!r}")
    t0 = time.perf_counter()
    cfg = with_tuning(config if config is not None else RunConfig(), tuning)
    scenario_truth: SimResult | None = None
    if truth == "scenario":
        scenario_truth = simulate_truth(cfg, scenario if scenario is not None else default_scenario(cfg.vehicle))
        t = scenario_truth.t
        x_phys0 = true_physical_states(scenario_truth)
    else:
        t = np.arange(cfg.n_steps) * cfg.plant.sample_time_s
        x_phys0 = hover_state(cfg)[None, :]
    probe = make_estimator(estimator, model_params(cfg), cfg.estimator, x_phys0[0], sensors=cfg.sensors.set)
    x_model = model_truth(x_phys0, probe)
    x0_model = x_model[0].copy()
    dof = statistics_dof(probe)
    blocks = blocks_of(probe.model.layout)
    sums = {k: np.zeros(t.shape[0]) for k in (*dof, *blocks)}
    healths = []
    for i in tqdm(range(runs), disable=not progress, desc="consistency", unit="run"):
        rng = np.random.default_rng([seed, i])
        if scenario_truth is not None:
            ys, us = draw_stream(scenario_truth, cfg, rng)
        else:
            x_model, ys, us = draw_model_truth(probe, x0_model, np.asarray(cfg.r0_m), t.shape[0], rng)
        x0 = initial_estimate(probe, x_model[0], rng)
        r = run_estimator(estimator, cfg, x0, x_model, ys, us)
        for k in dof:
            sums[k] += getattr(r, k)
        for b in blocks:
            sums[b] += r.blocks[b]
        healths.append(r.health)
    means = {k: sums[k] / runs for k in dof}
    bounds = {k: chi2_bounds(runs, d) for k, d in dof.items()}
    ramps = (ramp_steps(scenario_truth.wrench_true) if scenario_truth is not None
             else np.zeros(t.shape[0], dtype=np.bool_))
    summary: dict[str, Any] = {
        "runs": runs,
        "estimator": estimator,
        "tuning": tuning,
        "seed": seed,
        "truth": truth,
        **({"input": "hover-hold (from the measurements)"} if truth == "model" else {}),
        **{f"{k}_frac_inside": fraction_inside(means[k], bounds[k]) for k in dof},
        "bounds": {k: {"dof": dof[k], "lower": lo, "upper": hi, "confidence": CONFIDENCE}
                   for k, (lo, hi) in bounds.items()},
        "mean": {k: float(np.nanmean(means[k])) for k in dof},
        "median": {k: float(np.nanmedian(means[k])) for k in dof},
        "steps": int(np.sum(np.isfinite(means["nis"]))),
        "ramp_steps": int(np.sum(ramps[1:])),
        "nees_block_mean": block_means({b: sums[b] / runs for b in blocks}, ramps),
        "vehicle": cfg.vehicle.name,
        "duration_s": float(t[-1] + cfg.plant.sample_time_s),
        "noise": {"q": dict(zip([b.name for b in probe.model.layout], _per_block(probe.model.layout,
                                                                                 probe.q_density))),
                  "sigma0": dict(zip([b.name for b in probe.model.layout], _per_block(probe.model.layout,
                                                                                      np.sqrt(np.diag(probe.P))))),
                  "r": {n: np.diag(probe.sensors.R)[probe.sensors.residual_slices[n]].tolist()
                        for n in probe.sensors.names}},
        "health": sum_health(healths),
        "wall_s": time.perf_counter() - t0,
    }
    return ConsistencyResult(t, means, bounds, ramps, summary)


# --- outputs -------------------------------------------------------------------------------
LABELS = {"nees_full": "NEES, full state", "nees_wrench": "NEES, wrench", "nis": "NIS, measurement"}


def _per_block(layout: StateLayout, diag: Array) -> list[list[float]]:
    """A diagonal (n,) of the error state split into its blocks' lists."""
    return [diag[layout.error_slice(b.name)].tolist() for b in layout]


def _label(summary: Mapping[str, Any], k: str) -> str:
    return f"{LABELS[k]} ({summary['bounds'][k]['dof']} dof)"


def plot_consistency(result: ConsistencyResult, path: Path) -> Path:
    """The run-averaged NEES/NIS over time with the 95 % bounds shaded (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary
    fig, axes = plt.subplots(len(STATISTIC_NAMES), 1, figsize=(9, 8), sharex=True)
    edges = np.flatnonzero(np.diff(np.r_[0, result.ramps.astype(np.int8), 0]))
    for ax, k in zip(axes, STATISTIC_NAMES, strict=True):
        lo, hi = result.bounds[k]
        for j, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
            ax.axvspan(result.t[a], result.t[b - 1], color="0.85", lw=0, label="wrench ramps" if j == 0 else None)
        ax.axhspan(lo, hi, color="tab:green", alpha=0.25, label=f"{100 * CONFIDENCE:.0f} % bounds")
        ax.axhline(s["bounds"][k]["dof"], color="tab:green", lw=0.8)
        ax.plot(result.t, result.means[k], color="tab:blue", lw=0.7, label=f"mean over {s['runs']} runs")
        ax.set_yscale("log")
        ax.set_ylabel(f"{k.split('_')[0].upper()} (-)")
        ax.set_title(f"{_label(s, k)}: {100 * s[f'{k}_frac_inside']:.1f} % of steps inside", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    truth = "truth from its own model" if s.get("truth") == "model" else "truth: the scenario"
    fig.suptitle(f"{s['estimator']}, {s['tuning']} tuning, {truth}, {s['runs']} runs, seed {s['seed']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=DPI))
    plt.close(fig)
    return path


def summary_text(summary: Mapping[str, Any]) -> str:
    """A few lines for the terminal."""
    truth = ", truth drawn from its own model" if summary.get("truth") == "model" else ""
    lines = [f"consistency of {summary['estimator']} ({summary['tuning']} tuning{truth}), {summary['runs']} runs, "
             f"seed {summary['seed']}, {summary['steps']} steps each:"]
    for k in STATISTIC_NAMES:
        b = summary["bounds"][k]
        lines.append(f"  {_label(summary, k):<28} mean {summary['mean'][k]:9.3g} (dof {b['dof']}), 95 % bounds "
                     f"[{b['lower']:.3g}, {b['upper']:.3g}]: {100 * summary[f'{k}_frac_inside']:5.1f} % "
                     "of steps inside")
    lines.append(f"  wall time {summary['wall_s']:.1f} s")
    return "\n".join(lines)


def write_json(summary: Mapping[str, Any], path: Path) -> Path:
    """The summary as JSON: ``{"runs", "nees_full_frac_inside", "nees_wrench_frac_inside",
    "nis_frac_inside", "bounds": {statistic: {"dof", "lower", "upper", "confidence"}}, ...}``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, json.dumps(summary, indent=2) + "\n")


def output_stem(estimator: str, tuning: str, truth: str = DEFAULT_TRUTH) -> str:
    """``consistency-qukf-coupled-paper`` (``-model`` appended for the model truth): the default
    name of the outputs."""
    return f"consistency-{estimator}-{tuning}" + ("" if truth == DEFAULT_TRUTH else f"-{truth}")
