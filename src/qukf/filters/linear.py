"""Linear-Gaussian estimation on small models: exact discretisation, the Kalman filter, the
Rauch-Tung-Striebel (RTS) smoother and a fixed-lag smoother.

The model, on a uniform time grid ``t_k = k dt``::

    x_k = Phi x_{k-1} + d_k + w_k,    w_k ~ N(0, Qd)          (k >= 1)
    z_kj = H_kj x_k + v_kj,           v_kj ~ N(0, R_j)        (each channel j, when measured)
    x_0 ~ N(x0, P0)

with ``d_k`` a known input (the effect of known forces over the step), ``H_k`` (m, n) that may
change with ``k``, and independent scalar measurement channels (a ``NaN`` in ``z`` means that
channel was not measured at that step). ``Phi`` and ``Qd`` come from a continuous model
``x' = A x + B u + w``, ``E[w w^T] = Qc delta(t)``, discretised exactly (Van Loan's matrix
exponential); a known input that is piecewise linear in time (a first-order hold) is
discretised exactly by :func:`foh_input`.

The filter, smoother and fixed-lag smoother are compiled kernels that write into arrays the
caller provides; they know nothing of drones. References: Bar-Shalom, Li, Kirubarajan,
*Estimation with Applications to Tracking and Navigation* (2001), §5.2 (filter), §8.6
(smoothers); Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23
(1978).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qukf._jit import jit

Array = NDArray[np.float64]


def discretize(A: Array, Qc: Array, T: float) -> tuple[Array, Array]:
    """``Phi = e^(A T)`` and ``Qd = int_0^T e^(A s) Qc e^(A^T s) ds`` (Van Loan, 1978).

    ``A`` (n, n) continuous dynamics, ``Qc`` (n, n) continuous white-noise intensity (units of
    the state squared per second), ``T`` (s) the step. Exact for any ``A``.
    """
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * T)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def foh_input(A: Array, B: Array, T: float) -> tuple[Array, Array, Array]:
    """Exact discretisation of a known input that is linear in time over the step.

    With ``x' = A x + B u(t)`` and ``u(s) = u_0 + (u_1 - u_0) s / T`` on ``[0, T]``:
    ``x(T) = Phi x(0) + G0 u_0 + G1 u_1``. ``A`` (n, n), ``B`` (n, p); returns ``Phi`` (n, n),
    ``G0`` (n, p), ``G1`` (n, p), from one matrix exponential of the augmented system
    ``[x, u, u_1 - u_0]``.
    """
    from scipy.linalg import expm

    n, p = B.shape
    M = np.zeros((n + 2 * p, n + 2 * p))
    M[:n, :n] = A * T
    M[:n, n : n + p] = B * T
    M[n : n + p, n + p :] = np.eye(p)
    E = expm(M)
    Phi, Ga, Gb = E[:n, :n], E[:n, n : n + p], E[:n, n + p :]
    return Phi, Ga - Gb, Gb


@jit
def kalman_filter_into(Phi: Array, Qd: Array, d: Array, x0: Array, P0: Array, H: Array, R: Array, z: Array,
                       x_f: Array, P_f: Array, x_p: Array, P_p: Array) -> None:
    """The Kalman filter over the whole grid (see the module docstring).

    ``Phi``, ``Qd`` (n, n); ``d`` (N, n) known input of step ``k`` (``d[0]`` unused); ``x0``
    (n,), ``P0`` (n, n) the prior of ``x_0`` (before any measurement at ``k = 0``); ``H``
    (N, m, n); ``R`` (m,) variances; ``z`` (N, m), ``NaN`` where not measured. Writes the
    prediction ``x_p`` (N, n), ``P_p`` (N, n, n) (at ``k = 0`` the prior) and the posterior
    ``x_f``, ``P_f`` after the measurements of step ``k``. The channels of one step are applied
    one after the other as scalar updates, which equals one joint update because their noises
    are independent.
    """
    N, n = x_f.shape
    m = R.shape[0]
    x = x0.copy()
    P = P0.copy()
    tmp = np.empty((n, n))
    ph = np.empty(n)
    for k in range(N):
        if k > 0:
            # x = Phi x + d_k;  P = Phi P Phi^T + Qd
            xn = np.empty(n)
            for i in range(n):
                acc = d[k, i]
                for a in range(n):
                    acc += Phi[i, a] * x[a]
                xn[i] = acc
            x = xn
            for i in range(n):
                for b in range(n):
                    acc = 0.0
                    for a in range(n):
                        acc += Phi[i, a] * P[a, b]
                    tmp[i, b] = acc
            for i in range(n):
                for j in range(i, n):
                    acc = Qd[i, j]
                    for b in range(n):
                        acc += tmp[i, b] * Phi[j, b]
                    P[i, j] = acc
                    P[j, i] = acc
        x_p[k] = x
        P_p[k] = P
        for c in range(m):
            zc = z[k, c]
            if zc != zc:  # NaN: not measured
                continue
            h = H[k, c]
            innov = zc
            for a in range(n):
                innov -= h[a] * x[a]
            s = R[c]
            for i in range(n):
                acc = 0.0
                for a in range(n):
                    acc += P[i, a] * h[a]
                ph[i] = acc
                s += h[i] * acc
            for i in range(n):
                x[i] += ph[i] * innov / s
            for i in range(n):
                for j in range(i, n):
                    v = P[i, j] - ph[i] * ph[j] / s
                    P[i, j] = v
                    P[j, i] = v
        x_f[k] = x
        P_f[k] = P


@jit
def rts_smoother_into(Phi: Array, x_f: Array, P_f: Array, x_p: Array, P_p: Array, x_s: Array, C: Array) -> None:
    """The RTS smoother on a :func:`kalman_filter_into` run.

    Writes the smoothed means ``x_s`` (N, n) (the mean of ``x_k`` given every measurement) and
    the smoother gains ``C`` (N, n, n), ``C_k = P_f[k] Phi^T P_p[k+1]^-1`` (``C[N-1]`` is zero):
    ``x_s[k] = x_f[k] + C_k (x_s[k+1] - x_p[k+1])``.
    """
    N, n = x_f.shape
    x_s[N - 1] = x_f[N - 1]
    C[N - 1] = 0.0
    for k in range(N - 2, -1, -1):
        # C_k^T = P_p[k+1]^-1 Phi P_f[k]  (both covariances symmetric)
        Ct = np.linalg.solve(P_p[k + 1], Phi @ P_f[k])
        for i in range(n):
            acc = x_f[k, i]
            for a in range(n):
                C[k, i, a] = Ct[a, i]
                acc += Ct[a, i] * (x_s[k + 1, a] - x_p[k + 1, a])
            x_s[k, i] = acc


@jit
def fixed_lag_into(x_f: Array, x_p: Array, C: Array, lag: int, idx: NDArray[np.int64], comp: int,
                   out: Array) -> None:
    """Fixed-lag smoothed component ``comp`` at the steps ``idx`` (K,): ``out[i]`` is the mean of
    ``x[idx[i], comp]`` given the measurements up to step ``idx[i] + lag`` (or the last step),
    by the RTS recursion run back from there (``C`` from :func:`rts_smoother_into`; the gains
    depend only on the covariances, so they are the same for every end point)."""
    N, n = x_f.shape
    x = np.empty(n)
    xn = np.empty(n)
    for i in range(idx.shape[0]):
        k = idx[i]
        e = min(k + lag, N - 1)
        for a in range(n):
            x[a] = x_f[e, a]
        for j in range(e - 1, k - 1, -1):
            for b in range(n):
                acc = x_f[j, b]
                for a in range(n):
                    acc += C[j, b, a] * (x[a] - x_p[j + 1, a])
                xn[b] = acc
            for a in range(n):
                x[a] = xn[a]
        out[i] = x[comp]


def kalman_filter(Phi: Array, Qd: Array, d: Array, x0: Array, P0: Array, H: Array, R: Array,
                  z: Array) -> tuple[Array, Array, Array, Array]:
    """:func:`kalman_filter_into` with its outputs allocated: ``(x_f, P_f, x_p, P_p)``."""
    N, n = d.shape
    x_f, x_p = np.empty((N, n)), np.empty((N, n))
    P_f, P_p = np.empty((N, n, n)), np.empty((N, n, n))
    kalman_filter_into(np.ascontiguousarray(Phi), np.ascontiguousarray(Qd), np.ascontiguousarray(d),
                       np.asarray(x0, dtype=float).copy(), np.asarray(P0, dtype=float).copy(),
                       np.ascontiguousarray(H), np.asarray(R, dtype=float), np.ascontiguousarray(z),
                       x_f, P_f, x_p, P_p)
    return x_f, P_f, x_p, P_p


def rts_smoother(Phi: Array, x_f: Array, P_f: Array, x_p: Array, P_p: Array) -> tuple[Array, Array]:
    """:func:`rts_smoother_into` with its outputs allocated: ``(x_s, C)``."""
    N, n = x_f.shape
    x_s, C = np.empty((N, n)), np.empty((N, n, n))
    rts_smoother_into(np.ascontiguousarray(Phi), x_f, P_f, x_p, P_p, x_s, C)
    return x_s, C


def fixed_lag(x_f: Array, x_p: Array, C: Array, lag: int, idx: NDArray[np.int64], comp: int) -> Array:
    """:func:`fixed_lag_into` with its output allocated: (K,)."""
    if lag < 0:
        raise ValueError(f"lag: must be >= 0 steps, got {lag}")
    out = np.empty(idx.shape[0])
    fixed_lag_into(x_f, x_p, C, int(lag), np.asarray(idx, dtype=np.int64), int(comp), out)
    return out
