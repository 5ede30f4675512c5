"""Where the QUKF beats the EKF: ``qukf study regimes --runs N [--seed S] --out DIR``.

Both filters run in the coupled mode (``qukf-coupled``, ``ekf-coupled``) with the default
tuning and fault handling, on the same measurement stream and from the same initial estimate
in every run, so that their errors can be compared run by run: for each regime and error
metric the study reports the mean over the runs of the **paired difference QUKF - EKF**
(negative: the QUKF is better) with its 95 % percentile-bootstrap interval
(:func:`~qukf.studies.common.mean_ci_json`, seeded), and names the (regime,
metric) pairs whose interval excludes zero. Nothing is tuned per regime.

**Truths.** ``guidance``: the default human-guidance scenario flown once with the
true state in the loop (:func:`qukf.evaluation.consistency.simulate_truth`), the same for
every run; each run measures it afresh (:func:`~qukf.evaluation.consistency.draw_stream`).
``fast``: a prescribed manoeuvre (no estimator in the loop): the body, under gravity and the
scenario's human wrench, tracks a designed attitude whose roll, pitch and yaw each swing by
30 deg fast enough that the body rates swing by about ``Omega`` (:func:`fast_truth`;
frequencies and phases drawn per run), the thrust holding the weight.

**Regimes** (:data:`REGIMES`): the baseline; an initial attitude error of exactly 10, 45,
90, 135 or 170 deg about a random axis, with the prior saying so (``P0``'s rotation block
``(angle^2 / 3) I_3``, so that the expected squared error is the actual one: the default
``P0`` of 0.57 deg would have the gate reject the attitude sensor and the reset after
10 samples set both filters to the measurement); no attitude sensor (``present = [False,
True, True]``: the attitude is seen only through the thrust direction and the rates), alone
and with initial errors of 10, 45 and 90 deg; every sensor at 20 Hz or 10 Hz (an update every
5th or 10th sample, prediction at 100 Hz between); fast manoeuvres with ``Omega`` = 2 and
5 rad/s.

**Runs.** Run ``i`` of every regime draws from ``numpy.random.default_rng([seed, i])``: the
fast truth's design (fast regimes only), the sensor noise, the initial estimate's error
``e ~ N(0, P0)`` (18,), and for the initial-error regimes the error's axis (uniform on the
sphere). The metrics per run (:func:`score`): RMS over the run of the attitude error angle
(deg), of the tilt error (the angle between true and estimated body z axes, deg: the part of
the attitude the thrust direction reveals), of ``|F_h_hat - F_h|`` (N) and ``|M_h_hat - M_h|``
(N m), and of the attitude error over the first :data:`TRANSIENT_S`. A run whose estimate is
not finite (or whose filter raised) is counted and left out of its regime's pairs.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from qukf import quaternion as qt
from qukf.configio import ConfigError
from qukf.evaluation.consistency import draw_stream, simulate_truth, true_physical_states
from qukf.evaluation.stats import CI_LEVEL
from qukf.filters.manifold import state_boxplus
from qukf.layout import KINEMATIC, PHYSICAL
from qukf.models import COUPLED
from qukf.models.euler import body_rates_from_euler_rates, quaternion_from_euler
from qukf.models.params import EstimatorConfig
from qukf.models.rigid_body import U_FORCE
from qukf.runs.run import RunConfig, model_params
from qukf.sim.config import SimConfig
from qukf.sim.loop import SimResult
from qukf.sim.plant import N_STATE, integrate_zoh, plant_params
from qukf.sim.scenario import Scenario, default_scenario, wrench_series_into
from qukf.sim.sensors import draw_noise
from qukf.studies.attitude import measure
from qukf.studies.common import (
    OMEGA_SLICE,
    Q_SLICE,
    R_SLICE,
    U_TORQUE_SLICE,
    WRENCH_TRUE_SLICE,
    attitude_error_deg,
    build_estimator,
    mean_ci_json,
    run_over_stream,
    save_figure,
    write_study_json,
)

Array = NDArray[np.float64]

ESTIMATORS: dict[str, str] = {"qukf": "qukf-coupled", "ekf": "ekf-coupled"}
DEFAULT_DURATION_S = 65.0
# The attitude error over the first TRANSIENT_S of a run is scored apart (the initial-error
# regimes' transient).
TRANSIENT_S = 5.0
# The metrics of score(), with their units.
METRICS: dict[str, str] = {"att_rmse_deg": "deg", "att_transient_rmse_deg": "deg", "tilt_rmse_deg": "deg",
                           "force_rmse_n": "N", "torque_rmse_nm": "N m"}
# The fast truth (see fast_truth): each ZYX angle swings by FAST_ANGLE_DEG at a frequency set
# by the regime's rate amplitude, spread per axis by a factor drawn from FAST_HZ_SPREAD, ramped
# in over FAST_RAMP_S from rest; the tracking gains (1/s, 1/s^2: a critically damped 10 rad/s
# loop) keep the body on the design, and the thrust's tilt compensation is capped below
# FAST_MIN_COS (60 deg: at most twice the weight).
FAST_ANGLE_DEG = 30.0
FAST_HZ_SPREAD = (0.8, 1.2)
FAST_RAMP_S = 1.0
FAST_K_RATE = 20.0
FAST_K_ATT = 100.0
FAST_MIN_COS = 0.5
# Time step (s) of the central differences that give the designed angle rates.
RATE_DIFF_STEP_S = 1e-5
ATTITUDE_ABSENT = np.array([False, True, True])
# The figure's relative axis: linear within +-PLOT_LINEAR_PERCENT %, the band of
# +-PLOT_BAND_PERCENT % shaded (for scale only; what is named is decided by the intervals).
PLOT_LINEAR_PERCENT = 0.01
PLOT_BAND_PERCENT = 1.0
DPI = 110


@dataclass(frozen=True)
class Regime:
    """One regime of the study.

    truth : ``"guidance"`` (the default scenario, flown once) or ``"fast"`` (:func:`fast_truth`).
    init_att_deg : an exact initial attitude error (deg) about a random axis, with ``P0``'s
        rotation block ``(angle^2 / 3) I_3``; None: the initial error drawn from the default ``P0``.
    attitude_sensor : whether the attitude group is measured (False: ``present = [F, T, T]``).
    update_every : an update every this many samples (1: 100 Hz), prediction in between.
    rate_amp_rad_s : the fast truth's rate amplitude per axis, about (rad/s).
    relevant : the metrics this regime is about (every metric is reported).
    """

    name: str
    description: str
    truth: str = "guidance"
    init_att_deg: float | None = None
    attitude_sensor: bool = True
    update_every: int = 1
    rate_amp_rad_s: float = 0.0
    relevant: tuple[str, ...] = ("att_rmse_deg", "force_rmse_n", "torque_rmse_nm")


def _regimes() -> tuple[Regime, ...]:
    out = [Regime("baseline", "default scenario, every sensor at 100 Hz, initial error from the default P0")]
    for a in (10, 45, 90, 135, 170):
        out.append(Regime(f"init-att-{a}", f"initial attitude error {a} deg, P0 rotation ({a} deg)^2/3 per axis",
                          init_att_deg=float(a), relevant=("att_transient_rmse_deg", "att_rmse_deg", "force_rmse_n")))
    out.append(Regime("no-att-sensor", "no attitude sensor: position and rate only",
                      attitude_sensor=False, relevant=("tilt_rmse_deg", "att_rmse_deg", "force_rmse_n")))
    for a in (10, 45, 90):
        out.append(Regime(f"no-att-sensor+init-att-{a}", f"no attitude sensor and an initial attitude error of {a} deg",
                          init_att_deg=float(a), attitude_sensor=False,
                          relevant=("tilt_rmse_deg", "att_transient_rmse_deg", "force_rmse_n")))
    for hz, every in ((20, 5), (10, 10)):
        out.append(Regime(f"rate-{hz}hz", f"every sensor at {hz} Hz (an update every {every}th sample)",
                          update_every=every))
    for amp in (2.0, 5.0):
        out.append(Regime(f"fast-{amp:g}rad/s", f"prescribed manoeuvre: roll, pitch and yaw swinging by +-30 deg, "
                          f"body rates swinging by about {amp:g} rad/s per axis", truth="fast", rate_amp_rad_s=amp))
    return tuple(out)


REGIMES: tuple[Regime, ...] = _regimes()


# --- truths ----------------------------------------------------------------------------------
@dataclass
class Truth:
    """``n`` steps of truth: the physical state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (n, 19)
    at ``t_k``, the input (the rotors' body wrench ``[F_b, M_b]``, (n, 6)) held over
    ``[t_k, t_k + T]``, and for
    a flown truth its records (whose rotor thrusts the sensors' input is rebuilt from)."""

    x: Array
    u: Array
    sim: SimResult | None = None


def guidance_truth(config: RunConfig, scenario: Scenario) -> Truth:
    """The default scenario flown once with the true state in the loop."""
    sim = simulate_truth(config, scenario)
    return Truth(true_physical_states(sim), sim.u_applied, sim)


@dataclass(frozen=True)
class FastDesign:
    """A fast manoeuvre's designed attitude: ZYX angles ``A sin(2 pi f_i t + p_i)`` (rad) per
    axis (roll, pitch, yaw about 0), times the ramp-in ``e(t)``; ``f`` (3,) Hz, ``p`` (3,) rad."""

    amp_rad: float
    hz: tuple[float, float, float]
    phase: tuple[float, float, float]


def draw_fast_design(rng: np.random.Generator, rate_amp_rad_s: float) -> FastDesign:
    """Frequencies ``f_i = Omega / (2 pi A) U(FAST_HZ_SPREAD)`` for the angle amplitude
    ``A`` = :data:`FAST_ANGLE_DEG`, so that each axis's rate swings by about ``Omega``
    (rad/s), and phases ``U(0, 2 pi)``, from ``rng``."""
    amp = math.radians(FAST_ANGLE_DEG)
    hz = rate_amp_rad_s / (2.0 * math.pi * amp) * rng.uniform(*FAST_HZ_SPREAD, size=3)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=3)
    return FastDesign(amp, (float(hz[0]), float(hz[1]), float(hz[2])), (float(phase[0]), float(phase[1]),
                                                                         float(phase[2])))


def fast_angles(t: Array, d: FastDesign) -> Array:
    """The designed ZYX angles (n, 3) rad at ``t`` (n,) s; the ramp-in ``e(t) = sin^2(pi t /
    (2 FAST_RAMP_S))`` up to :data:`FAST_RAMP_S`, then 1 (the body starts at rest, level)."""
    e = np.where(t < FAST_RAMP_S, np.sin(0.5 * math.pi * np.clip(t, 0.0, None) / FAST_RAMP_S) ** 2, 1.0)
    hz, ph = np.asarray(d.hz), np.asarray(d.phase)
    return np.asarray(d.amp_rad * e[:, None] * np.sin(2.0 * math.pi * hz[None, :] * t[:, None] + ph[None, :]))


def fast_rates(t: Array, d: FastDesign, h: float = RATE_DIFF_STEP_S) -> Array:
    """The designed body rates (n, 3) rad/s of :func:`fast_angles` at ``t`` (n,), by central
    differences of step ``h`` s of the angles."""
    rates = (fast_angles(t + h, d) - fast_angles(t - h, d)) / (2.0 * h)
    return body_rates_from_euler_rates(fast_angles(t, d), rates)


def fast_truth(rng: np.random.Generator, rate_amp_rad_s: float, n: int, world: SimConfig,
               scenario: Scenario) -> Truth:
    """A prescribed manoeuvre of ``n`` steps (no estimator in any loop): from rest, level, at
    ``[0, 0, 1] m``, the body tracks the attitude of :func:`draw_fast_design` under gravity and
    the scenario's human wrench; ``world`` gives the vehicle, gravity and sample time.

    The torque held over ``[t_k, t_k + T]`` is computed from the true state, as a test rig
    would drive it: the inverse dynamics of the design plus a tracking term,
    ``tau = J (dw_d / T + K_w (w_d - w) + K_q e) + w_d x J w_d - M_h`` (``e`` the body-frame
    rotation vector from the true to the designed attitude, ``w_d`` mid-step); the thrust
    holds the weight, ``F_b = [0, 0, m g / max(c, FAST_MIN_COS)]``, ``c`` the world z part of
    the body z axis. Integrated by the plant's kernels (RK4 at T/10).
    """
    plant, vehicle = world.plant, world.vehicle
    T = plant.sample_time_s
    d = draw_fast_design(rng, rate_amp_rad_s)
    J = vehicle.inertia
    t = np.arange(n, dtype=np.float64) * T
    w = fast_rates(np.arange(n + 1, dtype=np.float64) * T, d)
    tm = t + 0.5 * T
    wm = fast_rates(tm, d)
    q_d = quaternion_from_euler(fast_angles(t, d))
    table = scenario.table()
    wrench = np.empty((n, 6))
    wrench_series_into(t, table, scenario.ramp_s, wrench)
    wrench_mid = np.empty((n, 6))
    wrench_series_into(tm, table, scenario.ramp_s, wrench_mid)
    feedforward = (w[1:] - w[:-1]) / T @ J.T + np.cross(wm, wm @ J.T) - wrench_mid[:, 3:6]
    weight = vehicle.mass_kg * plant.gravity_m_s2
    u = np.zeros((n, 6))
    x = np.zeros((n, N_STATE))
    x[0, Q_SLICE] = qt.identity()
    x[0, R_SLICE] = (0.0, 0.0, 1.0)
    p = plant_params(vehicle, plant)
    state = x[0].copy()
    for j in range(n):
        x[j] = state
        q = state[Q_SLICE]
        e = qt.boxminus(qt.multiply(qt.conjugate(q), q_d[j]), qt.identity())
        u[j, U_FORCE + 2] = weight / max(float(qt.to_matrix(q)[2, 2]), FAST_MIN_COS)
        u[j, U_TORQUE_SLICE] = feedforward[j] + J @ (FAST_K_RATE * (w[j] - state[OMEGA_SLICE]) + FAST_K_ATT * e)
        if j < n - 1:
            integrate_zoh(state, u[j], j * T, T, plant.rk4_substeps, table, scenario.ramp_s, p)
    return Truth(np.concatenate([x, wrench], axis=1), u)


# --- one run ---------------------------------------------------------------------------------
def regime_config(regime: Regime, base: EstimatorConfig) -> EstimatorConfig:
    """The estimators' tuning in ``regime``: ``base``, with ``P0``'s rotation block set to
    ``(angle^2 / 3)`` per axis for an initial attitude error ``angle``."""
    if regime.init_att_deg is None:
        return base
    sigma = math.radians(regime.init_att_deg) / math.sqrt(3.0)
    sigma0 = {**base.coupled.sigma0, "q_wb": (sigma, sigma, sigma)}
    return dataclasses.replace(base, coupled=dataclasses.replace(base.coupled, sigma0=sigma0))


def initial_estimate(x_true0: Array, P0: Array, init_att_deg: float | None, rng: np.random.Generator) -> Array:
    """A physical initial estimate (19,) around the true physical state ``x_true0`` (19,):
    ``x ⊕ e`` with ``e ~ N(0, P0)`` (18,); with ``init_att_deg``, the attitude is instead
    ``exp(angle a) ⊗ q_true``, ``a`` a unit axis drawn uniformly (after ``e``)."""
    e = np.linalg.cholesky(P0) @ rng.standard_normal(P0.shape[0])
    x = np.empty(PHYSICAL.nx)
    state_boxplus(x_true0, e, PHYSICAL.nq, x)
    if init_att_deg is not None:
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        x[Q_SLICE] = qt.boxplus(x_true0[Q_SLICE], math.radians(init_att_deg) * axis)
    return x


def tilt_error_deg(q_hat: Array, q_true: Array) -> Array:
    """The angle (deg) between the estimated and true body z axes in the world, (n,) of (n, 4)."""
    zh = qt.to_matrix(q_hat)[:, :, 2]
    zt = qt.to_matrix(q_true)[:, :, 2]
    c = np.clip(np.sum(zh * zt, axis=1), -1.0, 1.0)
    return np.asarray(np.degrees(np.arccos(c)))


def score(q_hat: Array, w_hat: Array, truth: Truth, sample_time_s: float) -> dict[str, float]:
    """The metrics (:data:`METRICS`) of one estimator's run: attitude estimates (n, 4), wrench
    estimates (n, 6), against the truth, sampled every ``sample_time_s`` (s); NaN everywhere
    when an estimate is not finite."""
    if not (np.all(np.isfinite(q_hat)) and np.all(np.isfinite(w_hat))):
        return {m: math.nan for m in METRICS}
    qn = q_hat / np.linalg.norm(q_hat, axis=1, keepdims=True)
    att = attitude_error_deg(qn, truth.x[:, Q_SLICE])
    tilt = tilt_error_deg(qn, truth.x[:, Q_SLICE])
    dw = w_hat - truth.x[:, WRENCH_TRUE_SLICE]
    k = max(1, round(TRANSIENT_S / sample_time_s))
    return {
        "att_rmse_deg": float(np.sqrt(np.mean(att**2))),
        "att_transient_rmse_deg": float(np.sqrt(np.mean(att[:k] ** 2))),
        "tilt_rmse_deg": float(np.sqrt(np.mean(tilt**2))),
        "force_rmse_n": float(np.sqrt(np.mean(np.sum(dw[:, 0:3] ** 2, axis=1)))),
        "torque_rmse_nm": float(np.sqrt(np.mean(np.sum(dw[:, 3:6] ** 2, axis=1)))),
    }


def run_once(regime: Regime, run: int, seed: int, config: RunConfig, scenario: Scenario,
             guidance: Truth) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, Any]]]:
    """Run ``run`` of ``regime`` (generator ``default_rng([seed, run])``): both estimators on the
    same stream; their metrics and statuses."""
    rng = np.random.default_rng([seed, run])
    est_config = regime_config(regime, config.estimator)
    if regime.truth == "fast":
        truth = fast_truth(rng, regime.rate_amp_rad_s, guidance.x.shape[0], config, scenario)
        noise = draw_noise(rng, truth.x.shape[0], config.sensors, config.vehicle.n_rotors)
        ys = measure(truth.x[:, : KINEMATIC.nx], noise)
        us = truth.u
    else:
        if guidance.sim is None:
            raise ValueError("the guidance truth must carry its simulation records")
        truth = guidance
        ys, us = draw_stream(guidance.sim, config, rng)
    x0 = initial_estimate(truth.x[0], COUPLED.layout.p0(est_config.coupled.sigma0), regime.init_att_deg, rng)
    present = None if regime.attitude_sensor else ATTITUDE_ABSENT
    metrics, status = {}, {}
    for key, name in ESTIMATORS.items():
        est = build_estimator(name, model_params(config), est_config, x0)
        q, w, st = run_over_stream(est, ys, us, regime.update_every, present)
        metrics[key] = score(q, w, truth, config.plant.sample_time_s)
        status[key] = st
    return metrics, status


