"""The all-attitude study (claim C4: "singularity-free, all-attitude estimation, which Euler
angles cannot give"): ``qukf study attitude --runs N [--seed S] --out DIR``.

**Truth.** A free rigid body (the vehicle's mass and inertia: the default vehicle, the
paper's transport) whose pitch makes two full loops, through +90 and -90 deg each,
while it rolls and yaws a little (:func:`loop_angles`), flown by a known torque sequence:
estimation only, no controller. Gravity and the rotors' force are zero (``g = 0`` in the
plant's kernels and in the estimators' model; the input is ``[F_b, M_b] = [0, tau]``), so the
body does not fall, and its attitude is seen only through the attitude sensor and the rates.
It is integrated by the plant's own kernels (:func:`qukf.sim.plant.integrate_zoh`: RK4 at
T/10, the torque held over each sample time, no human wrench) and measured by the paper's
sensors (:func:`qukf.sim.sensors.measure_into`).

**Runs.** Run ``i`` draws everything from ``numpy.random.default_rng([seed, i])``, in this
order: the truth's design (:func:`draw_loop_design`), the sensor noise, and the initial
estimate's error ``e ~ N(0, P0)`` (18,) with the coupled mode's ``P0``, the same for every
estimator (the Euler UKF starts from the same attitude, as angles). The estimators:

* ``qukf`` = ``qukf-coupled`` and ``ekf`` = ``ekf-coupled``, on a model with ``g = 0``;
* ``euler-ukf``: :class:`~qukf.estimators.euler.EulerUKF`, the same ``Q``, ``R``, ``P0``,
  attitude as ZYX Euler angles (:mod:`qukf.models.euler`), expected to fail near +-90 deg.

Each run is filtered twice on the same stream: with the estimators' fault handling as they
ship (``"estimators"``: a 99.9 % chi-square gate per group and, after 10 consecutive
rejections of a group, a reset of its states to the measurement; the Euler UKF gets the same),
and without it (``"without_gates"``: no gates, no resets: the filters alone).

**Scores.** Per run and estimator: the attitude error angle ``|q_hat ⊖ q_true|`` (deg) at
every step; its RMS over the run, over the steps whose true pitch is within
:data:`NEAR_SINGULAR_DEG` of +-90 deg, and over the last :data:`FINAL_WINDOW_S`; its maximum.
A run **diverged** when its estimate is not finite at some step (or the filter raised), or
its mean attitude error over the last :data:`FINAL_WINDOW_S` exceeds :data:`DIVERGED_DEG`; it
**lost track** when its error exceeded :data:`DIVERGED_DEG` at any step. Means are over the
runs whose estimate stayed finite, with a 95 % bootstrap interval of the mean
(:func:`~qukf.studies.common.mean_ci_json`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from qukf.configio import ConfigError
from qukf.dispatch import argument
from qukf.evaluation.stats import CI_LEVEL
from qukf.filters.manifold import state_boxplus
from qukf.layout import KINEMATIC, PHYSICAL
from qukf.models import COUPLED, SensorNoise
from qukf.models.euler import body_rates_from_euler_rates, euler_from_quaternion, quaternion_from_euler
from qukf.models.params import EstimatorConfig, FaultConfig, ModelParams
from qukf.runs.run import model_params
from qukf.sensors import SENSOR_SETS
from qukf.sim.config import SensorConfig, SimConfig
from qukf.sim.plant import N_STATE, PlantParams, integrate_zoh, plant_params
from qukf.sim.scenario import TABLE_COLS
from qukf.sim.sensors import draw_noise, measure_into, simulated_set
from qukf.studies.common import (
    EULER_UKF,
    Q_SLICE,
    U_TORQUE_SLICE,
    attitude_error_deg,
    build_estimator,
    mean_ci_json,
    rms,
    run_over_stream,
    save_figure,
    write_study_json,
)

Array = NDArray[np.float64]

# The estimators compared, by their keys in attitude.json.
ESTIMATORS: dict[str, str] = {"qukf": "qukf-coupled", "ekf": "ekf-coupled", "euler-ukf": EULER_UKF}
# The two fault-handling variants every run is filtered with (see the module docstring).
GATED, PLAIN = "estimators", "without_gates"
# No gate on any sensor and no reset.
NO_GATES = {n: SensorNoise(gate_probability=1.0) for n in SENSOR_SETS["paper"]}
NO_RESETS = FaultConfig(reset_after=0)
DEFAULT_DURATION_S = 25.0
# A run has diverged when its mean attitude error over its last FINAL_WINDOW_S exceeds
# DIVERGED_DEG: 10 deg is about 17 standard deviations of the attitude sensor's noise per axis
# (0.57 deg), far beyond any estimate that follows the measurements.
DIVERGED_DEG = 10.0
FINAL_WINDOW_S = 1.0
# Steps whose true pitch is within this of +-90 deg count as near the singularity.
NEAR_SINGULAR_DEG = 10.0
# The truth's design (see loop_angles): REST_S at rest before each of the two pitch loops, each
# lasting a time drawn from LOOP_S (peak pitch rate 4 pi / L: 1.3-1.8 rad/s), with roll and yaw
# oscillations of amplitude and frequency drawn from LOOP_SIDE_AMP_DEG and LOOP_SIDE_HZ.
REST_S = 1.0
LOOP_S = (7.0, 10.0)
LOOP_SIDE_AMP_DEG = (5.0, 20.0)
LOOP_SIDE_HZ = (0.1, 0.3)
# Time step (s) of the central differences that give the designed angle rates (their error,
# ~h^2 times the third derivative, is below 1e-9 rad/s).
RATE_DIFF_STEP_S = 1e-5
# Bins of the figure's error-against-pitch panels (deg) and the floor of its log axes (deg).
PITCH_BIN_DEG = 2.0
LOG_FLOOR_DEG = 1e-3
DPI = 110


# --- the truth -------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopDesign:
    """The drawn parameters of one run's truth (see :func:`loop_angles`): times in s, angles
    in rad, frequencies in Hz, ``direction`` +-1."""

    psi0_rad: float
    direction: float
    loop_s: float
    t1_s: float
    t2_s: float
    roll_amp_rad: float
    roll_hz: float
    yaw_amp_rad: float
    yaw_hz: float


def draw_loop_design(rng: np.random.Generator) -> LoopDesign:
    """One run's :class:`LoopDesign` from ``rng``: yaw ``psi0 ~ U(-pi, pi)``, the first loop's
    direction, the loop time in :data:`LOOP_S`, the roll and yaw oscillations'
    amplitudes in :data:`LOOP_SIDE_AMP_DEG` and frequencies in :data:`LOOP_SIDE_HZ`."""
    loop_s = float(rng.uniform(*LOOP_S))
    return LoopDesign(
        psi0_rad=float(rng.uniform(-math.pi, math.pi)),
        direction=float(rng.choice([-1.0, 1.0])),
        loop_s=loop_s, t1_s=REST_S, t2_s=2.0 * REST_S + loop_s,
        roll_amp_rad=math.radians(float(rng.uniform(*LOOP_SIDE_AMP_DEG))),
        roll_hz=float(rng.uniform(*LOOP_SIDE_HZ)),
        yaw_amp_rad=math.radians(float(rng.uniform(*LOOP_SIDE_AMP_DEG))),
        yaw_hz=float(rng.uniform(*LOOP_SIDE_HZ)))


def loop_angles(t: Array, design: LoopDesign) -> Array:
    """The designed ZYX angles ``(phi, theta, psi)`` (n, 3) rad at the times ``t`` (n,) s.

    Pitch makes two loops: over ``[t1, t1 + L]`` it turns by ``2 pi d`` (``d`` the direction)
    along ``2 pi d s(tau)``, ``s(tau) = tau - sin(2 pi tau) / (2 pi)`` (zero rate and
    acceleration at both ends, peak rate ``4 pi / L``), then back by ``-2 pi d`` over
    ``[t2, t2 + L]``. As a ZYX angle it runs through 90 deg (and 270 deg = -90 deg), where
    ``R(phi, theta, psi)`` is smooth although its inverse is not. During each loop roll and
    yaw oscillate about 0 and ``psi0``, ``A sin(2 pi f (t - t_start))`` times the envelope
    ``sin^2(pi tau)``: at the passes through +-90 deg the body turns about its other axes too.
    """
    ang = np.zeros((t.shape[0], 3))
    ang[:, 2] = design.psi0_rad
    for start, sign in ((design.t1_s, design.direction), (design.t2_s, -design.direction)):
        tau = np.clip((t - start) / design.loop_s, 0.0, 1.0)
        ang[:, 1] += 2.0 * math.pi * sign * (tau - np.sin(2.0 * math.pi * tau) / (2.0 * math.pi))
        envelope = np.sin(math.pi * tau) ** 2
        ang[:, 0] += envelope * design.roll_amp_rad * np.sin(2.0 * math.pi * design.roll_hz * (t - start))
        ang[:, 2] += envelope * design.yaw_amp_rad * np.sin(2.0 * math.pi * design.yaw_hz * (t - start))
    return ang


def body_rates(t: Array, design: LoopDesign, h: float = RATE_DIFF_STEP_S) -> Array:
    """The body rates ``omega_b`` (n, 3) rad/s of :func:`loop_angles` at ``t`` (n,)
    (:func:`~qukf.models.euler.body_rates_from_euler_rates`), the angle rates by central
    differences of step ``h`` s."""
    rates = (loop_angles(t + h, design) - loop_angles(t - h, design)) / (2.0 * h)
    return body_rates_from_euler_rates(loop_angles(t, design), rates)


@dataclass
class Truth:
    """A truth of ``n`` steps: ``t`` (n,) s; ``x`` (n, 13) the plant state ``[q_wb, r_w (m),
    v_w (m/s), omega_b (rad/s)]`` at ``t_k``; ``u`` (n, 6) the input, the rotors' body wrench
    ``[F_b (N), M_b (N m)]``, held over ``[t_k, t_k + T]``; and its design."""

    t: Array
    x: Array
    u: Array
    design: LoopDesign


def zero_gravity_plant_params(world: SimConfig) -> PlantParams:
    """The plant kernels' parameters of ``world``'s vehicle with ``g = 0`` (a free rigid body)."""
    return plant_params(world.vehicle, world.plant)._replace(gravity_m_s2=0.0)


def loop_truth(rng: np.random.Generator, duration_s: float, world: SimConfig) -> Truth:
    """A free rigid body (zero gravity and thrust), at rest at ``r = [0, 0, 1] m``, flown through
    the design of :func:`draw_loop_design` by its torques.

    The torque held over ``[t_k, t_k + T]`` is the inverse dynamics of the designed rates,
    ``tau_k = J (omega_d(t_k+1) - omega_d(t_k)) / T + omega x J omega`` (the latter at
    ``t_k + T/2``), so the integrated rates follow the design to within the gyroscopic term's
    change over a step (about 1e-5 rad/s) and the attitude to within about 0.01 deg; the
    truth is the integrated body, not the design.
    """
    T, n_sub = world.plant.sample_time_s, world.plant.rk4_substeps
    n = round(duration_s / T)
    if n < 2:
        raise ConfigError(f"duration: must cover at least two sample times, got {duration_s} s")
    design = draw_loop_design(rng)
    J = world.vehicle.inertia
    t = np.arange(n, dtype=np.float64) * T
    w = body_rates(np.arange(n + 1, dtype=np.float64) * T, design)
    wm = body_rates(t + 0.5 * T, design)
    u = np.zeros((n, 6))
    u[:, U_TORQUE_SLICE] = (w[1:] - w[:-1]) / T @ J.T + np.cross(wm, wm @ J.T)
    x = np.zeros((n, N_STATE))
    x[0, KINEMATIC.slice("q_wb")] = quaternion_from_euler(loop_angles(t[:1], design)[0])
    x[0, KINEMATIC.slice("r_w")] = (0.0, 0.0, 1.0)
    x[0, KINEMATIC.slice("omega_b")] = w[0]
    p = zero_gravity_plant_params(world)
    no_wrench = np.zeros((0, TABLE_COLS))
    state = x[0].copy()
    for j in range(n - 1):
        integrate_zoh(state, u[j], j * T, T, n_sub, no_wrench, 1.0, p)
        x[j + 1] = state
    return Truth(t, x, u, design)


def pitch_deg(q_wb: Array) -> Array:
    """ZYX pitch (deg) of attitudes (..., 4), in [-90, 90]."""
    return np.asarray(np.degrees(euler_from_quaternion(q_wb)[..., 1]))


def measure(x: Array, noise: Array) -> Array:
    """The paper's sensors' ``y = [q_wb, r_w, omega_b]`` (n, 10) of true states ``x`` (n, >= 13,
    the plant state first; the wrench, if any, after it), with the noise rows (n, ·) of
    :func:`qukf.sim.sensors.draw_noise`."""
    sensors = simulated_set(SensorConfig())
    truth = np.zeros((x.shape[0], PHYSICAL.nx))
    truth[:, : x.shape[1]] = x[:, : PHYSICAL.nx]
    ys = np.empty((x.shape[0], sensors.ny))
    s_arg = argument(sensors.record)
    for k in range(ys.shape[0]):
        measure_into(truth[k], noise[k], s_arg, ys[k])
    return ys


def initial_estimate(x_true0: Array, P0: Array, rng: np.random.Generator) -> Array:
    """A physical initial estimate (19,) ``[q, r, v, omega, F_h, M_h]`` around the true plant
    state ``x_true0`` (13,) with zero true wrench: ``x ⊕ e``, ``e ~ N(0, P0)`` (18,)."""
    e = np.linalg.cholesky(P0) @ rng.standard_normal(P0.shape[0])
    x = np.zeros(PHYSICAL.nx)
    x[: KINEMATIC.nx] = x_true0
    out = np.empty(PHYSICAL.nx)
    state_boxplus(x, e, PHYSICAL.nq, out)
    return out


# --- one run ---------------------------------------------------------------------------------
@dataclass
class RunResult:
    """One run: the true pitch (n,) deg; per variant (:data:`GATED`, :data:`PLAIN`) and
    estimator key, the attitude error (n,) deg (NaN after a breakdown) and the status of
    :func:`~qukf.studies.common.run_over_stream`; the truth's design."""

    pitch_deg: Array
    att_err_deg: dict[str, dict[str, Array]]
    status: dict[str, dict[str, dict[str, Any]]]
    design: LoopDesign


