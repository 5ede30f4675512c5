"""Statistics of a campaign's runs: mean, median and a percentile-bootstrap 95 % CI of the mean
of a sample, and the paired improvement of the QUKF over the EKF per seed.

The bootstrap (Efron and Tibshirani, *An Introduction to the Bootstrap*, ch. 13, the percentile
interval): draw ``n_resamples`` samples of size ``n`` with replacement from the ``n`` values
(resample ``b`` is ``values[rng.integers(0, n, size=n)]``, drawn in order ``b = 0, 1, ...``),
take the mean of each and report the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of
those means (NumPy's default linear interpolation between order statistics). Every draw comes
from the explicit, seeded generator passed in; :func:`bootstrap_rng` gives a campaign's (the
studies, :mod:`qukf.studies`, pass their own). A sample of one value draws nothing: every
resample is that value, and so is the interval; the generator is left as it was. Several
samples of the same ``n`` (the columns of a matrix, one row per run) share the resamples, so a
campaign's intervals are one joint bootstrap over its runs.

The improvement is **paired per seed**: run ``i`` flies every estimator on one measurement
stream, so the per-seed percentage ``100 (EKF_i - QUKF_i) / EKF_i`` removes what the
estimators share (the stream's noise), and the interval is the bootstrap of the **mean of the
per-seed percentages**, resampling seeds (each seed's EKF and QUKF stay together). The ratio of
means, ``100 (1 - mean(QUKF) / mean(EKF))``, is reported beside it as a point value: it weights
the seeds by their EKF error and answers a different question ("how much lower is the average
error").
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# Resamples of the bootstrap: with 10 000, the Monte Carlo error of a 2.5 % quantile is about
# sqrt(0.025 * 0.975 / 10 000) = 0.16 % in probability, negligible beside the interval itself,
# and 10 000 resampled means of 1000 runs cost about 0.2 s (all columns of a matrix at once).
N_RESAMPLES = 10_000
CI_LEVEL = 0.95
# The bootstrap's generator is default_rng([seed, BOOTSTRAP_STREAM]): run i of a campaign draws
# from default_rng([seed, i]) with 0 <= i < runs, so this key (above any run index we allow)
# keeps the resampling independent of every run's noise.
BOOTSTRAP_STREAM = 2**40

# Resampled indices are drawn in blocks of about this many (8 MiB of int64), so that 10 000
# resamples of 1000 runs never hold 10^7 indices at once.
BLOCK_ELEMENTS = 2**20
# Up to this many columns, the resampled values are gathered and averaged (cheapest for one);
# beyond, each resample's counts multiply all columns at once.
GATHER_MAX_COLUMNS = 2


def bootstrap_rng(seed: int) -> np.random.Generator:
    """The generator of a campaign's bootstrap: ``default_rng([seed, BOOTSTRAP_STREAM])``."""
    return np.random.default_rng([seed, BOOTSTRAP_STREAM])


def as_samples(values: ArrayLike, what: str = "sample") -> Array:
    """``values`` (n,) or (n, k) as an (n, k) float array of finite values, ``n >= 1``; a
    ``ValueError`` naming ``what`` otherwise (the statistics here are of finite numbers: a
    campaign reports what did not converge or diverged separately)."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"{what}: expected (n,) or (n, k) values, got shape {x.shape}")
    if x.shape[0] == 0:
        raise ValueError(f"{what}: empty")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: {int(np.sum(~np.isfinite(x)))} non-finite value(s)")
    return x


def bootstrap_means(values: ArrayLike, rng: np.random.Generator, n_resamples: int = N_RESAMPLES) -> Array:
    """The means (n_resamples, k) of ``n_resamples`` bootstrap resamples of the rows of
    ``values`` (n,) or (n, k); the columns share each resample (module docstring)."""
    x = as_samples(values)
    if n_resamples < 1:
        raise ValueError(f"n_resamples: must be >= 1, got {n_resamples}")
    n = x.shape[0]
    if n == 1:  # every resample is the one value: nothing to draw
        return np.repeat(x, n_resamples, axis=0)
    out = np.empty((n_resamples, x.shape[1]))
    rows = max(1, BLOCK_ELEMENTS // n)
    for start in range(0, n_resamples, rows):
        b = min(rows, n_resamples - start)
        idx = rng.integers(0, n, size=(b, n))  # row r: resample start + r
        if x.shape[1] <= GATHER_MAX_COLUMNS:
            out[start:start + b] = x[idx].mean(axis=1)
        else:  # each resample's counts, then all columns' sums in one product
            counts = np.bincount((idx + n * np.arange(b)[:, None]).ravel(), minlength=b * n).reshape(b, n)
            out[start:start + b] = (counts.astype(np.float64) @ x) / n
    return out


def percentile_interval(stats: Array, level: float = CI_LEVEL) -> Array:
    """The ``(1 -+ level) / 2`` quantiles of each column of ``stats`` (B, k): (k, 2)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: must be in (0, 1), got {level}")
    return np.percentile(stats, [50.0 * (1.0 - level), 50.0 * (1.0 + level)], axis=0).T


