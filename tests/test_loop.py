"""The closed loop: hover, the default scenario with truth in the loop, the estimator
interface, reproducibility and the saved records."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from qukf import quaternion as quat
from qukf.sensors import Attitude, Position, Rate
from qukf.sim import (
    SensorConfig,
    SimConfig,
    SimResult,
    TruthEstimator,
    default_scenario,
    hover_scenario,
    load_npz,
    simulate,
)
from qukf.sim.sensors import draw_noise
from qukf.vehicles import preset

HOVER_TOL_M = 1e-3  # hovers 10 s within 1 mm
TRACKING_RMS_LIMIT_M = 0.05  # RMS position tracking error below 5 cm
EXACT_TOL = 1e-10
NOISE_STD_RTOL = 0.1  # sample deviation of 1000+ draws within 10 % of the configured one
SHORT_S = 8.0  # long enough to include the first push (5-13 s)


@cache
def _default_run() -> SimResult:
    cfg = SimConfig()
    return simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False)


class Recorder:
    """An estimator that reports a fixed state and keeps every input it was handed."""

    def __init__(self, name: str, r0: tuple[float, float, float]) -> None:
        self.name = name
        self.q_wb = quat.identity()
        self.r_w = np.array(r0, dtype=float)
        self.v_w = np.zeros(3)
        self.omega_b = np.zeros(3)
        self.wrench = np.zeros(6)
        self.ys: list[np.ndarray] = []
        self.us: list[np.ndarray] = []
        self.calls: list[str] = []

    def predict(self, u: np.ndarray) -> None:
        self.us.append(np.array(u))
        self.calls.append("p")

    def update_all(self, y: np.ndarray) -> None:
        self.ys.append(np.array(y))
        self.calls.append("u")


def test_hovers_for_ten_seconds_with_truth_in_the_loop() -> None:
    cfg = SimConfig(duration_s=10.0)
    res = simulate(cfg, hover_scenario(), TruthEstimator(cfg), progress=False)
    assert res.t.shape == (1000,)
    err = np.linalg.norm(res.r_true - np.array(cfg.r0_m), axis=1)
    assert err.max() < HOVER_TOL_M
    assert res.saturation_count == 0


def test_follows_the_default_scenario_without_saturating() -> None:
    res = _default_run()
    assert res.t.shape == (6500,)
    assert res.tracking_error_rms_m() < TRACKING_RMS_LIMIT_M
    assert res.saturation_count == 0 and res.clipped_rotor_count == 0
    assert res.peak_rotor_thrust_n() < res.rotor_limit_n
    assert res.rotor_thrust.min() > 0.0
    # The human moved the load: the admittance reference (and the load) end far from r_0.
    assert np.linalg.norm(res.r_ref[-1] - res.r_ref[0]) > 1.0
    assert np.linalg.norm(res.r_true[-1] - res.r_ref[-1]) < TRACKING_RMS_LIMIT_M


def test_truth_estimator_reports_the_true_state() -> None:
    res = _default_run()
    est = res.estimates["truth"]
    np.testing.assert_array_equal(est.r, res.r_true)
    np.testing.assert_array_equal(est.v, res.v_true)
    np.testing.assert_array_equal(est.q, res.q_true)
    np.testing.assert_array_equal(est.omega, res.omega_true)
    np.testing.assert_array_equal(est.wrench, res.wrench_true)
    np.testing.assert_allclose(res.wrench_true, default_scenario().wrench(res.t), atol=EXACT_TOL)


def test_a_run_is_bit_for_bit_repeatable_from_its_seed() -> None:
    cfg = SimConfig(duration_s=SHORT_S, seed=11)
    a = simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False).to_arrays()
    b = simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False).to_arrays()
    other = dataclasses.replace(cfg, seed=12)
    c = simulate(other, default_scenario(), TruthEstimator(other), progress=False).to_arrays()
    for key in a:
        if key.endswith("_update_us"):  # wall-clock timings, not part of the simulation
            continue
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert not np.array_equal(a["y_meas"], c["y_meas"])


def test_every_estimator_sees_the_same_stream_in_order() -> None:
    cfg = SimConfig(duration_s=SHORT_S)
    rec1, rec2 = Recorder("rec-1", cfg.r0_m), Recorder("rec-2", cfg.r0_m)
    res = simulate(cfg, default_scenario(), TruthEstimator(cfg), (rec1, rec2), progress=False)
    n = res.t.shape[0]
    for rec in (rec1, rec2):
        np.testing.assert_array_equal(np.array(rec.ys), res.y_meas)
        np.testing.assert_array_equal(np.array(rec.us), res.u_measured[:-1])  # u_{k-1} at step k
        assert rec.calls == ["u"] + ["p", "u"] * (n - 1)
        np.testing.assert_array_equal(res.estimates[rec.name].r, np.broadcast_to(rec.r_w, (n, 3)))
    assert list(res.estimates) == ["truth", "rec-1", "rec-2"]


def test_estimators_beside_do_not_touch_the_flight() -> None:
    cfg = SimConfig(duration_s=SHORT_S)
    alone = simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False)
    beside = (Recorder("x", cfg.r0_m),)
    watched = simulate(cfg, default_scenario(), TruthEstimator(cfg), beside, progress=False)
    np.testing.assert_array_equal(alone.r_true, watched.r_true)
    np.testing.assert_array_equal(alone.rotor_thrust, watched.rotor_thrust)


def test_the_in_loop_estimate_drives_the_controllers() -> None:
    # A stuck estimate that always reports hovering at r_0 never sees the push, so the load
    # drifts off under the human force while the reference stays put.
    cfg = SimConfig(duration_s=SHORT_S)
    res = simulate(cfg, default_scenario(), Recorder("stuck", cfg.r0_m), progress=False)
    np.testing.assert_allclose(res.r_ref, np.broadcast_to(cfg.r0_m, res.r_ref.shape), atol=EXACT_TOL)
    assert res.r_true[-1, 0] - cfg.r0_m[0] > 0.1


def test_measurements_have_the_configured_noise() -> None:
    res = _default_run()
    y = res.y_meas
    # The configured noise: each sensor's default (Table II's R).
    np.testing.assert_allclose(np.std(y[:, 4:7] - res.r_true, axis=0), np.sqrt(Position.variance),
                               rtol=NOISE_STD_RTOL)
    np.testing.assert_allclose(np.std(y[:, 7:10] - res.omega_true, axis=0), np.sqrt(Rate.variance),
                               rtol=NOISE_STD_RTOL)
    att = quat.boxminus(y[:, 0:4], res.q_true)  # q_meas = exp(n) ⊗ q  =>  q_meas ⊖ q = n
    np.testing.assert_allclose(np.std(att, axis=0), np.sqrt(Attitude.variance), rtol=NOISE_STD_RTOL)
    np.testing.assert_allclose(np.linalg.norm(y[:, 0:4], axis=1), 1.0, atol=EXACT_TOL)
    # exact rotor speeds (the default): the estimator input is what the rotors applied
    np.testing.assert_allclose(res.u_measured, res.u_applied, atol=EXACT_TOL)


def test_measurements_are_the_truth_plus_the_seeded_draws() -> None:
    # Every draw comes from Generator(seed); q_meas = exp(n) ⊗ q is a left perturbation, so
    # q_meas ⊖ q (= log(q_meas ⊗ q^-1)) returns n itself, not n rotated by q.
    res = _default_run()
    cfg = SimConfig()
    noise = draw_noise(np.random.default_rng(cfg.seed), cfg.n_steps, cfg.sensors, cfg.vehicle.n_rotors)
    np.testing.assert_allclose(quat.boxminus(res.y_meas[:, 0:4], res.q_true), noise[:, 0:3], atol=EXACT_TOL)
    np.testing.assert_allclose(res.y_meas[:, 4:7] - res.r_true, noise[:, 3:6], atol=EXACT_TOL)
    np.testing.assert_allclose(res.y_meas[:, 7:10] - res.omega_true, noise[:, 6:9], atol=EXACT_TOL)
    assert np.max(np.abs(quat.to_rotvec(res.q_true))) > 0.5  # the attitude moved: the check bites


def test_estimator_input_comes_from_noisy_rotor_speeds() -> None:
    cfg = SimConfig(duration_s=SHORT_S, sensors=SensorConfig(rotor_speed_var_rad2_s2=100.0))
    res = simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False)
    diff = (res.u_measured - res.u_applied)[:, 2:]  # F_z and the torques; F_x = F_y = 0 exactly
    assert np.all(np.std(diff, axis=0) > 0.0)
    np.testing.assert_array_equal(res.u_measured[:, :2], 0.0)
    # thrust noise: 8 rotors, df = 2 k_t varpi dvarpi with varpi = sqrt(f / k_t) ~ 654 rad/s
    k_t = cfg.plant.thrust_constant_n_s2
    expected = np.sqrt(8) * 2 * np.sqrt(k_t * res.rotor_thrust.mean()) * 10.0
    assert np.std(diff[:, 0]) == pytest.approx(expected, rel=NOISE_STD_RTOL)


def test_the_plant_feels_the_clipped_thrusts() -> None:
    # Rotors weak enough (5 N each, hover 4.28 N) for the default pushes to saturate them.
    t = preset("transport")
    weak = dataclasses.replace(t, rotor=tuple(dataclasses.replace(r, thrust_max_n=5.0) for r in t.rotor))
    cfg = SimConfig(duration_s=20.0, vehicle=weak)
    res = simulate(cfg, default_scenario(), TruthEstimator(cfg), progress=False)
    assert res.saturation_count > 0 and res.saturation_count == np.count_nonzero(res.clipped_rotors)
    assert res.clipped_rotor_count == res.clipped_rotors.sum()
    assert res.rotor_thrust.max() <= 5.0 and res.rotor_thrust.min() >= 0.0
    f = res.rotor_thrust
    np.testing.assert_allclose(res.u_applied, f @ weak.effectiveness().T, atol=EXACT_TOL)
    sat = np.any((f <= 0.0) | (f >= 5.0), axis=1)
    np.testing.assert_array_equal(sat, res.clipped_rotors > 0)
    assert not np.allclose(res.u_applied[sat][:, 2:], res.u_command[sat])
    assert res.last_saturation_s() == res.t[np.flatnonzero(sat)[-1]]


def test_save_and_load_npz(tmp_path: Path) -> None:
    cfg = SimConfig(duration_s=1.0, seed=5)
    res = simulate(cfg, hover_scenario(), TruthEstimator(cfg), (Recorder("qukf-coupled", cfg.r0_m),),
                   progress=False)
    path = tmp_path / "timeseries.npz"
    res.save_npz(path)
    with np.load(path) as z:
        keys = set(z.files)
        n = res.t.shape[0]
        for key, width in [("r_true", 3), ("v_true", 3), ("q_true", 4), ("omega_true", 3), ("wrench_true", 6),
                           ("r_ref", 3), ("rotor_thrust", 8), ("u_applied", 6), ("u_measured", 6),
                           ("u_command", 4), ("y_meas", 10)]:
            assert z[key].shape == (n, width), key
        assert z["t"].shape == (n,)
        for name in ("truth", "qukf_coupled"):
            for part, width in [("r", 3), ("v", 3), ("q", 4), ("omega", 3), ("wrench", 6)]:
                assert z[f"{name}_{part}"].shape == (n, width)
            assert z[f"{name}_update_us"].shape == (n,)
        assert int(z["saturation_count"]) == 0 and int(z["seed"]) == 5 and str(z["vehicle"]) == "transport"
        assert z["clipped_rotors"].shape == (n,)
    assert "qukf-coupled_r" not in keys
    back = load_npz(path)
    assert back.seed == 5 and back.in_loop == "truth" and list(back.estimates) == ["truth", "qukf-coupled"]
    for key, value in res.to_arrays().items():
        np.testing.assert_array_equal(back.to_arrays()[key], value, err_msg=key)


def test_duplicate_names_and_malformed_estimates_are_refused() -> None:
    cfg = SimConfig(duration_s=0.1)
    with pytest.raises(ValueError, match="unique"):
        simulate(cfg, hover_scenario(), TruthEstimator(cfg), (TruthEstimator(cfg),), progress=False)
    bad = Recorder("bad", cfg.r0_m)
    bad.wrench = np.zeros(3)
    with pytest.raises(TypeError, match=r"'bad': wrench must have shape \(6,\)"):
        simulate(cfg, hover_scenario(), TruthEstimator(cfg), (bad,), progress=False)
