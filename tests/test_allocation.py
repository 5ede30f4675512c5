"""Allocation (19)-(25), rotor mixing (16), saturation and the wrench the clipped rotors apply."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qukf.sim.allocation import (
    allocate,
    allocation_arrays,
    configuration_matrix,
    min_norm_matrix,
    mixing_matrix,
    rotor_speeds_into,
    split_into,
    wrench_from_rotors_into,
)
from qukf.sim.config import PlantConfig

# Round-off level for maps built from a handful of products and one 4x4 inverse.
EXACT_TOL = 1e-10
PLANT = PlantConfig()
ARR = allocation_arrays(PLANT)
HOVER_N = PLANT.mass_kg * PLANT.gravity_m_s2

# Commands near hover that no rotor saturates: thrust +-10 %, moments well inside the authority.
unsaturated_commands = st.tuples(
    st.floats(0.9 * HOVER_N, 1.1 * HOVER_N),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-0.1, 0.1),
).map(np.array)


def test_configuration_matrix_is_eq_21() -> None:
    l1, l2 = np.array([0.3, 1.0, 0.0]), np.array([-0.2, -1.0, 0.0])
    expected = np.array(
        [
            [1, 0, 0, 0, 1, 0, 0, 0],
            [l1[1], 1, 0, 0, l2[1], 1, 0, 0],
            [-l1[0], 0, 1, 0, -l2[0], 0, 1, 0],
            [0, 0, 0, 1, 0, 0, 0, 1],
        ]
    )
    np.testing.assert_array_equal(configuration_matrix(l1, l2), expected)


def test_configuration_matrix_is_the_moment_of_the_uav_thrusts() -> None:
    # A thrust u at l_i along body z gives the moment l_i x [0, 0, u] = [l_y u, -l_x u, 0].
    l1, l2 = np.array([0.3, 1.0, 0.0]), np.array([-0.2, -1.0, 0.0])
    C = configuration_matrix(l1, l2)
    for i, l_m in enumerate((l1, l2)):
        u_c = np.zeros(8)
        u_c[4 * i] = 2.0
        np.testing.assert_allclose(C[1:, :] @ u_c, np.cross(l_m, [0.0, 0.0, 2.0]), atol=EXACT_TOL)


def test_mixing_matrix_is_eq_16() -> None:
    iota, nu = 0.2, 0.016
    f = np.array([1.0, 2.0, 3.0, 4.5])
    u = mixing_matrix(iota, nu) @ f
    expected = [f.sum(), iota * (f[1] - f[3]), iota * (f[2] - f[0]), nu * (f[0] - f[1] + f[2] - f[3])]
    np.testing.assert_allclose(u, expected, atol=EXACT_TOL)


@given(st.lists(st.floats(0.0, 8.0), min_size=4, max_size=4))
def test_mixing_round_trips(f_list: list[float]) -> None:
    f = np.array(f_list)
    np.testing.assert_allclose(ARR.unmix @ (ARR.mix @ f), f, atol=EXACT_TOL)
    u = np.array([17.0, 0.3, -0.2, 0.05])
    np.testing.assert_allclose(ARR.mix @ (ARR.unmix @ u), u, atol=EXACT_TOL)


@given(unsaturated_commands)
def test_allocation_reproduces_the_command_when_unsaturated(w_cmd: np.ndarray) -> None:
    u_c = ARR.B @ w_cmd
    np.testing.assert_allclose(ARR.C @ u_c, w_cmd, atol=EXACT_TOL)
    f, w_applied, n_clipped = allocate(w_cmd, ARR)
    assert n_clipped == 0
    assert np.all(f > 0.0) and np.all(f < ARR.f_max_n)
    np.testing.assert_allclose(w_applied, w_cmd, atol=EXACT_TOL)


def _weighted_lstsq(C: np.ndarray, kappa: np.ndarray, w: np.ndarray) -> np.ndarray:
    """min ||diag(kappa) u|| s.t. C u = w, by least squares in z = diag(kappa) u."""
    z, *_ = np.linalg.lstsq(C / kappa, w, rcond=None)
    return z / kappa


@given(unsaturated_commands, st.lists(st.floats(0.2, 5.0), min_size=8, max_size=8))
def test_allocation_is_the_weighted_minimum_norm_solution(w_cmd: np.ndarray, kappa_list: list[float]) -> None:
    kappa = np.array(kappa_list)
    C = configuration_matrix(np.array(PLANT.l1), np.array(PLANT.l2))
    u_c = min_norm_matrix(C, kappa) @ w_cmd
    np.testing.assert_allclose(u_c, _weighted_lstsq(C, kappa, w_cmd), rtol=1e-9, atol=EXACT_TOL)


def test_minimum_norm_beats_every_other_solution(rng: np.random.Generator) -> None:
    kappa = np.array([1.0, 2.0, 2.0, 3.0, 1.0, 2.0, 2.0, 3.0])
    C = configuration_matrix(np.array(PLANT.l1), np.array(PLANT.l2))
    w = np.array([HOVER_N, 0.5, -0.3, 0.1])
    u_star = min_norm_matrix(C, kappa) @ w
    null = np.linalg.svd(C)[2][4:].T  # (8, 4) basis of C's null space
    cost = float(np.sum((kappa * u_star) ** 2))
    for _ in range(50):
        u = u_star + null @ rng.normal(size=4)
        np.testing.assert_allclose(C @ u, w, atol=EXACT_TOL)
        assert np.sum((kappa * u) ** 2) > cost


def test_hover_loads_every_rotor_equally() -> None:
    f, _, n = allocate(np.array([HOVER_N, 0.0, 0.0, 0.0]), ARR)
    assert n == 0
    np.testing.assert_allclose(f, HOVER_N / 8, atol=EXACT_TOL)


def test_saturation_clips_and_the_applied_wrench_comes_from_the_clipped_thrusts() -> None:
    w_cmd = np.array([HOVER_N, 0.0, 0.0, 0.9])  # yaw beyond the drag authority
    f_raw = np.empty(8)
    split_into(w_cmd, ARR.B, ARR.unmix, f_raw)
    assert f_raw.min() < 0.0 or f_raw.max() > ARR.f_max_n
    f, w_applied, n_clipped = allocate(w_cmd, ARR)
    assert n_clipped == int(np.sum((f_raw < 0.0) | (f_raw > ARR.f_max_n))) > 0
    np.testing.assert_array_equal(f, np.clip(f_raw, 0.0, ARR.f_max_n))
    # The applied wrench, recomputed by hand through (16) and (21) from the clipped thrusts.
    u_c = np.concatenate([ARR.mix @ f[:4], ARR.mix @ f[4:]])
    np.testing.assert_allclose(w_applied, ARR.C @ u_c, atol=EXACT_TOL)
    assert abs(w_applied[3]) < abs(w_cmd[3])


def test_thrust_beyond_the_limit_is_capped() -> None:
    f, w, n = allocate(np.array([100.0, 0.0, 0.0, 0.0]), ARR)
    assert n == 8
    np.testing.assert_array_equal(f, ARR.f_max_n)
    assert w[0] == pytest.approx(8 * ARR.f_max_n, abs=EXACT_TOL)


def test_rotor_speeds_give_back_the_thrusts() -> None:
    f = np.linspace(0.0, ARR.f_max_n, 8)
    speed = np.empty(8)
    rotor_speeds_into(f, ARR.k_t, speed)
    np.testing.assert_allclose(speed, np.sqrt(f / PLANT.thrust_constant_n_s2), rtol=EXACT_TOL)
    np.testing.assert_allclose(ARR.k_t * speed**2, f, atol=EXACT_TOL)


def test_wrench_from_rotors_matches_matrix_products(rng: np.random.Generator) -> None:
    f = rng.uniform(0.0, ARR.f_max_n, size=8)
    w = np.empty(4)
    wrench_from_rotors_into(f, ARR.C, ARR.mix, w)
    np.testing.assert_allclose(w, ARR.C @ np.concatenate([ARR.mix @ f[:4], ARR.mix @ f[4:]]), atol=EXACT_TOL)
