"""The error-state (multiplicative) extended Kalman filter, as pure step functions.

``ekf_predict(x, P, ...) -> (x, P, repairs)`` and
``ekf_update_gated(x, P, ...) -> (x, P, innovation, S, nis, accepted, repairs)``
are the EKF baseline of SPEC §8 for any state made of ``nq`` unit-quaternion blocks followed
by Euclidean numbers (see :mod:`qukf.filters.manifold`). The mean lives on the manifold; the
covariance lives in the ``n``-dimensional error state (3 per quaternion block), where the
true state is ``x = x_hat ⊕ dx`` with the left perturbation ``q = exp(phi) ⊗ q_hat``.

The model enters as four functions, the two of the UKF core and their error-state Jacobians:

* ``f(x, u, args, out)``: the state after one step, into ``out`` (nx,);
* ``F_jac(x, u, args, out)``: ``d (f(x ⊕ dx) ⊖ f(x)) / d dx`` at ``dx = 0``, into ``out`` (n, n);
* ``h(x, args, out)``: the predicted measurement, into ``out`` (ny,);
* ``H_jac(x, args, out)``: ``d (h(x ⊕ dx) ⊖ h(x)) / d dx`` at ``dx = 0``, into ``out`` (my, n).

The steps are

* predict: ``x <- f(x, u)``, ``P <- F P F^T + Q``, with ``F`` taken at the prior mean;
* update: ``nu = y ⊖ h(x)``, ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x <- x ⊕ K nu`` and the
  Joseph form ``P <- (I - K H) P (I - K H)^T + K R K^T``, symmetrised.

After the injection ``x ⊕ K nu`` the error state is re-centred on the new mean without the
reset Jacobian ``I - [K nu]x / 2`` of the rotation block, as usual for a multiplicative EKF
and as the UKF core does too (it changes ``P`` by a relative ``|K nu| / 2``, a few mrad here).

Compiled by numba when the four model functions are numba functions; with plain Python ones
the same source runs through :func:`qukf._jit.python_version`.

numba cannot reuse an on-disk cache entry of a function that receives other compiled
functions as arguments: they enter its signature by identity, so every process writes a new
entry (about 0.5 MB) that no later process can hit, and the pickled signature imports the
module of the model functions when the index is read (a crash if that module is, say, a test
file). The two function-taking steps are therefore compiled per process without a disk cache
(:func:`qukf._jit.jit_uncached`), and are kept
thin: the costly linear algebra lives in :func:`ekf_correct` and
:func:`ekf_covariance_predict`, which take arrays only and are cached on disk.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit, jit_uncached
from qukf.filters.covariance import ensure_positive_definite, symmetrize
from qukf.filters.gating import gate_groups, take
from qukf.filters.manifold import state_boxminus, state_boxplus


@jit
def ekf_covariance_predict(P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, int]:
    """``(F P F^T + Q, repairs)``, symmetrised and repaired if it is not positive definite."""
    return ensure_positive_definite(symmetrize(F @ P @ F.T + Q))


@jit
def ekf_correct(
    x: np.ndarray,
    P: np.ndarray,
    nu: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    nq: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The Kalman correction for an innovation ``nu`` (m,).

    ``H`` (m, n) the error-state measurement Jacobian, ``R`` (m, m). ``S = H P H^T + R``,
    ``K = P H^T S^-1``, ``x <- x ⊕ K nu``, Joseph form
    ``P_post = (I - K H) P (I - K H)^T + K R K^T``, on the residual dimensions whose group is
    present and passes its gate (:func:`qukf.filters.gating.gate_groups`).
    Returns ``(x_post, P_post, S, nis, accepted, repairs)``; ``S`` is that of the full
    measurement. Free of model functions, so numba caches it on disk like any plain kernel.
    """
    n = P.shape[0]
    S = symmetrize(H @ P @ H.T + R)
    nis, accepted, idx = gate_groups(nu, S, groups, present, gates)
    if idx.shape[0] == 0:
        return x.copy(), P.copy(), S, nis, accepted, 0
    H_u = take(H, idx, np.arange(n))
    R_u = take(R, idx, idx)
    S_u = take(S, idx, idx)
    # K = P H^T S^-1 = (S^-1 H P)^T, as a solve with the symmetric S rather than an inverse.
    K = np.ascontiguousarray(np.linalg.solve(S_u, H_u @ P).T)
    x_post = np.empty(x.shape[0])
    state_boxplus(x, K @ nu[idx], nq, x_post)
    IKH = np.eye(n) - K @ H_u
    P_post, repairs = ensure_positive_definite(symmetrize(IKH @ P @ IKH.T + K @ R_u @ K.T))
    return x_post, P_post, S, nis, accepted, repairs


@jit_uncached
def ekf_predict(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,  # a numba or Python function f(x, u, args, out)
    F_jac,  # its error-state Jacobian F_jac(x, u, args, out)
    args: np.ndarray,
    nq: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Time update: ``(x, P) -> (f(x, u), F P F^T + Q, repairs)``.

    ``x`` (nx,) with ``nq`` leading quaternion blocks, ``P`` (n, n) error-state covariance,
    ``u`` the input passed to ``f`` and ``F_jac``, ``Q`` (n, n) process noise for this step,
    ``args`` the model parameters. ``nq`` is unused by the arithmetic (the model's ``f``
    handles the manifold) and kept for a signature parallel to the UKF core's.
    """
    n = P.shape[0]
    xp = np.empty(x.shape[0])
    f(x, u, args, xp)
    F = np.empty((n, n))
    F_jac(x, u, args, F)
    Pp, repairs = ekf_covariance_predict(P, F, Q)
    return xp, Pp, repairs


@jit_uncached
def ekf_update_gated(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,  # a numba or Python function h(x, args, out)
    H_jac,  # its error-state Jacobian H_jac(x, args, out)
    args: np.ndarray,
    nq: int,
    nqy: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update with groups, gates and missing groups.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my), ``my = ny - nqy``.
    Returns ``(x_post, P_post, nu, S, nis, accepted, repairs)`` with the innovation
    ``nu = y ⊖ h(x)`` (my,) and ``S = H P H^T + R`` (my, my) of the full measurement.
    """
    ny = y.shape[0]
    my = ny - nqy
    yh = np.empty(ny)
    h(x, args, yh)
    H = np.empty((my, P.shape[0]))
    H_jac(x, args, H)
    nu = np.empty(my)
    state_boxminus(y, yh, nqy, nu)
    x_post, P_post, S, nis, accepted, repairs = ekf_correct(x, P, nu, H, R, nq, groups, present, gates)
    return x_post, P_post, nu, S, nis, accepted, repairs
