"""Statistical consistency of the estimators: NEES and NIS over Monte Carlo runs (SPEC §10).

The truth is simulated once: the default human-guidance scenario flown with the true state in
the loop (:class:`~qukf.sim.loop.TruthEstimator`), so every run follows the same trajectory.
Each of ``N`` runs then draws fresh sensor noise from its own seeded generator,
``numpy.random.default_rng([seed, run])``, measures the recorded truth with it (SPEC §5:
attitude, position, rate, and the input rebuilt from the rotor speeds, exactly as the closed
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
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from qukf import quaternion as qt
from qukf._jit import jit
from qukf.configio import ConfigError
from qukf.estimators import make_estimator, parse_name
from qukf.estimators.wrench import wrench_of
from qukf.experiments.run import RunConfig, load_run_config, model_params
from qukf.models.params import TUNINGS, EstimatorConfig, Tuning
from qukf.models.transport import (
    E_OMEGA,
    E_R,
    E_ROT,
    E_V,
    NE,
    NR,
    NW,
    state_from_physical,
    wrench_jacobian,
)
from qukf.sim.allocation import N_WRENCH, allocation_arrays
from qukf.sim.config import with_vehicle
from qukf.sim.loop import SimResult, TruthEstimator, simulate
from qukf.sim.scenario import Scenario, default_scenario
from qukf.sim.sensors import N_MEAS, draw_noise, measure_into, measured_input_into

Array = NDArray[np.float64]

DEFAULT_RUNS = 50
DEFAULT_SEED = 0
DEFAULT_ESTIMATOR = "qukf-coupled"
CONSISTENCY_ESTIMATORS = ("qukf-paper", "qukf-coupled")
CONFIDENCE = 0.95
STATISTICS: dict[str, int] = {"nees_full": NE, "nees_wrench": NW, "nis": NR}  # name -> dof
# The blocks of the error state, for the diagnostic NEES per block (3 dof each); "force" and
# "torque" are the wrench states: Upsilon's halves in the paper mode.
BLOCKS: dict[str, slice] = {"attitude": E_ROT, "position": E_R, "velocity": E_V, "rate": E_OMEGA,
                            "force": slice(12, 15), "torque": slice(15, 18)}
DPI = 110


# --- the truth and the measurement streams ------------------------------------------------
def simulate_truth(config: RunConfig, scenario: Scenario) -> SimResult:
    """The scenario flown once with the true state in the loop (no estimator beside it)."""
    return simulate(config, scenario, TruthEstimator(config), (), progress=False)


def true_physical_states(truth: SimResult) -> Array:
    """``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (N, 19) of every step of ``truth``."""
    return np.concatenate([truth.q_true, truth.r_true, truth.v_true, truth.omega_true, truth.wrench_true],
                          axis=1)


@jit
def measure_stream(x_true: Array, f_rotor: Array, noise: Array, k_t: float, mix: Array, config: Array,
                   ys: Array, us: Array) -> None:
    """Measurements ``ys`` (N, 10) of the true states ``x_true`` (N, >= 13, layout
    ``[q, r, v, omega, ...]``) and estimator inputs ``us`` (N, 6) rebuilt from the measured
    speeds of the rotor thrusts ``f_rotor`` (N, n), with the noise rows ``noise`` (N, ·) of
    :func:`qukf.sim.sensors.draw_noise` (exactly what the closed loop does, SPEC §5)."""
    for k in range(x_true.shape[0]):
        measure_into(x_true[k, :13], noise[k], ys[k])
        measured_input_into(f_rotor[k], noise[k], k_t, mix, config, us[k])


def draw_stream(truth: SimResult, config: RunConfig, rng: np.random.Generator) -> tuple[Array, Array]:
    """One run's measurements ``y`` (N, 10) and inputs ``u`` (N, 6) of ``truth``, noise from ``rng``."""
    n = truth.t.shape[0]
    alloc = allocation_arrays(config.vehicle, config.plant)
    noise = draw_noise(rng, n, config.sensors, alloc.n_rotors)
    ys, us = np.empty((n, N_MEAS)), np.empty((n, N_WRENCH))
    x_true = true_physical_states(truth)
    measure_stream(x_true, truth.rotor_thrust, noise, alloc.k_t, alloc.mix, alloc.config, ys, us)
    return ys, us