# --- the study -------------------------------------------------------------------------------
@dataclass
class RegimesStudy:
    """Per regime, per run, per estimator: the metrics and statuses; and the summary
    (the ``regimes.json`` content)."""

    metrics: dict[str, list[dict[str, dict[str, float]]]]
    status: dict[str, list[dict[str, dict[str, Any]]]]
    summary: dict[str, Any]


def paired(metrics: list[dict[str, dict[str, float]]], metric: str) -> tuple[Array, Array]:
    """The QUKF's and the EKF's values of ``metric`` over the runs where both are finite."""
    a = np.array([m["qukf"][metric] for m in metrics])
    b = np.array([m["ekf"][metric] for m in metrics])
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok]


def summarise_regime(regime: Regime, metrics: list[dict[str, dict[str, float]]],
                     status: list[dict[str, dict[str, Any]]], boot: np.random.Generator) -> dict[str, Any]:
    """One regime's entry of ``regimes.json`` (see :func:`run_regimes_study`)."""
    out: dict[str, Any] = {}
    better: dict[str, list[str]] = {"qukf": [], "ekf": []}
    for m in METRICS:
        a, b = paired(metrics, m)
        diff = mean_ci_json(a - b, boot)
        ekf_mean = float(np.mean(b)) if b.size else math.nan
        out[m] = {"qukf": mean_ci_json(a, boot), "ekf": mean_ci_json(b, boot), "diff": diff,
                  "relative_diff": (diff["mean"] / ekf_mean) if diff["mean"] is not None and ekf_mean > 0 else None}
        lo, hi = diff["ci95"]
        if lo is not None and hi is not None and diff["n"] > 1:
            if hi < 0.0:
                better["qukf"].append(m)
            elif lo > 0.0:
                better["ekf"].append(m)
    health = {k: [s[k]["health"] for s in status] for k in ESTIMATORS}
    return {
        "description": regime.description,
        "relevant": list(regime.relevant),
        "metrics": out,
        "qukf_better": better["qukf"],
        "ekf_better": better["ekf"],
        "broke_down_runs": {k: sum(s[k]["failed_at_step"] is not None for s in status) for k in ESTIMATORS},
        "non_finite_runs": {k: int(sum(not all(math.isfinite(v) for v in mm[k].values()) for mm in metrics))
                            for k in ESTIMATORS},
        "gate_rejections": {k: {g: sum(h["rejected"][g] for h in hs) for g in hs[0]["rejected"]}
                            for k, hs in health.items()},
        "resets": {k: {g: sum(h["resets"][g] for h in hs) for g in hs[0]["resets"]} for k, hs in health.items()},
    }