def run_once(run: int, seed: int, duration_s: float, world: SimConfig, params: ModelParams,
             configs: dict[str, EstimatorConfig]) -> RunResult:
    """Run ``run`` of the study (generator ``default_rng([seed, run])``), every variant of
    ``configs`` on the same truth, stream and initial estimate."""
    rng = np.random.default_rng([seed, run])
    truth = loop_truth(rng, duration_s, world)
    ys = measure(truth.x, draw_noise(rng, truth.t.shape[0], world.sensors, world.vehicle.n_rotors))
    x0 = initial_estimate(truth.x[0], COUPLED.layout.p0(configs[GATED].coupled.sigma0), rng)
    errs: dict[str, dict[str, Array]] = {}
    status: dict[str, dict[str, dict[str, Any]]] = {}
    for variant, cfg in configs.items():
        errs[variant], status[variant] = {}, {}
        for key, name in ESTIMATORS.items():
            # a breakdown or a non-finite estimate ends the run: NaN from there on
            q, _, st = run_over_stream(build_estimator(name, params, cfg, x0), ys, truth.u, stop_if_not_finite=True)
            errs[variant][key] = attitude_error_deg(q, truth.x[:, Q_SLICE])
            status[variant][key] = st
    return RunResult(pitch_deg(truth.x[:, Q_SLICE]), errs, status, truth.design)


