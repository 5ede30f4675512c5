"""Allocation for any vehicle: the transport's eqs. (19)-(25) and (16) (today's numbers),
minimum-norm rotor thrusts, saturation and the wrench the clipped rotors apply."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qukf.sim.allocation import (
    allocate,
    allocation_arrays,
    rotor_speeds_into,
    split_into,
    wrench_from_rotors_into,
)
from qukf.sim.config import PlantConfig
from qukf.vehicles import preset, rotor_allocation_matrix

# Round-off level for maps built from a handful of products and one 4x4 inverse.
EXACT_TOL = 1e-10
# The transport's rotor thrusts against the paper's own maps: its preset writes the rotor
# positions from the centre of mass (1.2 - 1.0 = 0.19999999999999996 m, not 0.2 m), so the two
# differ by round-off of the ~10 N thrusts.
TODAY_TOL_N = 1e-13
PLANT = PlantConfig()
TRANSPORT = preset("transport")
ARR = allocation_arrays(TRANSPORT, PLANT)
HOVER_N = TRANSPORT.mass_kg * PLANT.gravity_m_s2


# --- the paper's maps, as written before vehicles were data (the reference) ------------------
def configuration_matrix(l1_m: np.ndarray, l2_m: np.ndarray) -> np.ndarray:
    """``C`` (4, 8) of eq. (21): ``[F_th, U_tau] = C u_c``."""
    C = np.zeros((4, 8))
    for i, l_m in enumerate((l1_m, l2_m)):
        c0 = 4 * i
        C[0, c0] = 1.0
        C[1, c0] = l_m[1]
        C[2, c0] = -l_m[0]
        C[1, c0 + 1] = 1.0
        C[2, c0 + 2] = 1.0
        C[3, c0 + 3] = 1.0
    return C


def mixing_matrix(iota_m: float, nu_m: float) -> np.ndarray:
    """Eq. (16): rotors 1, 3 on the +x/-x arms, 2, 4 on +y/-y, the drag of 1 and 3 gives +z."""
    return np.array([[1.0, 1.0, 1.0, 1.0], [0.0, iota_m, 0.0, -iota_m], [-iota_m, 0.0, iota_m, 0.0],
                     [nu_m, -nu_m, nu_m, -nu_m]])


def paper_rotor_thrusts(w: np.ndarray) -> np.ndarray:
    """Today's allocation with the transport's parameters (kappa = 1): ``u_c = L^-2 C^T (C L^-2 C^T)^-1 w`` (25),
    then each UAV's ``M^-1`` (16)."""
    C = configuration_matrix(np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0]))
    u_c = C.T @ np.linalg.solve(C @ C.T, w)
    unmix = np.linalg.inv(mixing_matrix(0.2, 1.6e-7 / 1.0e-5))
    return np.concatenate([unmix @ u_c[:4], unmix @ u_c[4:]])


def paper_wrench(f: np.ndarray) -> np.ndarray:
    """Today's applied ``[F_th, U_tau]`` of rotor thrusts ``f`` (8,): (16) then (21)."""
    C = configuration_matrix(np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0]))
    M = mixing_matrix(0.2, 0.016)
    return C @ np.concatenate([M @ f[:4], M @ f[4:]])


# Commands near hover that no rotor saturates: thrust +-10 %, moments well inside the authority.
unsaturated_commands = st.tuples(
    st.floats(0.9 * HOVER_N, 1.1 * HOVER_N),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-0.1, 0.1),
).map(np.array)


def test_the_transport_preset_allocates_as_the_paper(rng: np.random.Generator) -> None:
    # Random commands, saturating ones included (the clipping comes after): the same rotor
    # thrusts as eqs. (19)-(25) and (16) with the transport's parameters, to round-off.
    f = np.empty(8)
    for _ in range(500):
        w = np.array([rng.uniform(0.0, 2.0 * HOVER_N), *rng.normal(scale=[2.0, 2.0, 0.3])])
        split_into(w, ARR.B, ARR.unmix, f)
        np.testing.assert_allclose(f, paper_rotor_thrusts(w), rtol=0, atol=TODAY_TOL_N)
    # and the rotor-space form is the weighted pseudo-inverse with W = M^T M
    M = np.zeros((8, 8))
    M[:4, :4] = M[4:, 4:] = mixing_matrix(0.2, 0.016)
    W = M.T @ M
    E4 = TRANSPORT.effectiveness()[2:6]
    Winv = np.linalg.inv(W)
    A = Winv @ E4.T @ np.linalg.inv(E4 @ Winv @ E4.T)
    np.testing.assert_allclose(rotor_allocation_matrix(TRANSPORT), A, atol=EXACT_TOL)
    # which is not the plain minimum-norm solution (W = I) for this geometry
    assert not np.allclose(A, np.linalg.pinv(E4), atol=1e-3)


