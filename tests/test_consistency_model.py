"""The positive control of the consistency study (``qukf consistency --truth model``): the truth
drawn from the estimator's own stochastic model, on which every estimator must be consistent."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from qukf._jit import python_version
from qukf.cli import main
from qukf.dispatch import argument, measure, process
from qukf.estimators import ESTIMATOR_NAMES, make_estimator
from qukf.evaluation import consistency as cs
from qukf.filters.manifold import state_boxminus
from qukf.runs.run import RunConfig, model_params

Array = NDArray[np.float64]

# The short study of the test: RUNS runs of SHORT_S s each (1000 steps).
RUNS = 10
SHORT_S = 10.0
# The criterion of consistency: a consistent estimator keeps its run-averaged NEES inside the 95 %
# bounds of chi2(RUNS dof) / RUNS on at least this fraction of the steps.
MIN_FRACTION_INSIDE = 0.90
# Sample variances of M standard-normal-scaled draws spread by sqrt(2 / M) (relative): 1.8 % for
# the 6499 residuals of a run; this is over 4 standard deviations.
VARIANCE_REL_TOL = 0.08


def config(duration_s: float = SHORT_S) -> RunConfig:
    return dataclasses.replace(RunConfig(), duration_s=duration_s)


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_the_model_truth_follows_the_models_step_with_its_q_and_r(name: str) -> None:
    """The residuals ``x_k ⊖ f(x_{k-1}, u_{k-1})`` and ``y_k ⊖ h(x_k)`` of a drawn truth have the
    filter's ``Q_k = diag(q dt)`` and ``R`` as their covariances, and the step is the model's."""
    cfg = config(65.0)
    probe = make_estimator(name, model_params(cfg), cfg.estimator, cs.hover_state(cfg))
    xs, ys, us = cs.draw_model_truth(probe, probe.x, np.asarray(cfg.r0_m), cfg.n_steps, np.random.default_rng(1))
    layout, sensors = probe.model.layout, probe.sensors
    p, s = argument(probe.params)[0], argument(sensors.record)[0]
    fx, hy = np.empty(layout.nx), np.empty(sensors.ny)
    dx, dy = np.empty((cfg.n_steps - 1, layout.n)), np.empty((cfg.n_steps - 1, sensors.my))
    for k in range(1, cfg.n_steps):
        process(xs[k - 1], us[k - 1], p, fx)
        state_boxminus(xs[k], fx, layout.nq, dx[k - 1])
        measure(xs[k], us[k - 1], p, s, hy)
        state_boxminus(ys[k], hy, sensors.nqy, dy[k - 1])
    q_k = probe.q_density * cfg.plant.sample_time_s
    np.testing.assert_allclose(np.var(dx, axis=0) / q_k, 1.0, atol=VARIANCE_REL_TOL)
    np.testing.assert_allclose(np.var(dy, axis=0) / np.diag(sensors.R), 1.0, atol=VARIANCE_REL_TOL)
    # independent draws: no correlation between the components or from one step to the next
    corr = np.corrcoef(np.c_[dx[1:], dx[:-1]].T)
    assert np.max(np.abs(corr - np.eye(corr.shape[0]))) < 0.06


def test_the_hover_hold_input_is_a_function_of_the_measurements() -> None:
    """Recomputed from the measurements alone, the input is the one the truth flew: the filter,
    which is given the measurements, knows everything the input depends on."""
    cfg = config(5.0)
    probe = make_estimator("qukf-coupled", model_params(cfg), cfg.estimator, cs.hover_state(cfg))
    r0 = np.asarray(cfg.r0_m)
    xs, ys, us = cs.draw_model_truth(probe, probe.x, r0, cfg.n_steps, np.random.default_rng(3))
    offsets = np.array([probe.sensors.y_slices[n].start for n in cs.HOLD_SENSORS], dtype=np.int64)
    gains = np.array([cs.HOLD_ATTITUDE_RAD_S, cs.HOLD_POSITION_RAD_S, cs.HOLD_DAMPING, cs.TRACKER_ALPHA,
                      cs.TRACKER_BETA])
    hold = python_version(cs.hover_hold_into)
    p = probe.params.view(np.recarray)[0]  # plain Python reads the record's fields as attributes
    tracker = np.r_[r0, 0.0, 0.0, 0.0]
    u = np.empty(6)
    for k in range(cfg.n_steps - 1):
        hold(ys[k], offsets, r0, p, cfg.plant.sample_time_s, gains, tracker, u)
        np.testing.assert_allclose(u, us[k], rtol=1e-12, atol=1e-12)
    # and it holds the hover: the truth stays near r0 and level
    assert np.max(np.abs(xs[:, 4:7] - r0)) < 0.5
    assert np.max(np.abs(xs[:, 10:13])) < 0.5


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_every_estimator_is_consistent_on_its_own_model(name: str) -> None:
    """The positive control, short: RUNS runs of SHORT_S s; NEES of the full state and of the
    wrench inside the 95 % bounds of chi2 for RUNS runs on at least 90 % of the steps (the NIS
    too)."""
    result = cs.run_consistency(RUNS, name, seed=0, config=config(), progress=False, truth="model")
    s = result.summary
    assert s["truth"] == "model" and s["runs"] == RUNS and s["steps"] == round(SHORT_S / 0.01) - 1
    for k, dof in cs.statistics_dof(make_estimator(name, model_params(config()), config().estimator,
                                                   cs.hover_state(config()))).items():
        assert s["bounds"][k]["dof"] == dof
        lo, hi = cs.chi2_bounds(RUNS, dof)
        assert (s["bounds"][k]["lower"], s["bounds"][k]["upper"]) == (lo, hi)
        assert s[f"{k}_frac_inside"] >= MIN_FRACTION_INSIDE, (k, s[f"{k}_frac_inside"])
    assert s["health"]["repairs"] == 0


def test_the_scenario_truth_is_not_consistent_where_the_model_truth_is() -> None:
    """The same estimator and tuning on the scenario's truth leave the bounds most of the time
    (the study's negative result): the control tells the filter from the truth."""
    result = cs.run_consistency(RUNS, "qukf-coupled", seed=0, config=config(), progress=False, truth="scenario")
    assert result.summary["truth"] == "scenario"
    assert result.summary["nees_full_frac_inside"] < 0.5


def test_qukf_consistency_truth_model_writes_todays_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    json_path = tmp_path / "c.json"
    rc = main(["consistency", "--truth", "model", "--runs", "2", "--estimator", "ekf-coupled", "--duration", "1",
               "--json", str(json_path), "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    data = json.loads(json_path.read_text())
    for key in ("nees_full_frac_inside", "nees_wrench_frac_inside", "nis_frac_inside", "runs"):
        assert key in data
    assert data["truth"] == "model" and data["estimator"] == "ekf-coupled"
    assert (tmp_path / f"{cs.output_stem('ekf-coupled', 'paper', 'model')}.png").exists()
    assert "truth drawn from its own model" in capsys.readouterr().out
    assert main(["consistency", "--truth", "plant", "--runs", "1", "--duration", "1", "--out", str(tmp_path),
                 "--no-progress"]) == 2
