"""The numpy and plain-Python stand-ins for SciPy on the replay's start-up path, against SciPy
itself: the not-a-knot cubic spline (``scipy.interpolate.CubicSpline``), the tridiagonal solver
under it (a dense solve), and the chi-square quantile (``scipy.stats.chi2.ppf``), over random
knots, lengths, degrees of freedom and probabilities far into both tails."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from qukf._chi2 import chi2_cdf_tails, chi2_quantile
from qukf.replay.spline import not_a_knot_spline, solve_tridiagonal

# Both solve the same linear system (SciPy by banded LU with pivoting, ours by cyclic reduction):
# equal to a few ulps of the values' scale times the system's (small) conditioning.
SPLINE_RTOL = 1e-11
# Both converge to the quantile in double precision; large dof sum thousands of terms.
QUANTILE_RTOL = 1e-12
CDF_RTOL = 1e-13


@given(n=st.integers(4, 400), cols=st.integers(1, 3), seed=st.integers(0, 2**16),
       spread=st.floats(1.0, 100.0))
def test_the_spline_equals_scipy_cubic_spline(n: int, cols: int, seed: int, spread: float) -> None:
    rng = np.random.default_rng(seed)
    # knot intervals spread over up to two orders of magnitude (a log with dropouts)
    t = 3.0 + np.cumsum(rng.uniform(0.01, 0.01 * spread, n))
    y = np.cumsum(rng.normal(size=(n, cols)), axis=0)
    tg = np.concatenate([np.linspace(t[0] - 0.05, t[-1] + 0.05, 3 * n), t])
    ours = not_a_knot_spline(t, y, tg)
    ref = CubicSpline(t, y, axis=0)(tg)
    assert ours.shape == ref.shape == (tg.size, cols)
    np.testing.assert_allclose(ours, ref, rtol=0.0, atol=SPLINE_RTOL * np.max(np.abs(ref)))
    np.testing.assert_allclose(ours[3 * n:], y, rtol=0.0, atol=SPLINE_RTOL * np.max(np.abs(y)))  # interpolates


def test_the_spline_of_a_cubic_is_the_cubic_and_bad_knots_are_refused() -> None:
    t = np.array([0.0, 0.3, 0.35, 1.0, 2.2, 2.5])
    cubic = lambda x: 1.0 - 2.0 * x + 0.5 * x**2 - 0.25 * x**3  # noqa: E731 - not-a-knot reproduces any cubic
    tg = np.linspace(-0.5, 3.0, 50)
    np.testing.assert_allclose(not_a_knot_spline(t, cubic(t), tg), cubic(tg), rtol=0.0, atol=SPLINE_RTOL * 10)
    with pytest.raises(ValueError, match="at least 4 knots"):
        not_a_knot_spline(t[:3], t[:3], tg)
    with pytest.raises(ValueError, match="strictly increasing"):
        not_a_knot_spline(np.array([0.0, 1.0, 1.0, 2.0]), np.zeros(4), tg)


@given(n=st.integers(1, 300), seed=st.integers(0, 2**16))
def test_cyclic_reduction_solves_a_dominant_tridiagonal_system(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lower, upper = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
    diag = (np.abs(lower) + np.abs(upper) + rng.uniform(0.1, 2.0, n)) * rng.choice([-1.0, 1.0], n)
    rhs = rng.normal(size=(n, 2))
    A = np.diag(diag) + np.diag(lower[1:], -1) + np.diag(upper[:-1], 1)
    np.testing.assert_allclose(solve_tridiagonal(lower, diag, upper, rhs), np.linalg.solve(A, rhs),
                               rtol=0.0, atol=SPLINE_RTOL * np.max(np.abs(np.linalg.solve(A, rhs))))


PROBABILITIES = [1e-300, 1e-30, 1e-9, 0.001, 0.025, 0.3, 0.5, 0.9, 0.975, 0.999, 1.0 - 1e-9, 1.0 - 2.0**-53]


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 6, 9, 17, 18, 100, 999, 9000])
def test_chi2_quantile_equals_scipy(dof: int) -> None:
    ours = np.array([chi2_quantile(p, dof) for p in PROBABILITIES])
    np.testing.assert_allclose(ours, scipy.stats.chi2.ppf(PROBABILITIES, dof), rtol=QUANTILE_RTOL, atol=0.0)
    assert chi2_quantile(0.0, dof) == 0.0 and chi2_quantile(1.0, dof) == np.inf


@given(dof=st.integers(1, 60), x=st.floats(1e-6, 400.0))
def test_chi2_cdf_tails_equal_scipy(dof: int, x: float) -> None:
    lower, upper = chi2_cdf_tails(x, dof)
    ref_lower, ref_upper = scipy.stats.chi2.cdf(x, dof), scipy.stats.chi2.sf(x, dof)
    # the smaller tail is the one computed, to relative precision; the other is 1 minus it
    if ref_lower <= ref_upper:
        assert lower == pytest.approx(ref_lower, rel=CDF_RTOL, abs=1e-300)
    else:
        assert upper == pytest.approx(ref_upper, rel=CDF_RTOL, abs=1e-300)
    assert lower + upper == pytest.approx(1.0, abs=4e-16)


@pytest.mark.parametrize(("p", "dof"), [(-0.1, 3), (1.5, 3), (0.5, 0), (0.5, 2.5), (float("nan"), 3)])
def test_chi2_quantile_refuses_bad_arguments(p: float, dof: float) -> None:
    with pytest.raises(ValueError, match="chi2_quantile"):
        chi2_quantile(p, dof)  # type: ignore[arg-type]
