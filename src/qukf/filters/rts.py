"""Rauch-Tung-Striebel smoothing on quaternion-block states: the links, the backward recursion,
and a fixed-lag buffer whose memory is bounded by the lag.

A filter run is a chain of *nodes* and *links*. Node ``j`` is the filtered estimate at its time
``t_j``: the posterior ``(x_f[j], P_f[j])`` after every sample taken at ``t_j`` (or the
prediction itself when none was). Link ``j`` joins node ``j`` to node ``j + 1``: the prediction
``(x_p[j+1], P_p[j+1])`` from ``(x_f[j], P_f[j])`` over ``[t_j, t_{j+1}]`` and the smoother
gain (Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
2001, §8.6; Särkkä, *Bayesian Filtering and Smoothing*, 2013, §8-9)::

    G_j = C_j P_p[j+1]^-1,      C_j = Cov(x_j, x_{j+1} | data up to t_j)

with both covariances in the error state (:mod:`qukf.filters.manifold`): ``x_j`` in the tangent
space at ``x_f[j]``, ``x_{j+1}`` in that at ``x_p[j+1]``. The backward recursion is then, on
the manifold::

    x_s[j] = x_f[j] ⊕ G_j (x_s[j+1] ⊖ x_p[j+1]),        x_s[e] = x_f[e]

for a chain ending at node ``e``: ``x_s[j]`` is the estimate of ``x_j`` given the data up to
``t_e``. On a linear-Gaussian model it is the RTS smoother exactly; the gains depend only on
the covariances, so they serve every end point ``e``, which is what makes a fixed-lag smoother
a backward pass over stored links.

The cross-covariance ``C_j`` comes from the filter's own prediction, computed again here by
the filter's own kernels (so the link's ``x_p``, ``P_p`` are the filter's, bit for bit):

* **UKF** (the unscented RTS smoother, Särkkä 2008): the sigma points ``X_i = x_f ⊕ s_i`` of
  :func:`~qukf.filters.ukf_core.ukf_predict_begin` through the process model and
  :func:`~qukf.filters.ukf_core.ukf_predict_end`, then
  ``C = sum_i wc_i s_i (f(X_i) ⊖ x_p)^T``. The offsets are ``s_0 = 0``,
  ``s_{1+j} = -s_{1+n+j} = sqrt(c) L e_j`` (``L`` the Cholesky factor of ``P_f``), so
  ``C = sqrt(c) L (Dw_+ - Dw_-)`` with ``Dw_±`` the weighted residual rows of the ``+`` and
  ``-`` points, which the prediction has left in its workspace: one matrix product;
* **EKF**: ``C = P_f F^T`` with ``F`` the Jacobian at ``x_f`` that its prediction used
  (:func:`~qukf.filters.ekf_core.ekf_covariance_predict_into` leaves ``F P_f`` in its
  workspace).

The gain is stored transposed, ``GT = G^T = P_p^-1 C^T``, from a solve (never an inverse); a
singular ``P_p`` gives a zero gain (that link passes nothing back) and a status saying so.

The links come in the two forms of the filter cores: with the model functions as arguments
(:func:`ukf_link_checked`, :func:`ekf_link_checked`, compiled per process) and bound to a
registered model by the type of its parameter record (:func:`ukf_model_link`,
:func:`ekf_model_link`, cached on disk); the arithmetic is in the cached kernels
(:func:`ukf_link_end`, :func:`ekf_link_end`, :func:`emit_into`).

:class:`FixedLagBuffer` keeps the nodes and links of the last ``lag`` seconds in a ring and
outputs each node once the data ``lag`` past it has arrived: the estimate of ``x_k`` given the
samples up to ``t_k + lag``, from one backward pass per output event (every node that falls
due at one event comes out of the same pass). See its docstring for the chain breaks (resets)
and the end of a run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from qukf._jit import jit, jit_uncached
from qukf.dispatch import process, process_jacobian
from qukf.filters.checks import NOT_FINITE, all_finite
from qukf.filters.ekf_core import Workspace as EKFWorkspace
from qukf.filters.ekf_core import ekf_covariance_predict_into, ekf_views, ekf_workspace
from qukf.filters.linalg import cholesky_into, lu_solve_into
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.filters.records import ProcessModel
from qukf.filters.ukf_core import Workspace as UKFWorkspace
from qukf.filters.ukf_core import (
    model_predict_points,
    ukf_filter_workspace,
    ukf_predict_begin,
    ukf_predict_end,
    ukf_views,
)

Array = NDArray[np.float64]

# Status of a link whose predicted covariance is singular (its gain is set to zero); the other
# statuses are the filter cores': repairs (>= 0) or NOT_FINITE for a non-finite input.
GAIN_SINGULAR = -10


# --- the gain ------------------------------------------------------------------------------


@jit
def gain_into(CT: np.ndarray, P_p: np.ndarray, A: np.ndarray, GT: np.ndarray) -> bool:
    """``GT = P_p^-1 C^T`` (n, n): the smoother gain ``G = C P_p^-1`` transposed.

    ``CT`` (n, n) the cross-covariance transposed, ``Cov(x_{j+1}, x_j)``; ``P_p`` (n, n) the
    predicted covariance (symmetric); ``A`` (n, n) scratch, which may be ``CT`` itself. By the
    Cholesky factor of ``P_p`` and two triangular solves (a quarter faster than elimination
    with pivoting at n = 18); should ``P_p`` not be numerically positive definite, by Gaussian
    elimination with partial pivoting (:func:`~qukf.filters.linalg.lu_solve_into`). Returns
    False, with ``GT`` zero, when ``P_p`` is exactly singular.
    """
    n = P_p.shape[0]
    GT[:, :] = CT
    if cholesky_into(P_p, A):
        L = A
        for i in range(n):  # L Y = C^T, row by row (axpy along the rows of GT)
            for k in range(i):
                a = L[i, k]
                for j in range(n):
                    GT[i, j] -= a * GT[k, j]
            inv = 1.0 / L[i, i]
            for j in range(n):
                GT[i, j] *= inv
        for i in range(n - 1, -1, -1):  # L^T Z = Y
            for k in range(i + 1, n):
                a = L[k, i]
                for j in range(n):
                    GT[i, j] -= a * GT[k, j]
            inv = 1.0 / L[i, i]
            for j in range(n):
                GT[i, j] *= inv
        return True
    A[:, :] = P_p  # GT still holds C^T (and A, which may have been C^T, is free)
    if lu_solve_into(A, GT):
        return True
    GT[:, :] = 0.0
    return False


# --- UKF links -----------------------------------------------------------------------------


@jit
def ukf_link_workspace(nx: int, n: int, wm: np.ndarray, wc: np.ndarray, n_lin: int) -> tuple[UKFWorkspace, np.ndarray]:
    """``(ws, scratch)`` for the UKF links of a filter with weights ``wm, wc`` (2n+1,) and a
    linear tail of ``n_lin`` directions: a predict-only workspace of
    :func:`~qukf.filters.ukf_core.ukf_filter_workspace` (the filter's own is left alone) and
    ``scratch`` (2n, n)."""
    ws, _ = ukf_filter_workspace(nx, n, 0, 0, wm, wc, np.zeros(0, dtype=np.int64), np.zeros(0), 0, n_lin)
    return ws, np.zeros((2 * n, n))


@jit
def ukf_link_end(Q: np.ndarray, nq: int, c: float, n_lin: int, ws: UKFWorkspace, scratch: np.ndarray,
                 x_p: np.ndarray, P_p: np.ndarray, GT: np.ndarray) -> int:
    """A UKF link after the model: the prediction (:func:`~qukf.filters.ukf_core.ukf_predict_end`,
    with a linear tail of ``n_lin`` directions) into ``x_p`` (nx,), ``P_p`` (n, n), then the
    cross-covariance from the sigma points left in ``ws`` and the gain into ``GT`` (n, n) (see
    the module docstring). ``scratch`` (2n, n). Returns 0, or :data:`GAIN_SINGULAR`."""
    n = P_p.shape[0]
    ukf_predict_end(Q, nq, n_lin, ws, x_p, P_p)
    v = ukf_views(ws, n, 0, 0, 0)
    L, Dw = v.L, v.Dw
    M, A = scratch[0:n], scratch[n : 2 * n]
    s = math.sqrt(c)
    na = n - n_lin
    # M[j] = wc_{1+j} (f(X_{1+j}) ⊖ x_p) - wc_{1+na+j} (f(X_{1+na+j}) ⊖ x_p), the rows of Dw,
    # for the directions through the model; for a tail direction k the two images differ by
    # 2 s (J L_bb)_k, so that M[na + k] = 2 w s (J L_bb)_k = (J L_bb)_k / s, the tail row that
    # ukf_predict_end left in Dw after the 2 na + 1 sigma residuals.
    for j in range(na):
        for b in range(n):
            M[j, b] = Dw[1 + j, b] - Dw[1 + na + j, b]
    for k in range(n_lin):
        for b in range(n):
            M[na + k, b] = Dw[2 * na + 1 + k, b] / s
    # C^T = sqrt(c) M^T L^T: CT[b, a] = sqrt(c) sum_j M[j, b] L[a, j].
    np.dot(M.T, L.T, A)
    for b in range(n):
        for a in range(n):
            A[b, a] *= s
    if gain_into(A, P_p, M, GT):  # M is free again: the solve's scratch
        return 0
    return GAIN_SINGULAR


@jit_uncached
def ukf_link_checked(x_f: np.ndarray, P_f: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: UKFWorkspace,
                     scratch: np.ndarray, x_p: np.ndarray, P_p: np.ndarray, GT: np.ndarray) -> int:
    """The UKF link from node ``(x_f, P_f)`` under ``u`` with the filter's process model ``pm``
    (:class:`~qukf.filters.records.ProcessModel`: the in-place ``f(x, u, f_args, out)`` and
    the process noise ``Q`` (n, n) of the interval): the prediction into ``x_p``, ``P_p`` (as
    :func:`~qukf.filters.ukf_core.ukf_predict_checked` computes it) and the gain transposed
    into ``GT``. ``ws, scratch`` from :func:`ukf_link_workspace`.

    Returns the repairs of ``P_f`` (0 or 1), :data:`~qukf.filters.checks.NOT_FINITE` (nothing
    written) or :data:`GAIN_SINGULAR`.
    """
    status = ukf_predict_begin(x_f, P_f, u, pm.nq, pm.c, 0, ws)
    if status < 0:
        return status
    v = ukf_views(ws, P_f.shape[0], 0, 0, 0)
    X, Xp = v.X, v.Xp
    for i in range(X.shape[0]):
        pm.f(X[i], u, pm.f_args, Xp[i])
    g = ukf_link_end(pm.Q, pm.nq, pm.c, 0, ws, scratch, x_p, P_p, GT)
    return g if g < 0 else status


@jit
def ukf_model_link(x_f: np.ndarray, P_f: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: UKFWorkspace,
                   scratch: np.ndarray, x_p: np.ndarray, P_p: np.ndarray, GT: np.ndarray) -> int:
    """:func:`ukf_link_checked` with the registered model of the parameter record ``pm.f_args``
    (:mod:`qukf.dispatch`), as :func:`~qukf.filters.ukf_core.ukf_model_predict` predicts."""
    status = ukf_predict_begin(x_f, P_f, u, pm.nq, pm.c, pm.n_lin, ws)
    if status < 0:
        return status
    model_predict_points(u, pm, ws, P_f.shape[0])
    g = ukf_link_end(pm.Q, pm.nq, pm.c, pm.n_lin, ws, scratch, x_p, P_p, GT)
    return g if g < 0 else status


# --- EKF links -----------------------------------------------------------------------------


@jit
def ekf_link_workspace(n: int) -> tuple[EKFWorkspace, np.ndarray]:
    """``(ws, scratch)`` for the EKF links of an ``n``-dimensional error state: a predict-only
    workspace of :func:`~qukf.filters.ekf_core.ekf_workspace` and ``scratch`` (2n, n)."""
    return ekf_workspace(n, 0, 0, 0), np.zeros((2 * n, n))


@jit
def ekf_link_end(P_f: np.ndarray, Q: np.ndarray, ws: EKFWorkspace, scratch: np.ndarray, P_p: np.ndarray,
                 GT: np.ndarray) -> int:
    """An EKF link after the model has written ``F`` into the ``F`` view of ``ws``
    (:func:`~qukf.filters.ekf_core.ekf_views`): ``P_p = F P_f F^T + Q``
    (:func:`~qukf.filters.ekf_core.ekf_covariance_predict_into`) and ``GT = P_p^-1 F P_f``
    (``C^T = F P_f``, which that kernel leaves in its ``T1`` view). Returns the repairs of
    ``P_p`` (0 or 1), or :data:`GAIN_SINGULAR`."""
    n = P_f.shape[0]
    v = ekf_views(ws, n, 0, 0, 0)
    repairs = ekf_covariance_predict_into(P_f, v.F, Q, ws, P_p)
    if not gain_into(v.T1, P_p, scratch[0:n], GT):
        return GAIN_SINGULAR
    return repairs


@jit_uncached
def ekf_link_checked(x_f: np.ndarray, P_f: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: EKFWorkspace,
                     scratch: np.ndarray, x_p: np.ndarray, P_p: np.ndarray, GT: np.ndarray) -> int:
    """The EKF link from ``(x_f, P_f)`` under ``u`` with the filter's process model ``pm``: the
    in-place ``f`` and its error-state Jacobian ``F_jac(x, u, f_args, out)``; ``x_p = f(x_f)``,
    ``P_p = F P_f F^T + Q`` (as :func:`~qukf.filters.ekf_core.ekf_predict_checked`) and the
    gain into ``GT``. Returns the repairs, :data:`~qukf.filters.checks.NOT_FINITE` (nothing
    written) or :data:`GAIN_SINGULAR`."""
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_views(ws, P_f.shape[0], 0, 0, 0).F
    pm.f(x_f, u, pm.f_args, x_p)
    pm.F_jac(x_f, u, pm.f_args, F)
    return ekf_link_end(P_f, pm.Q, ws, scratch, P_p, GT)


@jit
def ekf_model_link(x_f: np.ndarray, P_f: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: EKFWorkspace,
                   scratch: np.ndarray, x_p: np.ndarray, P_p: np.ndarray, GT: np.ndarray) -> int:
    """:func:`ekf_link_checked` with the registered model (and Jacobian) of ``pm.f_args``, as
    :func:`~qukf.filters.ekf_core.ekf_model_predict` predicts."""
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_views(ws, P_f.shape[0], 0, 0, 0).F
    p = pm.f_args[0]
    process(x_f, u, p, x_p)
    process_jacobian(x_f, u, p, F)
    return ekf_link_end(P_f, pm.Q, ws, scratch, P_p, GT)


# --- the backward recursion ------------------------------------------------------------------


# The ring of a FixedLagBuffer, as the compiled functions take it (one tuple: a call from
# Python types a tuple of arrays faster than as many array arguments): (xf (cap, nx),
# Pf (cap, n, n), xp (cap, nx), Pp (cap, n, n), GT (cap, n, n), t (cap,) int64 ns,
# marks (cap,) bool), node j in slot j % cap; and its outputs: (x (K, nx), node (K,),
# t (K,) ns, future (K,) ns).
Ring = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
Outputs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@jit
def emit_into(x_end: np.ndarray, ring: Ring, nq: int, e: int, k_first: int, k_last: int, outs: Outputs, o: int,
              work: np.ndarray) -> int:
    """The backward pass over a ring of nodes, from node ``e`` down to node ``k_first``, and the
    output of the marked nodes ``k_first .. k_last`` (``k_last <= e``).

    The ring (:data:`Ring`) holds node ``j`` in slot ``j % cap``, ``cap`` its number of rows:
    ``xf`` its filtered mean, ``t`` its time (ns), ``marks`` whether it is to be output, and for
    its link to ``j + 1``, ``xp`` the prediction of node ``j + 1`` and ``GT`` the gain
    transposed. ``x_end`` (nx,) is
    node ``e``'s smoothed mean (its filtered one, for a chain that ends there). The outputs
    (:data:`Outputs`) go, oldest first, into the rows ``o, o + 1, ...``: the smoothed mean, the
    node's index, its time and ``t_e - t_k`` (ns: the data past the node that the estimate
    saw); returns how many. ``work`` (3, nx) scratch.
    """
    xf, xp, GT, t, marks = ring[0], ring[2], ring[4], ring[5], ring[6]
    cap = xf.shape[0]
    out_x, out_node, out_t, out_future = outs
    n = GT.shape[1]
    x_cur, x_new, dx = work[0], work[1], work[2, 0:n]
    d = np.empty(n)
    count = 0
    for j in range(k_first, k_last + 1):
        if marks[j % cap]:
            count += 1
    if count == 0:
        return 0
    t_e = t[e % cap]
    r = o + count - 1  # the newest output's row: the pass runs backwards in time
    x_cur[:] = x_end
    if k_last == e and marks[e % cap]:
        out_x[r] = x_end
        out_node[r], out_t[r], out_future[r] = e, t_e, 0
        r -= 1
    for j in range(e - 1, k_first - 1, -1):
        s = j % cap
        # One step of the recursion, x_j = x_f ⊕ G (x_{j+1} ⊖ x_p), written out with indices into the
        # ring (no views per link: a quarter faster, and the pass is bound by reading the gains).
        state_boxminus(x_cur, xp[s], nq, dx)
        a0 = dx[0]
        for i in range(n):
            d[i] = a0 * GT[s, 0, i]
        for a in range(1, n):
            da = dx[a]
            for i in range(n):
                d[i] += da * GT[s, a, i]
        state_boxplus(xf[s], d, nq, x_new)
        x_cur, x_new = x_new, x_cur  # the two rows of work take turns
        if j <= k_last and marks[s]:
            out_x[r] = x_cur
            out_node[r], out_t[r], out_future[r] = j, t[s], t_e - t[s]
            r -= 1
    return count


@jit
def fixed_lag_advance(ring: Ring, nq: int, lag_ns: int, p: int, e: int, t_new: int, x_new: np.ndarray,
                      P_new: np.ndarray, mark_new: bool, outs: Outputs, o: int, work: np.ndarray) -> tuple[int, int]:
    """A new node ``(x_new, P_new)`` at ``t_new`` after the newest node ``e``, whose link is in
    slot ``e % cap`` of the ring (``cap`` its number of rows) already: output the waiting nodes
    ``p .. e`` that fall due (``t_k + lag_ns < t_new``: no sample at or before ``t_k + lag`` can come any more, and
    node ``e`` holds them all) from one backward pass from ``e`` (:func:`emit_into`), then
    write the new node into slot ``(e + 1) % cap``, which must be free. Returns ``(p, count)``:
    the oldest node still waiting and the number of outputs written from row ``o``."""
    xf, Pf, t, marks = ring[0], ring[1], ring[5], ring[6]
    cap = xf.shape[0]
    q = p
    while q <= e and t[q % cap] + lag_ns < t_new:
        q += 1
    count = 0
    if q > p:
        count = emit_into(xf[e % cap], ring, nq, e, p, q - 1, outs, o, work)
    s = (e + 1) % cap
    xf[s] = x_new
    Pf[s] = P_new
    t[s] = t_new
    marks[s] = mark_new
    return q, count


def rts_backward(xf: Array, xp: Array, GT: Array, nq: int) -> Array:
    """The fixed-interval smoother of a whole recorded chain: ``xf`` (N, nx) filtered means,
    ``xp`` (N, nx) with ``xp[j]`` the prediction of node ``j + 1`` (``xp[N-1]`` unused), ``GT``
    (N, n, n) the link gains transposed (``GT[N-1]`` unused). Returns the smoothed means (N, nx):
    each node's estimate given the whole chain."""
    N, nx = xf.shape
    idx = np.arange(N, dtype=np.int64)
    ring = (np.ascontiguousarray(xf), np.empty((0, 0, 0)), np.ascontiguousarray(xp), np.empty((0, 0, 0)),
            np.ascontiguousarray(GT), idx, np.ones(N, dtype=np.bool_))
    outs = (np.empty_like(xf), np.empty(N, dtype=np.int64), np.empty(N, dtype=np.int64), np.empty(N, dtype=np.int64))
    emit_into(ring[0][N - 1], ring, nq, N - 1, 0, N - 1, outs, 0, np.empty((3, nx)))
    return outs[0]


