"""The error-state (multiplicative) extended Kalman filter, as step functions on arrays.

:func:`ekf_predict_checked` and :func:`ekf_update_checked` are the EKF baseline (the paper's
comparison filter) for any state made of ``nq`` unit-quaternion blocks followed by Euclidean
numbers (see :mod:`qukf.filters.manifold`). The mean lives on the manifold; the
covariance lives in the ``n``-dimensional error state (3 per quaternion block), where the
true state is ``x = x_hat ⊕ dx`` with the left perturbation ``q = exp(phi) ⊗ q_hat``.

The model enters as four functions, the two of the UKF core and their error-state Jacobians:

* ``f(x, u, args, out)``: the state after one step, into ``out`` (nx,);
* ``F_jac(x, u, args, out)``: ``d (f(x ⊕ dx) ⊖ f(x)) / d dx`` at ``dx = 0``, into ``out`` (n, n);
* ``h(x, args, out)``: the predicted measurement, into ``out`` (ny,);
* ``H_jac(x, args, out)``: ``d (h(x ⊕ dx) ⊖ h(x)) / d dx`` at ``dx = 0``, into ``out`` (my, n).

The steps are

* predict: ``x <- f(x, u)``, ``P <- F P F^T + Q``, with ``F`` taken at the prior mean;
* update: ``nu = y ⊖ h(x)``, ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x <- x ⊕ K nu`` and
  ``P <- P - K H P``, exactly symmetric and checked positive definite (the Joseph form
  ``(I - K H) P (I - K H)^T + K R K^T`` for this gain, the same matrix: see
  :func:`ekf_correct_into`).

After the injection ``x ⊕ K nu`` the error state is re-centred on the new mean without the
reset Jacobian ``I - [K nu]x / 2`` of the rotation block, as usual for a multiplicative EKF
and as the UKF core does too (it changes ``P`` by a relative ``|K nu| / 2``, a few mrad here).

Compiled by numba when the four model functions are numba functions; with plain Python ones
the same source runs through :func:`qukf._jit.python_version`.

Structure (as in :mod:`qukf.filters.ukf_core`): the linear algebra lives in array-only kernels
cached on disk (:func:`ekf_covariance_predict_into`, :func:`ekf_correct_into`) that write into
a workspace (:func:`ekf_workspace`, :func:`ekf_views`) and output arrays; the two steps
that call the model functions (:func:`ekf_predict_checked`, :func:`ekf_update_checked`, which
include the filter wrapper's per-sample checks and gate counts) are thin and compiled per
process without a disk cache (:func:`qukf._jit.jit_uncached`: numba records
function arguments by identity, so such an entry is never hit by a later process). The filter
wrapper :class:`qukf.filters.ekf.EKF` allocates the workspace and calls them, with its
constants and buffers in the named records of :mod:`qukf.filters.records`.

The products with the Jacobians skip their zeros (:func:`~qukf.filters.linalg.congruence_sum_into`,
which goes to BLAS's dense products for a Jacobian with few zeros).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from qukf._jit import jit, jit_inline, jit_uncached
from qukf.dispatch import measure, measure_jacobian, process, process_jacobian
from qukf.filters.checks import (
    MEASUREMENT_NONE_PRESENT,
    MEASUREMENT_OK,
    NOT_FINITE,
    all_finite,
    diagonal_finite,
    int_views,
    int_workspace,
    prepare_measurement,
)
from qukf.filters.covariance import factor_or_repair
from qukf.filters.gating import (
    count_used,
    gate_groups_into,
    gather_used,
    gather_used_rows,
    gather_used_vector,
    tally_gates,
)
from qukf.filters.linalg import congruence_sum_into, kalman_correction_into
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.filters.records import MeasurementModel, ProcessModel, StepWork

Workspace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@jit
def ekf_workspace(n: int, ny: int, my: int, G: int) -> Workspace:
    """The float buffers of one EKF, named by :func:`ekf_views` (one
    2-D buffer per row width, as :func:`qukf.filters.ukf_core.ukf_workspace`, and one flat
    buffer, which also holds the gates and the last update's outputs)."""
    return (np.zeros((3 * n + 3 * my, n)), np.zeros((3 * my, my)), np.zeros((my, 1)),
            np.zeros(my + ny + G + ny + my + G + n))


class EKFViews(NamedTuple):
    """The arrays inside a workspace of :func:`ekf_workspace`, by name (views, no copies).

    The scratch of the steps: ``F`` (n, n) the Jacobian of ``f``, ``T1`` (n, n) product
    scratch, ``L`` (n, n) a Cholesky factor; ``H``, ``HP`` (my, n) the Jacobian of ``h`` and
    ``H P``; ``Cu`` (my, n) the used rows of ``H P`` (then overwritten by
    :func:`~qukf.filters.linalg.kalman_correction_into`); ``Ag``, ``Su`` (my, my) gate block
    and used ``S``; ``gb`` (my, 1) gate right-hand side, ``nuu`` (my,) used innovation,
    ``yh`` (ny,) predicted measurement, ``dx`` (n,) the correction ``K nu``.

    The filter's own arrays, as in :class:`qukf.filters.ukf_core.UKFViews`: the gates (G,),
    the checked measurement ``y_work`` (ny,), and the last update's innovation ``nu`` (my,),
    ``nis`` (G,) and ``S`` (my, my).
    """

    F: np.ndarray
    T1: np.ndarray
    L: np.ndarray
    H: np.ndarray
    HP: np.ndarray
    Cu: np.ndarray
    Ag: np.ndarray
    Su: np.ndarray
    gb: np.ndarray
    nuu: np.ndarray
    yh: np.ndarray
    dx: np.ndarray
    gates: np.ndarray
    y_work: np.ndarray
    nu: np.ndarray
    nis: np.ndarray
    S: np.ndarray


@jit_inline
def ekf_views(ws: Workspace, n: int, ny: int, my: int, G: int) -> EKFViews:
    """The named arrays (:class:`EKFViews`) of a workspace of :func:`ekf_workspace` made for
    ``n`` error-state numbers, ``ny`` measured numbers, ``my`` residual dimensions and ``G``
    groups (a step that only predicts may give ``ny = my = G = 0``). Inlined into its compiled
    callers, where the views that a caller does not read cost nothing."""
    Wn, Wmy, W1, v = ws
    o = 3 * n
    o4 = my + ny
    o5 = o4 + G + ny
    o6 = o5 + my + G
    return EKFViews(
        F=Wn[0:n], T1=Wn[n : 2 * n], L=Wn[2 * n : 3 * n],
        H=Wn[o : o + my], HP=Wn[o + my : o + 2 * my], Cu=Wn[o + 2 * my : o + 3 * my],
        Ag=Wmy[0:my], Su=Wmy[my : 2 * my],
        gb=W1[0:my],
        nuu=v[0:my], yh=v[my:o4],
        gates=v[o4 : o4 + G], y_work=v[o4 + G : o5],
        nu=v[o5 : o5 + my], nis=v[o5 + my : o6], dx=v[o6 : o6 + n],
        S=Wmy[2 * my : 3 * my],
    )


@jit
def ekf_covariance_predict_into(P: np.ndarray, F: np.ndarray, Q: np.ndarray, ws: Workspace,
                                P_out: np.ndarray) -> int:
    """``P_out = F P F^T + Q`` (n, n), symmetrised and repaired if it is not positive definite;
    returns the number of repairs, or :data:`~qukf.filters.checks.NOT_FINITE` when it is not
    finite (its diagonal, :func:`~qukf.filters.checks.prediction_finite`; a repair of such a
    matrix is meaningless). ``ws`` a workspace of :func:`ekf_workspace` (its ``F`` view may be
    the ``F`` given)."""
    v = ekf_views(ws, P.shape[0], 0, 0, 0)
    T1, L = v.T1, v.L
    congruence_sum_into(F, P, Q, T1, P_out)  # F = I + dt A: sparse in few states
    if not diagonal_finite(P_out):
        return NOT_FINITE
    return factor_or_repair(P_out, L)


@jit
def ekf_moments_into(x_out: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, ws: Workspace,
                     P_out: np.ndarray) -> int:
    """The predicted covariance (:func:`ekf_covariance_predict_into`) beside the predicted mean
    ``x_out`` that the model wrote: its status, :data:`~qukf.filters.checks.NOT_FINITE` also
    for a non-finite mean."""
    if not all_finite(x_out):
        return NOT_FINITE
    return ekf_covariance_predict_into(P, F, Q, ws, P_out)


@jit
def ekf_correct_into(x: np.ndarray, P: np.ndarray, R: np.ndarray, nq: int, nqy: int, present: np.ndarray,
                     ws: Workspace, iws: np.ndarray, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """The Kalman correction for the innovation ``nu`` (my,) and the measurement Jacobian ``H``
    (my, n) in the views of ``ws`` (:func:`ekf_views`, a workspace of :func:`ekf_workspace`);
    returns the number of repairs.

    ``R`` (my, my), ``nqy`` the quaternion blocks of the measurement (``ny = my + nqy``), the
    groups in ``iws`` (:func:`~qukf.filters.checks.int_views`). ``S = H P H^T + R``,
    ``K = P H^T S^-1``, ``x <- x ⊕ K nu``, ``P_post = P - K H P``, on the residual dimensions
    whose group is present and passes its gate (:func:`qukf.filters.gating.gate_groups_into`).
    Writes ``x_out``, ``P_out``, and into the views ``S`` (that of the full measurement),
    ``nis`` and the acceptances. Should the used ``S`` not be numerically positive definite
    (with ``P`` and ``R`` positive definite it is, but for round-off), nothing is applied and
    every group counts as rejected.

    ``P - K H P`` is the Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` for this gain: that
    expands to ``P - K H P - (K H P)^T + K S K^T``, and ``K S = P H^T`` makes the last two cancel.
    It is computed as ``P - W^T W`` with ``W = L^-1 H_u P`` and ``S_u = L L^T``
    (:func:`~qukf.filters.linalg.kalman_correction_into`, the UKF's correction too): exactly
    symmetric, and the round-off the Joseph form keeps out of ``P`` (a lost direction) is
    caught by the positive-definite check that follows, as in the UKF.
    """
    n, m, G = P.shape[0], R.shape[0], present.shape[0]
    ny = m + nqy
    v = ekf_views(ws, n, ny, m, G)
    groups, _, acc_out, _, _ = int_views(iws, m, ny, G)
    nu, H, S_out, HP = v.nu, v.H, v.S, v.HP
    congruence_sum_into(H, P, R, HP, S_out)  # H P (for the gain) and S; H mostly picks states
    gate_groups_into(nu, S_out, groups, present, v.gates, v.Ag, v.gb, v.nis, acc_out)
    k = count_used(groups, acc_out)
    dx = v.dx
    if k > 0:
        Sk, Ck, nuu = v.Su[:k, :k], v.Cu[:k], v.nuu[:k]
        gather_used(S_out, groups, acc_out, Sk)
        gather_used_rows(HP, groups, acc_out, Ck)  # (P H_u^T)^T = H_u P
        gather_used_vector(nu, groups, acc_out, nuu)
        if not kalman_correction_into(P, Sk, Ck, nuu, dx, P_out):
            for g in range(acc_out.shape[0]):
                acc_out[g] = False
            k = 0
    if k == 0:
        x_out[:] = x
        P_out[:, :] = P
        return 0
    state_boxplus(x, dx, nq, x_out)
    return factor_or_repair(P_out, v.L)


@jit
def ekf_update_begin(y: np.ndarray, present: np.ndarray, nqy: int, tol: float, ws: Workspace,
                     iws: np.ndarray, n: int) -> int:
    """The measurement update up to the model: check ``y`` into the filter's ``y_work``
    (:func:`~qukf.filters.checks.prepare_measurement`, against ``present`` and the quaternion
    tolerance ``tol``; ``n`` the error-state size). Returns its status; on
    :data:`~qukf.filters.checks.MEASUREMENT_OK` the caller writes ``h(x)`` and its Jacobian
    into the views ``yh`` and ``H`` of :func:`ekf_views` and calls :func:`ekf_update_end`."""
    ny = y.shape[0]
    my, G = ny - nqy, present.shape[0]
    y_work = ekf_views(ws, n, ny, my, G).y_work
    _, y_group, _, _, _ = int_views(iws, my, ny, G)
    return prepare_measurement(y, present, y_group, nqy, tol, y_work)


@jit
def ekf_update_end(x: np.ndarray, P: np.ndarray, R: np.ndarray, nq: int, nqy: int, present: np.ndarray,
                   ws: Workspace, iws: np.ndarray, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """The measurement update after the model: ``nu = y ⊖ h(x)``, the correction
    (:func:`ekf_correct_into`) and the gate counts; returns the number of repairs."""
    n, my, G = P.shape[0], R.shape[0], present.shape[0]
    ny = my + nqy
    v = ekf_views(ws, n, ny, my, G)
    _, _, acc, rejected, consecutive = int_views(iws, my, ny, G)
    state_boxminus(v.y_work, v.yh, nqy, v.nu)
    repairs = ekf_correct_into(x, P, R, nq, nqy, present, ws, iws, x_out, P_out)
    tally_gates(present, acc, rejected, consecutive)
    return repairs


# --- the steps (as in qukf.filters.ukf_core): the glue between the kernels and the model, on
# the filter's records (qukf.filters.records). The ``*_checked`` steps call the in-place
# functions of the records (``pm.f``, ``pm.F_jac``, ``mm.h``, ``mm.H_jac``), compiled per
# process; the ``ekf_model_*`` steps find the model and the sensors from the types of their
# records (qukf.dispatch), cached on disk like any kernel.


@jit_uncached
def ekf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: Workspace,
                        x_out: np.ndarray, P_out: np.ndarray) -> int:
    """Time update: ``x_out = f(x, u)``, ``P_out = F P F^T + Q``.

    ``x`` (nx,) with ``nq`` leading quaternion blocks, ``P`` (n, n) error-state covariance,
    ``u`` the input passed to ``f`` and ``F_jac``, ``pm`` the process model
    (:class:`~qukf.filters.records.ProcessModel`: ``Q`` (n, n) for this step,
    ``f(x, u, f_args, out)``, ``F_jac(x, u, f_args, out)``), ``ws`` a workspace of
    :func:`ekf_workspace`. Returns the number of repairs, or
    :data:`~qukf.filters.checks.NOT_FINITE` (nothing written) for a non-finite ``u``.
    """
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_views(ws, P.shape[0], 0, 0, 0).F
    pm.f(x, u, pm.f_args, x_out)
    pm.F_jac(x, u, pm.f_args, F)
    return ekf_moments_into(x_out, P, F, pm.Q, ws, P_out)


@jit_uncached
def ekf_update_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                       mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                       P_out: np.ndarray) -> int:
    """Measurement update with groups, gates and missing groups, behind the filter's
    measurement check (as :func:`qukf.filters.ukf_core.ukf_update_checked`).

    ``y`` (ny,) the measurement of ``mm`` (:class:`~qukf.filters.records.MeasurementModel`,
    whose ``h(x, h_args, out)`` and ``H_jac(x, h_args, out)`` are called; ``u`` is not used),
    beginning with ``nqy`` quaternion blocks; ``R`` (my, my), ``my = ny - nqy``. Writes the
    posterior, and into ``work.ws`` (:func:`ekf_views`) the innovation ``nu = y ⊖ h(x)`` (my,),
    ``S = H P H^T + R`` (my, my) of the full measurement and the NIS, into ``work.iws`` the
    acceptances and gate counts; returns the number of repairs or a negative status of
    :mod:`qukf.filters.checks`. The glue between :func:`ekf_update_begin`, the model and
    :func:`ekf_update_end`.
    """
    ws, iws = work.ws, work.iws
    n = P.shape[0]
    status = ekf_update_begin(y, present, mm.nqy, mm.tol, ws, iws, n)
    if status != MEASUREMENT_OK:
        return status
    v = ekf_views(ws, n, y.shape[0], mm.R.shape[0], 0)
    mm.h(x, mm.h_args, v.yh)
    mm.H_jac(x, mm.h_args, v.H)
    return ekf_update_end(x, P, mm.R, pm.nq, mm.nqy, present, ws, iws, x_out, P_out)


@jit_uncached
def ekf_step_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                     mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                     P_out: np.ndarray) -> tuple[int, int]:
    """:func:`ekf_predict_checked` then :func:`ekf_update_checked` in one call, through the
    predicted ``work.x_mid`` (nx,), ``work.P_mid`` (n, n), into ``x_out``, ``P_out``; the
    statuses as in :func:`qukf.filters.ukf_core.ukf_step_checked` (inputs checked first,
    ``u`` then ``y``, nothing written when one is refused)."""
    if not all_finite(u):
        return NOT_FINITE, 0
    ws, iws, x_mid, P_mid = work
    n = P.shape[0]
    sy = ekf_update_begin(y, present, mm.nqy, mm.tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    v = ekf_views(ws, n, y.shape[0], mm.R.shape[0], 0)
    F, yh, H = v.F, v.yh, v.H
    if sy == MEASUREMENT_NONE_PRESENT:
        pm.f(x, u, pm.f_args, x_out)
        pm.F_jac(x, u, pm.f_args, F)
        return ekf_moments_into(x_out, P, F, pm.Q, ws, P_out), sy
    pm.f(x, u, pm.f_args, x_mid)
    pm.F_jac(x, u, pm.f_args, F)
    sp = ekf_moments_into(x_mid, P, F, pm.Q, ws, P_mid)
    if sp < 0:
        return NOT_FINITE, 0
    mm.h(x_mid, mm.h_args, yh)
    mm.H_jac(x_mid, mm.h_args, H)
    return sp, ekf_update_end(x_mid, P_mid, mm.R, pm.nq, mm.nqy, present, ws, iws, x_out, P_out)


@jit
def ekf_model_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: Workspace,
                      x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`ekf_predict_checked` with the registered model of the record ``pm.f_args`` and its
    Jacobian."""
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_views(ws, P.shape[0], 0, 0, 0).F
    p = pm.f_args[0]
    process(x, u, p, x_out)
    process_jacobian(x, u, p, F)
    return ekf_moments_into(x_out, P, F, pm.Q, ws, P_out)


@jit
def ekf_model_update(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                     mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                     P_out: np.ndarray) -> int:
    """:func:`ekf_update_checked` with the registered sensor set of the record ``mm.h_args``
    and its Jacobian."""
    ws, iws = work.ws, work.iws
    n = P.shape[0]
    status = ekf_update_begin(y, present, mm.nqy, mm.tol, ws, iws, n)
    if status != MEASUREMENT_OK:
        return status
    v = ekf_views(ws, n, y.shape[0], mm.R.shape[0], 0)
    p, s = pm.f_args[0], mm.h_args[0]
    measure(x, u, p, s, v.yh)
    measure_jacobian(x, u, p, s, v.H)
    return ekf_update_end(x, P, mm.R, pm.nq, mm.nqy, present, ws, iws, x_out, P_out)


@jit
def ekf_model_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                   mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                   P_out: np.ndarray) -> tuple[int, int]:
    """:func:`ekf_step_checked` with the registered model of ``pm.f_args`` and sensor set of
    ``mm.h_args``."""
    if not all_finite(u):
        return NOT_FINITE, 0
    ws, iws, x_mid, P_mid = work
    n = P.shape[0]
    sy = ekf_update_begin(y, present, mm.nqy, mm.tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    v = ekf_views(ws, n, y.shape[0], mm.R.shape[0], 0)
    F, yh, H = v.F, v.yh, v.H
    p, s = pm.f_args[0], mm.h_args[0]
    if sy == MEASUREMENT_NONE_PRESENT:
        process(x, u, p, x_out)
        process_jacobian(x, u, p, F)
        return ekf_moments_into(x_out, P, F, pm.Q, ws, P_out), sy
    process(x, u, p, x_mid)
    process_jacobian(x, u, p, F)
    sp = ekf_moments_into(x_mid, P, F, pm.Q, ws, P_mid)
    if sp < 0:
        return NOT_FINITE, 0
    measure(x_mid, u, p, s, yh)
    measure_jacobian(x_mid, u, p, s, H)
    return sp, ekf_update_end(x_mid, P_mid, mm.R, pm.nq, mm.nqy, present, ws, iws, x_out, P_out)


@jit
def ekf_model_run(x: np.ndarray, P: np.ndarray, u: np.ndarray, ys: np.ndarray, pm: ProcessModel,
                  mm: MeasurementModel, present: np.ndarray, work: StepWork, x_alt: np.ndarray,
                  P_alt: np.ndarray) -> tuple[int, int]:
    """:func:`ekf_model_step` on each row of ``ys`` (L, ny) in turn, as
    :func:`qukf.filters.ukf_core.ukf_model_run`: ``(rows done, repairs)``, the state in
    ``(x_alt, P_alt)`` after an odd number of rows."""
    if not all_finite(u):
        return 0, 0
    repairs = 0
    for l in range(ys.shape[0]):
        if l % 2 == 0:
            sp, su = ekf_model_step(x, P, u, ys[l], pm, mm, present, work, x_alt, P_alt)
        else:
            sp, su = ekf_model_step(x_alt, P_alt, u, ys[l], pm, mm, present, work, x, P)
        if sp < 0 or (su < 0 and su != MEASUREMENT_NONE_PRESENT):
            return l, repairs
        repairs += sp + max(su, 0)
    return ys.shape[0], repairs


@jit
def ekf_filter_workspace(n: int, ny: int, my: int, groups: np.ndarray, gates: np.ndarray,
                         nqy: int) -> tuple[Workspace, np.ndarray]:
    """``(ws, iws)`` of an EKF: :func:`ekf_workspace` with the gates written in, and
    :func:`~qukf.filters.checks.int_workspace` with the groups."""
    G = gates.shape[0]
    ws = ekf_workspace(n, ny, my, G)
    v = ekf_views(ws, n, ny, my, G)
    v.gates[:] = gates
    v.nis[:] = np.nan
    return ws, int_workspace(groups, nqy, ny, G)
