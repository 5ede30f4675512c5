"""Wrench estimation end to end: accuracy on the default scenario, convergence after
the ramps, unbiasedness with no human wrench, and the written outputs."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from qukf.estimators import ESTIMATOR_NAMES
from qukf.runs import metrics as mx
from qukf.runs.outputs import write_outputs
from qukf.runs.run import RunConfig, build_metrics, run_scenario
from qukf.sim.loop import SimResult
from qukf.sim.scenario import Scenario, Segment, default_scenario, hover_scenario

# What qukf-coupled must reach on the default scenario: force and yaw-torque RMSE, convergence time.
FORCE_RMSE_MAX_N = 0.5
TORQUE_Z_RMSE_MAX_NM = 0.05
CONVERGENCE_MAX_S = 1.0
# Unbiasedness: the mean estimated force lies within this many standard errors of zero.
BIAS_STANDARD_ERRORS = 3.0
# Batches for the standard error of a time average of an autocorrelated series (batch means).
N_BATCHES = 20
# A figure is "not blank" if its pixels vary by at least this much (RGB in [0, 1]).
MIN_PIXEL_STD = 0.05

SEED = 0


@pytest.fixture(scope="module")
def default_run() -> tuple[SimResult, dict]:
    config = RunConfig(seed=SEED)
    health: dict = {}
    result, wall_s = run_scenario(config, default_scenario(), "qukf-coupled", progress=False, health_out=health)
    return result, build_metrics(result, config, wall_s, health)


def test_coupled_qukf_accuracy_on_the_default_scenario(default_run: tuple[SimResult, dict]) -> None:
    _, metrics = default_run
    rmse = metrics["filters"]["qukf-coupled"]["rmse"]
    for axis in ("Fx", "Fy", "Fz"):
        assert rmse[axis] < FORCE_RMSE_MAX_N, (axis, rmse[axis])
    assert rmse["Mz"] < TORQUE_Z_RMSE_MAX_NM
    # The same stream reaches every estimator: each has its own series, all finite.
    for name in ESTIMATOR_NAMES:
        assert np.all(np.isfinite(list(metrics["filters"][name]["rmse"].values())))


def test_paper_mode_is_the_noisier_one(default_run: tuple[SimResult, dict]) -> None:
    """tau_hat = Upsilon + delta chi_dot amplifies the velocity noise."""
    _, metrics = default_run
    f = metrics["filters"]
    for axis in ("Fx", "Fy", "Fz"):
        assert f["qukf-paper"]["rmse"][axis] > 2.0 * f["qukf-coupled"]["rmse"][axis]


def test_convergence_after_each_ramp_of_a_push() -> None:
    """A shortened scenario (the default's first push and release): t_c < 1 s after each ramp."""
    push = Scenario(segment=(Segment(name="push forward", start_s=2.0, end_s=10.0, Fx=2.0),))
    config = RunConfig(seed=SEED, duration_s=14.0)
    result, _ = run_scenario(config, push, "qukf-coupled", progress=False)
    _, ramps = mx.convergence_times(result.to_arrays(), "qukf-coupled")
    assert [r["component"] for r in ramps] == ["Fx", "Fx"]
    for r in ramps:
        assert float(r["t_c"]) < CONVERGENCE_MAX_S, r


def test_estimators_are_unbiased_without_a_human() -> None:
    """Hover with truth feedback, so that every estimator sees the same, wrench-free flight."""
    config = RunConfig(seed=3, duration_s=30.0)
    result, _ = run_scenario(config, hover_scenario(), "truth", progress=False)
    assert np.all(result.wrench_true == 0.0)
    skip = 200  # the first 2 s: the filters settle from P0
    for name in ESTIMATOR_NAMES:
        force = result.estimates[name].wrench[skip:, :3]
        batches = np.array_split(force, N_BATCHES)
        means = np.array([b.mean(axis=0) for b in batches])
        standard_error = means.std(axis=0, ddof=1) / np.sqrt(N_BATCHES)
        assert np.all(np.abs(force.mean(axis=0)) < BIAS_STANDARD_ERRORS * standard_error), (
            name, force.mean(axis=0), standard_error)


def test_outputs_have_the_documented_layout(default_run: tuple[SimResult, dict], tmp_path: Path) -> None:
    result, metrics = default_run
    paths = write_outputs(result, metrics, tmp_path)
    assert {p.name for p in paths} == {"timeseries.npz", "metrics.json", "table.md", "fig3_trajectory.png",
                                       "fig4_position_velocity.png", "fig5_attitude_rates.png", "fig6_wrench.png"}
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["seed"] == SEED and m["in_loop"] == "qukf-coupled" and isinstance(m["version"], str)
    assert m["config"]["estimator"]["delta"] == 72.0 and "plant" in m["config"]
    assert set(m["filters"]) == set(ESTIMATOR_NAMES)
    for f in m["filters"].values():
        assert list(f["rmse"]) == ["x", "y", "z", "vx", "vy", "vz", "p", "q", "r", "att_deg",
                                   "Fx", "Fy", "Fz", "Mx", "My", "Mz"]
        assert {"Fx", "Fy", "Fz", "Mz", "mean"} <= set(f["t_c"])
        assert f["update_us_median"] > 0.0
        assert set(f["health"]) >= {"rejected", "resets", "repairs", "skipped"}
    table = (tmp_path / "table.md").read_text()
    assert "| Mx (N m) |" in table and "| attitude (deg) |" in table
    with np.load(tmp_path / "timeseries.npz") as z:
        for name in ESTIMATOR_NAMES:
            k = name.replace("-", "_")
            assert z[f"{k}_wrench"].shape == (6500, 6) and z[f"{k}_q"].shape == (6500, 4)
        for k in ("t", "r_true", "v_true", "q_true", "omega_true", "wrench_true", "r_ref", "rotor_thrust",
                  "u_applied", "y_meas"):
            assert z[k].shape[0] == 6500
    for p in paths:
        if p.suffix == ".png":
            img = matplotlib.image.imread(p)[..., :3]
            assert img.std() > MIN_PIXEL_STD, p.name


def test_run_config_round_trips_through_toml(tmp_path: Path) -> None:
    from qukf.configio import ConfigError, dump_toml
    from qukf.runs.run import load_run_config

    path = tmp_path / "run.toml"
    path.write_text("seed = 7\n[estimator]\ndelta = 50.0\n[estimator.coupled.q]\nF_h = [0.2, 0.2, 0.2]\n")
    cfg = load_run_config(path)
    assert cfg.seed == 7 and cfg.estimator.delta == 50.0 and cfg.estimator.coupled.q == {"F_h": (0.2, 0.2, 0.2)}
    assert cfg.estimator.coupled.sigma0 == RunConfig().estimator.coupled.sigma0  # the rest: defaults
    dump_toml(cfg, tmp_path / "again.toml")
    assert load_run_config(tmp_path / "again.toml") == cfg
    path.write_text("[estimator]\ndeltaa = 50.0\n")
    with pytest.raises(ConfigError, match=r"estimator\.deltaa: unknown key"):
        load_run_config(path)