def test_the_transport_applies_the_papers_wrench(rng: np.random.Generator) -> None:
    f = rng.uniform(0.0, ARR.f_max_n, size=(50, 8))
    w = np.empty(6)
    for fk in f:
        wrench_from_rotors_into(fk, ARR.mix, ARR.config, w)
        assert w[0] == 0.0 and w[1] == 0.0  # exact zeros: no lateral force
        np.testing.assert_allclose(w[2:], paper_wrench(fk), rtol=0, atol=TODAY_TOL_N)


def test_the_wrench_maps_are_the_effectiveness_matrix() -> None:
    for name in ("transport", "acsl-x8", "jmavsim-quad"):
        arr = allocation_arrays(preset(name), PLANT)
        np.testing.assert_allclose(arr.config @ arr.mix, preset(name).effectiveness(), atol=EXACT_TOL)


@given(unsaturated_commands)
def test_allocation_reproduces_the_command_when_unsaturated(w_cmd: np.ndarray) -> None:
    f, w_applied, n_clipped = allocate(w_cmd, ARR)
    assert n_clipped == 0
    assert np.all(f > 0.0) and np.all(f < ARR.f_max_n)
    np.testing.assert_allclose(w_applied[2:], w_cmd, atol=EXACT_TOL)
    np.testing.assert_array_equal(w_applied[:2], 0.0)


@pytest.mark.parametrize("name", ["acsl-x8", "jmavsim-quad"])
def test_without_sub_vehicles_the_thrusts_are_minimum_norm(name: str, rng: np.random.Generator) -> None:
    v = preset(name)
    arr = allocation_arrays(v, PLANT)
    E4 = v.effectiveness()[2:6]
    f = np.empty(v.n_rotors)
    null = np.linalg.svd(E4)[2][4:].T  # basis of E_4's null space (empty for a quadrotor)
    for _ in range(20):
        w = np.array([rng.uniform(0.5, 1.5) * v.mass_kg * 9.81, *rng.normal(scale=0.05, size=3)])
        split_into(w, arr.B, arr.unmix, f)
        np.testing.assert_allclose(E4 @ f, w, atol=EXACT_TOL)
        np.testing.assert_allclose(f, np.linalg.lstsq(E4, w, rcond=None)[0], atol=EXACT_TOL)
        for _ in range(5):  # every other solution is longer
            other = f + null @ rng.normal(size=null.shape[1])
            assert null.shape[1] == 0 or np.sum(other**2) > np.sum(f**2)


def test_hover_loads_every_rotor_equally() -> None:
    f, _, n = allocate(np.array([HOVER_N, 0.0, 0.0, 0.0]), ARR)
    assert n == 0
    np.testing.assert_allclose(f, HOVER_N / 8, atol=EXACT_TOL)


def test_saturation_clips_and_the_applied_wrench_comes_from_the_clipped_thrusts() -> None:
    w_cmd = np.array([HOVER_N, 0.0, 0.0, 0.9])  # yaw beyond the drag authority
    f_raw = np.empty(8)
    split_into(w_cmd, ARR.B, ARR.unmix, f_raw)
    assert f_raw.min() < 0.0 or f_raw.max() > ARR.f_max_n.max()
    f, w_applied, n_clipped = allocate(w_cmd, ARR)
    assert n_clipped == int(np.sum((f_raw < ARR.f_min_n) | (f_raw > ARR.f_max_n))) > 0
    np.testing.assert_array_equal(f, np.clip(f_raw, ARR.f_min_n, ARR.f_max_n))
    # The applied wrench, recomputed through the full effectiveness from the clipped thrusts.
    np.testing.assert_allclose(w_applied, TRANSPORT.effectiveness() @ f, atol=EXACT_TOL)
    assert abs(w_applied[5]) < abs(w_cmd[3])


def test_clipping_honours_each_rotors_own_limits() -> None:
    v = preset("acsl-x8")  # thrust 0.3 to 9.5 N
    arr = allocation_arrays(v, PLANT)
    f, _, n = allocate(np.array([0.0, 0.0, 0.0, 0.0]), arr)
    assert n == 8
    np.testing.assert_array_equal(f, 0.3)
    f, w, n = allocate(np.array([1000.0, 0.0, 0.0, 0.0]), arr)
    assert n == 8
    np.testing.assert_array_equal(f, 9.5)
    assert w[2] == pytest.approx(8 * 9.5, abs=EXACT_TOL)


def test_rotor_speeds_give_back_the_thrusts() -> None:
    f = np.linspace(0.0, 8.75, 8)
    speed = np.empty(8)
    rotor_speeds_into(f, ARR.k_t, speed)
    np.testing.assert_allclose(speed, np.sqrt(f / PLANT.thrust_constant_n_s2), rtol=EXACT_TOL)
    np.testing.assert_allclose(ARR.k_t * speed**2, f, atol=EXACT_TOL)
