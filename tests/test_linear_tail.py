"""The QUKF's linear tail in closed form (``[estimator] sigma = "reduced"``, the default) is the
same filter as every sigma point through the model (``sigma = "full"``, the reference).

The blocks after the kinematic ones (the wrench, the paper model's observer state, the IMU
biases) enter each model's step affinely, with a transition the model declares
(:mod:`qukf.dispatch`, ``tail``), and every sensor's measurement affinely too (its
``tail_affine``). The tests check those declarations against the model and the sensors
themselves, then that the two forms agree, to :data:`REL_TOL`, step by step over whole seeded runs of the
default scenario: the state, the covariance, the NIS and every gate decision of each estimator
and sensor set, the fixed-lag smoother, and the closed loop that an estimator drives.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qukf import quaternion as qt
from qukf.dispatch import (
    argument,
    measure,
    measure_jacobian,
    process,
    process_jacobian,
    process_tail,
    set_is_tail_affine,
    tail_size,
)
from qukf.estimators import ESTIMATOR_NAMES, initial_state, make_estimator
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.runs.imu_feed import fuse_interval, imu_feed
from qukf.runs.run import RunConfig, model_params, run_scenario, with_sensors
from qukf.sensors import SENSOR_SETS
from qukf.sim.scenario import default_scenario

# The two forms sum the same terms in another order (and the quaternion mean's power iteration
# sees a matrix that differs in its last bits): round-off, which a stable filter keeps near
# 1e-13 over a run. Relative to each number's own scale (see _scaled_gap).
REL_TOL = 1e-9
# The declared transition against the model: f is affine along the tail, so a finite step of
# any size gives J e up to the round-off of the step's own numbers.
AFFINE_TOL = 1e-9
QUKF_NAMES = tuple(n for n in ESTIMATOR_NAMES if n.startswith("qukf"))
SEED = 0
SMOOTH_LAG_S = 0.2


def _config(sigma: str, sensor_set: str = "paper") -> RunConfig:
    cfg = with_sensors(RunConfig(seed=SEED), sensor_set)
    return dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, sigma=sigma))


# --- the declared tail against the model -----------------------------------------------------


def _model_and_record(name: str, sensor_set: str) -> tuple[Any, np.ndarray, Any]:
    est = make_estimator(name, ModelParams(), EstimatorConfig(), _hover(), sensors=sensor_set)
    return est.model, est.filter.params, est


def _hover() -> np.ndarray:
    x = np.zeros(19)
    x[0] = 1.0
    x[6] = 1.0
    return x


def _random_state(model: Any, rng: np.random.Generator) -> np.ndarray:
    lay = model.layout
    x = rng.normal(size=lay.nx)
    x[lay.slice("q_wb")] = qt.from_rotvec(rng.uniform(-np.pi, np.pi, 3))
    return x


@pytest.mark.parametrize("name", QUKF_NAMES)
@pytest.mark.parametrize("sensor_set", SENSOR_SETS)
def test_the_declared_tail_is_the_steps_own(name: str, sensor_set: str, rng: np.random.Generator) -> None:
    """Along the tail the step is affine, ``f(x ⊕ e) ⊖ f(x) = J e`` for steps of any size, and
    the declared ``J`` is the tail's columns of the model's Jacobian."""
    model, rec, _ = _model_and_record(name, sensor_set)
    lay = model.layout
    n, nl = lay.n, model.n_linear
    assert nl == n - lay.error_offset(lay.names[4])  # the tail: everything after the kinematic blocks
    p = argument(rec)[0]
    for _ in range(5):
        x = _random_state(model, rng)
        u = rng.normal(size=6) * [1.0, 1.0, 10.0, 0.1, 0.1, 0.1]
        Jt = np.empty((nl, n))
        process_tail(x, u, p, Jt)
        F = np.empty((n, n))
        process_jacobian(x, u, p, F)
        np.testing.assert_allclose(Jt, F[:, n - nl :].T, rtol=0, atol=1e-15)
        fx, fxe, x_e, d = (np.empty(lay.nx), np.empty(lay.nx), np.empty(lay.nx), np.empty(n))
        process(x, u, p, fx)
        for scale in (1e-3, 1.0, 1e3):
            e = np.zeros(n)
            e[n - nl :] = scale * rng.normal(size=nl)
            state_boxplus(x, e, lay.nq, x_e)
            process(x_e, u, p, fxe)
            state_boxminus(fxe, fx, lay.nq, d)
            np.testing.assert_allclose(d, Jt.T @ e[n - nl :], rtol=0,
                                       atol=AFFINE_TOL * max(1.0, float(np.max(np.abs(fx)))) * scale)
        # Fewer directions: the last rows of the whole tail's.
        part = np.empty((2, n))
        process_tail(x, u, p, part)
        np.testing.assert_array_equal(part, Jt[-2:])


@pytest.mark.parametrize("name", QUKF_NAMES)
@pytest.mark.parametrize("sensor_set", SENSOR_SETS)
def test_every_sensor_is_affine_in_the_tail(name: str, sensor_set: str, rng: np.random.Generator) -> None:
    """Each unit declares itself affine in the tail (what lets an update take it in closed
    form): ``h(x ⊕ e) ⊖ h(x) = H_b e`` for tail steps of any size, with ``H_b`` the tail columns
    of the set's Jacobian."""
    model, rec, est = _model_and_record(name, sensor_set)
    sensors = est.sensors
    assert set_is_tail_affine(sensors.record.dtype)
    lay = model.layout
    n, nl = lay.n, model.n_linear
    p, srec = argument(rec)[0], argument(sensors.record)[0]
    my = sensors.R.shape[0]
    for _ in range(5):
        x = _random_state(model, rng)
        u = rng.normal(size=6) * [1.0, 1.0, 10.0, 0.1, 0.1, 0.1]
        H = np.empty((my, n))
        measure_jacobian(x, u, p, srec, H)
        y, y_e, x_e, d = np.empty(sensors.ny), np.empty(sensors.ny), np.empty(lay.nx), np.empty(my)
        measure(x, u, p, srec, y)
        for scale in (1e-3, 1.0, 1e3):
            e = np.zeros(n)
            e[n - nl :] = scale * rng.normal(size=nl)
            state_boxplus(x, e, lay.nq, x_e)
            measure(x_e, u, p, srec, y_e)
            state_boxminus(y_e, y, sensors.nqy, d)
            np.testing.assert_allclose(d, H[:, n - nl :] @ e[n - nl :], rtol=0,
                                       atol=AFFINE_TOL * max(1.0, float(np.max(np.abs(y)))) * scale)


