"""NED/FRD -> ours (world z up, body FLU): known attitudes, and the map as a change of frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qukf.filters.base import QUATERNION_NORM_TOLERANCE
from qukf.logs.frames import (
    QUAT_EXACT_TOL,
    QUAT_NORM_TOL,
    ned_frd_quaternions_to_ours,
    ned_frd_vectors_to_ours,
    unit_quaternions_or_nan,
)
from qukf.quaternion import from_rotvec, to_matrix

# Products of a few float64 rotations: agreement to this is exact up to rounding.
EXACT = 1e-12
C = np.diag([1.0, -1.0, -1.0])  # the half turn about x, NED/FRD <-> ours


def _axis_angle(axis: tuple[float, float, float], deg: float) -> np.ndarray:
    return from_rotvec(math.radians(deg) * np.asarray(axis, dtype=float))


def test_a_yaw_of_plus_30_deg_in_ned_is_minus_30_deg_in_ours() -> None:
    q_ned = _axis_angle((0, 0, 1), 30.0)  # about z down: the nose turns east
    q = ned_frd_quaternions_to_ours(q_ned)
    np.testing.assert_allclose(q, _axis_angle((0, 0, 1), -30.0), atol=EXACT)
    nose_w = to_matrix(q) @ [1.0, 0.0, 0.0]
    # east is -y in our world (x north, y west, z up)
    np.testing.assert_allclose(nose_w, [math.cos(math.radians(30)), -math.sin(math.radians(30)), 0.0], atol=EXACT)


def test_a_nose_up_pitch_stays_nose_up() -> None:
    q_ned = _axis_angle((0, 1, 0), 10.0)  # FRD: positive pitch about y right is nose up
    nose_ned = to_matrix(q_ned) @ [1.0, 0.0, 0.0]
    assert nose_ned[2] < 0.0  # up is -z in NED
    q = ned_frd_quaternions_to_ours(q_ned)
    nose_w = to_matrix(q) @ [1.0, 0.0, 0.0]
    assert nose_w[2] == pytest.approx(math.sin(math.radians(10.0)), abs=EXACT)  # up is +z in ours
    np.testing.assert_allclose(q, _axis_angle((0, 1, 0), -10.0), atol=EXACT)  # a negative pitch in FLU


def test_a_roll_keeps_its_sign_right_wing_down() -> None:
    q_ned = _axis_angle((1, 0, 0), 20.0)
    q = ned_frd_quaternions_to_ours(q_ned)
    np.testing.assert_allclose(q, q_ned, atol=EXACT)
    right_wing_w = to_matrix(q) @ [0.0, -1.0, 0.0]  # the right wing is -y in FLU
    assert right_wing_w[2] < 0.0


def test_the_quaternion_map_is_the_change_of_frame_of_the_rotation(rng: np.random.Generator) -> None:
    q_ned = rng.normal(size=(50, 4))
    q_ned /= np.linalg.norm(q_ned, axis=1, keepdims=True)
    q = ned_frd_quaternions_to_ours(q_ned)
    np.testing.assert_allclose(to_matrix(q), C @ to_matrix(q_ned) @ C, atol=EXACT)
    # and a body vector goes the same way: convert it then rotate, or rotate then convert
    v_frd = rng.normal(size=(50, 3))
    lhs = np.einsum("nij,nj->ni", to_matrix(q), ned_frd_vectors_to_ours(v_frd))
    rhs = ned_frd_vectors_to_ours(np.einsum("nij,nj->ni", to_matrix(q_ned), v_frd))
    np.testing.assert_allclose(lhs, rhs, atol=EXACT)


def test_vectors_flip_y_and_z() -> None:
    np.testing.assert_array_equal(ned_frd_vectors_to_ours([1.0, 2.0, -3.0]), [1.0, -2.0, 3.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        ned_frd_vectors_to_ours([1.0, 2.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        ned_frd_quaternions_to_ours([1.0, 0.0, 0.0])


def test_quaternions_far_from_unit_become_nan_and_are_counted() -> None:
    slightly = 1.0 + 0.5 * QUAT_NORM_TOL
    q = np.array([[slightly, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0],
                  [1.0 + 2 * QUAT_NORM_TOL, 0.0, 0.0, 0.0]])
    out, n_bad = unit_quaternions_or_nan(q, normalise=True)
    assert n_bad == 2
    np.testing.assert_array_equal(out[0], [1.0, 0.0, 0.0, 0.0])
    assert np.all(np.isnan(out[1:]))
    kept, _ = unit_quaternions_or_nan(q, normalise=False)
    assert kept[0, 0] == slightly


def test_quaternions_close_to_unit_may_be_left_as_they_are() -> None:
    exact = np.array([0.5, 0.5, 0.5, 0.5 + 1e-12])
    rounded = np.array([0.99999, 0.00265, -0.00349, 0.0])  # five decimals: norm 0.999996
    out, n_bad = unit_quaternions_or_nan(np.array([exact, rounded]), normalise=True, unchanged_within=QUAT_EXACT_TOL)
    assert n_bad == 0
    np.testing.assert_array_equal(out[0], exact)  # bit for bit
    np.testing.assert_array_equal(out[1], rounded / np.linalg.norm(rounded))


def test_what_the_readers_pass_on_the_estimators_accept() -> None:
    assert QUAT_EXACT_TOL < QUATERNION_NORM_TOLERANCE
