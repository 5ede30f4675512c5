"""The Euler-angle model (qukf.models.euler) and the Euler-angle UKF of the all-attitude study.

References are independent of the code under test: the quaternion algebra (its rotation
matrix, its exact kinematics ``q ⊗ exp(omega h)``), products of elementary rotations, and
the coupled transport model for the parts the two models share.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.estimators.euler import EULER_UKF, EulerUKF, euler_measurement
from qukf.models import COUPLED
from qukf.models import euler as E
from qukf.models.params import EstimatorConfig, FaultConfig, ModelParams
from qukf.studies.common import build_estimator

# Round-off of a handful of trigonometric evaluations on angles of order 1.
EXACT_TOL = 1e-12
# Central differences of step FD_STEP: truncation ~ h^2 |f'''| ~ 1e-10, round-off ~ 1e-16 / h ~ 1e-10.
FD_STEP = 1e-6
FD_TOL = 1e-8
# One RK4 step of the Euler kinematics over T = 0.01 s at rates ~1 rad/s, away from the
# singularity, against the exact rotation: local error ~ T^5 |d^5/dt^5| ~ 1e-10 rad.
RK4_STEP_TOL = 1e-8
# Pitch kept below this (rad, 74 deg) in random draws "away from the singularity".
MAX_PITCH = 1.3


def _feed(est: Any, u: np.ndarray, y: np.ndarray | None, present: np.ndarray | None = None) -> None:
    """One sample, as the studies' loop takes it: the prediction, then the update."""
    est.predict(u)
    est.update_all(y, present)


def _random_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-3.1, -MAX_PITCH, -3.1], [3.1, MAX_PITCH, 3.1], size=(n, 3))


def _elementary(axis: int, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_rotation_is_rz_ry_rx_and_matches_the_quaternion(rng: np.random.Generator) -> None:
    for phi, theta, psi in _random_angles(rng, 20):
        R = _elementary(2, psi) @ _elementary(1, theta) @ _elementary(0, phi)
        b = rng.normal(size=3)
        np.testing.assert_allclose(E.rotate_zyx(phi, theta, psi, *b), R @ b, atol=EXACT_TOL)
        np.testing.assert_allclose(qt.to_matrix(E.quaternion_from_euler([phi, theta, psi])), R, atol=EXACT_TOL)


def test_conversions_round_trip_within_the_canonical_ranges(rng: np.random.Generator) -> None:
    e = _random_angles(rng, 200)
    np.testing.assert_allclose(E.euler_from_quaternion(E.quaternion_from_euler(e)), e, atol=EXACT_TOL)
    q = qt.normalize(rng.normal(size=(200, 4)))
    back = E.quaternion_from_euler(E.euler_from_quaternion(q))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=EXACT_TOL)  # the same rotation


def test_euler_rates_match_finite_differences_of_the_quaternion_kinematics(rng: np.random.Generator) -> None:
    for e in _random_angles(rng, 20):
        w = rng.normal(size=3)
        q = E.quaternion_from_euler(e)
        ahead = E.euler_from_quaternion(qt.multiply(q, qt.from_rotvec(w * FD_STEP)))
        behind = E.euler_from_quaternion(qt.multiply(q, qt.from_rotvec(-w * FD_STEP)))
        fd = E.wrap_angle(ahead - behind) / (2 * FD_STEP)
        np.testing.assert_allclose(E.euler_rates(e[0], e[1], *w), fd, atol=FD_TOL)


def test_the_euler_rates_blow_up_at_pitch_90_deg() -> None:
    """The singularity the study is about: the roll and yaw rates divide by cos(pitch)."""
    slow = E.euler_rates(0.3, math.radians(60.0), 0.0, 0.0, 0.1)
    fast = E.euler_rates(0.3, math.radians(89.999), 0.0, 0.0, 0.1)
    assert abs(fast[2]) > 1e4 * abs(slow[2])


def _state(rng: np.random.Generator, angles: np.ndarray) -> np.ndarray:
    return np.concatenate([angles, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=6)])


def test_one_step_agrees_with_the_coupled_quaternion_model(rng: np.random.Generator) -> None:
    """Away from the singularity the two models describe the same motion: the translation,
    rate and wrench parts are the same formulas; the attitude differs by the RK4 error only."""
    params = ModelParams(gravity_m_s2=9.81)
    rec_e = E.record(params)
    rec_q = COUPLED.record(params)
    for angles in _random_angles(rng, 10):
        x = _state(rng, angles)
        u = rng.normal(size=6) + np.array([0.0, 0.0, 30.0, 0.0, 0.0, 0.0])  # [F_b, M_b]
        out_e, out_q = np.empty(18), np.empty(19)
        E.f_euler(x, u, rec_e[0], out_e)
        xq = E.physical_from_euler_state(x)
        COUPLED.f(xq, u, rec_q[0], out_q)
        np.testing.assert_allclose(out_e[3:], out_q[4:], rtol=EXACT_TOL, atol=EXACT_TOL)
        err = qt.boxminus(E.quaternion_from_euler(out_e[0:3]), out_q[0:4])
        assert np.linalg.norm(err) < RK4_STEP_TOL