# --- one run's statistics -----------------------------------------------------------------
def error_states(x_true: Array, x_hat: Array) -> Array:
    """``x_true ⊖ x_hat`` (N, 18) of model states (N, 19): rotation vector, then differences."""
    return np.concatenate([qt.boxminus(x_true[:, 0:4], x_hat[:, 0:4]), x_true[:, 4:] - x_hat[:, 4:]], axis=1)


def normalised_squares(e: Array, P: Array) -> Array:
    """``e_k^T P_k^-1 e_k`` (N,) for ``e`` (N, d) and ``P`` (N, d, d)."""
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])


@dataclass
class RunStatistics:
    """NEES and NIS of one run, (N,) each (NaN at k = 0, before the first update), the NEES of
    each 3-dof block of the error state (:data:`BLOCKS`), and the estimator's health counters
    at the end."""

    nees_full: Array
    nees_wrench: Array
    nis: Array
    blocks: dict[str, Array]
    health: dict[str, Any]


def initial_estimate(x_true_model: Array, P0: Array, args: Array, rng: np.random.Generator) -> Array:
    """A physical initial estimate (19,) drawn around the true model state (19,): ``x ⊕ e``,
    ``e ~ N(0, P0)`` (18,), so that the filter's ``P0`` is the initial error's covariance."""
    e = np.linalg.cholesky(P0) @ rng.standard_normal(NE)
    x = np.concatenate([qt.boxplus(x_true_model[0:4], e[0:3]), x_true_model[4:] + e[3:]])
    return np.concatenate([x[:13], wrench_of(x, args)])


def run_estimator(name: str, config: RunConfig, x0: Array, x_true_model: Array, ys: Array,
                  us: Array) -> RunStatistics:
    """Run ``name`` from the physical initial state ``x0`` (19,) on one stream and score it.

    ``x_true_model`` (N, 19) true states in the estimator's model layout, ``ys`` (N, 10),
    ``us`` (N, 6): ``us[k - 1]`` acts over step k.
    """
    n = ys.shape[0]
    est = make_estimator(name, model_params(config), config.estimator, x0)
    xs, Ps = np.empty((n, 19)), np.empty((n, NE, NE))
    nus, Ss = np.full((n, NR), np.nan), np.full((n, NR, NR), np.nan)
    Ss[0] = np.eye(NR)
    xs[0], Ps[0] = est.x, est.P
    for k in range(1, n):
        est.predict(us[k - 1])
        est.update(ys[k])
        xs[k], Ps[k] = est.x, est.P
        nu, S = est.innovation, est.S
        if nu is not None and S is not None:
            nus[k], Ss[k] = nu, S
    W = wrench_jacobian(est.args)
    e = error_states(x_true_model, xs)
    e_w = e @ W.T
    P_w = np.einsum("ij,kjl,ml->kim", W, Ps, W)
    full, wr, nis = normalised_squares(e, Ps), normalised_squares(e_w, P_w), normalised_squares(nus, Ss)
    blocks = {b: normalised_squares(e[:, s], Ps[:, s, s]) for b, s in BLOCKS.items()}
    for a in (full, wr, nis, *blocks.values()):
        a[0] = np.nan
    return RunStatistics(full, wr, nis, blocks, est.health)


def model_truth(x_phys: Array, args: Array) -> Array:
    """True states (N, 19) in the model layout of ``args`` (paper mode: ``Upsilon``)."""
    return np.array([state_from_physical(x, args) for x in x_phys])


