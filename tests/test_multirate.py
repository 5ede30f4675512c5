"""Fusion at mixed rates: an IMU at 1 kHz beside the pose at 100 Hz through
``Estimator.run`` (the compiled fast path) and ``update``, against an independent EKF written
here in NumPy, against the same samples fed one by one through the asynchronous API, and the
filter's ``step_many`` against that many ``step`` calls."""

from __future__ import annotations

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.dispatch import argument, measure, measure_jacobian, process, process_jacobian
from qukf.estimators import make_estimator
from qukf.filters.base import FilterInputError
from qukf.layout import PHYSICAL
from qukf.models.params import EstimatorConfig, ModelParams, SensorNoise

PARAMS = ModelParams(drag_n_per_m_s=(0.2, 0.3, 0.4))
IMU = ("accelerometer", "gyro")
POSE = ("attitude", "position", "rate")
DT_IMU = 1e-3
PER_POSE = 10
STEPS = 30  # pose samples (0.3 s), 300 IMU samples
# No gates, so that the independent reference need not gate.
NO_GATES = EstimatorConfig(sensors={n: SensorNoise(gate_probability=1.0) for n in (*POSE, *IMU)})
# The NumPy EKF against the compiled one over 300 IMU and 30 pose updates: the same equations,
# another order of the floating-point operations (BLAS, Joseph form), on a covariance whose
# entries span 1e-10 .. 1.
REFERENCE_RTOL = 1e-7
REFERENCE_ATOL = 1e-11
# run() against predict_to + update through the whole set's measurement model with the others
# absent: the same equations on other matrix shapes (rounding only).
PATHS_TOL = 1e-9


def hover_u() -> np.ndarray:
    return np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0])


def truth(t: float) -> np.ndarray:
    """A slow yaw and drift (physical state, 19,)."""
    x = np.zeros(PHYSICAL.nx)
    x[0:4] = qt.from_rotvec([0.0, 0.0, 0.05 * t])
    x[4:7] = (0.02 * t, -0.01 * t, 1.0)
    x[7:10] = (0.02, -0.01, 0.0)
    x[12] = 0.05
    return x


