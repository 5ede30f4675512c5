"""What the studies of the paper's claims share: the glue to the estimators, a paired
bootstrap, and the outputs.

* :func:`build_estimator`, :func:`read_estimate` and :func:`run_over_stream` are the *only*
  places where the studies touch the estimator API (``make_estimator(name, params, config,
  x0)``, ``q_wb``, ``wrench``, ``health``, and ``predict(u)``, ``update_all(y, present)``
  through the one loop over a stream, :func:`qukf.estimators.over_stream.run_over_stream`):
  when that API changes, these are what to adapt. The Euler-angle UKF baseline is
  :class:`qukf.estimators.euler.EulerUKF`.
* :func:`mean_ci_json` is a mean with its percentile-bootstrap interval
  (:func:`qukf.evaluation.stats.bootstrap_ci`, seeded).

``qukf study attitude`` is :mod:`qukf.studies.attitude` (claim C4, all-attitude
estimation); ``qukf study regimes`` is :mod:`qukf.studies.regimes` (where the QUKF beats
the EKF); the command line is :mod:`qukf.commands.study`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf import quaternion as qt
from qukf._io import write_atomic_with, write_json_atomic
from qukf.estimators import make_estimator
from qukf.estimators.euler import EULER_UKF, EulerUKF
from qukf.estimators.over_stream import run_over_stream as stream_loop
from qukf.evaluation.stats import bootstrap_ci
from qukf.layout import PHYSICAL
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.models.rigid_body import U_FORCE, U_TORQUE

Array = NDArray[np.float64]

# Where the studies' truths (the physical layout, :data:`qukf.layout.PHYSICAL`; the plant's state
# is its first part) keep their blocks, and the parts of the input ``u = [F_b, M_b]`` (6,).
Q_SLICE = PHYSICAL.slice("q_wb")
R_SLICE = PHYSICAL.slice("r_w")
OMEGA_SLICE = PHYSICAL.slice("omega_b")
WRENCH_TRUE_SLICE = slice(PHYSICAL.offset("F_h"), PHYSICAL.slice("M_h").stop)
U_FORCE_SLICE = slice(U_FORCE, U_FORCE + 3)
U_TORQUE_SLICE = slice(U_TORQUE, U_TORQUE + 3)


# --- the glue to the estimator API ---------------------------------------------------------
class StudyEstimator(Protocol):
    """What the studies read of an estimator (today's :class:`~qukf.estimators.WrenchEstimator`
    API; :class:`EulerUKF` has the same)."""

    @property
    def q_wb(self) -> Array: ...

    @property
    def wrench(self) -> Array: ...

    @property
    def health(self) -> dict[str, Any]: ...

    def predict(self, u: ArrayLike) -> None: ...

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None: ...


def build_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> StudyEstimator:
    """The estimator ``name`` (one of :data:`~qukf.estimators.ESTIMATOR_NAMES` or
    :data:`EULER_UKF`) assuming ``params``, tuned by ``config``, started at the physical state
    ``x0 = [q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,)."""
    if name == EULER_UKF:
        return EulerUKF(params, config, x0)
    return make_estimator(name, params, config, x0)


def read_estimate(est: StudyEstimator) -> tuple[Array, Array]:
    """``(q_wb (4,), wrench [F_h (N, world), M_h (N m, body)] (6,))`` of an estimator."""
    return est.q_wb, est.wrench


def run_over_stream(est: StudyEstimator, ys: Array, us: Array, update_every: int = 1,
                    present: NDArray[np.bool_] | None = None,
                    stop_if_not_finite: bool = False) -> tuple[Array, Array, dict[str, Any]]:
    """Step ``est`` over a stream (:func:`qukf.estimators.over_stream.run_over_stream`):
    ``us[k - 1]`` the input over step k, ``ys[k]`` (n, 10) measured
    when ``k`` is a multiple of ``update_every`` (else prediction only), ``present`` the groups
    measured (None: all).

    Returns the attitude (n, 4) and wrench (n, 6) estimates, row 0 the estimator's start, NaN
    from the first step at which the filter raised (or, with ``stop_if_not_finite``, at which
    its estimate was not finite) on, and ``{"failed_at_step", "error", "health"}``.
    """
    n = ys.shape[0]
    q, w = np.full((n, 4), np.nan), np.full((n, 6), np.nan)
    q[0], w[0] = read_estimate(est)

    def record(k: int) -> str | None:
        qk, wk = read_estimate(est)
        if stop_if_not_finite and not (np.all(np.isfinite(qk)) and np.all(np.isfinite(wk))):
            return "non-finite estimate"
        q[k], w[k] = qk, wk
        return None

    stop = stream_loop(est, us, ys, record, update_every, present)
    status = {"failed_at_step": None, "error": None} if stop is None else {"failed_at_step": stop.step,
                                                                             "error": stop.error}
    return q, w, {**status, "health": est.health}


# --- errors and statistics -------------------------------------------------------------------
def attitude_error_deg(q_hat: ArrayLike, q_true: ArrayLike) -> Array:
    """The angle (deg) of the rotation between estimated and true attitudes, (...,) of (..., 4):
    ``|q_hat ⊖ q_true|``, in [0, 180]; NaN where ``q_hat`` is not finite."""
    qh, qtr = np.asarray(q_hat, dtype=np.float64), np.asarray(q_true, dtype=np.float64)
    ok = np.all(np.isfinite(qh), axis=-1)
    out = np.full(qh.shape[:-1], np.nan)
    if np.any(ok):
        qn = qh[ok] / np.linalg.norm(qh[ok], axis=-1, keepdims=True)
        out[ok] = np.degrees(np.linalg.norm(qt.boxminus(qn, qtr[ok]), axis=-1))
    return out


def rms(a: ArrayLike, axis: int | None = None) -> Array:
    """Root mean square of ``a`` (over ``axis``; NaN if any entry is NaN)."""
    return np.asarray(np.sqrt(np.mean(np.square(np.asarray(a, dtype=np.float64)), axis=axis)))


def mean_ci_json(values: ArrayLike, rng: np.random.Generator) -> dict[str, Any]:
    """``{"mean", "ci95": [lo, hi], "n"}`` of ``values`` (n,): the mean and the percentile-bootstrap
    95 % interval of the mean (:func:`qukf.evaluation.stats.bootstrap_ci`, its draws from
    ``rng``; one value: that value, with no draw); for no value, nulls."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    lo, hi = bootstrap_ci(v, rng)
    return {"mean": finite_or_none(float(np.mean(v))), "ci95": [finite_or_none(lo), finite_or_none(hi)],
            "n": int(v.size)}


def finite_or_none(v: float) -> float | None:
    """``v``, or None (JSON null) when it is not finite."""
    return float(v) if math.isfinite(v) else None


# --- outputs ---------------------------------------------------------------------------------
def write_study_json(path: Path, data: Any) -> Path:
    """A study's summary as JSON (ASCII, indent 2), written atomically (:mod:`qukf._io`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(path, data, ensure_ascii=True)


def save_figure(fig: Any, path: Path, dpi: int) -> Path:
    """Save the matplotlib figure ``fig`` as PNG to ``path``, atomically (:mod:`qukf._io`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