def test_the_euler_baselines_tail_is_its_steps_own(rng: np.random.Generator) -> None:
    """The Euler-angle model declares the coupled model's transition for its wrench (the same
    error offsets): its step is affine along it, for steps of any size."""
    from qukf.models import euler as E

    rec = E.record(ModelParams())
    p = argument(rec)[0]
    lay = E.LAYOUT
    n, nl = lay.n, tail_size(E.PARAMS, lay.n)
    assert nl == 6
    for _ in range(5):
        x = rng.normal(size=lay.nx) * 0.5
        u = rng.normal(size=6) * [1.0, 1.0, 10.0, 0.1, 0.1, 0.1]
        Jt = np.empty((nl, n))
        process_tail(x, u, p, Jt)
        fx, fxe = np.empty(lay.nx), np.empty(lay.nx)
        process(x, u, p, fx)
        for scale in (1e-3, 1.0, 1e3):
            e = scale * rng.normal(size=nl)
            x_e = x.copy()
            x_e[n - nl :] += e
            process(x_e, u, p, fxe)
            np.testing.assert_allclose(fxe - fx, Jt.T @ e, rtol=0,
                                       atol=AFFINE_TOL * max(1.0, float(np.max(np.abs(fx)))) * scale)


def test_the_euler_baseline_reduced_equals_full(seed0_runs: dict[str, Any]) -> None:
    """The Euler-angle UKF fed the seed-0 run's samples: both forms agree at every step."""
    from qukf.estimators.euler import EulerUKF

    result = seed0_runs["paper"]
    params = model_params(_config("full"))
    x0 = initial_state(make_estimator("qukf-coupled", params, EstimatorConfig(), _hover()).sensors,
                       result.y_meas[0])
    pair = [EulerUKF(params, EstimatorConfig(sigma=s), x0) for s in ("full", "reduced")]
    assert pair[0]._filter.n_lin == 0 and pair[1]._filter.n_lin == 6
    worst = 0.0
    for k in range(1, result.t.shape[0]):
        for e in pair:
            e.predict(result.u_measured[k - 1])
            e.update_all(result.y_meas[k])
        a, b = (e._filter for e in pair)
        sd = np.sqrt(np.diag(a.P))
        worst = max(worst, _scaled_gap(a.x, b.x, np.maximum(np.abs(a.x), sd)),
                    _scaled_gap(a.P, b.P, np.sqrt(np.outer(sd, sd))))
        assert pair[0].health == pair[1].health, f"step {k}: a gate decision or a reset differs"
    assert worst <= REL_TOL


