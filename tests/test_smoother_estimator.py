"""The estimators' fixed-lag smoother (qukf.estimators.fixed_lag): it follows every call of an
Estimator (the fixed-rate step, the asynchronous predict_to/update, dropouts, resets), its links
are the filter's own predictions, and on the transport's models it smooths (the scenario, and a
truth drawn from the model itself)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from qukf.estimators import make_estimator
from qukf.estimators.fixed_lag import FixedLagSmoother
from qukf.evaluation import consistency as cs
from qukf.filters import rts as sm
from qukf.layout import PHYSICAL
from qukf.models.params import EstimatorConfig, FaultConfig
from qukf.runs.run import RunConfig, model_params
from qukf.sim.scenario import default_scenario

Array = NDArray[np.float64]

SHORT_S = 12.0
NAMES = ("qukf-coupled", "ekf-coupled", "qukf-paper", "ekf-paper")
WRENCH = slice(PHYSICAL.offset("F_h"), PHYSICAL.offset("M_h") + 3)


@pytest.fixture(scope="module")
def stream() -> tuple[RunConfig, Array, Array, Array]:
    """The default scenario (its first SHORT_S s) measured once: config, truth (N, 19), y, u."""
    config = dataclasses.replace(RunConfig(), duration_s=SHORT_S, seed=4)
    truth = cs.simulate_truth(config, default_scenario())
    ys, us = cs.draw_stream(truth, config, np.random.default_rng(4))
    return config, cs.true_physical_states(truth), ys, us


def run(name: str, config: RunConfig, x0: Array, ys: Array, us: Array, lag_s: float,
        estimator_config: EstimatorConfig | None = None) -> tuple[FixedLagSmoother, Array]:
    """Step the estimator over the stream through its smoother; returns it (finished) and the
    filtered physical estimates (N, 19)."""
    est = make_estimator(name, model_params(config), estimator_config or config.estimator, x0)
    s = FixedLagSmoother(est, lag_s)
    filtered = np.empty((ys.shape[0], PHYSICAL.nx))
    est.estimate_into(filtered[0])
    for k in range(1, ys.shape[0]):
        s.step(us[k - 1], ys[k])
        est.estimate_into(filtered[k])
    s.finish()
    return s, filtered


@pytest.mark.parametrize("name", NAMES)
def test_a_zero_lag_gives_the_filtered_estimates(name: str, stream: tuple[RunConfig, Array, Array, Array]) -> None:
    config, truth, ys, us = stream
    s, filtered = run(name, config, truth[0], ys[:300], us, 0.0)
    t, x, future = s.physical_series()
    np.testing.assert_array_equal(x, filtered)
    np.testing.assert_allclose(t, np.arange(300) * config.plant.sample_time_s, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(future, 0.0)


@pytest.mark.parametrize("name", ("qukf-coupled", "ekf-paper"))
def test_the_links_are_the_filters_own_predictions(name: str, stream: tuple[RunConfig, Array, Array, Array]) -> None:
    """The prediction of a link, computed again by the smoother, is the filter's, bit for bit,
    whatever the interval."""
    config, truth, ys, us = stream
    est = make_estimator(name, model_params(config), config.estimator, truth[0])
    s = FixedLagSmoother(est, 1.0)
    for k, dt in enumerate((0.01, 0.0037, 0.02, 0.01), start=1):
        s.predict_to(est.t + dt, us[k])  # a prediction only: the node is the prediction itself
        _, _, xp, Pp, _ = s.buffer.link_at(k - 1)
        xf, Pf, _, _, _ = s.buffer.link_at(k)
        np.testing.assert_array_equal(xp, est.x)
        np.testing.assert_array_equal(Pp, est.P)
        np.testing.assert_array_equal(xf, est.x)
        np.testing.assert_array_equal(Pf, est.P)
        s.update_all(ys[k])


@pytest.mark.parametrize("name", ("qukf-coupled", "ekf-coupled"))
def test_the_asynchronous_api_with_missing_sensors(name: str, stream: tuple[RunConfig, Array, Array, Array]) -> None:
    """Predictions at uneven times, sensors arriving one by one or not at all, two samples at the
    same time: with a lag covering the run, the outputs are the RTS smoother of the recorded
    chain (the backward recursion over its links), one per distinct time."""
    config, truth, ys, us = stream
    rng = np.random.default_rng(8)
    est = make_estimator(name, model_params(config), config.estimator, truth[0])
    s = FixedLagSmoother(est, 100.0)
    names = est.sensors.names
    slices = [est.sensors.y_slices[n] for n in names]
    t = 0.0
    n_nodes = 1
    for k in range(1, 200):
        t += float(rng.uniform(0.004, 0.016))
        s.predict_to(t, us[k])
        n_nodes += 1
        for g in np.flatnonzero(rng.uniform(size=len(names)) < 0.6):  # each sensor, with a chance
            s.update(names[g], ys[k][slices[g]], t)
    s.finish()
    assert s.buffer.outputs == n_nodes
    links = [s.buffer.link_at(j) for j in range(n_nodes)]
    xf = np.array([lk[0] for lk in links])
    xp = np.array([lk[2] for lk in links])
    GT = np.array([lk[4] for lk in links])
    _, _, x_s, _ = s.buffer.take()
    np.testing.assert_array_equal(x_s, sm.rts_backward(xf, xp, GT, est.model.layout.nq))
    np.testing.assert_array_equal(x_s[-1], est.x)


def test_a_reset_breaks_the_chain(stream: tuple[RunConfig, Array, Array, Array]) -> None:
    """A position sensor that jumps by 1 m and stays there is reset to after reset_after
    rejections: the nodes before get the data up to the reset only (exactly what a run stopped
    there gives them), every node is output once, and nothing crosses the break."""
    config, truth, ys, us = stream
    jumped = ys.copy()
    k_jump = 400
    jumped[k_jump:, 4:7] += 1.0
    est_cfg = dataclasses.replace(config.estimator, faults=FaultConfig(reset_after=10))
    lag = 0.3
    s, _ = run("qukf-coupled", config, truth[0], jumped[:700], us, lag, est_cfg)
    assert s.health["breaks"] == 1 and s.estimator.health["resets"]["position"] == 1
    k_reset = k_jump + 9  # the tenth rejection in a row
    _, x, future = s.physical_series()
    assert x.shape[0] == 700
    stopped, _ = run("qukf-coupled", config, truth[0], jumped[:k_reset], us, lag, est_cfg)
    _, x_stopped, fut_stopped = stopped.physical_series()
    np.testing.assert_array_equal(x[:k_reset], x_stopped)
    np.testing.assert_array_equal(future[:k_reset], fut_stopped)
    assert np.all(future[k_reset - 30 : k_reset] < lag)
    # the reset state starts the new chain: the position there is the jumped measurement's
    np.testing.assert_allclose(x[k_reset, 4:7], jumped[k_reset, 4:7], atol=0.05)


@pytest.mark.parametrize("name", ("qukf-coupled", "ekf-coupled"))
def test_smoothing_lowers_the_coupled_modes_force_error(name: str,
                                                        stream: tuple[RunConfig, Array, Array, Array]) -> None:
    config, truth, ys, us = stream
    s, filtered = run(name, config, truth[0], ys, us, 0.5)
    _, x, _ = s.physical_series()
    rmse_f = np.sqrt(np.mean((filtered[:, WRENCH] - truth[:, WRENCH]) ** 2, axis=0))
    rmse_s = np.sqrt(np.mean((x[:, WRENCH] - truth[:, WRENCH]) ** 2, axis=0))
    # lower on every component; on Fx, pushed by 2 N from 5 s on, the filter's error is mostly its
    # lag behind the ramp, which a 0.5 s lag removes: at least half of it goes
    assert np.all(rmse_s < rmse_f)
    assert rmse_s[0] < 0.5 * rmse_f[0]


@pytest.mark.parametrize("name", ("qukf-paper", "ekf-coupled"))
def test_smoothing_helps_on_a_truth_drawn_from_the_model(name: str) -> None:
    """On the model's own truth (the consistency study's positive control) the smoother beats the
    filter on every wrench component: in the paper mode too, whose smoothed force on the
    scenario is worse (its model lacks the human force there, not its smoother)."""
    config = dataclasses.replace(RunConfig(), duration_s=8.0)
    probe = make_estimator(name, model_params(config), config.estimator, cs.hover_state(config))
    rng = np.random.default_rng(2)
    x_model, ys, us = cs.draw_model_truth(probe, probe.x, np.asarray(config.r0_m), config.n_steps, rng)
    x0 = cs.initial_estimate(probe, x_model[0], rng)
    s, filtered = run(name, config, x0, ys, us, 0.25)
    _, x, _ = s.physical_series()
    rec = probe.params
    true_wrench = np.array([probe.model.physical_state(xm, rec)[WRENCH] for xm in x_model])
    skip = 100  # the filter's first second from its prior
    rmse_f = np.sqrt(np.mean((filtered[skip:, WRENCH] - true_wrench[skip:]) ** 2, axis=0))
    rmse_s = np.sqrt(np.mean((x[skip:, WRENCH] - true_wrench[skip:]) ** 2, axis=0))
    assert np.all(rmse_s < rmse_f)


def test_a_bad_lag_is_refused(stream: tuple[RunConfig, Array, Array, Array]) -> None:
    config, truth, _, _ = stream
    est = make_estimator("ekf-coupled", model_params(config), config.estimator, truth[0])
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="lag_s"):
            FixedLagSmoother(est, bad)
