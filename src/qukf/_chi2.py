"""Chi-square quantiles for the innovation gates and the consistency bands, in plain Python
(``scipy.special`` takes about a quarter of a second to import, a tenth of a short replay),
shared by the filters' gates, the replay's self-check and the consistency study.

``chi2_quantile(p, k)`` equals ``scipy.stats.chi2.ppf(p, k)`` to round-off for every integer
number of degrees of freedom ``k`` (tests check it). The chi-square CDF of ``k`` degrees of
freedom at ``x`` is the regularised lower incomplete gamma function ``P(a, z)`` with ``a = k/2``
and ``z = x/2``. For the half-integer ``a`` of integer ``k`` both tails are sums of positive
terms, so that neither loses digits to cancellation:

* below the mode (``z < a + 1``) the series ``P(a, z) = z^a e^-z sum_n z^n / Gamma(a + n + 1)``;
* above it, the finite sum ``Q(a, z) = 1 - P(a, z) = e^-z sum_{i < a} z^i / i!`` for integer
  ``a``, and ``Q(a, z) = erfc(sqrt z) + e^-z sum_{j < a - 1/2} z^(j + 1/2) / Gamma(j + 3/2)``
  for half-integer ``a`` (the recursion ``Q(b + 1, z) = Q(b, z) + z^b e^-z / Gamma(b + 1)``
  from ``Q(1, z) = e^-z`` or ``Q(1/2, z) = erfc(sqrt z)``).

Each term is formed in logarithms (``exp(b log z - z - lgamma(b + 1))``), so that large ``a``
(a campaign's ``runs * dof / 2``) neither overflows nor underflows. The quantile is then found by
Newton's method on whichever tail is the smaller at the current point, kept inside a bracket
that bisection narrows whenever a Newton step would leave it.
"""

from __future__ import annotations

import math

# Newton's iteration stops after a step that moves the quantile by less than this, relative: it
# converges quadratically, so the error left after such a step is of order its square.
QUANTILE_RTOL = 1e-11
# The series for P stops when a term falls below this share of the sum.
SERIES_RTOL = 1e-17
MAX_ITERATIONS = 200


def _log_term(b: float, z: float) -> float:
    """``log(z^b e^-z / Gamma(b + 1))``."""
    return b * math.log(z) - z - math.lgamma(b + 1.0)


def _lower(a: float, z: float) -> float:
    """``P(a, z)`` by its series (accurate for ``z < a + 1``)."""
    term = math.exp(_log_term(a, z))
    total = term
    n = 1
    while term > SERIES_RTOL * total:
        term *= z / (a + n)
        total += term
        n += 1
    return total


def _upper(a: float, z: float) -> float:
    """``Q(a, z)`` by its finite sum, ``a`` a positive multiple of 1/2."""
    if float(a).is_integer():
        total, b = math.exp(-z), 1.0
    else:
        total, b = math.erfc(math.sqrt(z)), 0.5
    while b < a:
        total += math.exp(_log_term(b, z))
        b += 1.0
    return total


def chi2_cdf_tails(x: float, dof: int) -> tuple[float, float]:
    """``(P, Q)``: the chi-square CDF of ``dof`` degrees of freedom at ``x`` >= 0 and its
    complement, the smaller of the two computed directly (see the module docstring)."""
    a, z = 0.5 * dof, 0.5 * x
    if z <= 0.0:
        return 0.0, 1.0
    if z < a + 1.0:
        p = _lower(a, z)
        return p, 1.0 - p
    q = _upper(a, z)
    return 1.0 - q, q


def chi2_quantile(p: float, dof: int) -> float:
    """``x`` with ``P(chi2_dof <= x) = p``: ``scipy.stats.chi2.ppf(p, dof)`` for ``0 <= p <= 1``
    and a positive integer ``dof`` (0 at ``p = 0``, ``inf`` at ``p = 1``)."""
    if not (isinstance(dof, int) or float(dof).is_integer()) or dof < 1:
        raise ValueError(f"chi2_quantile: the degrees of freedom must be a positive integer, got {dof!r}")
    dof = int(dof)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"chi2_quantile: the probability must lie in [0, 1], got {p!r}")
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return math.inf
    a = 0.5 * dof
    # start: the Wilson-Hilferty approximation; where it fails (far in the lower tail), the
    # bound z^a / Gamma(a + 1) >= P(a, z), solved for z (a point below the quantile)
    wh = 1.0 - 2.0 / (9.0 * dof) + _normal_quantile(p) * math.sqrt(2.0 / (9.0 * dof))
    x = dof * wh**3 if wh > 0.0 else 2.0 * math.exp((math.log(p) + math.lgamma(a + 1.0)) / a)
    lo, hi = 0.0, math.inf
    for _ in range(MAX_ITERATIONS):
        if x == 0.0:  # the quantile underflows
            return 0.0
        lower, upper = chi2_cdf_tails(x, dof)
        # Newton's method on the logarithm of the tail that is small there (the accurate one,
        # and nearly linear in log x far out): g(x) = log P - log p, or log(1 - p) - log Q;
        # both increase with x, with g' = density / tail
        density = 0.5 * math.exp((a - 1.0) * math.log(0.5 * x) - 0.5 * x - math.lgamma(a))
        if lower <= 0.5:
            g, dg = math.log(lower) - math.log(p) if lower > 0.0 else -math.inf, density / max(lower, 1e-300)
        else:
            g, dg = math.log1p(-p) - math.log(upper) if upper > 0.0 else math.inf, density / max(upper, 1e-300)
        if g == 0.0:
            return x
        if g > 0.0:
            hi = x
        else:
            lo = x
        step = g / dg if math.isfinite(g) and dg > 0.0 else math.copysign(math.inf, g)
        new = x - step
        if lo < new < hi:
            if abs(step) <= QUANTILE_RTOL * x:
                return new
        elif math.isfinite(hi):  # Newton left the bracket: bisect it, geometrically
            new = math.sqrt(lo * hi) if lo > 0.0 else 0.125 * hi
        else:
            new = 4.0 * x
        x = new
    return x


def _normal_quantile(p: float) -> float:
    """A rough standard normal quantile (a start for Newton's method only): the inverse of the
    logistic approximation ``Phi(z) ~ 1 / (1 + exp(-1.702 z))``."""
    return math.log(p / (1.0 - p)) / 1.702