# --- the study -------------------------------------------------------------------------------
def study_params(world: SimConfig) -> ModelParams:
    """What the estimators assume: the vehicle's mass and inertia, the sample time, no gravity."""
    return dataclasses.replace(model_params(world), gravity_m_s2=0.0)


def final_steps(sample_time_s: float) -> int:
    """The number of steps in the last :data:`FINAL_WINDOW_S` of a run sampled every
    ``sample_time_s`` (s)."""
    return max(1, round(FINAL_WINDOW_S / sample_time_s))


def diverged(err_deg: Array, sample_time_s: float) -> bool:
    """Whether a run's attitude error (n,) deg, sampled every ``sample_time_s`` (s), diverged:
    not finite somewhere, or its mean over the last :data:`FINAL_WINDOW_S` above
    :data:`DIVERGED_DEG`."""
    if not np.all(np.isfinite(err_deg)):
        return True
    return bool(np.mean(err_deg[-final_steps(sample_time_s):]) > DIVERGED_DEG)


def lost_track(err_deg: Array) -> bool:
    """Whether a run's attitude error (n,) deg exceeded :data:`DIVERGED_DEG` (or was not
    finite) at some step."""
    return bool(not np.all(np.isfinite(err_deg)) or np.max(err_deg) > DIVERGED_DEG)