def bootstrap_ci(values: ArrayLike, rng: np.random.Generator, n_resamples: int = N_RESAMPLES,
                 level: float = CI_LEVEL) -> tuple[float, float]:
    """Percentile-bootstrap interval ``(low, high)`` of the mean of the sample ``values`` (n,)."""
    (low, high), = percentile_interval(bootstrap_means(np.reshape(values, -1), rng, n_resamples), level)
    return float(low), float(high)


def summarize_columns(values: ArrayLike, rng: np.random.Generator,
                      n_resamples: int = N_RESAMPLES) -> list[dict[str, Any]]:
    """For each column of ``values`` (n, k): ``{"mean", "median", "ci95": [low, high] (of the
    mean), "n"}``, the columns sharing the resamples."""
    x = as_samples(values)
    ci = percentile_interval(bootstrap_means(x, rng, n_resamples))
    return [{"mean": float(np.mean(c)), "median": float(np.median(c)), "ci95": [float(lo), float(hi)],
             "n": int(x.shape[0])} for c, (lo, hi) in zip(x.T, ci, strict=True)]


def summarize(values: ArrayLike, rng: np.random.Generator, n_resamples: int = N_RESAMPLES) -> dict[str, Any]:
    """``{"mean", "median", "ci95": [low, high] (of the mean), "n"}`` of a finite sample (n,)."""
    return summarize_columns(np.reshape(values, (-1, 1)), rng, n_resamples)[0]


def paired_improvement_pct(ekf: ArrayLike, qukf: ArrayLike) -> Array:
    """Per seed ``100 (EKF_i - QUKF_i) / EKF_i`` (%), positive where the QUKF is better;
    ``ekf`` and ``qukf`` (n,) or (n, k) hold the same seeds in the same order."""
    e = as_samples(ekf, "ekf")
    q = as_samples(qukf, "qukf")
    if e.shape != q.shape:
        raise ValueError(f"ekf and qukf: shapes {e.shape} and {q.shape}; a paired comparison needs the same seeds")
    if np.any(e <= 0.0):
        raise ValueError("ekf: an RMSE <= 0 leaves the improvement undefined")
    return 100.0 * (e - q) / e


def improvement_columns(ekf: ArrayLike, qukf: ArrayLike, rng: np.random.Generator,
                        n_resamples: int = N_RESAMPLES) -> list[dict[str, Any]]:
    """The paired improvement of the QUKF over the EKF (module docstring) for each column of
    ``ekf`` and ``qukf`` (n, k), n seeds: ``mean_pct``, ``median_pct`` and ``ci95_pct``
    (bootstrap of the mean) of the per-seed percentages, ``ratio_of_means_pct`` and ``n``."""
    pct = paired_improvement_pct(ekf, qukf)
    e, q = as_samples(ekf, "ekf"), as_samples(qukf, "qukf")
    ci = percentile_interval(bootstrap_means(pct, rng, n_resamples))
    return [{"mean_pct": float(np.mean(p)), "median_pct": float(np.median(p)), "ci95_pct": [float(lo), float(hi)],
             "ratio_of_means_pct": float(100.0 * (1.0 - np.mean(qc) / np.mean(ec))), "n": int(pct.shape[0])}
            for p, ec, qc, (lo, hi) in zip(pct.T, e.T, q.T, ci, strict=True)]


def improvement_summary(ekf: ArrayLike, qukf: ArrayLike, rng: np.random.Generator,
                        n_resamples: int = N_RESAMPLES) -> dict[str, Any]:
    """:func:`improvement_columns` of one pair of samples (n,)."""
    return improvement_columns(np.reshape(ekf, (-1, 1)), np.reshape(qukf, (-1, 1)), rng, n_resamples)[0]