# --- the fixed-lag buffer --------------------------------------------------------------------

# A link function: (ring, s) -> status, computing the link from the node in slot s of the ring
# (its filtered xf[s], Pf[s]) into the same slot's xp[s], Pp[s] and GT[s] (see Ring and the
# *_link functions above; ukf_model_link_slot and ekf_model_link_slot for registered models).
LinkFunction = Callable[[Ring, int], int]
# The ring has room for this many more nodes than the lag spans at the nominal step, and
# doubles whenever a varying step needs more.
RING_SLACK = 2
# ... but starts with room for at most this many nodes (a lag covering a whole run would
# otherwise allocate its whole length up front), growing as the nodes come.
MAX_FIRST_RING = 1024
FIRST_OUTPUT_ROWS = 256


@jit
def ukf_model_link_slot(ring: Ring, s: int, u: np.ndarray, pm: ProcessModel, ws: UKFWorkspace,
                        scratch: np.ndarray) -> int:
    """:func:`ukf_model_link` on slot ``s`` of the ring (one call from Python, no views)."""
    return ukf_model_link(ring[0][s], ring[1][s], u, pm, ws, scratch, ring[2][s], ring[3][s], ring[4][s])


@jit
def ekf_model_link_slot(ring: Ring, s: int, u: np.ndarray, pm: ProcessModel, ws: EKFWorkspace,
                        scratch: np.ndarray) -> int:
    """:func:`ekf_model_link` on slot ``s`` of the ring."""
    return ekf_model_link(ring[0][s], ring[1][s], u, pm, ws, scratch, ring[2][s], ring[3][s], ring[4][s])


