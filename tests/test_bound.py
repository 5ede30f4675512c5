"""``qukf bound`` (:mod:`qukf.experiments.bound`): the replayed truth, the channels' models
against the plant, the accelerometer draw, the search over q, the JSON layout and the command
line. The linear filters themselves are tested in ``test_bound_linear.py``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.cli import main
from qukf.configio import ConfigError
from qukf.experiments import bound as bd
from qukf.experiments import linear
from qukf.experiments import metrics as mx
from qukf.experiments.run import RunConfig, run_scenario
from qukf.sim.config import PlantConfig
from qukf.sim.plant import X_V, X_W
from qukf.sim.scenario import Scenario, Segment
from qukf.sim.sensors import N_ATT, draw_noise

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
def run_tilted_inertia() -> tuple:
    """A plant whose inertia has products of inertia, so the other torques reach omega_z."""
    J = ((3.227, 0.0, 0.05), (0.0, 0.061, 0.0), (0.05, 0.0, 3.277))
    config = RunConfig(duration_s=SHORT_S, plant=PlantConfig(inertia_kg_m2=J))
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
    noise = draw_noise(np.random.default_rng(config.seed), result.t.shape[0], config.sensors)
    n_att = qt.boxminus(result.y_meas[:, 0:4], result.q_true)
    np.testing.assert_allclose(n_att, noise[:, N_ATT : N_ATT + 3], rtol=0, atol=NOISE_TOL_RAD)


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
    m, T = config.plant.mass_kg, config.plant.sample_time_s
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
    a_M = np.linalg.inv(config.plant.inertia)[2, 2]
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


def test_imu_increments_compose_into_the_sample_increments(run: tuple) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    spec = bd.ImuSpec()
    imu = bd.imu_on_grid(bd.draw_imu(fine, spec, config.plant.mass_kg, np.random.default_rng(1)), fine)
    paper = bd.force_channel(0, result, config, fine)
    aided = bd.force_channel(0, result, config, fine, imu, spec)
    n_sub = config.plant.rk4_substeps
    Phi_h, _ = linear.discretize(aided.A[:3, :3], np.zeros((3, 3)), aided.dt)
    for k in (0, 50, 150):
        acc = np.zeros(3)
        for j in range(n_sub):
            acc = Phi_h @ acc + aided.d[1 + k * n_sub + j, :3]
        np.testing.assert_allclose(acc, paper.d[k + 1], rtol=0, atol=COMPOSE_TOL)
    np.testing.assert_array_equal(aided.out_idx, np.arange(result.t.shape[0]) * n_sub)


# --- the accelerometer -------------------------------------------------------------------------
def test_ideal_accelerometer_integrates_to_the_velocity_change(run: tuple) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    n_sub = fine.n_sub
    k = np.repeat(np.arange(result.t.shape[0]), n_sub + 1)
    j = np.tile(np.arange(n_sub + 1), result.t.shape[0])
    a_w = bd.specific_force_w(fine, k, j, config.plant.mass_kg).reshape(-1, n_sub + 1, 3)
    a_w[..., 2] -= config.plant.gravity_m_s2
    v = fine.x[:, :, X_V : X_V + 3]
    trapezoid = 0.5 * fine.h * (a_w[:, :-1] + a_w[:, 1:])
    np.testing.assert_allclose(v[:, 1:] - v[:, :-1], trapezoid, rtol=0, atol=TRAPEZOID_TOL_M_S)


def test_accelerometer_draw_is_seeded_and_has_the_specified_noise(run: tuple) -> None:
    config, scenario, result = run
    fine = bd.fine_truth(result, config, scenario)
    spec = bd.ImuSpec(noise_m_s2=0.35, bias_rw_m_s3=0.0, bias0_m_s2=0.2)
    m = config.plant.mass_kg
    a = bd.draw_imu(fine, spec, m, np.random.default_rng(7))
    b = bd.draw_imu(fine, spec, m, np.random.default_rng(7))
    np.testing.assert_array_equal(a.accel_b, b.accel_b)
    k, j = np.divmod(np.rint(a.t_s / fine.h).astype(np.int64), fine.n_sub)
    ideal_b = np.einsum("mba,mb->ma", fine.R[k, j], bd.specific_force_w(fine, k, j, m))
    err = a.accel_b - ideal_b  # = the constant bias + white noise
    M = err.shape[0]
    b0 = 0.2 * np.random.default_rng(7).standard_normal(3)  # the first draw is the bias
    np.testing.assert_allclose(err.mean(axis=0), b0, atol=5 * 0.35 / np.sqrt(M))
    np.testing.assert_allclose(err.std(axis=0), 0.35, rtol=5 / np.sqrt(2 * M))


def test_passed_imu_samples_give_the_same_channels_as_the_draw(run: tuple) -> None:
    config, scenario, result = run
    drawn, samples = bd.build_channels(result, config, scenario, "paper+imu")
    assert samples is not None
    passed, _ = bd.build_channels(result, config, scenario, "paper+imu", imu_samples=samples)
    np.testing.assert_array_equal(drawn["Fy"].z, passed["Fy"].z)
    short = dataclasses.replace(samples, t_s=samples.t_s[:-5], accel_b=samples.accel_b[:-5])
    with pytest.raises(ConfigError, match="imu samples: no finite reading"):
        bd.build_channels(result, config, scenario, "paper+imu", imu_samples=short)


@pytest.mark.parametrize(("kwargs", "message"), [({"rate_hz": 300.0}, "imu.rate_hz: 300 Hz"),
                                                 ({"rate_hz": 250.0}, "imu.rate_hz: 250 Hz"),
                                                 ({"noise_m_s2": -1.0}, "imu.noise_m_s2"),
                                                 ({"bias0_m_s2": float("nan")}, "imu.bias0_m_s2")])
def test_bad_imu_specification_is_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        spec = bd.ImuSpec(**kwargs)
        bd.substeps_per_sample(spec, 0.001, 10)


def test_divisor_rates_are_accepted() -> None:
    assert [bd.substeps_per_sample(bd.ImuSpec(rate_hz=r), 0.001, 10) for r in (1000, 500, 200, 100)] == [1, 2, 5, 10]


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


def test_summary_has_the_issue_layout_and_the_estimators_ratios(run: tuple) -> None:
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
    assert s["estimators_saw_imu"] is False
    assert set(s["axes"]["Fx"]["estimators"]) == {"qukf-coupled", "qukf-paper", "ekf-coupled", "ekf-paper"}
    assert (out / "bound-paper+imu.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    printed = capsys.readouterr().out
    assert "| Fz (N) |" in printed and "bound-paper+imu.json" in printed
    assert "note: the estimators of this run had no IMU" in printed
    assert sorted(p.name for p in out.iterdir()) == ["bound-paper+imu.json", "bound-paper+imu.png"]


@pytest.mark.parametrize(("args", "message"), [
    (["--sensors", "gps"], "qukf: error: --sensors: unknown sensor set 'gps' (choose from: paper, paper+imu)"),
    (["--sensors", "paper+imu", "--imu-rate", "300"], "qukf: error: imu.rate_hz: 300 Hz does not divide"),
    (["--accel-noise", "0"], "qukf: error: imu.noise_m_s2: must be a positive number"),
    (["--seed", "-1"], "qukf: error: --seed: seed"),
])
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["bound", *args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1
    assert not out.exists()  # refused before anything ran or was written
