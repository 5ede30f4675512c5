"""The four state-and-wrench estimators, (filter) x (model): ``qukf-paper``, ``qukf-coupled``,
``ekf-paper`` and ``ekf-coupled`` (SPEC §7, §7b, §8).

An estimator runs at the sample rate: after the plant has moved over one step under the input
``u = [F_th, U_tau]``, call ``predict(u)`` and then ``update(y)`` with the new measurement
``y = [q_wb, r_w, omega_b]``. Its estimates are then read from the properties. The filters
and models are those of :mod:`qukf.filters` and :mod:`qukf.models`; this layer knows nothing
of the simulation or of the controllers.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled
from qukf.estimators import steps
from qukf.filters.ekf import EKF
from qukf.filters.ukf import UKF
from qukf.models.params import EstimatorConfig, Mode, ModelParams
from qukf.models.transport import (
    NU,
    NW,
    NX,
    NY,
    X_OMEGA,
    X_Q,
    X_R,
    X_V,
    F_transport,
    H_pose_rate,
    f_transport,
    h_pose_rate,
    pack_args,
    state_from_physical,
    wrench_from_state,
    wrench_jacobian,
)

Array = NDArray[np.float64]
FilterKind = Literal["qukf", "ekf"]

ESTIMATOR_NAMES: tuple[str, ...] = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")


def parse_name(name: str) -> tuple[FilterKind, Mode]:
    """``"qukf-coupled" -> ("qukf", "coupled")``; an unknown name raises ``ValueError``."""
    if name not in ESTIMATOR_NAMES:
        raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATOR_NAMES)}")
    kind, mode = name.split("-")
    return kind, mode  # type: ignore[return-value]


def _finite_vector(a: ArrayLike, n: int, name: str) -> Array:
    """``a`` as a finite float64 vector of length ``n``, or a ``ValueError`` naming it."""
    v = np.asarray(a, dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def initial_state_from_measurement(y: ArrayLike) -> Array:
    """A physical initial state (19,) from a first measurement ``y = [q, r, omega]`` (10,).

    ``q_wb``, ``r_w`` and ``omega_b`` are taken from ``y`` (the quaternion normalised), the
    velocity and the wrench are zero: ``[q, r, 0, omega, 0]``.
    """
    ya = _finite_vector(y, NY, "y")
    q = ya[0:4] / np.linalg.norm(ya[0:4])
    return np.concatenate([q, ya[4:7], np.zeros(3), ya[7:10], np.zeros(NW)])


class WrenchEstimator:
    """A QUKF or an EKF on the paper or the coupled model, estimating state and human wrench.

    Parameters
    ----------
    name : one of :data:`ESTIMATOR_NAMES`.
    params : the physical constants the model assumes.
    config : the filter tuning (``delta``, sigma-point parameters, noise per mode).
    x0 : (19,) the *physical* initial state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]``, the same
        for every estimator (see :func:`initial_state_from_measurement`); in the paper mode it
        is turned into the model state with ``Upsilon = tau_h - delta [v, omega]``.

    The filter's own state and covariance are :attr:`x` (19,) and :attr:`P` (18, 18), in the
    layout of :mod:`qukf.models.transport` (so ``x[13:19]`` is ``Upsilon`` in the paper mode).
    """

    def __init__(self, name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> None:
        kind, mode = parse_name(name)
        self._name, self._kind, self._mode = name, kind, mode
        self._args = pack_args(params, config, mode)
        x_model = state_from_physical(_finite_vector(x0, NX, "x0"), self._args)
        noise = config.noise(mode)
        Qk, R, P0 = noise.q_discrete(params.T), noise.r_matrix(), noise.p0_matrix()
        self._filter: UKF | EKF
        # The model-bound steps are the generic ones with the functions bound in, cacheable by numba.
        compiled = is_compiled(steps.qukf_predict)
        if kind == "qukf":
            bound = (steps.qukf_predict, steps.qukf_update) if compiled else None
            self._filter = UKF.from_inplace(f_transport, h_pose_rate, self._args, self._args, x_model, P0,
                                            Qk, R, config.alpha, config.beta, config.kappa, 1, 1,
                                            bound_steps=bound)
        else:
            bound = (steps.ekf_predict, steps.ekf_update) if compiled else None
            self._filter = EKF.from_inplace(f_transport, h_pose_rate, F_transport, H_pose_rate, self._args,
                                            self._args, x_model, P0, Qk, R, 1, 1, bound_steps=bound)
        self._wrench_map = wrench_jacobian(self._args)
        self._wrench = np.empty(NW)
        self._refresh()

    def _refresh(self) -> None:
        wrench_from_state(self._filter.x, self._args, self._wrench)

    def predict(self, u: ArrayLike) -> None:
        """Propagate over one step under ``u = [F_th (N), U_tau (N m, body)]`` (4,) held over it.

        Non-finite or malformed input raises ``ValueError`` and leaves the state untouched.
        """
        self._filter.predict(_finite_vector(u, NU, "u"))
        self._refresh()

    def update(self, y: ArrayLike) -> None:
        """Correct with ``y = [q_wb (4), r_w (3) m, omega_b (3) rad/s]`` (10,).

        Non-finite or malformed input raises ``ValueError`` and leaves the state untouched.
        """
        self._filter.update(_finite_vector(y, NY, "y"))
        self._refresh()

    @property
    def name(self) -> str:
        """The estimator's name, e.g. ``"qukf-coupled"``."""
        return self._name

    @property
    def kind(self) -> FilterKind:
        """The filter: ``"qukf"`` or ``"ekf"``."""
        return self._kind

    @property
    def mode(self) -> Mode:
        """The model: ``"paper"`` or ``"coupled"``."""
        return self._mode

    @property
    def args(self) -> Array:
        """The packed model parameters (a copy)."""
        return self._args.copy()

    @property
    def compiled(self) -> bool:
        """True when the filter steps run compiled."""
        return self._filter.compiled

    @property
    def x(self) -> Array:
        """The filter's state (19,) in the model's layout (a copy)."""
        return self._filter.x.copy()

    @property
    def P(self) -> Array:
        """The error-state covariance (18, 18) (a copy)."""
        return self._filter.P.copy()

    @property
    def q_wb(self) -> Array:
        """Attitude, unit quaternion ``[w, x, y, z]`` rotating body into world (4,)."""
        return self._filter.x[X_Q].copy()

    @property
    def r_w(self) -> Array:
        """Position of the centre of mass, m, world (3,)."""
        return self._filter.x[X_R].copy()

    @property
    def v_w(self) -> Array:
        """Velocity, m/s, world (3,)."""
        return self._filter.x[X_V].copy()

    @property
    def omega_b(self) -> Array:
        """Body angular rate, rad/s, body (3,)."""
        return self._filter.x[X_OMEGA].copy()

    @property
    def wrench(self) -> Array:
        """Human wrench estimate ``[F_h (N, world), M_h (N m, body)]`` (6,).

        Paper mode: ``Upsilon + delta [v, omega]`` (eq. (35)); coupled mode: the wrench states.
        """
        return self._wrench.copy()

    @property
    def wrench_cov(self) -> Array:
        """Covariance (6, 6) of :attr:`wrench`, ``W P W^T`` with the linear map ``W`` (6, 18)."""
        W = self._wrench_map
        return W @ self._filter.P @ W.T

    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (9,), or None before the first update."""
        nu = self._filter.innovation
        return None if nu is None else nu.copy()

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (9, 9), or None before the first update."""
        S = self._filter.S
        return None if S is None else S.copy()


def make_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> WrenchEstimator:
    """The estimator called ``name`` (one of :data:`ESTIMATOR_NAMES`), started at ``x0`` (19,)."""
    return WrenchEstimator(name, params, config, x0)