def _scaled_gap(a: np.ndarray, b: np.ndarray, scale: np.ndarray) -> float:
    """The largest ``|a - b| / scale``, NaNs where both are NaN."""
    both_nan = np.isnan(a) & np.isnan(b)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    return float(np.max(np.where(both_nan, 0.0, np.abs(a - b) / scale), initial=0.0))


def _gaps(full: Any, reduced: Any) -> tuple[float, float, float]:
    """State, covariance and NIS gaps of two estimators: each Euclidean component against the
    larger of its size and its standard deviation, the quaternions as numbers of size 1, each
    covariance entry against ``sqrt(P_aa P_bb)``, each NIS against the larger of it and 1."""
    lay = full.model.layout
    P = full.P
    sd = np.sqrt(np.diag(P))
    scale_x = np.ones(lay.nx)
    o, e = 4 * lay.nq, 3 * lay.nq
    scale_x[o:] = np.maximum(np.abs(full.x[o:]), sd[e:])
    nis_scale = np.maximum(np.nan_to_num(np.abs(full.nis), nan=1.0), 1.0)
    return (_scaled_gap(full.x, reduced.x, scale_x), _scaled_gap(P, reduced.P, np.sqrt(np.outer(sd, sd))),
            _scaled_gap(full.nis, reduced.nis, nis_scale))


@pytest.fixture(scope="module")
def seed0_runs() -> dict[str, Any]:
    """The default scenario's seed-0 run per sensor set (its measurements, inputs and IMU)."""
    return {s: run_scenario(_config("full", s), default_scenario(), progress=False, estimators=())[0]
            for s in SENSOR_SETS}


@pytest.mark.parametrize("name", QUKF_NAMES)
@pytest.mark.parametrize("sensor_set", SENSOR_SETS)
def test_reduced_equals_full_over_a_seeded_run(name: str, sensor_set: str, seed0_runs: dict[str, Any]) -> None:
    """Fed the seed-0 run's samples (at the IMU's rate too), the two forms agree at every step:
    state, covariance, NIS, and every gate decision and reset."""
    result = seed0_runs[sensor_set]
    cfg = {s: _config(s, sensor_set) for s in ("full", "reduced")}
    params = model_params(cfg["full"])
    # The run's start: the state of the first pose sample (the IMU's units measure no state).
    x0 = initial_state(make_estimator(name, params, cfg["full"].estimator, _hover()).sensors, result.y_meas[0])
    ests = {s: make_estimator(name, params, cfg[s].estimator, x0, sensors=sensor_set) for s in ("full", "reduced")}
    assert ests["full"].filter.n_lin == 0 and ests["reduced"].filter.n_lin == ests["reduced"].model.n_linear > 0
    feed = imu_feed(name, cfg["full"])
    imu = result.imu
    L = 0 if imu is None else imu.y.shape[0] // result.t.shape[0]
    worst = np.zeros(3)
    for k in range(1, result.t.shape[0]):
        u, y = result.u_measured[k - 1], result.y_meas[k]
        for e in ests.values():
            if feed is None:
                e.step(u, y)
            else:
                assert imu is not None
                fuse_interval(e, feed, u, imu.y[k * L : (k + 1) * L], y)
        worst = np.maximum(worst, _gaps(ests["full"], ests["reduced"]))
        assert ests["full"].health == ests["reduced"].health, f"step {k}: a gate decision or a reset differs"
    assert np.all(worst <= REL_TOL), f"state, covariance, NIS gaps {worst} (relative)"


