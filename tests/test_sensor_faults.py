"""Faults of the simulated sensors: dropouts (runs of NaN samples) and outliers (spikes), drawn
from the run's generator after everything else, and what a run makes of them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qukf.configio import ConfigError
from qukf.runs.run import RunConfig, run_scenario
from qukf.sim import SensorConfig, SimConfig, TruthEstimator, hover_scenario, simulate
from qukf.sim.config import SensorFaultConfig
from qukf.sim.sensors import draw_faults, draw_noise, simulated_set, with_faults

T_S = 0.01
N_STEPS = 100_000
RATE_HZ = 0.5
MEAN_S = 0.2
# Sample statistics of N_STEPS draws within this (relative) of what the rates give.
RATE_RTOL = 0.2
SHORT_S = 3.0


def _sensors(**kw: float) -> SensorConfig:
    return SensorConfig(faults=SensorFaultConfig(**kw))


def test_dropouts_start_at_their_rate_and_last_their_mean() -> None:
    sensors = _sensors(dropout_rate_hz=RATE_HZ, dropout_mean_s=MEAN_S)
    f = draw_faults(np.random.default_rng(1), N_STEPS, sensors, T_S)
    G = len(simulated_set(sensors).units)
    assert f.dropped.shape == (N_STEPS, G) and not f.dropped[0].any()
    assert not f.spike.any()  # no outliers asked for
    for g in range(G):
        d = f.dropped[:, g].astype(np.int8)
        runs = np.flatnonzero(np.diff(np.r_[0, d]) == 1).size
        # Dropouts that overlap merge, so the runs are fewer and longer than the draws.
        expected_runs = RATE_HZ * N_STEPS * T_S / (1.0 + RATE_HZ * MEAN_S)
        assert runs == pytest.approx(expected_runs, rel=RATE_RTOL)
        assert d.sum() * T_S / runs == pytest.approx(MEAN_S + T_S / 2, rel=RATE_RTOL)


def test_outliers_are_spikes_of_their_size() -> None:
    sensors = _sensors(outlier_probability=0.05, outlier_sigma=20.0)
    f = draw_faults(np.random.default_rng(2), N_STEPS, sensors, T_S)
    s = simulated_set(sensors)
    std = s.simulation_std()
    assert not f.dropped.any()
    for name in s.names:
        cols = s.noise_slices[name]
        norms = np.linalg.norm(f.spike[:, cols] / std[cols], axis=1)
        hit = norms > 0.0
        assert hit.mean() == pytest.approx(0.05, rel=RATE_RTOL) and not hit[0]
        np.testing.assert_allclose(norms[hit], 20.0, rtol=1e-12)


def test_faults_go_into_the_sensor_columns_only() -> None:
    sensors = _sensors(dropout_rate_hz=RATE_HZ, dropout_mean_s=MEAN_S, outlier_probability=0.05,
                       outlier_sigma=10.0)
    s = simulated_set(sensors)
    rng = np.random.default_rng(3)
    noise = draw_noise(rng, 2000, sensors, 8)
    f = draw_faults(rng, 2000, sensors, T_S)
    out = with_faults(noise, f, sensors)
    np.testing.assert_array_equal(out[:, s.noise_dim:], noise[:, s.noise_dim:])  # the rotor speeds' noise
    for g, name in enumerate(s.names):
        cols = out[:, s.noise_slices[name]]
        assert np.all(np.isnan(cols[f.dropped[:, g]]))
        kept = ~f.dropped[:, g]
        np.testing.assert_array_equal(cols[kept], (noise[:, : s.noise_dim] + f.spike)[kept][:, s.noise_slices[name]])
    assert np.isnan(out).any() and (f.spike != 0.0).any()


def test_no_faults_draws_nothing_and_changes_nothing() -> None:
    """A run without faults is the run it was before faults existed: the same draws, the same
    records; with faults the other draws stay the same too (the faults are drawn last)."""
    cfg = SimConfig(duration_s=SHORT_S)
    plain = simulate(cfg, hover_scenario(), TruthEstimator(cfg), progress=False)
    faulty_cfg = dataclasses.replace(cfg, sensors=_sensors(dropout_rate_hz=1.0, dropout_mean_s=0.1))
    faulty = simulate(faulty_cfg, hover_scenario(), TruthEstimator(faulty_cfg), progress=False)
    dropped = np.isnan(faulty.y_meas)
    assert dropped.any() and not dropped[0].any()
    np.testing.assert_array_equal(faulty.y_meas[~dropped], plain.y_meas[~dropped])


def test_a_run_with_dropouts_and_outliers_stays_finite() -> None:
    """The estimators leave the dropped samples out and gate the spikes: every estimate finite,
    the dropped samples counted as skipped and the spikes as rejected."""
    faults = SensorFaultConfig(dropout_rate_hz=1.0, dropout_mean_s=0.2, outlier_probability=0.02,
                               outlier_sigma=50.0)
    config = dataclasses.replace(RunConfig(duration_s=SHORT_S), sensors=SensorConfig(faults=faults))
    health: dict[str, dict[str, object]] = {}
    result, _ = run_scenario(config, hover_scenario(), progress=False, health_out=health,
                             estimators=["qukf-coupled", "ekf-paper"])
    assert np.isnan(result.y_meas).any()
    for name, series in result.estimates.items():
        for part in (series.q, series.r, series.v, series.omega, series.wrench):
            assert np.all(np.isfinite(part)), name
        h = health[name]
        assert int(h["skipped"]) > 0 and sum(h["rejected"].values()) > 0  # type: ignore[attr-defined]
    assert result.tracking_error_rms_m() < 0.05


def test_bad_fault_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"^outlier_probability: must lie in \[0, 1\]"):
        SensorFaultConfig(outlier_probability=1.5)
    with pytest.raises(ConfigError, match=r"^dropout_rate_hz: must be finite and >= 0"):
        SensorFaultConfig(dropout_rate_hz=-1.0)