def near_singularity(pitch: Array) -> NDArray[np.bool_]:
    """The steps whose true pitch (deg) is within :data:`NEAR_SINGULAR_DEG` of +-90 deg."""
    return np.asarray(np.abs(pitch) >= 90.0 - NEAR_SINGULAR_DEG)


def summarise_estimator(results: list[RunResult], variant: str, key: str, sample_time_s: float,
                        boot: np.random.Generator) -> dict[str, Any]:
    """One estimator's entry of ``attitude.json`` (see :func:`run_attitude_study`), for runs
    sampled every ``sample_time_s`` (s)."""
    errs = [r.att_err_deg[variant][key] for r in results]
    ok = [bool(np.all(np.isfinite(e))) for e in errs]
    finite = [e for e, good in zip(errs, ok, strict=True) if good]
    near = [e[near_singularity(r.pitch_deg)] for r, e, good in zip(results, errs, ok, strict=True) if good]
    status = [r.status[variant][key] for r in results]
    health = [s["health"] for s in status]
    return {
        "estimator": ESTIMATORS[key],
        "diverged_runs": sum(diverged(e, sample_time_s) for e in errs),
        "lost_track_runs": sum(lost_track(e) for e in errs),
        "broke_down_runs": sum(s["failed_at_step"] is not None for s in status),
        "att_rmse_deg": mean_ci_json([float(rms(e)) for e in finite], boot),
        "att_rmse_near_singularity_deg": mean_ci_json([float(rms(e)) for e in near if e.size], boot),
        "att_final_deg": mean_ci_json([float(np.mean(e[-final_steps(sample_time_s):])) for e in finite], boot),
        "att_max_deg": mean_ci_json([float(np.max(e)) for e in finite], boot),
        "gate_rejections": {g: sum(h["rejected"][g] for h in health) for g in health[0]["rejected"]},
        "resets": {g: sum(h["resets"][g] for h in health) for g in health[0]["resets"]},
        "errors": sorted({s["error"] for s in status if s["error"] is not None}),
    }