@given(seed=st.integers(0, 2**32 - 1), angle=st.sampled_from([0.0, 1e-8, 1.0, np.pi - 1e-6]))
@settings(max_examples=30, deadline=None)
def test_one_prediction_from_any_state(seed: int, angle: float) -> None:
    """One prediction from a random state and a random covariance that couples every block (the
    attitude near identity and near pi): the two forms agree."""
    rng = np.random.default_rng(seed)
    for name in QUKF_NAMES:
        pair = [make_estimator(name, ModelParams(), EstimatorConfig(sigma=s), _hover(), sensors="paper+imu")
                for s in ("full", "reduced")]
        model = pair[0].model
        lay = model.layout
        x = _random_state(model, rng)
        axis = rng.normal(size=3)
        x[lay.slice("q_wb")] = qt.from_rotvec(angle * axis / np.linalg.norm(axis))
        A = rng.normal(size=(lay.n, lay.n)) * 0.1
        P = A @ A.T + 1e-4 * np.eye(lay.n)
        u = np.array([0.1, -0.2, 30.0, 0.01, 0.02, -0.01])
        for e in pair:
            e.filter.x, e.filter.P = x, P
            e.filter.predict(u)
        full, red = (e.filter for e in pair)
        sd = np.sqrt(np.diag(full.P))
        np.testing.assert_allclose(red.P, full.P, rtol=0, atol=REL_TOL * float(np.max(sd)) ** 2)
        np.testing.assert_allclose(red.x, full.x, rtol=0, atol=REL_TOL * max(1.0, float(np.max(np.abs(full.x)))))


def test_smoother_and_closed_loop_agree() -> None:
    """The whole seed-0 closed loop, with every estimator beside the one that drives it and their
    fixed-lag smoothers: the truth, every estimate and every counter agree."""
    out = {}
    for s in ("full", "reduced"):
        cfg = dataclasses.replace(_config(s), smooth_lag_s=SMOOTH_LAG_S)
        health: dict[str, dict[str, Any]] = {}
        smoothing: dict[str, dict[str, Any]] = {}
        result, _ = run_scenario(cfg, default_scenario(), progress=False, health_out=health, smoothing_out=smoothing)
        out[s] = (result.to_arrays(), health, smoothing)
    (a, ha, sa), (b, hb, sb) = out["full"], out["reduced"]
    assert ha == hb and sa == sb
    for key, va in a.items():
        va = np.asarray(va)
        if key.endswith("update_us") or va.dtype.kind not in "fc":
            continue
        vb = np.asarray(b[key])
        scale = np.maximum(np.abs(va), 1.0)
        assert np.max(np.abs(va - vb) / scale, initial=0.0) <= REL_TOL, key
    assert any("smoothed" in k for k in a), "the smoothers' series were compared"


def test_the_form_is_chosen_in_the_run_configuration(tmp_path: Any) -> None:
    """``[estimator] sigma`` picks the form; a wrong value is named in one line."""
    from qukf.configio import ConfigError
    from qukf.runs.run import load_run_config

    path = tmp_path / "run.toml"
    path.write_text('[estimator]\nsigma = "full"\n')
    assert load_run_config(path).estimator.sigma == "full"
    assert RunConfig().estimator.sigma == "reduced"
    path.write_text('[estimator]\nsigma = "half"\n')
    with pytest.raises(ConfigError, match=r"sigma: must be one of \['reduced', 'full'\], got 'half'"):
        load_run_config(path)
