"""The error-state (multiplicative) extended Kalman filter, as pure step functions.

``ekf_predict(x, P, ...) -> (x, P)`` and ``ekf_update(x, P, ...) -> (x, P, innovation, S)``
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
(:data:`jit_uncached`, the options of :func:`qukf._jit.jit` but ``cache=False``), and are kept
thin: the costly linear algebra lives in :func:`ekf_correct` and
:func:`ekf_covariance_predict`, which take arrays only and are cached on disk.
"""

from __future__ import annotations

import numba
import numpy as np

from qukf._jit import jit
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.filters.ukf_core import symmetrize

# For functions that take compiled functions as arguments (see the module docstring).
jit_uncached = numba.njit(cache=False, nogil=True, error_model="numpy")


@jit
def ekf_covariance_predict(P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``F P F^T + Q``, symmetrised: ``P`` (n, n), ``F`` (n, n), ``Q`` (n, n)."""
    return symmetrize(F @ P @ F.T + Q)


@jit
def ekf_correct(
    x: np.ndarray, P: np.ndarray, nu: np.ndarray, H: np.ndarray, R: np.ndarray, nq: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Kalman correction for an innovation ``nu`` (m,): ``(x, P) -> (x ⊕ K nu, P_post, S)``.

    ``H`` (m, n) the error-state measurement Jacobian, ``R`` (m, m). ``S = H P H^T + R``,
    ``K = P H^T S^-1``, Joseph form ``P_post = (I - K H) P (I - K H)^T + K R K^T``.
    Free of model functions, so numba caches it on disk like any plain kernel.
    """
    n = P.shape[0]
    HP = H @ P
    S = symmetrize(HP @ H.T + R)
    # K = P H^T S^-1 = (S^-1 H P)^T, as a solve with the symmetric S rather than an inverse.
    K = np.linalg.solve(S, HP).T
    x_post = np.empty(x.shape[0])
    state_boxplus(x, K @ nu, nq, x_post)
    IKH = np.eye(n) - K @ H
    P_post = symmetrize(IKH @ P @ IKH.T + K @ R @ K.T)
    return x_post, P_post, S


@jit_uncached
def ekf_predict(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,
    F_jac,
    args: np.ndarray,
    nq: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Time update: ``(x, P) -> (f(x, u), F P F^T + Q)``.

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
    return xp, ekf_covariance_predict(P, F, Q)


@jit_uncached
def ekf_update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,
    H_jac,
    args: np.ndarray,
    nq: int,
    nqy: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update: ``(x, P, y) -> (x_post, P_post, nu, S)``.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my), ``my = ny - nqy``.
    Returns the posterior, the innovation ``nu = y ⊖ h(x)`` (my,) and its covariance
    ``S = H P H^T + R`` (my, my).
    """
    ny = y.shape[0]
    my = ny - nqy
    yh = np.empty(ny)
    h(x, args, yh)
    H = np.empty((my, P.shape[0]))
    H_jac(x, args, H)
    nu = np.empty(my)
    state_boxminus(y, yh, nqy, nu)
    x_post, P_post, S = ekf_correct(x, P, nu, H, R, nq)
    return x_post, P_post, nu, S
