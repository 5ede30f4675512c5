"""The campaign's statistics against hand-computed values and an independent bootstrap loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qukf.evaluation import stats as st

# Fixed data for the bootstrap checks (no meaning; 7 values so resamples are not symmetric).
DATA = [0.31, 1.7, 2.2, 0.05, 4.4, 3.3, 2.9]
RESAMPLES = 2000
# Two computations of the same resampled means differ only in summation order.
SUM_ORDER_RTOL = 1e-12


def percentile_by_hand(sorted_values: list[float], p: float) -> float:
    """The p-th percentile (0-100) by linear interpolation between order statistics."""
    pos = p / 100.0 * (len(sorted_values) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


def bootstrap_ci_by_hand(data: list[float], seed: int, resamples: int) -> tuple[float, float]:
    """Resample by resample, index by index, with the same generator."""
    rng = np.random.default_rng(seed)
    n = len(data)
    means = []
    for _ in range(resamples):
        total = 0.0
        for _ in range(n):
            total += data[int(rng.integers(0, n))]
        means.append(total / n)
    means.sort()
    return percentile_by_hand(means, 2.5), percentile_by_hand(means, 97.5)


def test_ci_matches_a_hand_written_bootstrap() -> None:
    expected = bootstrap_ci_by_hand(DATA, 123, RESAMPLES)
    got = st.bootstrap_ci(DATA, np.random.default_rng(123), n_resamples=RESAMPLES)
    assert got == pytest.approx(expected, rel=SUM_ORDER_RTOL)
    assert got[0] < np.mean(DATA) < got[1]


@pytest.mark.parametrize("columns", [1, 3])  # the gathering and the counting path
def test_blocks_do_not_change_the_resamples(columns: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Drawn in many small blocks (3 resamples of 7 each), the resamples are the same."""
    x = np.column_stack([np.power(DATA, p + 1) for p in range(columns)])
    whole = st.bootstrap_means(x, np.random.default_rng(5), n_resamples=100)
    monkeypatch.setattr(st, "BLOCK_ELEMENTS", 21)
    blocks = st.bootstrap_means(x, np.random.default_rng(5), n_resamples=100)
    np.testing.assert_allclose(blocks, whole, rtol=SUM_ORDER_RTOL)
    by_hand = [[np.mean(x[np.random.default_rng(5).integers(0, 7, size=(100, 7))[b], j]) for j in range(columns)]
               for b in range(100)]
    np.testing.assert_allclose(whole, by_hand, rtol=SUM_ORDER_RTOL)


def test_columns_share_the_resamples_and_match_single_samples() -> None:
    """Three columns take the counting path, one column the gathering path: same resamples."""
    x = np.column_stack([DATA, np.square(DATA), np.sqrt(DATA)])
    assert x.shape[1] > st.GATHER_MAX_COLUMNS
    cols = st.summarize_columns(x, np.random.default_rng(9), n_resamples=RESAMPLES)
    for j in range(3):
        single = st.summarize(x[:, j], np.random.default_rng(9), n_resamples=RESAMPLES)
        assert cols[j]["ci95"] == pytest.approx(single["ci95"], rel=SUM_ORDER_RTOL)
        assert cols[j]["mean"] == pytest.approx(np.mean(x[:, j])) and cols[j]["median"] == np.median(x[:, j])
        assert cols[j]["n"] == 7


def test_summary_of_hand_computed_data() -> None:
    s = st.summarize([1.0, 2.0, 3.0, 10.0], np.random.default_rng(0), n_resamples=500)
    assert s["mean"] == 4.0 and s["median"] == 2.5 and s["n"] == 4
    lo, hi = s["ci95"]
    assert 1.0 <= lo < 4.0 < hi <= 10.0  # resampled means lie between the extremes
    assert st.summarize([2.5] * 5, np.random.default_rng(0))["ci95"] == [2.5, 2.5]


def test_ci_width_of_a_normal_sample_is_the_textbook_one() -> None:
    """For n = 400 draws of N(0, 1), the 95 % interval of the mean is about 2 x 1.96 / sqrt(n)
    wide; the bootstrap's width estimates it with a relative spread of ~1/sqrt(2n) = 3.5 %."""
    x = np.random.default_rng(11).normal(size=400)
    lo, hi = st.bootstrap_ci(x, st.bootstrap_rng(0))
    assert (hi - lo) == pytest.approx(2 * 1.959964 * x.std(ddof=1) / np.sqrt(x.size), rel=0.10)


def test_paired_improvement_per_seed() -> None:
    ekf, qukf = [2.0, 4.0, 5.0], [1.0, 3.0, 5.0]
    np.testing.assert_allclose(st.paired_improvement_pct(ekf, qukf).ravel(), [50.0, 25.0, 0.0])
    imp = st.improvement_summary(ekf, qukf, np.random.default_rng(0), n_resamples=RESAMPLES)
    assert imp["mean_pct"] == pytest.approx(25.0) and imp["median_pct"] == pytest.approx(25.0)
    assert imp["ratio_of_means_pct"] == pytest.approx(100.0 * (1.0 - 9.0 / 11.0))
    assert imp["ci95_pct"] == pytest.approx(bootstrap_ci_by_hand([50.0, 25.0, 0.0], 0, RESAMPLES),
                                            rel=SUM_ORDER_RTOL)
    assert imp["n"] == 3


def test_bootstrap_rng_is_seeded_and_apart_from_the_runs() -> None:
    a = st.bootstrap_rng(0).integers(0, 2**62, size=4)
    assert np.array_equal(a, st.bootstrap_rng(0).integers(0, 2**62, size=4))
    assert not np.array_equal(a, np.random.default_rng([0, 0]).integers(0, 2**62, size=4))


@pytest.mark.parametrize(("values", "message"), [([], "empty"), ([1.0, float("nan")], "non-finite"),
                                                 ([1.0, float("inf")], "non-finite")])
def test_bad_samples_are_refused(values: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        st.summarize(values, np.random.default_rng(0))


def test_bad_pairs_are_refused() -> None:
    with pytest.raises(ValueError, match="same seeds"):
        st.paired_improvement_pct([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="RMSE <= 0"):
        st.paired_improvement_pct([0.0, 2.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="n_resamples"):
        st.bootstrap_ci(DATA, np.random.default_rng(0), n_resamples=0)