# --- bounds and summary --------------------------------------------------------------------
def chi2_bounds(runs: int, dof: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Two-sided bounds of the run average of ``runs`` chi-square(``dof``) statistics."""
    # chi2.ppf(p, k) is 2 gammaincinv(k / 2, p), bit for bit, without importing scipy.stats.
    from scipy.special import gammaincinv

    a = 0.5 * (1.0 - confidence)
    lo, hi = 2 * gammaincinv((runs * dof) / 2, np.array([a, 1.0 - a])) / runs
    return float(lo), float(hi)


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
                    scenario: Scenario | None = None, progress: bool = True) -> ConsistencyResult:
    """NEES/NIS of ``estimator`` over ``runs`` Monte Carlo runs (see the module docstring)."""
    if estimator not in CONSISTENCY_ESTIMATORS:
        raise ConfigError(f"estimator: must be one of {list(CONSISTENCY_ESTIMATORS)}, got {estimator!r}")
    if runs < 1:
        raise ConfigError(f"runs: must be >= 1, got {runs}")
    if seed < 0:
        raise ConfigError(f"seed: must be >= 0, got {seed}")
    if tuning not in TUNINGS:
        raise ConfigError(f"tuning: must be one of {list(TUNINGS)}, got {tuning!r}")
    t0 = time.perf_counter()
    cfg = with_tuning(config if config is not None else RunConfig(), tuning)
    truth = simulate_truth(cfg, scenario if scenario is not None else default_scenario(cfg.vehicle))
    x_phys = true_physical_states(truth)
    probe = make_estimator(estimator, model_params(cfg), cfg.estimator, x_phys[0])
    x_model = model_truth(x_phys, probe.args)
    P0 = probe.P
    sums = {k: np.zeros(x_phys.shape[0]) for k in (*STATISTICS, *BLOCKS)}
    healths = []
    for i in tqdm(range(runs), disable=not progress, desc="consistency", unit="run"):
        rng = np.random.default_rng([seed, i])
        ys, us = draw_stream(truth, cfg, rng)
        x0 = initial_estimate(x_model[0], P0, probe.args, rng)
        r = run_estimator(estimator, cfg, x0, x_model, ys, us)
        for k in STATISTICS:
            sums[k] += getattr(r, k)
        for b in BLOCKS:
            sums[b] += r.blocks[b]
        healths.append(r.health)
    means = {k: sums[k] / runs for k in STATISTICS}
    bounds = {k: chi2_bounds(runs, dof) for k, dof in STATISTICS.items()}
    ramps = ramp_steps(truth.wrench_true)
    summary: dict[str, Any] = {
        "runs": runs,
        "estimator": estimator,
        "tuning": tuning,
        "seed": seed,
        **{f"{k}_frac_inside": fraction_inside(means[k], bounds[k]) for k in STATISTICS},
        "bounds": {k: {"dof": STATISTICS[k], "lower": lo, "upper": hi, "confidence": CONFIDENCE}
                   for k, (lo, hi) in bounds.items()},
        "mean": {k: float(np.nanmean(means[k])) for k in STATISTICS},
        "median": {k: float(np.nanmedian(means[k])) for k in STATISTICS},
        "steps": int(np.sum(np.isfinite(means["nis"]))),
        "ramp_steps": int(np.sum(ramps[1:])),
        "nees_block_mean": block_means({b: sums[b] / runs for b in BLOCKS}, ramps),
        "vehicle": cfg.vehicle.name,
        "duration_s": float(truth.t[-1] + cfg.plant.sample_time_s),
        "noise": dataclasses.asdict(cfg.estimator.noise(parse_name(estimator)[1])),
        "health": sum_health(healths),
        "wall_s": time.perf_counter() - t0,
    }
    return ConsistencyResult(truth.t, means, bounds, ramps, summary)


# --- outputs -------------------------------------------------------------------------------
LABELS = {"nees_full": "NEES, full state (18 dof)", "nees_wrench": "NEES, wrench (6 dof)",
          "nis": "NIS, measurement (9 dof)"}


def plot_consistency(result: ConsistencyResult, path: Path) -> Path:
    """The run-averaged NEES/NIS over time with the 95 % bounds shaded (PNG)."""
    s = result.summary
    fig, axes = plt.subplots(len(STATISTICS), 1, figsize=(9, 8), sharex=True)
    edges = np.flatnonzero(np.diff(np.r_[0, result.ramps.astype(np.int8), 0]))
    for ax, k in zip(axes, STATISTICS, strict=True):
        lo, hi = result.bounds[k]
        for j, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
            ax.axvspan(result.t[a], result.t[b - 1], color="0.85", lw=0, label="wrench ramps" if j == 0 else None)
        ax.axhspan(lo, hi, color="tab:green", alpha=0.25, label=f"{100 * CONFIDENCE:.0f} % bounds")
        ax.axhline(STATISTICS[k], color="tab:green", lw=0.8)
        ax.plot(result.t, result.means[k], color="tab:blue", lw=0.7, label=f"mean over {s['runs']} runs")
        ax.set_yscale("log")
        ax.set_ylabel(f"{k.split('_')[0].upper()} (-)")
        ax.set_title(f"{LABELS[k]}: {100 * s[f'{k}_frac_inside']:.1f} % of steps inside", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{s['estimator']}, {s['tuning']} tuning, {s['runs']} runs, seed {s['seed']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def summary_text(summary: Mapping[str, Any]) -> str:
    """A few lines for the terminal."""
    lines = [f"consistency of {summary['estimator']} ({summary['tuning']} tuning), {summary['runs']} runs, "
             f"seed {summary['seed']}, {summary['steps']} steps each:"]
    for k, dof in STATISTICS.items():
        b = summary["bounds"][k]
        lines.append(f"  {LABELS[k]:<28} mean {summary['mean'][k]:9.3g} (dof {dof}), 95 % bounds "
                     f"[{b['lower']:.3g}, {b['upper']:.3g}]: {100 * summary[f'{k}_frac_inside']:5.1f} % "
                     "of steps inside")
    lines.append(f"  wall time {summary['wall_s']:.1f} s")
    return "\n".join(lines)


def write_json(summary: Mapping[str, Any], path: Path) -> Path:
    """The summary as JSON: ``{"runs", "nees_full_frac_inside", "nees_wrench_frac_inside",
    "nis_frac_inside", "bounds": {statistic: {"dof", "lower", "upper", "confidence"}}, ...}``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


# --- the command line: ``qukf consistency`` --------------------------------------------------
def add_parser(sub: Any, default_out: str) -> None:
    """Add the ``consistency`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("consistency", help="NEES and NIS over seeded Monte Carlo runs, against 95 %% "
                       "chi-square bounds")
    p.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"Monte Carlo runs (default {DEFAULT_RUNS})")
    p.add_argument("--estimator", default=DEFAULT_ESTIMATOR,
                   help=f"one of: {', '.join(CONSISTENCY_ESTIMATORS)} (default {DEFAULT_ESTIMATOR})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"run i draws its noise from default_rng([seed, i]) (default {DEFAULT_SEED})")
    p.add_argument("--tuning", default="paper", help=f"noise tuning, one of: {', '.join(TUNINGS)} (default paper)")
    p.add_argument("--config", type=Path, help="run configuration (TOML); default: built-in")
    p.add_argument("--vehicle", help="vehicle: a preset name (see `qukf vehicles`) or a vehicle file (TOML); "
                   "overrides the config's (default transport)")
    p.add_argument("--duration", type=float, help="seconds of the scenario to use (default: all of it)")
    p.add_argument("--json", type=Path, help="summary file (default: OUT/consistency-ESTIMATOR-TUNING.json)")
    p.add_argument("--out", type=Path, default=Path(default_out), help="output directory of the plot")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def output_stem(estimator: str, tuning: str) -> str:
    """``consistency-qukf-coupled-paper``: the default name of the outputs."""
    return f"consistency-{estimator}-{tuning}"


def command(args: argparse.Namespace) -> int:
    """``qukf consistency``: run, print the summary, write the JSON and the plot."""
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    if args.vehicle is not None:
        try:
            config = with_vehicle(config, args.vehicle)
        except ConfigError as exc:
            raise ConfigError(f"--vehicle: {exc}") from None
    if args.duration is not None:
        config = dataclasses.replace(config, duration_s=args.duration)
    result = run_consistency(args.runs, args.estimator, args.seed, args.tuning, config=config,
                             progress=not args.no_progress)
    stem = output_stem(args.estimator, args.tuning)
    json_path = write_json(result.summary, args.json if args.json is not None else args.out / f"{stem}.json")
    png_path = plot_consistency(result, args.out / f"{stem}.png")
    print(summary_text(result.summary))
    print(f"wrote {json_path}, {png_path}")
    return 0
