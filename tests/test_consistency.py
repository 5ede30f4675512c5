"""NEES / NIS consistency: the statistics, the bounds, the measurement streams, and
``qukf consistency`` end to end on a short run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from qukf import quaternion as qt
from qukf.cli import main
from qukf.estimators import make_estimator
from qukf.evaluation import consistency as cs
from qukf.models import MODELS, EstimatorConfig
from qukf.models.params import TUNINGS
from qukf.runs.run import RunConfig, model_params
from qukf.sim.scenario import default_scenario
from qukf.vehicles import preset

SHORT_S = 2.0
SHORT_RUNS = 3
# Run averages of chi-square draws fall inside the 95 % bounds this often, within the tolerance
# (binomial spread of STEPS draws: sd 0.007).
STEPS = 1000
FRACTION_TOL = 0.03
NEES_MEAN_REL_TOL = 0.05
EXACT_TOL = 1e-12
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def short_config(seed: int = 7) -> RunConfig:
    return dataclasses.replace(RunConfig(), duration_s=SHORT_S, seed=seed)


def test_bounds_are_the_two_sided_chi_square_quantiles_of_the_run_average() -> None:
    lo, hi = cs.chi2_bounds(50, 18)
    np.testing.assert_allclose([lo, hi], scipy.stats.chi2.ppf([0.025, 0.975], 900) / 50, rtol=EXACT_TOL)
    assert lo < 18 < hi


@pytest.mark.parametrize(("runs", "dof"), [(1, 9), (50, 18), (50, 6)])
def test_a_consistent_statistic_is_inside_95_percent_of_the_time(rng: np.random.Generator, runs: int,
                                                                  dof: int) -> None:
    draws = rng.chisquare(dof, size=(runs, STEPS))
    frac = cs.fraction_inside(draws.mean(axis=0), cs.chi2_bounds(runs, dof))
    assert frac == pytest.approx(cs.CONFIDENCE, abs=FRACTION_TOL)


def test_nees_of_gaussian_errors_averages_to_the_dimension(rng: np.random.Generator) -> None:
    d = 18
    A = rng.standard_normal((STEPS, d, d))
    P = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)
    e = np.einsum("kij,kj->ki", np.linalg.cholesky(P), rng.standard_normal((STEPS, d)))
    assert np.mean(cs.normalised_squares(e, P)) == pytest.approx(d, rel=NEES_MEAN_REL_TOL)


def test_error_states_invert_boxplus(rng: np.random.Generator) -> None:
    x_hat = np.concatenate([qt.from_rotvec(rng.normal(size=(5, 3))), rng.normal(size=(5, 15))], axis=1)
    e = rng.normal(scale=0.5, size=(5, 18))
    x_true = np.concatenate([qt.boxplus(x_hat[:, 0:4], e[:, 0:3]), x_hat[:, 4:] + e[:, 3:]], axis=1)
    np.testing.assert_allclose(cs.error_states(x_true, x_hat, MODELS["coupled"].layout), e, atol=EXACT_TOL)


def test_the_initial_estimate_is_drawn_from_p0(rng: np.random.Generator) -> None:
    config = short_config()
    x = np.r_[qt.from_rotvec([0.1, -0.2, 0.3]), 1, 2, 3, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, np.zeros(6)]
    for name in cs.CONSISTENCY_ESTIMATORS:
        probe = make_estimator(name, model_params(config), config.estimator, x)
        x_model, P0 = probe.x, probe.P
        layout = probe.model.layout
        e = np.array([cs.error_states(x_model[None, :],
                                      cs.model_truth(cs.initial_estimate(probe, x_model, rng)[None, :], probe),
                                      layout)[0] for _ in range(STEPS)])
        nees = cs.normalised_squares(e, np.broadcast_to(P0, (STEPS, *P0.shape)))
        assert np.mean(nees) == pytest.approx(P0.shape[0], rel=NEES_MEAN_REL_TOL)


def test_the_streams_are_the_closed_loops_own_measurements() -> None:
    """Measuring the recorded truth with the noise of Generator(seed) gives exactly what the
    closed loop measured with that seed: the Monte Carlo runs see the loop's sensor model."""
    config = short_config()
    truth = cs.simulate_truth(config, default_scenario())
    ys, us = cs.draw_stream(truth, config, np.random.default_rng(config.seed))
    np.testing.assert_array_equal(ys, truth.y_meas)
    np.testing.assert_array_equal(us, truth.u_measured)
    other, _ = cs.draw_stream(truth, config, np.random.default_rng([config.seed, 1]))
    assert not np.allclose(other, ys)