def summarise(results: list[RunResult], seed: int, duration_s: float, sample_time_s: float) -> dict[str, Any]:
    """The ``attitude.json`` layout (see :func:`run_attitude_study`) of runs sampled every
    ``sample_time_s`` (s)."""
    boot = np.random.default_rng([seed, len(results), 1])  # the bootstrap's own stream, seeded
    variants = {v: {key: summarise_estimator(results, v, key, sample_time_s, boot) for key in ESTIMATORS}
                for v in (GATED, PLAIN)}
    max_pitch = [float(np.max(np.abs(r.pitch_deg))) for r in results]
    return {
        "study": "attitude",
        "runs": len(results),
        "seed": seed,
        "duration_s": duration_s,
        GATED: variants[GATED],
        PLAIN: {"estimators": variants[PLAIN]},
        "fault_handling": {GATED: "the estimators' defaults: a 99.9 % chi-square gate per measurement group, a "
                                  "reset of a group's states to the measurement after 10 consecutive rejections",
                           PLAIN: "no gates, no resets"},
        "divergence": {"threshold_deg": DIVERGED_DEG, "final_window_s": FINAL_WINDOW_S,
                       "rule": "diverged: the estimate is not finite at some step (or the filter raised), or the "
                               "mean attitude error over the last final_window_s exceeds threshold_deg; lost track: "
                               "the error exceeds threshold_deg at some step"},
        "near_singularity_deg": NEAR_SINGULAR_DEG,
        "truth": {"kind": "free rigid body, g = 0, zero thrust: two pitch loops through +-90 deg with roll and yaw "
                          "oscillations, flown by known torques",
                  "max_abs_pitch_deg_lowest_run": min(max_pitch),
                  "designs": [dataclasses.asdict(r.design) for r in results]},
        "confidence": CI_LEVEL,
        "units": {"*_deg": "deg", "duration_s": "s", "designs": "s, rad, Hz"},
    }


