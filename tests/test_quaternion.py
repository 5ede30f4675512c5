"""The quaternion algebra against scipy's Rotation as the oracle (scipy puts the scalar last)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from qukf import quaternion as qt

# Agreement with scipy: both compute the same closed forms in double precision.
ORACLE_TOL = 1e-12
# Round trips that pass through atan2/sqrt near pi lose a few more digits.
ROUNDTRIP_TOL = 1e-9
# The brute-force minimiser of the chordal cost stops at this gradient tolerance.
MINIMISER_TOL = 1e-7
# The Taylor branches of exp and log against the closed forms, both rounded: about 4 ulps.
SERIES_RTOL = 1e-15


def to_scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]].reshape(-1, 4))


def from_scipy(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


def same_rotation(p: np.ndarray, q: np.ndarray, tol: float) -> None:
    """p and q are the same rotation: equal up to sign."""
    d = np.abs(np.sum(p * q, axis=-1))
    np.testing.assert_allclose(d, 1.0, atol=tol)


finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
quat_raw = arrays(np.float64, (4,), elements=finite).filter(lambda a: np.linalg.norm(a) > 1e-3)
# |p| <= sqrt(3) * 1.8 = 3.12 < pi: inside the domain where ⊖ inverts ⊕.
rotvec_any = arrays(np.float64, (3,), elements=st.floats(-1.8, 1.8))
unit_axis = arrays(np.float64, (3,), elements=finite).filter(lambda a: np.linalg.norm(a) > 1e-3)


def unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q)


def near_pi_rotvec(axis: np.ndarray, eps: float) -> np.ndarray:
    return (np.pi - eps) * unit(axis)


def rotvec_cases(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random rotation vectors mixing generic, near-identity and near-pi angles."""
    axes = rng.normal(size=shape + (3,))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    kind = rng.integers(0, 3, size=shape + (1,))
    angle = np.where(kind == 0, rng.uniform(0, np.pi, shape + (1,)),
                     np.where(kind == 1, 10.0 ** rng.uniform(-12, -3, shape + (1,)),
                              np.pi - 10.0 ** rng.uniform(-10, -3, shape + (1,))))
    return axes * angle


SHAPES = [(), (5,), (2, 3), (1, 4, 2)]


@pytest.mark.parametrize("shape", SHAPES)
def test_multiply_matches_scipy(rng: np.random.Generator, shape: tuple[int, ...]) -> None:
    p = qt.from_rotvec(rotvec_cases(rng, shape))
    q = qt.from_rotvec(rotvec_cases(rng, shape))
    pq = qt.multiply(p, q)
    assert pq.shape == shape + (4,)
    ref = from_scipy(to_scipy(p) * to_scipy(q)).reshape(shape + (4,))
    same_rotation(pq, ref, ORACLE_TOL)


def test_multiply_broadcasts(rng: np.random.Generator) -> None:
    p = qt.from_rotvec(rotvec_cases(rng, (3, 1)))
    q = qt.from_rotvec(rotvec_cases(rng, (4,)))
    pq = qt.multiply(p, q)
    assert pq.shape == (3, 4, 4)
    np.testing.assert_allclose(pq[2, 1], qt.multiply(p[2, 0], q[1]), atol=0)


def test_hamilton_convention() -> None:
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(qt.multiply(i, j), k)  # Hamilton: ij = k
    np.testing.assert_array_equal(qt.multiply(j, i), -k)


@pytest.mark.parametrize("shape", SHAPES)
def test_to_matrix_matches_scipy(rng: np.random.Generator, shape: tuple[int, ...]) -> None:
    q = qt.from_rotvec(rotvec_cases(rng, shape))
    R = qt.to_matrix(q)
    assert R.shape == shape + (3, 3)
    ref = to_scipy(q).as_matrix().reshape(shape + (3, 3))
    np.testing.assert_allclose(R, ref, atol=ORACLE_TOL)