def test_the_paper_modes_true_upsilon_is_tau_minus_delta_chi_dot() -> None:
    config = short_config()
    x = np.r_[1.0, 0, 0, 0, 1, 2, 3, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3][None, :]
    probe = make_estimator("qukf-paper", model_params(config), config.estimator, x[0])
    upsilon = cs.model_truth(x, probe)[0, 13:]
    np.testing.assert_allclose(upsilon, x[0, 13:] - config.estimator.delta * x[0, 7:13], atol=EXACT_TOL)


def test_the_consistent_tuning_leaves_the_default_alone() -> None:
    assert RunConfig().estimator == EstimatorConfig() == EstimatorConfig.tuned("paper")
    tuned = EstimatorConfig.tuned("consistent")
    assert tuned.faults == EstimatorConfig().faults and tuned.delta == EstimatorConfig().delta
    assert set(TUNINGS) == {"paper", "consistent"}


@pytest.mark.parametrize("estimator", cs.CONSISTENCY_ESTIMATORS)
def test_qukf_consistency_writes_the_json_and_the_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        estimator: str) -> None:
    json_path = tmp_path / "c.json"
    rc = main(["consistency", "--runs", str(SHORT_RUNS), "--estimator", estimator, "--seed", "3",
               "--duration", str(SHORT_S), "--json", str(json_path), "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    data = json.loads(json_path.read_text())
    assert data["runs"] == SHORT_RUNS and data["estimator"] == estimator and data["seed"] == 3
    for k, dof in {"nees_full": 18, "nees_wrench": 6, "nis": 9}.items():
        assert 0.0 <= data[f"{k}_frac_inside"] <= 1.0
        b = data["bounds"][k]
        assert b["dof"] == dof
        np.testing.assert_allclose([b["lower"], b["upper"]], cs.chi2_bounds(SHORT_RUNS, dof), rtol=EXACT_TOL)
        assert data["mean"][k] > 0.0
    assert data["steps"] == round(SHORT_S / RunConfig().plant.sample_time_s) - 1
    assert set(data["health"]) >= {"rejected", "resets", "repairs", "skipped"}
    png = tmp_path / f"{cs.output_stem(estimator, 'paper')}.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    out = capsys.readouterr().out
    assert "of steps inside" in out and str(json_path) in out


@pytest.mark.parametrize(("args", "match"), [
    (["--runs", "0"], "runs: must be >= 1"),
    (["--estimator", "ukf-euler"], "estimator: must be one of"),
    (["--truth", "plant"], "truth: must be one of"),
    (["--tuning", "loose"], "tuning: must be one of"),
    (["--duration", "-1"], "duration_s: must be finite and > 0"),
    (["--vehicle", "nope"], "--vehicle: nope: no such preset or file"),
])
def test_bad_arguments_give_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                args: list[str], match: str) -> None:
    assert main(["consistency", *args, "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err


def test_qukf_consistency_flies_the_named_vehicle(tmp_path: Path) -> None:
    json_path = tmp_path / "c.json"
    assert main(["consistency", "--runs", "2", "--vehicle", "jmavsim-quad", "--duration", str(SHORT_S), "--json",
                 str(json_path), "--out", str(tmp_path), "--no-progress"]) == 0
    data = json.loads(json_path.read_text())
    assert data["vehicle"] == "jmavsim-quad" and data["runs"] == 2
    for k in cs.STATISTIC_NAMES:
        assert np.isfinite(data["mean"][k])
    # the streams are the vehicle's: four rotors, a 6-vector input
    cfg = dataclasses.replace(RunConfig(), vehicle=preset("jmavsim-quad"), duration_s=SHORT_S)
    truth = cs.simulate_truth(cfg, default_scenario(cfg.vehicle))
    ys, us = cs.draw_stream(truth, cfg, np.random.default_rng(0))
    assert truth.rotor_thrust.shape[1] == 4 and us.shape == (ys.shape[0], 6)
    np.testing.assert_array_equal(us, truth.u_measured)  # exact rotor speeds: the loop's own input