def samples(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u (STEPS, 6), imu (STEPS * PER_POSE, 6), pose (STEPS, 10))``: plausible readings with noise."""
    u = hover_u() + np.concatenate([rng.normal(scale=0.2, size=(STEPS, 3)), rng.normal(scale=0.01, size=(STEPS, 3))],
                                   axis=1)
    imu = np.empty((STEPS * PER_POSE, 6))
    for i in range(imu.shape[0]):
        imu[i, 0:3] = u[i // PER_POSE, 0:3] / PARAMS.mass_kg + rng.normal(scale=0.35, size=3)
        imu[i, 3:6] = truth((i + 1) * DT_IMU)[10:13] + rng.normal(scale=0.015, size=3)
    pose = np.empty((STEPS, 10))
    for k in range(STEPS):
        x = truth((k + 1) * PER_POSE * DT_IMU)
        pose[k, 0:4] = qt.boxplus(x[0:4], rng.normal(scale=0.01, size=3))
        pose[k, 4:7] = x[4:7] + rng.normal(scale=0.01, size=3)
        pose[k, 7:10] = x[10:13] + rng.normal(scale=0.03, size=3)
    return u, imu, pose


class NumpyEKF:
    """The error-state EKF (a prediction through the Jacobian, a Joseph-form update) written out
    in NumPy, on the model's registered step and Jacobians and the sensors' registered
    measurement functions (called one by one): its filter arithmetic shares no code with
    :mod:`qukf.filters`."""

    def __init__(self, est) -> None:
        self.model = est.model
        self.lay = self.model.layout
        self.x = est.x.copy()
        self.P = est.P.copy()
        self.q = est.q_density
        self.sets = {names: est.sensors.subset(list(names)) for names in (IMU, POSE)}

    def predict(self, u: np.ndarray, dt: float) -> None:
        rec = argument(self.model.record(PARAMS, dt))
        x_next = np.empty_like(self.x)
        F = np.empty((self.lay.n, self.lay.n))
        process(self.x, u, rec[0], x_next)
        process_jacobian(self.x, u, rec[0], F)
        self.x = x_next
        self.P = F @ self.P @ F.T + np.diag(self.q * dt)

    def update(self, names: tuple[str, ...], y: np.ndarray, u: np.ndarray) -> None:
        s = self.sets[names]
        rec = argument(self.model.record(PARAMS, DT_IMU))
        sa = argument(s.record)
        yh = np.empty(s.ny)
        H = np.empty((s.my, self.lay.n))
        measure(self.x, u, rec[0], sa[0], yh)
        measure_jacobian(self.x, u, rec[0], sa[0], H)
        if s.nqy:  # the attitude leads: its residual is log(y ⊗ yh^-1)
            nu = np.concatenate([qt.boxminus(y[0:4], yh[0:4]), y[4:] - yh[4:]])
        else:
            nu = y - yh
        S = H @ self.P @ H.T + s.R
        K = np.linalg.solve(S, H @ self.P).T
        dx = K @ nu
        self.x = np.concatenate([qt.boxplus(self.x[0:4], dx[0:3]), self.x[4:] + dx[3:]])
        A = np.eye(self.lay.n) - K @ H
        P = A @ self.P @ A.T + K @ s.R @ K.T
        self.P = 0.5 * (P + P.T)


def test_imu_at_1khz_and_pose_at_100hz_match_an_independent_numpy_ekf(rng: np.random.Generator) -> None:
    u, imu, pose = samples(rng)
    est = make_estimator("ekf-coupled", PARAMS, NO_GATES, truth(0.0), sensors="paper+imu")
    ref = NumpyEKF(est)
    for k in range(STEPS):
        block = imu[k * PER_POSE : (k + 1) * PER_POSE]
        est.run(IMU, block, DT_IMU, u[k])
        est.update(POSE, pose[k])
        for row in block:
            ref.predict(u[k], DT_IMU)
            ref.update(IMU, row, u[k])
        ref.update(POSE, pose[k], u[k])
    assert est.t == pytest.approx(STEPS * PER_POSE * DT_IMU, abs=1e-12)
    np.testing.assert_allclose(est.x, ref.x, rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
    np.testing.assert_allclose(est.P, ref.P, rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
    # The filter learned something from the samples (the check is not of a filter that did nothing).
    assert np.all(np.diag(est.P)[:9] < 0.1 * np.diag(ref_prior(est))[:9])


def ref_prior(est) -> np.ndarray:
    return est.model.layout.p0()


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled", "qukf-paper", "ekf-paper"])
def test_run_is_the_asynchronous_api_sample_by_sample(name: str, rng: np.random.Generator) -> None:
    u, imu, pose = samples(rng)
    fast = make_estimator(name, PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    slow = make_estimator(name, PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    names = tuple(n for n in IMU if n in fast.sensors.names)
    cols = np.concatenate([np.arange(3 * IMU.index(n), 3 * IMU.index(n) + 3) for n in names])
    imu = imu.copy()
    imu[37, 0] = 40.0  # an outlier: rejected by the gate either way
    imu[55, 4] = np.nan  # a non-finite sample: skipped (that sensor) either way
    for k in range(STEPS):
        block = imu[k * PER_POSE : (k + 1) * PER_POSE][:, cols]
        fast.run(names, block, DT_IMU, u[k])
        fast.update(POSE, pose[k])
        for row in block:
            slow.predict_to(slow.t + DT_IMU, u[k])
            slow.update(names, row)
        slow.update(POSE, pose[k])
    assert fast.t == slow.t
    np.testing.assert_allclose(fast.x, slow.x, rtol=PATHS_TOL, atol=PATHS_TOL)
    np.testing.assert_allclose(fast.P, slow.P, rtol=PATHS_TOL, atol=1e-15)
    # The same counts, but of sensors "missing": the asynchronous path counts the pose sensors
    # absent from every IMU update and the IMU from every pose update, all through the whole
    # set; with run() each samples at its own rate, and none is missing.
    fh, sh = fast.health, slow.health
    assert {k: v for k, v in fh.items() if k != "missing"} == {k: v for k, v in sh.items() if k != "missing"}
    assert fh["missing"] == {n: 0 for n in fast.sensors.names}
    assert sh["missing"] == {n: (STEPS * PER_POSE if n in POSE else STEPS) for n in fast.sensors.names}
    if "accelerometer" in names:
        assert fast.health["rejected"]["accelerometer"] >= 1
    assert fast.health["skipped"] == 1


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled"])
def test_step_many_is_that_many_steps_bit_for_bit(name: str, rng: np.random.Generator) -> None:
    _, imu, _ = samples(rng)
    a = make_estimator(name, PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    b = make_estimator(name, PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    k = a._subset(IMU)[0]
    b._subset(IMU)
    fa, fb = a._filter, b._filter
    for f in (fa, fb):
        f.params[0]["dt_s"] = DT_IMU  # both on a 1 ms step (the record the filters hold)
    for rows in (imu[:7], imu[7:8], imu[8:40]):  # odd and even counts: the state in either buffer
        assert fa.step_many(hover_u(), rows, None, k) == rows.shape[0]
        for row in rows:
            fb.step(hover_u(), row, None, k)
        assert np.array_equal(fa.x, fb.x) and np.array_equal(fa.P, fb.P)
    assert np.array_equal(fa.measurement(k).rejected, fb.measurement(k).rejected)
    bad = imu[40:45].copy()
    bad[2, 1] = np.inf
    assert fa.step_many(hover_u(), bad, None, k) == 2  # stops before the refused row
    with pytest.raises(FilterInputError, match="ys must have shape"):
        fa.step_many(hover_u(), imu[:3, :5], None, k)


def test_run_refuses_bad_arguments_naming_them() -> None:
    est = make_estimator("ekf-coupled", PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    with pytest.raises(FilterInputError, match=r"no sensor 'lidar'"):
        est.run(("lidar",), np.zeros((1, 3)), DT_IMU, hover_u())
    with pytest.raises(FilterInputError, match=r"ys must have shape \(L, 6\)"):
        est.run(IMU, np.zeros((4, 3)), DT_IMU, hover_u())
    with pytest.raises(FilterInputError, match="dt must be > 0"):
        est.run(IMU, np.zeros((1, 6)), 0.0, hover_u())
    paper = make_estimator("ekf-paper", PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    assert "accelerometer" not in paper.sensors.names
    with pytest.raises(FilterInputError, match="no sensor 'accelerometer'"):
        paper.run(IMU, np.zeros((1, 6)), DT_IMU, hover_u())
    # Reversed order of the named sensors: the columns follow the names.
    a = make_estimator("ekf-coupled", PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    b = make_estimator("ekf-coupled", PARAMS, EstimatorConfig(), truth(0.0), sensors="paper+imu")
    rows = np.tile(np.r_[0.0, 0.0, 9.81, 0.0, 0.0, 0.01], (5, 1))
    a.run(IMU, rows, DT_IMU, hover_u())
    b.run(("gyro", "accelerometer"), rows[:, [3, 4, 5, 0, 1, 2]], DT_IMU, hover_u())
    assert np.array_equal(a.x, b.x)