def run_regimes_study(runs: int, seed: int = 0, duration_s: float = DEFAULT_DURATION_S,
                      regimes: tuple[Regime, ...] = REGIMES, progress: bool = True,
                      config: RunConfig | None = None) -> RegimesStudy:
    """Run every regime ``runs`` times (run ``i`` from ``default_rng([seed, i])``) over truths of
    ``duration_s`` (the default scenario cut there).

    ``summary`` (``regimes.json``): ``{"study", "runs", "seed", "duration_s", "estimators",
    "regimes": {name: {"description", "relevant", "metrics": {metric: {"qukf" | "ekf" | "diff":
    {"mean", "ci95": [lo, hi], "n"}, "relative_diff"}}, "qukf_better", "ekf_better",
    "broke_down_runs", "non_finite_runs", "gate_rejections", "resets"}}, "qukf_better":
    [{"regime", "metric", "diff", "ci95", "relative_diff"}], "ekf_better": [...],
    "intervals", "units"}``; ``diff`` is the QUKF's value minus the EKF's, per run.
    """
    if runs < 1:
        raise ConfigError(f"runs: must be at least 1, got {runs}")
    base = config if config is not None else RunConfig()
    cfg = dataclasses.replace(base, duration_s=duration_s)
    scenario = default_scenario(cfg.vehicle)
    guidance = guidance_truth(cfg, scenario)
    metrics: dict[str, list[dict[str, dict[str, float]]]] = {}
    status: dict[str, list[dict[str, dict[str, Any]]]] = {}
    total = runs * len(regimes)
    with tqdm(total=total, disable=not progress, desc="study regimes", unit="run") as bar:
        for regime in regimes:
            metrics[regime.name], status[regime.name] = [], []
            for i in range(runs):
                m, s = run_once(regime, i, seed, cfg, scenario, guidance)
                metrics[regime.name].append(m)
                status[regime.name].append(s)
                bar.update(1)
    entries = {r.name: summarise_regime(r, metrics[r.name], status[r.name], bootstrap_rng(seed, runs, r.name))
               for r in regimes}
    summary = {
        "study": "regimes",
        "runs": runs,
        "seed": seed,
        "duration_s": duration_s,
        "vehicle": cfg.vehicle.name,
        "estimators": dict(ESTIMATORS),
        "regimes": entries,
        "qukf_better": _named(entries, "qukf_better"),
        "ekf_better": _named(entries, "ekf_better"),
        "intervals": len(regimes) * len(METRICS),
        "confidence": CI_LEVEL,
        "difference": "per run, the QUKF's metric minus the EKF's (negative: the QUKF is better); the mean over the "
                      "runs with a percentile-bootstrap interval; relative_diff = mean difference / the EKF's mean",
        "units": dict(METRICS),
    }
    return RegimesStudy(metrics, status, summary)


