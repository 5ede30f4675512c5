"""Controllers: admittance, backstepping, desired attitude and FNTSMC."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qukf import quaternion as quat
from qukf.control import ControlConfig, control_params
from qukf.control.admittance import REF_PSI_DOT, REF_R, REF_V, initial_reference, reference_response
from qukf.control.backstepping import BacksteppingParams, backstepping_into, desired_attitude_into
from qukf.control.fntsmc import FntsmcParams, error_quaternion, fntsmc_into, sig
from qukf.sim.config import PlantConfig
from qukf.sim.plant import X_Q, X_W, initial_state, integrate_zoh, plant_params
from qukf.sim.scenario import hover_scenario
from qukf.vehicles import preset

STEADY_SPEED_RTOL = 0.02  # steady reference speed within 2 %
EXACT_TOL = 1e-12
ATTITUDE_SETTLED_RAD = 1e-3  # attitude error after SETTLE_S of regulation from about 0.6 rad
SETTLE_S = 20.0  # the yaw loop is slow by design (poles -1 and -2 1/s)
# At zero error the round-off in q_d^-1 ⊗ q (~1e-17) passes through the terminal reaching term
# k2 |s|^rho, whose gain is unbounded at s = 0: the result is ~1e-11 N m, not exactly 0.
TERMINAL_TOL = 1e-9

PLANT = PlantConfig()
VEHICLE = preset("transport")
T = PLANT.sample_time_s
CFG = ControlConfig().resolved(VEHICLE.mass_kg, VEHICLE.inertia)  # every gain filled
P = control_params(CFG, VEHICLE.mass_kg, PLANT.gravity_m_s2, VEHICLE.inertia)
R0 = np.array([0.0, 0.0, 1.0])


def _constant_wrench(n: int, component: int, value: float) -> np.ndarray:
    w = np.zeros((n, 6))
    w[:, component] = value
    return w


def test_admittance_steady_speed_under_a_constant_push() -> None:
    n = round(20.0 / T)
    ref = reference_response(_constant_wrench(n, 0, 2.0), initial_reference(R0), R0, P.admittance, T)
    assert ref[-1, REF_V] == pytest.approx(2.0 / 1.59, rel=STEADY_SPEED_RTOL)
    np.testing.assert_allclose(ref[-1, REF_V + 1 : REF_V + 3], 0.0, atol=EXACT_TOL)
    # the admittance's documented example: 3 N gives 1.89 m/s
    ref3 = reference_response(_constant_wrench(n, 1, 3.0), initial_reference(R0), R0, P.admittance, T)
    assert ref3[-1, REF_V + 1] == pytest.approx(1.89, rel=STEADY_SPEED_RTOL)


def test_admittance_starts_like_the_virtual_mass() -> None:
    ref = reference_response(_constant_wrench(3, 0, 2.0), initial_reference(R0), R0, P.admittance, T)
    # first step from rest: v = T F / M_v, r = T^2 F / (2 M_v)
    assert ref[1, REF_V] == pytest.approx(T * 2.0 / CFG.admittance_mass_kg, rel=1e-12)
    assert ref[1, REF_R] == pytest.approx(0.5 * T**2 * 2.0 / CFG.admittance_mass_kg, rel=1e-12)


def test_yaw_admittance_steady_rate() -> None:
    n = round(20.0 / T)
    ref = reference_response(_constant_wrench(n, 5, 0.2), initial_reference(R0), R0, P.admittance, T)
    assert ref[-1, REF_PSI_DOT] == pytest.approx(0.2 / 1.59, rel=STEADY_SPEED_RTOL)


def test_admittance_stiffness_settles_at_the_spring_deflection() -> None:
    cfg = dataclasses.replace(CFG, admittance_stiffness_n_m=4.0)
    p = control_params(cfg, VEHICLE.mass_kg, PLANT.gravity_m_s2, VEHICLE.inertia)
    n = round(30.0 / T)
    ref = reference_response(_constant_wrench(n, 2, 2.0), initial_reference(R0), R0, p.admittance, T)
    assert ref[-1, REF_R + 2] == pytest.approx(R0[2] + 2.0 / 4.0, rel=1e-3)


def _backstepping(r: np.ndarray, v: np.ndarray, q: np.ndarray, r_ref: np.ndarray, v_ref: np.ndarray,
                  a_ref: np.ndarray, f_h: np.ndarray, p_bs: BacksteppingParams) -> tuple[np.ndarray, float]:
    f = np.empty(3)
    thrust = backstepping_into(r, v, q, r_ref, v_ref, a_ref, f_h, p_bs, f)
    return f, thrust


def test_backstepping_at_the_reference_asks_for_hover_thrust() -> None:
    z = np.zeros(3)
    f, thrust = _backstepping(R0, z, quat.identity(), R0, z, z, z, P.backstepping)
    mg = VEHICLE.mass_kg * PLANT.gravity_m_s2
    np.testing.assert_allclose(f, [0.0, 0.0, mg], atol=EXACT_TOL)
    assert thrust == pytest.approx(mg, abs=EXACT_TOL)


def test_backstepping_law_and_force_compensation() -> None:
    r, v = np.array([0.1, -0.2, 1.05]), np.array([0.3, 0.0, -0.1])
    r_ref, v_ref, a_ref = np.array([0.0, 0.0, 1.0]), np.array([0.2, 0.1, 0.0]), np.array([0.5, -0.2, 0.1])
    f_h = np.array([2.0, -1.0, 0.5])
    k1, k2 = CFG.backstepping_k1, CFG.backstepping_k2
    e1 = r - r_ref
    e2 = v - (v_ref - k1 * e1)
    a = a_ref - k1 * (v - v_ref) - e1 - k2 * e2
    m, g = VEHICLE.mass_kg, PLANT.gravity_m_s2
    q = quat.from_rotvec([0.1, -0.2, 0.3])
    f, thrust = _backstepping(r, v, q, r_ref, v_ref, a_ref, f_h, P.backstepping)
    np.testing.assert_allclose(f, m * (a + [0.0, 0.0, g]) - f_h, atol=EXACT_TOL)
    assert thrust == pytest.approx(float(f @ quat.to_matrix(q)[:, 2]), abs=EXACT_TOL)
    off = control_params(dataclasses.replace(CFG, compensate_force=False), m, g, VEHICLE.inertia)
    f_off, _ = _backstepping(r, v, q, r_ref, v_ref, a_ref, f_h, off.backstepping)
    np.testing.assert_allclose(f_off, m * (a + [0.0, 0.0, g]), atol=EXACT_TOL)


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5, np.pi])
@pytest.mark.parametrize("f_w", [[0.0, 0.0, 30.0], [3.0, -2.0, 33.0], [-5.0, 4.0, 20.0]])
def test_desired_attitude_points_thrust_along_f_and_heads_at_psi(f_w: list[float], psi: float) -> None:
    q_d = np.empty(4)
    desired_attitude_into(np.array(f_w), psi, q_d)
    R = quat.to_matrix(q_d)
    np.testing.assert_allclose(R[:, 2], np.array(f_w) / np.linalg.norm(f_w), atol=1e-12)
    heading = np.array([np.cos(psi), np.sin(psi), 0.0])
    assert abs(R[:, 1] @ heading) < 1e-12  # body y is normal to the heading: body x points at psi
    assert R[:, 0] @ heading > 0.0
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_sig_is_a_signed_power() -> None:
    assert sig(4.0, 0.5) == pytest.approx(2.0)
    assert sig(-4.0, 0.5) == pytest.approx(-2.0)
    assert sig(0.0, 0.5) == 0.0


def test_error_quaternion_is_flipped_to_nonnegative_w() -> None:
    q_d = quat.from_rotvec([0.0, 0.0, 0.2])
    q = quat.from_rotvec([0.0, 0.0, 0.5])
    for q_meas in (q, -q):
        e = np.array(error_quaternion(q_d, q_meas))
        assert e[0] >= 0.0
        np.testing.assert_allclose(quat.to_rotvec(e), [0.0, 0.0, 0.3], atol=1e-12)


def _fntsmc(q: np.ndarray, omega: np.ndarray, q_d: np.ndarray, m_h: np.ndarray,
            p_smc: FntsmcParams) -> np.ndarray:
    u = np.empty(3)
    fntsmc_into(q, omega, q_d, 0.0, 0.0, m_h, p_smc, u)
    return u


def test_fntsmc_on_target_only_cancels_the_human_torque() -> None:
    q = quat.from_rotvec([0.1, 0.2, -0.3])
    m_h = np.array([0.05, -0.02, 0.1])
    np.testing.assert_allclose(_fntsmc(q, np.zeros(3), q, m_h, P.fntsmc), -m_h, atol=TERMINAL_TOL)
    off = control_params(dataclasses.replace(CFG, compensate_torque=False), VEHICLE.mass_kg,
                              PLANT.gravity_m_s2, VEHICLE.inertia)
    np.testing.assert_allclose(_fntsmc(q, np.zeros(3), q, m_h, off.fntsmc), 0.0, atol=TERMINAL_TOL)


def test_fntsmc_pushes_back_against_an_error_and_ignores_the_quaternion_sign() -> None:
    q_d = quat.identity()
    q = quat.from_rotvec([0.1, -0.05, 0.02])
    u = _fntsmc(q, np.zeros(3), q_d, np.zeros(3), P.fntsmc)
    assert u[0] < 0.0 and u[1] > 0.0 and u[2] < 0.0
    np.testing.assert_allclose(_fntsmc(-q, np.zeros(3), q_d, np.zeros(3), P.fntsmc), u, atol=EXACT_TOL)
    np.testing.assert_allclose(_fntsmc(q, np.zeros(3), -q_d, np.zeros(3), P.fntsmc), u, atol=EXACT_TOL)


def test_fntsmc_regulates_the_plant_attitude() -> None:
    pp = plant_params(VEHICLE, PLANT)
    sc = hover_scenario()
    q_d = quat.from_rotvec([0.05, -0.1, 0.3])
    x = initial_state(R0)
    x[X_Q : X_Q + 4] = quat.from_rotvec([0.4, 0.3, -0.3])
    u = np.array([0.0, 0.0, VEHICLE.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    table = sc.table()
    for k in range(round(SETTLE_S / T)):
        fntsmc_into(x[X_Q : X_Q + 4], x[X_W : X_W + 3], q_d, 0.0, 0.0, np.zeros(3), P.fntsmc, u[3:])
        integrate_zoh(x, u, k * T, T, PLANT.rk4_substeps, table, sc.ramp_s, pp)
    err = np.linalg.norm(quat.boxminus(x[X_Q : X_Q + 4], q_d))
    assert err < ATTITUDE_SETTLED_RAD
    np.testing.assert_allclose(x[X_W : X_W + 3], 0.0, atol=ATTITUDE_SETTLED_RAD)


def test_unset_gains_are_scaled_to_the_vehicle() -> None:
    # control_params fills what is not given: the admittance by m / 3.49 kg and J_zz / 3.277
    # kg m^2, the rest as for the transport.
    v = preset("acsl-x8")
    p = control_params(ControlConfig(), v.mass_kg, PLANT.gravity_m_s2, v.inertia)
    np.testing.assert_allclose(p.admittance, [v.mass_kg / 3.49, 1.59 * v.mass_kg / 3.49, 0.0,
                                              v.inertia[2, 2] / 3.277, 1.59 * v.inertia[2, 2] / 3.277], rtol=1e-15)
    np.testing.assert_array_equal(p.backstepping, [2.5, 2.5, 1.0, v.mass_kg, PLANT.gravity_m_s2])
    ref = control_params(CFG, v.mass_kg, PLANT.gravity_m_s2, v.inertia).fntsmc
    for name in ("lambda1", "lambda2", "k1", "k2", "gamma1", "rho", "torque_compensation"):
        np.testing.assert_array_equal(getattr(p.fntsmc, name), getattr(ref, name))  # the same gains
    np.testing.assert_array_equal(p.fntsmc.J, v.inertia.ravel())  # times the vehicle's own J


@pytest.mark.parametrize("name", ["acsl-x8", "jmavsim-quad"])
def test_fntsmc_regulates_every_presets_attitude_with_the_default_gains(name: str) -> None:
    # The same acceleration gains on another vehicle (full J for the X8): the same response.
    v = preset(name)
    p = control_params(ControlConfig(), v.mass_kg, PLANT.gravity_m_s2, v.inertia)
    pp = plant_params(v, PLANT)
    table = hover_scenario().table()
    q_d = quat.from_rotvec([0.05, -0.1, 0.3])
    x = initial_state(R0)
    x[X_Q : X_Q + 4] = quat.from_rotvec([0.4, 0.3, -0.3])
    u = np.array([0.0, 0.0, v.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    for k in range(round(SETTLE_S / T)):
        fntsmc_into(x[X_Q : X_Q + 4], x[X_W : X_W + 3], q_d, 0.0, 0.0, np.zeros(3), p.fntsmc, u[3:])
        integrate_zoh(x, u, k * T, T, PLANT.rk4_substeps, table, 1.0, pp)
    assert np.linalg.norm(quat.boxminus(x[X_Q : X_Q + 4], q_d)) < ATTITUDE_SETTLED_RAD
