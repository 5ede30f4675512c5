"""What an estimation model is, for the estimators: its declared state, its parameter record,
and the maps between its state and the physical one.

A model (:class:`RigidBodyModel`) is plain data and functions: a :class:`~qukf.layout.StateLayout`
(declared once, with defaults for the initial spread and the process noise), the dtype of its
parameter record (registered with its compiled step and Jacobian in :mod:`qukf.dispatch`), and
three conversions, since the estimators report the physical state
(:data:`qukf.layout.PHYSICAL`) whatever their own state holds:

* :meth:`RigidBodyModel.physical_into`, compiled: the physical state of a model state;
* :meth:`RigidBodyModel.from_physical`: a model state from a physical one (its extra blocks,
  biases say, at zero);
* :meth:`RigidBodyModel.wrench_jacobian`: the linear map ``W`` (6, n) from the error state to
  the physical wrench, whose covariance is ``W P W^T``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.dispatch import argument, record, tail_size
from qukf.layout import PHYSICAL, WRENCH_BLOCKS, Block, StateLayout
from qukf.models.params import ModelParams
from qukf.models.rigid_body import check_kinematic_prefix

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RigidBodyModel:
    """An estimation model of a rigid body guided by a person.

    name : ``"paper"``, ``"coupled"``, ...; layout : its state; dtype : its parameter record;
    f, F : its compiled step and Jacobian (registered for ``dtype``); physical : compiled
    ``physical(x, p_arr, out)``, the physical state (19,) of the model state ``x`` with the
    parameter record array ``p_arr`` (:func:`qukf.dispatch.argument`);
    wrench_blocks : the blocks whose error columns map to the wrench (with ``delta`` on the
    velocity and rate in the paper model, see :meth:`wrench_jacobian`).
    """

    name: str
    layout: StateLayout
    dtype: np.dtype[Any]
    f: Callable[..., Any]
    F: Callable[..., Any]
    physical: Callable[..., Any]
    fill: Callable[[np.ndarray, ModelParams, float, float], None]
    observer_delta: bool = False  # True: the wrench is Upsilon + delta [v, omega] (eq. (35))
    config_key: str = ""  # the table of EstimatorConfig with its noise overrides (default: name)
    # The part of ``fill`` that depends on the step's length (and delta): what set_dt rewrites
    # in a record ``fill`` made for the same parameters (None: ``fill`` again).
    fill_dt: Callable[[np.ndarray, ModelParams, float, float], None] | None = None

    def __post_init__(self) -> None:
        check_kinematic_prefix(self.layout)
        if not self.config_key:
            object.__setattr__(self, "config_key", self.name)

    def with_blocks(self, blocks: tuple[Block, ...], name: str | None = None) -> RigidBodyModel:
        """The model with random-walk ``blocks`` after its own (sensor biases, say): the same
        step and Jacobian (each model's step copies the blocks after its own, and its Jacobian
        is the identity there), the same noise table (``config_key``), the blocks' declared
        ``sigma0`` and ``q`` as defaults. ``blocks`` empty: the model itself."""
        if not blocks:
            return self
        label = name if name is not None else f"{self.name}+{'+'.join(b.name for b in blocks)}"
        return dataclasses.replace(self, name=label, layout=StateLayout(label, self.layout.blocks + tuple(blocks)),
                                   config_key=self.config_key)

    @property
    def n_linear(self) -> int:
        """The error-state directions of the model's linear tail (its registered ``tail_from``
        on, :mod:`qukf.dispatch`), which a UKF may predict in closed form; 0 without one."""
        return tail_size(self.dtype, self.layout.n)

    def record(self, params: ModelParams, dt: float | None = None, delta: float = 0.0) -> np.ndarray:
        """The one-element parameter record for a step of ``dt`` (default ``params.sample_time_s``) s;
        ``delta`` the paper model's observer gain (eq. (36))."""
        rec = record(self.dtype)
        self.fill(rec, params, params.sample_time_s if dt is None else dt, delta)
        return rec

    def set_dt(self, rec: np.ndarray, params: ModelParams, dt: float, delta: float = 0.0) -> None:
        """Rewrite ``rec`` in place for a step of ``dt`` s (the record a filter holds, filled for
        ``params``): only its fields that depend on ``dt`` and ``delta`` (``fill_dt``), which
        gives the record ``fill`` would (a test checks it field by field)."""
        (self.fill_dt or self.fill)(rec, params, dt, delta)

    def physical_state(self, x: Array, rec: np.ndarray) -> Array:
        """The physical state (19,) ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` of the model state."""
        out = np.empty(PHYSICAL.nx)
        self.physical(x, argument(rec), out)
        return out

    def from_physical(self, x_phys: Array, rec: np.ndarray) -> Array:
        """The model state (nx,) of a physical state (19,): the inverse of :meth:`physical_state`
        on the physical blocks; the model's other blocks (biases) start at zero. In the paper
        model ``Upsilon = tau_h - delta [v, omega]`` (eq. (32))."""
        x_phys = np.asarray(x_phys, dtype=np.float64)
        if x_phys.shape != (PHYSICAL.nx,):
            raise ValueError(f"the physical state must have shape ({PHYSICAL.nx},), got {x_phys.shape}")
        x = np.zeros(self.layout.nx)
        n_common = PHYSICAL.offset(WRENCH_BLOCKS[0])
        x[:n_common] = x_phys[:n_common]
        wrench = x_phys[n_common:]
        if self.observer_delta:
            delta = float(rec[0]["delta"])
            wrench = wrench - delta * np.concatenate([x_phys[PHYSICAL.slice("v_w")], x_phys[PHYSICAL.slice("omega_b")]])
        x[n_common : n_common + wrench.shape[0]] = wrench
        return x

    def wrench_jacobian(self, rec: np.ndarray) -> Array:
        """``d wrench / d dx`` (6, n): the linear map from the error state to the wrench.

        Coupled: the identity on the wrench blocks; paper: ``[0 | 0 | delta I_6 on (v, omega)
        | I_6 on Upsilon]`` (eq. (35)). The wrench's covariance is ``W P W^T``.
        """
        lay = self.layout
        W = np.zeros((6, lay.n))
        e = PHYSICAL.error_offset(WRENCH_BLOCKS[0])  # the wrench blocks follow the kinematic ones
        W[:, e : e + 6] = np.eye(6)
        if self.observer_delta:
            delta = float(rec[0]["delta"])
            W[0:3, lay.error_slice("v_w")] = delta * np.eye(3)
            W[3:6, lay.error_slice("omega_b")] = delta * np.eye(3)
        return W