def bootstrap_rng(seed: int, runs: int, regime: str) -> np.random.Generator:
    """The bootstrap's own generator for one regime, ``default_rng([seed, runs, crc32(name)])``:
    a regime's intervals do not depend on which other regimes ran."""
    return np.random.default_rng([seed, runs, zlib.crc32(regime.encode())])


def _named(entries: dict[str, Any], which: str) -> list[dict[str, Any]]:
    return [{"regime": name, "metric": m, "diff": e["metrics"][m]["diff"]["mean"],
             "ci95": e["metrics"][m]["diff"]["ci95"], "relative_diff": e["metrics"][m]["relative_diff"]}
            for name, e in entries.items() for m in e[which]]


# --- outputs ---------------------------------------------------------------------------------
def plot_regimes(summary: dict[str, Any], path: Path) -> Path:
    """One panel per metric: each regime's mean paired difference QUKF - EKF relative to the
    EKF's mean (%), with its 95 % interval, on a symmetric log axis; the band of
    +-:data:`PLOT_BAND_PERCENT` % shaded for scale (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(summary["regimes"])
    fig = Figure(figsize=(16, 0.32 * len(names) + 2.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(METRICS), sharey=True)
    y = np.arange(len(names))[::-1]
    for ax, m in zip(axes, METRICS, strict=True):
        reach = PLOT_BAND_PERCENT
        for yi, name in zip(y, names, strict=True):
            e = summary["regimes"][name]["metrics"][m]
            ekf = e["ekf"]["mean"]
            d, (lo, hi) = e["diff"]["mean"], e["diff"]["ci95"]
            if d is None or lo is None or hi is None or not ekf:
                continue
            rel = 100.0 * np.array([d, lo, hi]) / ekf
            reach = max(reach, float(np.max(np.abs(rel))))
            color = "tab:blue" if hi < 0 else "tab:red" if lo > 0 else "0.4"
            ax.errorbar(rel[0], yi, xerr=[[rel[0] - rel[1]], [rel[2] - rel[0]]], fmt="o", ms=3, color=color,
                        capsize=2, lw=1)
        ax.axvspan(-PLOT_BAND_PERCENT, PLOT_BAND_PERCENT, color="0.92", lw=0, zorder=0)
        ax.axvline(0.0, color="k", lw=0.7)
        ax.set_xscale("symlog", linthresh=PLOT_LINEAR_PERCENT)
        ax.set_xlim(-3.0 * reach, 3.0 * reach)
        ax.set_title(f"{m} ({METRICS[m]})", fontsize=9)
        ax.set_xlabel("(QUKF - EKF) / EKF (%)", fontsize=8)
        ax.grid(True, axis="x", which="both", alpha=0.3)
        ax.tick_params(labelsize=7)
        # A symmetric log axis puts a label at every decade on both sides: turned, they do
        # not run into one another.
        ax.tick_params(axis="x", labelrotation=45)
    axes[0].set_yticks(y)
    axes[0].set_yticklabels(names, fontsize=8)
    fig.suptitle(f"Paired QUKF - EKF differences, mean and 95 % bootstrap interval over {summary['runs']} runs "
                 f"(seed {summary['seed']}); blue: QUKF better, red: EKF better, grey: interval contains 0; "
                 f"shaded: within ±{PLOT_BAND_PERCENT:g} %", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, DPI)


def _fmt(v: float | None, spec: str = ".3g") -> str:
    return "n/a" if v is None else format(v, spec)


def _percent(rel: float | None) -> str:
    return "n/a" if rel is None else f"{100 * rel:+.2g} %"


def summary_text(summary: dict[str, Any]) -> str:
    """The regimes' differences of their relevant metrics, and the named ones, for the terminal."""
    lines = [f"QUKF vs EKF (coupled), {summary['runs']} runs of {summary['duration_s']:g} s per regime, "
             f"seed {summary['seed']}: mean paired difference QUKF - EKF [95 % CI], relative to the EKF"]
    for name, e in summary["regimes"].items():
        parts = []
        for m in e["relevant"]:
            r = e["metrics"][m]
            d = r["diff"]
            rel = r["relative_diff"]
            parts.append(f"{m} {_fmt(d['mean'], '+.3g')} [{_fmt(d['ci95'][0], '+.3g')}, {_fmt(d['ci95'][1], '+.3g')}] "
                         f"{METRICS[m]} ({_percent(rel)})")
        lines.append(f"  {name:<26} " + "; ".join(parts))
    for who in ("qukf", "ekf"):
        named = summary[f"{who}_better"]
        lines.append(f"  {who.upper()} better (interval excludes 0), of {summary['intervals']} intervals: "
                     + (", ".join(f"{n['regime']}/{n['metric']} ({_percent(n['relative_diff'])})" for n in named)
                        if named else "none"))
    return "\n".join(lines)


def run_and_write(runs: int, seed: int, out: Path, duration_s: float = DEFAULT_DURATION_S,
                  progress: bool = True, config: RunConfig | None = None) -> tuple[str, list[Path]]:
    """``qukf study regimes``: run and write ``regimes.json`` and ``regimes.png`` into ``out``;
    ``config`` the run (vehicle, sensors, tuning; default the transport's)."""
    study = run_regimes_study(runs, seed, duration_s, progress=progress, config=config)
    paths = [write_study_json(out / "regimes.json", study.summary), plot_regimes(study.summary, out / "regimes.png")]
    return summary_text(study.summary), paths