class FixedLagBuffer:
    """Fixed-lag smoothing of a chain of filter nodes, in a ring whose size the lag bounds.

    Feed it, in time order (times in integer nanoseconds, as the estimators keep them):

    * :meth:`start`: the first node, a filtered ``(x, P)`` at ``t``;
    * :meth:`replace`: more samples at the newest node's time changed its posterior;
    * :meth:`advance`: a new node ``(x, P)`` at a later ``t``, with ``link``, the function that
      computes the link from the newest node (the filter's prediction over the interval, as
      the filter made it: :data:`LinkFunction`);
    * :meth:`restart`: the filter's state was changed outside its Bayesian steps (a reset to a
      measurement). **A reset breaks the chain**: every node still waiting is output at once
      from the newest node before the break (so it gets the data up to there, less than the
      lag), and a new chain starts at the reset state. Nothing is smoothed across a reset,
      whose state is not a posterior of the prediction before it;
    * :meth:`finish`: at the end of the data, the nodes of the last ``lag`` seconds are output
      with the data there is (less than the lag, down to none for the newest node, which comes
      out as filtered). No node is dropped.

    A node ``k`` is output when the first node later than ``t_k + lag`` arrives (no sample at
    or before ``t_k + lag`` can come after that): the estimate of ``x_k`` given every sample
    up to ``t_k + lag``, from one backward pass from the newest node; all the nodes due at one
    :meth:`advance` come out of the same pass. Only *marked* nodes are output: ``mark_all``
    (the default) marks every node, otherwise :meth:`mark` marks the newest one (a filter
    predicting at 1 kHz whose estimates are wanted at 100 Hz then makes 100 passes a second).
    :meth:`take` returns the outputs so far.

    ``nq`` leading quaternion blocks, ``nx`` numbers, ``n`` error-state numbers; ``lag_ns`` the
    lag (ns, >= 0); ``step_ns`` the nominal interval (ns), which sizes the ring (it grows when
    a shorter interval needs more room). Memory: ``(lag / step + 3) (2 nx + 3 n^2)`` numbers.
    """

    def __init__(self, nq: int, nx: int, n: int, lag_ns: int, step_ns: int, mark_all: bool = True) -> None:
        if lag_ns < 0:
            raise ValueError(f"lag: must be >= 0 s, got {lag_ns * 1e-9} s")
        if step_ns <= 0:
            raise ValueError(f"step: must be > 0 s, got {step_ns * 1e-9} s")
        self.nq, self.nx, self.n = int(nq), int(nx), int(n)
        self.lag_ns = int(lag_ns)
        self.mark_all = bool(mark_all)
        self._alloc(min(int(self.lag_ns // step_ns) + 1 + RING_SLACK, MAX_FIRST_RING))
        self._work = np.empty((3, self.nx))
        self._outs: Outputs = (np.empty((FIRST_OUTPUT_ROWS, self.nx)), np.empty(FIRST_OUTPUT_ROWS, dtype=np.int64),
                               np.empty(FIRST_OUTPUT_ROWS, dtype=np.int64), np.empty(FIRST_OUTPUT_ROWS, dtype=np.int64))
        self._n_out = 0
        self._e = -1  # the newest node
        self._p = 0  # the oldest node not yet output (e + 1 when none waits)
        self.gain_singular = 0  # links whose predicted covariance was singular (zero gain)
        self.link_repairs = 0  # covariance repairs in the links' predictions
        self.breaks = 0  # chain breaks (restart)

    def _alloc(self, cap: int) -> None:
        nx, n = self.nx, self.n
        self.cap = cap
        self.xf, self.Pf = np.empty((cap, nx)), np.empty((cap, n, n))
        self.xp, self.Pp = np.empty((cap, nx)), np.empty((cap, n, n))
        self.GT = np.zeros((cap, n, n))
        self.t = np.zeros(cap, dtype=np.int64)
        self.marks = np.zeros(cap, dtype=np.bool_)
        self.ring: Ring = (self.xf, self.Pf, self.xp, self.Pp, self.GT, self.t, self.marks)

    def _grow(self) -> None:
        """Double the ring, keeping the live nodes ``p .. e``."""
        cap0 = self.cap
        old = self.ring
        self._alloc(2 * cap0)
        for j in range(min(self._p, self._e), self._e + 1):
            for a, b in zip(old, self.ring, strict=True):
                b[j % self.cap] = a[j % cap0]

    def _reserve(self, k: int) -> None:
        """Room for ``k`` more outputs."""
        m = self._outs[0].shape[0]
        if self._n_out + k <= m:
            return
        while self._n_out + k > m:
            m *= 2
        x, node, t, fut = self._outs
        self._outs = (np.resize(x, (m, self.nx)), np.resize(node, m), np.resize(t, m), np.resize(fut, m))

    # --- feeding -----------------------------------------------------------------------------
    @property
    def newest(self) -> int:
        """The index of the newest node (-1 before :meth:`start`)."""
        return self._e

    @property
    def newest_slot(self) -> int:
        """The ring slot of the newest node."""
        return self._e % self.cap

    def start(self, t_ns: int, x: Array, P: Array) -> None:
        """The first node: the filtered ``(x, P)`` at ``t_ns``."""
        if self._e >= 0:
            raise ValueError("start: the buffer has started already (restart breaks a chain)")
        self._e, self._p = 0, 0
        self._write(0, t_ns, x, P, self.mark_all)

    def _write(self, j: int, t_ns: int, x: Array, P: Array, mark: bool) -> None:
        s = j % self.cap
        self.xf[s], self.Pf[s], self.t[s], self.marks[s] = x, P, t_ns, mark

    def mark(self) -> None:
        """Output the newest node (what ``mark_all`` does for every node)."""
        self.marks[self._e % self.cap] = True

    def replace(self, x: Array, P: Array) -> None:
        """The newest node's posterior changed (another sample at its time): keep the new one."""
        s = self._e % self.cap
        self.xf[s], self.Pf[s] = x, P

    def advance(self, t_ns: int, x: Array, P: Array, link: LinkFunction) -> None:
        """A new node ``(x, P)`` at ``t_ns`` (later than the newest), whose prediction from the
        newest node ``link`` computes (:data:`LinkFunction`)."""
        e = self._e
        s = e % self.cap
        if e < 0:
            raise ValueError("advance: start the buffer first")
        if t_ns <= self.t[s]:
            raise ValueError(f"advance: t = {t_ns} ns is not after the newest node's {int(self.t[s])} ns")
        status = link(self.ring, s)
        if status == GAIN_SINGULAR:
            self.gain_singular += 1
        elif status == NOT_FINITE:  # the filter cannot have predicted with this input either
            raise ValueError("advance: the link's input is not finite")
        elif status > 0:
            self.link_repairs += status
        if e + 2 - self._p > self.cap:  # the waiting nodes and the new one, before any output
            self._grow()
        self._reserve(e + 1 - self._p)
        self._p, count = fixed_lag_advance(self.ring, self.nq, self.lag_ns, self._p, e, t_ns, x, P, self.mark_all,
                                           self._outs, self._n_out, self._work)
        self._n_out += count
        self._e = e + 1

    def _emit(self, k_first: int, k_last: int) -> None:
        """Output the marked nodes ``k_first .. k_last`` from a backward pass from the newest."""
        if k_first > k_last:
            return
        e = self._e
        self._reserve(k_last - k_first + 1)
        self._n_out += emit_into(self.xf[e % self.cap], self.ring, self.nq, e, k_first, k_last, self._outs,
                                 self._n_out, self._work)

    def restart(self, t_ns: int, x: Array, P: Array) -> None:
        """Break the chain (see the class docstring): output every waiting node from the newest
        node as it stands, then start a new chain at ``(x, P)`` at ``t_ns``: a new node when
        later than the newest, else the newest node itself becomes the new chain's start."""
        e = self._e
        s = e % self.cap
        later = t_ns > int(self.t[s])
        self._emit(self._p, e if later else e - 1)
        self.breaks += 1
        if later:
            self._e = e + 1
            self._write(e + 1, t_ns, x, P, self.mark_all)
        else:
            self._write(e, t_ns, x, P, bool(self.marks[s]))
        self._p = self._e

    def finish(self) -> None:
        """Output every node still waiting, with the data up to the newest node."""
        if self._e >= 0:
            self._emit(self._p, self._e)
            self._p = self._e + 1

    # --- reading -------------------------------------------------------------------------------
    @property
    def outputs(self) -> int:
        """How many nodes have been output so far."""
        return self._n_out

    @property
    def waiting(self) -> int:
        """How many nodes wait for their data (not yet output)."""
        return self._e + 1 - self._p

    def take(self) -> tuple[NDArray[np.int64], NDArray[np.int64], Array, NDArray[np.int64]]:
        """Every output so far, oldest first: ``(node, t_ns, x_s, future_ns)``: the node indices
        (K,), their times (K,) ns, the smoothed means (K, nx) and how much data past each node
        its estimate saw (K,) ns (the lag or more, except for the nodes output by
        :meth:`finish` or :meth:`restart`). Copies."""
        k = self._n_out
        x, node, t, fut = self._outs
        return node[:k].copy(), t[:k].copy(), x[:k].copy(), fut[:k].copy()

    def link_at(self, j: int) -> tuple[Array, Array, Array, Array, Array]:
        """``(x_f, P_f, x_p, P_p, GT)`` of node ``j`` and its link to ``j + 1``, while the ring
        holds them (for tests and diagnostics; copies)."""
        lo = max(0, self._e - self.cap + 1)
        if not lo <= j <= self._e:
            raise IndexError(f"node {j} is not in the ring (it holds nodes {lo}..{self._e})")
        s = j % self.cap
        return self.xf[s].copy(), self.Pf[s].copy(), self.xp[s].copy(), self.Pp[s].copy(), self.GT[s].copy()
