"""qukf.replay.smoothing against its exact reference, SciPy's Savitzky-Golay filter
(``savgol_filter(..., mode="interp")`` and ``savgol_coeffs``), over windows, orders, derivatives,
sample intervals and series lengths, for signals with motion and noise; and the chi-square band of
the self-check against ``scipy.stats.chi2``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.stats import chi2

from qukf.replay.smoothing import savgol, savgol_weights

# Both solve the same least-squares fits (SciPy by lstsq and polyfit, ours by one pseudo-inverse):
# equal to a few ulps of the signal's scale times the fit's conditioning.
SAVGOL_RTOL = 1e-9


@given(half=st.integers(1, 30), order=st.integers(0, 5), deriv=st.integers(0, 3),
       extra=st.integers(0, 200), delta=st.floats(1e-3, 10.0), seed=st.integers(0, 2**16))
def test_savgol_equals_scipy(half: int, order: int, deriv: int, extra: int, delta: float, seed: int) -> None:
    window = 2 * half + 1
    order = min(order, window - 1)
    rng = np.random.default_rng(seed)
    n = window + extra
    t = np.arange(n) * delta
    x = np.stack([np.sin(0.3 * t / delta) + rng.normal(0.0, 0.1, n), 5.0 + rng.normal(0.0, 1.0, n)], axis=1)
    ours = savgol(x, window, order, deriv, delta)
    ref = savgol_filter(x, window, order, deriv=deriv, delta=delta, axis=0, mode="interp")
    scale = np.max(np.abs(ref)) + np.max(np.abs(x)) / delta**deriv
    np.testing.assert_allclose(ours, ref, rtol=0, atol=SAVGOL_RTOL * scale)
    np.testing.assert_allclose(savgol_weights(window, order, deriv, delta),
                               savgol_coeffs(window, order, deriv=deriv, delta=delta, use="dot"),
                               rtol=0, atol=SAVGOL_RTOL * np.max(np.abs(savgol_coeffs(window, order, deriv=deriv,
                                                                                       delta=delta, use="dot"))))


def test_savgol_shapes_and_bad_input() -> None:
    x = np.zeros((20, 3, 3))
    assert savgol(x, 5, 3).shape == (20, 3, 3)
    with pytest.raises(ValueError, match="odd"):
        savgol(x, 4, 2)
    with pytest.raises(ValueError, match="order"):
        savgol(x, 5, 5)
    with pytest.raises(ValueError, match="fewer than the window"):
        savgol(x[:3], 5, 3)


@pytest.mark.parametrize("dof", [1, 3, 4, 6, 10])
def test_the_self_check_band_is_chi2(dof: int) -> None:
    from qukf.replay.selfcheck import inside_band_count
    from qukf.replay.stream import NIS_BAND

    lo, hi = chi2.ppf(NIS_BAND, dof)
    values = np.array([lo * (1 - 1e-9), lo * (1 + 1e-9), hi * (1 - 1e-9), hi * (1 + 1e-9), np.nan])
    assert inside_band_count(values, dof) == 2
