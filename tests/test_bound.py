"""``qukf bound`` (:mod:`qukf.evaluation.bound`): the replayed truth, the channels' models
against the plant and against the simulator's IMU samples, the search over q, the JSON layout and the command
line. The linear filters themselves are tested in ``test_bound_linear.py``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import qukf
from qukf import quaternion as qt
from qukf.cli import main
from qukf.configio import ConfigError
from qukf.evaluation import bound as bd
from qukf.filters import linear
from qukf.runs import metrics as mx
from qukf.runs.run import RunConfig, run_scenario, scenario_or_default, with_sensors
from qukf.sim.plant import X_V, X_W
from qukf.sim.scenario import Scenario, Segment
from qukf.sim.sensors import draw_noise
from qukf.vehicles import preset

# The replay runs the plant's own arithmetic; only the stage times may differ in the last bit.
REPLAY_TOL = 1e-12
# A channel's one-step prediction of the truth, with the true wrench put in, may miss by the
# first-order hold of the attitude and rate over a 1 ms substep and by the Simpson rule used
# here for the wrench: ~1e-6 N (or N m) equivalent; this bound is 1000x below the references.
MODEL_WRENCH_TOL = 1e-4
# The ideal accelerometer integrated by the trapezoid rule over a 1 ms substep against the
# velocity change: the rule's error, h^3/12 times the jerk's rate (~1e-10 m/s here).
TRAPEZOID_TOL_M_S = 1e-8
# Composing ten 1 ms known-input increments into one 10 ms increment: rounding only.
COMPOSE_TOL = 1e-13
# The attitude noise recovered from q_meas against the draw: rounding of exp and log.
NOISE_TOL_RAD = 1e-12
# The accelerometer channel's measurement against its model at the truth, without white
# noise: the replayed attitude against the simulator's (REPLAY_TOL) on a ~10 m/s^2 reading.
IMU_CHANNEL_TOL_M_S2 = 1e-10
SHORT_S = 3.0


def short_scenario() -> Scenario:
    return Scenario(ramp_s=0.5, segment=(Segment(name="all at once", start_s=0.3, end_s=2.6, Fx=1.5, Fy=-1.0,
                                                 Fz=0.8, Mx=0.05, My=-0.03, Mz=0.1),))


@pytest.fixture(scope="module")
def run() -> tuple:
    config = RunConfig(duration_s=SHORT_S)
    scenario = short_scenario()
    result, _ = run_scenario(config, scenario, progress=False, estimators=("qukf-coupled",))
    return config, scenario, result


@pytest.fixture(scope="module")
def run_imu() -> tuple:
    """The short run with the IMU (its estimators fuse it)."""
    config = with_sensors(RunConfig(duration_s=SHORT_S), "paper+imu")
    scenario = short_scenario()
    result, _ = run_scenario(config, scenario, progress=False, estimators=("qukf-coupled",))
    return config, scenario, result


@pytest.fixture(scope="module")
def run_imu_ideal() -> tuple:
    """The short run with an IMU without white noise (its biases are drawn)."""
    config = with_sensors(RunConfig(duration_s=SHORT_S), "paper+imu")
    zero = {"accelerometer": (0.0, 0.0, 0.0), "gyro": (0.0, 0.0, 0.0)}
    config = dataclasses.replace(config, sensors=dataclasses.replace(config.sensors, variance=zero))
    scenario = short_scenario()
    result, _ = run_scenario(config, scenario, progress=False, estimators=("ekf-coupled",))
    return config, scenario, result


@pytest.fixture(scope="module")
def run_tilted_inertia() -> tuple:
    """A plant whose inertia has products of inertia, so the other torques reach omega_z."""
    J = ((3.227, 0.0, 0.05), (0.0, 0.061, 0.0), (0.05, 0.0, 3.277))
    config = RunConfig(duration_s=SHORT_S, vehicle=dataclasses.replace(preset("transport"), inertia_kg_m2=J))
    scenario = short_scenario()
    result, _ = run_scenario(config, scenario, progress=False, estimators=("qukf-coupled",))
    return config, scenario, result


# --- the glue ---------------------------------------------------------------------------------
def test_body_input_of_the_four_and_six_vector_inputs() -> None:
    u4 = np.array([[34.2, 0.1, -0.2, 0.3], [30.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(bd.body_input(u4), [[0, 0, 34.2, 0.1, -0.2, 0.3], [0, 0, 30.0, 0, 0, 0]])
    u6 = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(bd.body_input(u6), u6)
    with pytest.raises(ValueError, match="u_applied"):
        bd.body_input(np.zeros((2, 5)))


def test_replay_lands_on_the_recorded_truth(run: tuple) -> None:
    config, scenario, result = run
    nodes = bd.replay_substeps(result, config, scenario)
    x = bd.true_states(result)
    assert nodes.shape == (x.shape[0], config.plant.rk4_substeps + 1, 13)
    np.testing.assert_array_equal(nodes[:, 0], x)
    np.testing.assert_allclose(nodes[:-1, -1], x[1:], rtol=0, atol=REPLAY_TOL)
    assert np.ptp(nodes[:, :, X_W + 2]) > 1e-3  # the run turns: the check is not of a standstill


def test_attitude_noise_recovered_from_the_measurement_is_the_runs_draw(run: tuple) -> None:
    config, _, result = run
    noise = draw_noise(np.random.default_rng(config.seed), result.t.shape[0], config.sensors,
                       len(config.vehicle.rotor))
    n_att = qt.boxminus(result.y_meas[:, 0:4], result.q_true)
    np.testing.assert_allclose(n_att, noise[:, 0:3], rtol=0, atol=NOISE_TOL_RAD)  # the attitude's draws come first


# --- the channels against the plant ----------------------------------------------------------
def simpson_moments(f, t0: np.ndarray, T: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``int_t0^(t0+T) f(s) ds`` and ``int (t0 + T - s) f(s) ds`` (K,) by composite Simpson over
    ``n`` panels (``f`` maps times (K, M) to values (K, M))."""
    s = t0[:, None] + np.linspace(0.0, T, 2 * n + 1)[None, :]
    w = np.ones(2 * n + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    w *= T / (6 * n)
    fs = f(s)
    return fs @ w, (fs * (t0[:, None] + T - s)) @ w


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_force_channel_predicts_the_plant_with_the_true_force(run: tuple, axis: int) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    ch = bd.force_channel(axis, result, config, fine)
    m, T = config.vehicle.mass_kg, config.plant.sample_time_s
    t0 = result.t[:-1]
    i_f, i2_f = simpson_moments(lambda s: scenario.wrench(s)[..., axis], t0, T, config.plant.rk4_substeps)
    dv = result.v_true[1:, axis] - result.v_true[:-1, axis]
    dr = result.r_true[1:, axis] - result.r_true[:-1, axis] - T * result.v_true[:-1, axis]
    res_v = dv - ch.d[1:, 1] - i_f / m
    res_r = dr - ch.d[1:, 0] - i2_f / m
    assert np.max(np.abs(res_v)) * m / T < MODEL_WRENCH_TOL
    assert np.max(np.abs(res_r)) * 2 * m / T**2 < MODEL_WRENCH_TOL
    assert np.max(np.abs(i_f)) * m / T > 0.5  # the force is there: a sign error would show


@pytest.mark.parametrize("which", ["run", "run_tilted_inertia"])
def test_yaw_channel_predicts_the_plant_with_the_true_torque(which: str, request: pytest.FixtureRequest) -> None:
    config, scenario, result = request.getfixturevalue(which)
    fine = bd.fine_truth(result, config, scenario)
    ch = bd.yaw_channel(result, config, fine)
    T = config.plant.sample_time_s
    a_M = np.linalg.inv(np.asarray(config.vehicle.inertia))[2, 2]
    i_m, _ = simpson_moments(lambda s: scenario.wrench(s)[..., 5], result.t[:-1], T, config.plant.rk4_substeps)
    dw = result.omega_true[1:, 2] - result.omega_true[:-1, 2]
    res = dw - ch.d[1:, 1] - a_M * i_m
    assert np.max(np.abs(res)) / (a_M * T) < MODEL_WRENCH_TOL  # N m equivalent
    assert np.max(np.abs(i_m)) / T > 0.05


def test_yaw_channel_measures_the_integral_of_the_rate(run: tuple) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    ch = bd.yaw_channel(result, config, fine)
    # theta: Simpson over pairs of 1 ms substeps of the replayed omega_z.
    wz = fine.x[:, :, X_W + 2]
    h = fine.h
    per_step = (h / 3) * (wz[:, 0:-1:2] + 4 * wz[:, 1::2] + wz[:, 2::2]).sum(axis=1)
    theta = np.concatenate([[0.0], np.cumsum(per_step[:-1])])
    n_att = qt.boxminus(result.y_meas[:, 0:4], result.q_true)
    body_z = qt.to_matrix(result.q_true)[:, :, 2]
    expected = theta + np.einsum("ka,ka->k", body_z, n_att)
    np.testing.assert_allclose(ch.z[1:, 1], expected[1:], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ch.z[1:, 0], result.y_meas[1:, 9])
    assert np.all(np.isnan(ch.z[0]))  # y_0 built the prior


def test_imu_increments_compose_into_the_sample_increments(run_imu: tuple) -> None:
    config, scenario, result = run_imu
    fine = bd.fine_truth(result, config, scenario)
    samples = bd.imu_samples(result, config)
    accel, _ = bd.imu_on_grid(samples, fine)
    paper = bd.force_channel(0, result, config, fine)
    aided = bd.force_channel(0, result, config, fine, accel, samples.spec)
    n_sub = config.plant.rk4_substeps
    Phi_h, _ = linear.discretize(aided.A[:3, :3], np.zeros((3, 3)), aided.dt)
    for k in (0, 50, 150):
        acc = np.zeros(3)
        for j in range(n_sub):
            acc = Phi_h @ acc + aided.d[1 + k * n_sub + j, :3]
        np.testing.assert_allclose(acc, paper.d[k + 1], rtol=0, atol=COMPOSE_TOL)
    np.testing.assert_array_equal(aided.out_idx, np.arange(result.t.shape[0]) * n_sub)


# --- the accelerometer and the gyro -----------------------------------------------------------
def test_ideal_accelerometer_integrates_to_the_velocity_change(run: tuple) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    n_sub = fine.n_sub
    k = np.repeat(np.arange(result.t.shape[0]), n_sub + 1)
    j = np.tile(np.arange(n_sub + 1), result.t.shape[0])
    a_w = bd.specific_force_w(fine, k, j, config.vehicle.mass_kg).reshape(-1, n_sub + 1, 3)
    a_w[..., 2] -= config.plant.gravity_m_s2
    v = fine.x[:, :, X_V : X_V + 3]
    trapezoid = 0.5 * fine.h * (a_w[:, :-1] + a_w[:, 1:])
    np.testing.assert_allclose(v[:, 1:] - v[:, :-1], trapezoid, rtol=0, atol=TRAPEZOID_TOL_M_S)


def test_the_imu_channels_are_exact_on_the_simulators_own_samples(run_imu_ideal: tuple) -> None:
    # Without white noise the accelerometer channel's measurement is exactly its model at the
    # true force and bias, F_i / m + (R b)_i, and the gyro's is omega_z + b_gz: the reference
    # reads the simulator's samples with the simulator's timing (the input held over the
    # interval that ends at each sample).
    config, scenario, result = run_imu_ideal
    fine = bd.fine_truth(result, config, scenario)
    samples = bd.imu_samples(result, config)
    accel, gyro = bd.imu_on_grid(samples, fine)
    assert np.all(np.isnan(accel[0])) and np.all(np.isfinite(accel[1:]))  # no sample at t = 0
    L = accel.shape[0] - 1  # the grid's samples: up to the run's last sample time (the run has 10 more)
    F_true = scenario.wrench(result.imu.t[:L])[:, 0:3]
    bias = result.imu.bias[:L]
    for axis in range(3):
        ch = bd.force_channel(axis, result, config, fine, accel, samples.spec)
        x = np.concatenate([np.zeros((L, 2)), F_true[:, axis : axis + 1], bias[:, 0:3]], axis=1)
        predicted = np.einsum("ln,ln->l", ch.H[1:, 1], x)
        np.testing.assert_allclose(ch.z[1:, 1], predicted, rtol=0, atol=IMU_CHANNEL_TOL_M_S2)
        assert np.all(np.isnan(ch.z[0]))
    yaw = bd.yaw_channel(result, config, fine, gyro, samples.spec)
    assert yaw.states[-1] == "b_gz (rad/s)" and yaw.dt == pytest.approx(1e-3)
    np.testing.assert_allclose(yaw.z[1:, 2], result.imu.x[:L, X_W + 2] + bias[:, 5], rtol=0, atol=1e-15)
    assert np.ptp(F_true[:, 0]) > 1.0  # the force moves: the check is not of a standstill


def test_passed_imu_samples_give_the_same_channels_as_the_runs(run_imu: tuple) -> None:
    config, scenario, result = run_imu
    own, samples = bd.build_channels(result, config, scenario, "paper+imu")
    assert samples is not None
    passed, _ = bd.build_channels(result, config, scenario, "paper+imu", imu=samples)
    np.testing.assert_array_equal(own["Fy"].z, passed["Fy"].z)
    np.testing.assert_array_equal(own["Mz"].z, passed["Mz"].z)
    short = dataclasses.replace(samples, t_s=samples.t_s[:-15], accel_b=samples.accel_b[:-15],
                                gyro_b=samples.gyro_b[:-15])  # the grid needs all but the last 10
    with pytest.raises(ConfigError, match="imu samples: no finite accel_b reading"):
        bd.build_channels(result, config, scenario, "paper+imu", imu=short)
    paper_config = RunConfig(duration_s=0.2)
    paper_run, _ = run_scenario(paper_config, scenario, progress=False, estimators=("ekf-coupled",))
    with pytest.raises(ConfigError, match="the run has no IMU samples"):
        bd.build_channels(paper_run, paper_config, scenario, "paper+imu")


@pytest.mark.parametrize("rate", [300.0, 250.0, 3000.0])
def test_a_rate_off_the_plants_grid_is_refused(rate: float) -> None:
    with pytest.raises(ConfigError, match=rf"^sensors\.imu\.rate_hz: {rate:g} Hz does not divide"):
        bd.substeps_per_sample(rate, 0.001, 10)


def test_divisor_rates_are_accepted() -> None:
    assert [bd.substeps_per_sample(r, 0.001, 10) for r in (1000, 500, 200, 100)] == [1, 2, 5, 10]


def test_the_imu_options_set_the_simulation_and_the_estimators_belief() -> None:
    cfg = bd.with_imu(with_sensors(RunConfig(), "paper+imu"), 500.0, 0.1, 0.0, 0.02)
    assert cfg.sensors.imu.rate_hz == 500.0 and cfg.sensors.variance["accelerometer"] == pytest.approx((0.01,) * 3)
    assert cfg.estimator.sensors["accelerometer"].variance == pytest.approx((0.01,) * 3)
    assert cfg.sensors.imu.accel_bias_rw_m_s3 == 0.0
    assert cfg.estimator.coupled.q["accel_bias_b"] == (bd.MIN_BIAS_Q,) * 3  # floored, P stays positive definite
    assert cfg.estimator.coupled.sigma0["accel_bias_b"] == (0.02,) * 3
    assert bd.ImuSpec.of(cfg).accel_noise_m_s2 == pytest.approx(0.1)


# --- the search and the summary ----------------------------------------------------------------
def test_grid_search_picks_the_minimum_of_independent_evaluations(run: tuple) -> None:
    config, scenario, result = run
    channels, _ = bd.build_channels(result, config, scenario, "paper")
    ch = channels["Fx"]
    grid = bd.q_grid(1e-2, 1e2, per_decade=1)
    np.testing.assert_allclose(grid, [1e-2, 1e-1, 1.0, 1e1, 1e2], rtol=1e-12)
    scores = bd.search(ch, grid, lags_s=(0.1,))
    for i, q in enumerate(grid):
        causal, smooth, lags = bd.evaluate(ch, float(q), (0.1,))
        assert (scores.causal[i], scores.smoother[i], scores.fixed_lag[0.1][i]) == (causal, smooth, lags[0.1])
    rmse, q_best, edge = bd.best(scores.q, scores.causal)
    assert rmse == scores.causal.min() and q_best == grid[np.argmin(scores.causal)]
    assert edge == (np.argmin(scores.causal) in (0, grid.size - 1))
    assert bd.best(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == (1.0, 3.0, True)
    assert bd.best(np.array([1.0, 2.0, 3.0]), np.array([3.0, 1.0, 2.0])) == (1.0, 2.0, False)


def test_a_best_q_at_an_end_extends_the_grid_past_it(run: tuple) -> None:
    """A grid wholly above the best q (as for a vehicle far smaller than the transport) is
    extended downwards until every curve's minimum is inside, keeping the points searched."""
    config, scenario, result = run
    channels, _ = bd.build_channels(result, config, scenario, "paper")
    ch = channels["Fx"]
    grid = bd.q_grid(1e3, 1e4, per_decade=1)
    plain = bd.search(ch, grid, lags_s=(0.1,))
    assert bd.edges_reached(plain) == (True, False)
    ext = bd.search_extending(ch, grid, lags_s=(0.1,))
    assert bd.edges_reached(ext) == (False, False)
    assert np.all(np.diff(ext.q) > 0) and ext.q[0] < grid[0] / 10**bd.GRID_EXTENSION_DECADES * 1.0001
    keep = np.isin(ext.q, grid)
    np.testing.assert_array_equal(ext.causal[keep], plain.causal)
    i = int(np.argmin(ext.causal))
    assert ext.causal[i] == bd.evaluate(ch, float(ext.q[i]), (0.1,))[0]


def test_summary_has_its_documented_layout_and_the_estimators_ratios(run: tuple) -> None:
    config, scenario, result = run
    res = bd.run_bound(config, scenario, "paper", result=result, progress=False)
    s = json.loads(bd.to_json(res.summary))
    assert s["sensors"] == "paper" and s["seed"] == config.seed
    assert set(s["axes"]) == {"Fx", "Fy", "Fz", "Mz"}
    rmse = mx.rmse(result.to_arrays(), "qukf-coupled")
    for a, v in s["axes"].items():
        assert {"reference_causal", "reference_smoother", "best_q", "estimators", "fixed_lag", "grid",
                "unit"} <= set(v)
        assert v["reference_causal"] == min(v["grid"]["causal"])
        assert v["reference_smoother"] == min(v["grid"]["smoother"])
        assert v["best_q"] == v["grid"]["q"][int(np.argmin(v["grid"]["causal"]))]
        e = v["estimators"]["qukf-coupled"]
        assert e["rmse"] == rmse[a]
        assert e["ratio"] == pytest.approx(rmse[a] / v["reference_causal"], rel=1e-15)
        assert set(v["fixed_lag"]) == {"0.1", "0.25", "0.5"}
    assert s["units"]["rmse"]["Mz"] == "N m"
    text = bd.table_text(res.summary)
    assert "| Fx (N) |" in text and "| Mz (N m) |" in text and "N^2/s" in text


# --- the command line --------------------------------------------------------------------------
def _inputs(tmp_path: Path) -> list[str]:
    cfg = tmp_path / "short.toml"
    cfg.write_text("duration_s = 2.5\n")
    sc = tmp_path / "sc.toml"
    sc.write_text("ramp_s = 0.5\n[[segment]]\nname = 'push'\nstart_s = 0.2\nend_s = 2.2\nFx = 1.0\nMz = 0.1\n")
    return ["--config", str(cfg), "--scenario", str(sc)]


def test_cli_writes_the_json_and_the_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rc = main(["bound", *_inputs(tmp_path), "--seed", "4", "--sensors", "paper+imu", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    s = json.loads((out / "bound-paper+imu.json").read_text())
    assert s["sensors"] == "paper+imu" and s["seed"] == 4 and s["imu"]["rate_hz"] == 1000.0
    assert s["estimators_saw_imu"] is True
    assert s["imu"]["accel_noise_m_s2"] == pytest.approx(0.35) and s["imu"]["gyro_noise_rad_s"] == pytest.approx(0.015)
    assert set(s["axes"]["Fx"]["estimators"]) == {"qukf-coupled", "qukf-paper", "ekf-coupled", "ekf-paper"}
    assert (out / "bound-paper+imu.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    printed = capsys.readouterr().out
    assert "| Fz (N) |" in printed and "bound-paper+imu.json" in printed
    assert "note: the estimators of this run had no IMU" not in printed
    assert "fuse the gyro but not the accelerometer" in printed
    assert sorted(p.name for p in out.iterdir()) == ["bound-paper+imu.json", "bound-paper+imu.png"]


@pytest.mark.parametrize(("args", "message"), [
    (["--sensors", "gps"], "qukf: error: --sensors: unknown sensor set 'gps' (choose from: paper, paper+imu)"),
    (["--sensors", "paper+imu", "--imu-rate", "300"], "qukf: error: sensors.imu.rate_hz: 300 Hz does not divide"),
    (["--accel-noise", "0"], "qukf: error: --accel-noise: must be a positive number, got 0.0"),
    (["--accel-bias0", "nan"], "qukf: error: --accel-bias0: must be a non-negative number, got nan"),
    (["--seed", "-1"], "qukf: error: --seed: seed"),
    (["--vehicle", "no-such"], "qukf: error: --vehicle: no-such: no such preset or file"),
])
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["bound", *args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1
    assert not out.exists()  # refused before anything ran or was written


def test_vehicle_flies_the_scaled_scenario_and_drag_is_refused(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """``--vehicle`` replaces the config's vehicle (recorded in the JSON); a vehicle with drag,
    which the linear reference does not model, is refused before anything runs."""
    cfg = tmp_path / "short.toml"
    cfg.write_text("duration_s = 2.0\n")
    out = tmp_path / "x8"
    assert main(["bound", "--config", str(cfg), "--vehicle", "acsl-x8", "--out", str(out), "--no-progress"]) == 0
    s = json.loads((out / "bound-paper.json").read_text())
    assert s["vehicle"] == "acsl-x8" and s["axes"]["Fx"]["reference_causal"] > 0
    capsys.readouterr()
    x8 = (Path(qukf.__file__).parent / "vehicles" / "presets" / "acsl-x8.toml").read_text()
    draggy = tmp_path / "draggy.toml"
    draggy.write_text(x8.replace("drag_n_per_m_s = [0.0, 0.0, 0.0]", "drag_n_per_m_s = [0.1, 0.1, 0.0]"))
    refused = tmp_path / "refused"
    assert main(["bound", "--vehicle", str(draggy), "--out", str(refused), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: --vehicle: ") and "has drag_n_per_m_s = [0.1, 0.1, 0.0]" in err
    assert not refused.exists()
    # the same refusal from the API, before anything runs
    from qukf.sim.config import with_vehicle

    with pytest.raises(ConfigError, match=r"has drag_n_per_m_s = \[0\.1, 0\.1, 0\.0\]"):
        bd.run_bound(with_vehicle(RunConfig(), str(draggy)), scenario_or_default(None), progress=False)