def test_the_measurement_picks_angles_position_and_rate(rng: np.random.Generator) -> None:
    from qukf.dispatch import measure
    from qukf.sensors import Position, Rate, SensorSet

    x = rng.normal(size=18)
    out = np.empty(9)
    sensors = SensorSet((E.EulerAttitude, Position, Rate), E.LAYOUT)
    measure(x, np.zeros(6), E.record(ModelParams())[0], sensors.record[0], out)
    np.testing.assert_array_equal(out, np.concatenate([x[0:6], x[9:12]]))


def test_wrap_angle_lands_in_minus_pi_pi() -> None:
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi + 0.1, -7.0])
    w = E.wrap_angle(a)
    assert np.all((w >= -math.pi) & (w < math.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=EXACT_TOL)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=EXACT_TOL)


def test_the_attitude_innovation_is_wrapped_against_the_prediction() -> None:
    """Yaw measured at -179 deg while predicted at +179 deg: the measurement is moved to +181
    deg, so the innovation is +2 deg, not -358 deg."""
    q = E.quaternion_from_euler([0.0, 0.0, math.radians(-179.0)])
    y = np.concatenate([q, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3]])
    ref = np.array([0.0, 0.0, math.radians(179.0)])
    ye = euler_measurement(y, ref, np.array([True, True, True]))
    assert math.degrees(ye[2] - ref[2]) == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_array_equal(ye[3:], y[4:])


def _static_stream(q_true: np.ndarray, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        qm = qt.boxplus(q_true, 0.01 * rng.normal(size=3))
        out.append(np.concatenate([qm, [0.0, 0.0, 1.0] + 0.01 * rng.normal(size=3), 0.03 * rng.normal(size=3)]))
    return out


def test_the_euler_ukf_tracks_an_attitude_across_yaw_180_deg(rng: np.random.Generator) -> None:
    """A body at rest at yaw 180 deg, where the measured yaw flips between +-180 deg: the
    wrapped innovation keeps the filter on it."""
    q_true = E.quaternion_from_euler([0.1, 0.2, math.pi])
    x0 = np.concatenate([qt.boxplus(q_true, [0.0, 0.0, 0.01]), [0.0, 0.0, 1.0], np.zeros(12)])
    est = build_estimator(EULER_UKF, ModelParams(gravity_m_s2=0.0), EstimatorConfig(), x0)
    for y in _static_stream(q_true, rng, 300):
        _feed(est, np.zeros(6), y)
    assert math.degrees(np.linalg.norm(qt.boxminus(est.q_wb, q_true))) < 0.5
    assert est.health["rejected"]["attitude"] < 5


def test_the_euler_ukf_resets_a_persistently_rejected_attitude(rng: np.random.Generator) -> None:
    """Started 90 deg off with the default (tight) P0, every attitude update fails the gate;
    after reset_after of them the attitude is set to the measurement, as the QUKF's is."""
    q_true = E.quaternion_from_euler([0.0, 0.3, 1.0])
    x0 = np.concatenate([qt.boxplus(q_true, [math.pi / 2, 0.0, 0.0]), [0.0, 0.0, 1.0], np.zeros(12)])
    cfg = EstimatorConfig()
    est = EulerUKF(ModelParams(gravity_m_s2=0.0), cfg, x0)
    stream = _static_stream(q_true, rng, cfg.faults.reset_after + 5)
    for y in stream[: cfg.faults.reset_after]:
        _feed(est, np.zeros(6), y)
    assert est.health["resets"]["attitude"] == 1
    assert math.degrees(np.linalg.norm(qt.boxminus(est.q_wb, q_true))) < 3.0
    no_reset = EulerUKF(ModelParams(gravity_m_s2=0.0), EstimatorConfig(faults=FaultConfig(reset_after=0)), x0)
    for y in stream:
        _feed(no_reset, np.zeros(6), y)
    assert no_reset.health["resets"]["attitude"] == 0
    assert math.degrees(np.linalg.norm(qt.boxminus(no_reset.q_wb, q_true))) > 80.0


def test_an_absent_attitude_group_is_not_read(rng: np.random.Generator) -> None:
    q_true = E.quaternion_from_euler([0.1, 0.2, 0.3])
    x0 = np.concatenate([q_true, [0.0, 0.0, 1.0], np.zeros(12)])
    est = build_estimator(EULER_UKF, ModelParams(gravity_m_s2=0.0), EstimatorConfig(), x0)
    y = _static_stream(q_true, rng, 1)[0]
    y[0:4] = np.nan
    _feed(est, np.zeros(6), y, np.array([False, True, True]))
    assert np.all(np.isfinite(est.q_wb))