def test_to_matrix_is_body_to_world() -> None:
    q = qt.from_rotvec([0.0, 0.0, np.pi / 2])  # yaw +90 deg: body x points along world y
    np.testing.assert_allclose(qt.to_matrix(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("shape", SHAPES)
def test_from_matrix_matches_scipy(rng: np.random.Generator, shape: tuple[int, ...]) -> None:
    v = rotvec_cases(rng, shape)
    R = Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(shape + (3, 3))
    q = qt.from_matrix(R)
    assert q.shape == shape + (4,)
    assert np.all(q[..., 0] >= 0.0)
    same_rotation(q, from_scipy(Rotation.from_rotvec(v.reshape(-1, 3))).reshape(shape + (4,)), ORACLE_TOL)
    np.testing.assert_allclose(qt.to_matrix(q), R, atol=ORACLE_TOL)


@pytest.mark.parametrize("axis", np.eye(3))
def test_from_matrix_exact_half_turns(axis: np.ndarray) -> None:
    """Eq. (10) divides by 4w = 0 here; Shepperd's method does not."""
    R = Rotation.from_rotvec(np.pi * axis).as_matrix()
    q = qt.from_matrix(R)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.abs(q), np.r_[0.0, np.abs(axis)], atol=ORACLE_TOL)


@pytest.mark.parametrize("shape", SHAPES)
def test_rotvec_matches_scipy(rng: np.random.Generator, shape: tuple[int, ...]) -> None:
    v = rotvec_cases(rng, shape)
    q = qt.from_rotvec(v)
    same_rotation(q, from_scipy(Rotation.from_rotvec(v.reshape(-1, 3))).reshape(shape + (4,)), ORACLE_TOL)
    np.testing.assert_allclose(qt.to_rotvec(q), v, atol=ROUNDTRIP_TOL, rtol=ROUNDTRIP_TOL)
    ref = Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_rotvec().reshape(shape + (3,))
    np.testing.assert_allclose(qt.to_rotvec(q), ref, atol=ROUNDTRIP_TOL)


def test_identity_and_zero_are_nan_free() -> None:
    np.testing.assert_array_equal(qt.from_rotvec(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(qt.to_rotvec(qt.identity()), np.zeros(3))
    np.testing.assert_array_equal(qt.to_rotvec(-qt.identity()), np.zeros(3))
    np.testing.assert_array_equal(qt.boxminus(qt.identity(), qt.identity()), np.zeros(3))
    np.testing.assert_array_equal(qt.to_matrix(qt.identity()), np.eye(3))
    np.testing.assert_array_equal(qt.from_matrix(np.eye(3)), qt.identity())


@given(rotvec_any)
def test_small_angle_series_is_continuous(v: np.ndarray) -> None:
    """Across the Taylor threshold, the series and the closed form agree to round-off."""
    direction = unit(v) if np.linalg.norm(v) > 1e-6 else np.array([1.0, 0.0, 0.0])
    for a in (qt.SMALL_ANGLE_RAD * (1 - 1e-9), qt.SMALL_ANGLE_RAD * (1 + 1e-9)):
        q = qt.from_rotvec(a * direction)
        ref = np.r_[np.cos(a / 2), np.sin(a / 2) * direction]
        np.testing.assert_allclose(q, ref, atol=1e-16)
        np.testing.assert_allclose(qt.to_rotvec(q), a * direction, rtol=1e-12, atol=1e-20)


@given(rotvec_any, st.floats(1e-6, 1.0))
def test_log_series_is_continuous(v: np.ndarray, scale: float) -> None:
    """Across the series threshold of log (t^2 = tan^2(a/2)), and at a spread of angles below
    it, the series equals the closed form 2 atan2(|q_v|, w) q_v / |q_v| on the same q to
    round-off; the quaternion need not be unit."""
    direction = unit(v) if np.linalg.norm(v) > 1e-6 else np.array([1.0, 0.0, 0.0])
    a_edge = 2.0 * np.arctan(np.sqrt(qt.SMALL_TAN_HALF_ANGLE_SQ))
    for a in (a_edge * (1 - 1e-9), a_edge * (1 + 1e-9), a_edge * scale):
        q = np.r_[np.cos(a / 2), np.sin(a / 2) * direction] * (0.5 + scale)
        n = np.linalg.norm(q[1:])
        np.testing.assert_allclose(qt.to_rotvec(q), 2.0 * np.arctan2(n, q[0]) / n * q[1:], rtol=SERIES_RTOL,
                                   atol=1e-300)


def test_exp_series_matches_closed_form_below_threshold() -> None:
    """The exponential's series, over its whole range, equals cos/sin to round-off."""
    a = np.linspace(0.0, qt.SMALL_ANGLE_RAD * (1 - 1e-12), 2001)
    q = qt.from_rotvec(a[:, None] * np.array([0.0, 0.6, 0.8]))
    np.testing.assert_allclose(q[:, 0], np.cos(a / 2), rtol=SERIES_RTOL, atol=0)
    np.testing.assert_allclose(np.linalg.norm(q[:, 1:], axis=1), np.sin(a / 2), rtol=SERIES_RTOL, atol=0)


def test_to_rotvec_is_shortest(rng: np.random.Generator) -> None:
    """A rotation by 1.5 pi is returned as the rotation by -0.5 pi about the same axis."""
    axis = unit(rng.normal(size=3))
    q = np.r_[np.cos(0.75 * np.pi), np.sin(0.75 * np.pi) * axis]
    np.testing.assert_allclose(qt.to_rotvec(q), -0.5 * np.pi * axis, atol=1e-14)
    v = qt.to_rotvec(qt.from_rotvec(rotvec_cases(rng, (200,))))
    assert np.all(np.linalg.norm(v, axis=-1) <= np.pi + 1e-15)


@given(quat_raw, rotvec_any)
def test_boxplus_boxminus_roundtrip(q_raw: np.ndarray, p: np.ndarray) -> None:
    """(q ⊕ p) ⊖ q = p for |p| < pi, and q2 ⊕ (q1 ⊖ q2) = ±q1."""
    q = unit(q_raw)
    np.testing.assert_allclose(qt.boxminus(qt.boxplus(q, p), q), p, atol=ROUNDTRIP_TOL)
    q1 = qt.boxplus(q, p)
    same_rotation(qt.boxplus(q, qt.boxminus(q1, q)), q1, ROUNDTRIP_TOL)


@given(quat_raw, unit_axis, st.floats(1e-9, 1e-3))
def test_boxplus_boxminus_near_pi(q_raw: np.ndarray, axis: np.ndarray, eps: float) -> None:
    q = unit(q_raw)
    p = near_pi_rotvec(axis, eps)
    np.testing.assert_allclose(qt.boxminus(qt.boxplus(q, p), q), p, atol=ROUNDTRIP_TOL)


@given(quat_raw, quat_raw)
def test_boxminus_is_sign_independent(a: np.ndarray, b: np.ndarray) -> None:
    q1, q2 = unit(a), unit(b)
    d = qt.boxminus(q1, q2)
    for s1, s2 in ((-1, 1), (1, -1), (-1, -1)):
        d2 = qt.boxminus(s1 * q1, s2 * q2)
        if np.linalg.norm(d) < np.pi - 1e-6:
            np.testing.assert_allclose(d2, d, atol=1e-12)
        else:  # a half turn: +pi and -pi about the axis are the same rotation
            same_rotation(qt.from_rotvec(d2), qt.from_rotvec(d), 1e-12)


@given(quat_raw, rotvec_any)
def test_boxplus_is_left_perturbation(q_raw: np.ndarray, p: np.ndarray) -> None:
    """q ⊕ p = exp(p) ⊗ q: a rotation applied in the world frame, after q."""
    q = unit(q_raw)
    ref = from_scipy(Rotation.from_rotvec(p) * to_scipy(q))[0]
    same_rotation(qt.boxplus(q, p), ref, ORACLE_TOL)


def chordal_brute_force(qs: np.ndarray, w: np.ndarray) -> np.ndarray:
    """argmin over unit q of sum_i w_i |R(q) - R(q_i)|_F^2, by a generic optimiser."""

    def cost(v: np.ndarray) -> float:
        R = qt.to_matrix(qt.from_rotvec(v))
        return float(np.sum(w * np.sum((qt.to_matrix(qs) - R) ** 2, axis=(-1, -2))))

    v0 = qt.to_rotvec(qs[0])
    best = minimize(cost, v0, method="BFGS", options={"gtol": MINIMISER_TOL})
    return qt.from_rotvec(best.x)


@pytest.mark.parametrize("spread", [0.05, 0.5, 1.5])
def test_weighted_mean_minimises_chordal_distance(rng: np.random.Generator, spread: float) -> None:
    centre = qt.from_rotvec(rng.normal(size=3))
    qs = qt.boxplus(centre, spread * rng.normal(size=(9, 3)))
    qs[1::2] *= -1.0  # the mean must not depend on the sign of each sample
    w = rng.uniform(0.1, 1.0, size=9)
    w /= w.sum()
    mean = qt.weighted_mean(qs, w)
    same_rotation(mean, chordal_brute_force(qs, w), 1e-8)
    assert np.dot(mean, qs[0]) >= 0.0
    np.testing.assert_allclose(np.linalg.norm(mean), 1.0, atol=1e-15)


def test_weighted_mean_batched(rng: np.random.Generator) -> None:
    qs = qt.from_rotvec(0.3 * rng.normal(size=(4, 7, 3)))
    w = np.full(7, 1.0 / 7)
    means = qt.weighted_mean(qs, w)
    assert means.shape == (4, 4)
    for b in range(4):
        np.testing.assert_array_equal(means[b], qt.weighted_mean(qs[b], w))


def test_weighted_mean_of_identical_is_that_quaternion(rng: np.random.Generator) -> None:
    q = qt.from_rotvec(rng.normal(size=3))
    mean = qt.weighted_mean(np.stack([q, -q, q]), [0.2, 0.3, 0.5])
    np.testing.assert_allclose(mean, q, atol=1e-14)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: qt.multiply(np.zeros(3), np.zeros(4)), "p"),
        (lambda: qt.to_matrix(np.zeros((2, 3))), "q"),
        (lambda: qt.from_matrix(np.eye(4)), "R"),
        (lambda: qt.from_rotvec(np.zeros(4)), "v"),
        (lambda: qt.weighted_mean(np.zeros((3, 4)), np.ones(2)), "weights"),
        (lambda: qt.normalize(np.zeros(4)), "q"),
    ],
)
def test_bad_shapes_name_the_argument(call, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        call()