@dataclass
class AttitudeStudy:
    """The runs, their summary (the ``attitude.json`` content) and their sample time (s)."""

    runs: list[RunResult]
    summary: dict[str, Any]
    sample_time_s: float


def run_attitude_study(runs: int, seed: int = 0, duration_s: float = DEFAULT_DURATION_S,
                       progress: bool = True, config: EstimatorConfig | None = None,
                       world: SimConfig | None = None) -> AttitudeStudy:
    """Run the study: ``runs`` runs, run ``i`` from ``default_rng([seed, i])``; ``config`` the
    estimators' tuning (default: the defaults), used as it is for :data:`GATED` and with
    :data:`NO_GATES` for :data:`PLAIN`; ``world`` the vehicle, sample time and sensors
    (default: :class:`~qukf.sim.config.SimConfig`'s, the transport).

    ``summary`` (``attitude.json``): ``{"study", "runs", "seed", "duration_s",
    "estimators": {"qukf" | "ekf" | "euler-ukf": {"diverged_runs", "lost_track_runs",
    "broke_down_runs", "att_rmse_deg": {"mean", "ci95": [lo, hi], "n"},
    "att_rmse_near_singularity_deg", "att_final_deg", "att_max_deg", "gate_rejections",
    "resets", "errors"}}, "without_gates": {"estimators": {...}}, "divergence", "truth",
    ...}``, angles in deg; a mean over no run is null.
    """
    if runs < 1:
        raise ConfigError(f"runs: must be at least 1, got {runs}")
    w = world if world is not None else SimConfig()
    params = study_params(w)
    cfg = config if config is not None else EstimatorConfig()
    configs = {GATED: cfg, PLAIN: dataclasses.replace(cfg, faults=NO_RESETS, sensors=NO_GATES)}
    results = [run_once(i, seed, duration_s, w, params, configs)
               for i in tqdm(range(runs), disable=not progress, desc="study attitude", unit="run")]
    sample_time_s = w.plant.sample_time_s
    summary = summarise(results, seed, duration_s, sample_time_s)
    summary["truth"]["vehicle"] = w.vehicle.name
    return AttitudeStudy(results, summary, sample_time_s)


# --- outputs ---------------------------------------------------------------------------------
# The Euler UKF is drawn first, so that the QUKF and the EKF (which nearly coincide) stay visible.
STYLE: dict[str, dict[str, Any]] = {
    "euler-ukf": {"color": "tab:purple", "ls": "-", "zorder": 1},
    "ekf": {"color": "tab:red", "ls": "-", "zorder": 2},
    "qukf": {"color": "tab:blue", "ls": "--", "zorder": 3},
}
TITLES = {GATED: "with the estimators' gates and resets", PLAIN: "without gates or resets"}


def _variant(summary: dict[str, Any], variant: str) -> dict[str, Any]:
    return dict(summary[GATED] if variant == GATED else summary[PLAIN]["estimators"])


def _error_against_time(ax: Any, twin: Any, study: AttitudeStudy, variant: str) -> None:
    r0 = study.runs[0]
    t = np.arange(r0.pitch_deg.shape[0]) * study.sample_time_s
    for key in STYLE:
        ax.plot(t, np.maximum(r0.att_err_deg[variant][key], LOG_FLOOR_DEG), lw=0.8, label=key, **STYLE[key])
    ax.axhline(DIVERGED_DEG, color="0.3", lw=0.7, ls=":", label=f"{DIVERGED_DEG:g} deg")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("attitude error (deg)")
    twin.plot(t, r0.pitch_deg, color="0.65", lw=0.8, zorder=0)
    twin.set_ylim(-100, 100)
    twin.set_ylabel("true ZYX pitch (deg, grey)", color="0.45")
    ax.set_title(f"run 0, {TITLES[variant]}", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)


def _error_against_pitch(ax: Any, study: AttitudeStudy, variant: str) -> None:
    edges = np.arange(-90.0, 90.0 + PITCH_BIN_DEG, PITCH_BIN_DEG)
    mids = 0.5 * (edges[1:] + edges[:-1])
    pitch = np.concatenate([r.pitch_deg for r in study.runs])
    which = np.clip(np.digitize(pitch, edges) - 1, 0, mids.size - 1)
    entries = _variant(study.summary, variant)
    for key in STYLE:
        e = np.concatenate([r.att_err_deg[variant][key] for r in study.runs])
        lo, med, hi = (np.full(mids.size, np.nan) for _ in range(3))
        for b in range(mids.size):
            v = e[(which == b) & np.isfinite(e)]
            if v.size:
                lo[b], med[b], hi[b] = np.quantile(v, [0.1, 0.5, 0.9])
        s = entries[key]
        rmse = s["att_rmse_deg"]["mean"]
        ax.plot(mids, np.maximum(med, LOG_FLOOR_DEG), lw=1.2,
                label=f"{key}: RMSE {_fmt(rmse)} deg, lost track {s['lost_track_runs']}, diverged "
                      f"{s['diverged_runs']} of {study.summary['runs']}", **STYLE[key])
        ax.fill_between(mids, np.maximum(lo, LOG_FLOOR_DEG), np.maximum(hi, LOG_FLOOR_DEG),
                        color=STYLE[key]["color"], alpha=0.15, lw=0, zorder=0)
    ax.set_yscale("log")
    ax.set_xlim(-90, 90)
    ax.set_xlabel("true ZYX pitch (deg)")
    ax.set_ylabel("attitude error (deg)")
    ax.set_title(f"all runs, {TITLES[variant]}: median per {PITCH_BIN_DEG:g} deg of pitch, 10-90 % band",
                 fontsize=9)
    ax.legend(loc="upper center", fontsize=7)


def plot_attitude(study: AttitudeStudy, path: Path) -> Path:
    """The attitude error of run 0 against time (with its true pitch) and of every run against
    the true pitch, with and without the gates, log scale (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 8.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2)
    for col, variant in enumerate((GATED, PLAIN)):
        _error_against_time(axes[0, col], axes[0, col].twinx(), study, variant)
        _error_against_pitch(axes[1, col], study, variant)
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    s = study.summary
    fig.suptitle(f"All-attitude study: a free rigid body looping through pitch ±90°, {s['runs']} runs of "
                 f"{s['duration_s']:g} s, seed {s['seed']}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, DPI)


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def summary_text(summary: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    lines = [f"all-attitude study: {summary['runs']} runs of {summary['duration_s']:g} s, seed {summary['seed']}; "
             f"diverged: mean error over the last {FINAL_WINDOW_S:g} s > {DIVERGED_DEG:g} deg or not finite, "
             f"lost track: error > {DIVERGED_DEG:g} deg at some step"]
    for variant in (GATED, PLAIN):
        lines.append(f" {TITLES[variant]}:")
        for key, e in _variant(summary, variant).items():
            a, nr, mx = e["att_rmse_deg"], e["att_rmse_near_singularity_deg"], e["att_max_deg"]
            lines.append(f"  {key:<10} attitude RMSE {_fmt(a['mean'])} deg [{_fmt(a['ci95'][0])}, "
                         f"{_fmt(a['ci95'][1])}], within {NEAR_SINGULAR_DEG:g} deg of ±90° {_fmt(nr['mean'])} deg, "
                         f"max {_fmt(mx['mean'])} deg; diverged {e['diverged_runs']}, lost track "
                         f"{e['lost_track_runs']} of {summary['runs']}; attitude updates rejected "
                         f"{e['gate_rejections']['attitude']}, resets {e['resets']['attitude']}")
    return "\n".join(lines)


def run_and_write(runs: int, seed: int, out: Path, duration_s: float = DEFAULT_DURATION_S,
                  progress: bool = True, config: SimConfig | None = None) -> tuple[str, list[Path]]:
    """``qukf study attitude``: run and write ``attitude.json`` and ``attitude.png`` into ``out``;
    ``config`` the world (vehicle, sample time, sensors; default the transport's)."""
    study = run_attitude_study(runs, seed, duration_s, progress, world=config)
    paths = [write_study_json(out / "attitude.json", study.summary), plot_attitude(study, out / "attitude.png")]
    return summary_text(study.summary), paths
