"""The closed-loop simulation: plant, sensors, estimators, controllers, allocation.

Per step ``k`` (``t_k = k T``, ``k = 0..N-1``):

1. measure ``y_k`` from the true state with the simulated sensor set;
2. every estimator: ``predict(u_{k-1})`` if ``k > 0``, then ``update_all(y_k)``; all see the
   same ``y_k`` and ``u_{k-1}`` (the input rebuilt from the measured rotor speeds). An estimator
   with a ``set_truth(x, wrench)`` method is handed the true state and wrench first;
3. record the truth, the reference and each estimator's posterior;
4. the in-loop estimator's posterior (state and wrench) feeds admittance -> backstepping ->
   FNTSMC -> the command ``[F_th, U_tau]`` -> allocation -> clipped rotor thrusts -> the applied
   body wrench ``u = [F_b, M_b]`` (6,, through the vehicle's effectiveness);
5. integrate the plant over ``[t_k, t_k + T]`` with the applied input held.

The numerics of steps 1, 3, 4 and 5 are compiled kernels; the Python loop only calls the
estimators and two kernels per step. All noise is drawn up front from one
``numpy.random.Generator(seed)``, so a run is bit-for-bit repeatable from its seed.

**With an IMU** (a sensor set such as ``paper+imu``, :mod:`qukf.sensors`): step 5 also samples
the IMU at its rate (default 1 kHz, every plant substep) from the plant's own state and
dynamics at each sample instant (the end of each IMU interval, under the input held over it,
:func:`qukf.sim.plant.integrate_zoh_sampled`), with its biases and noise
(:func:`qukf.sim.sensors.draw_imu`, drawn after the other sensors' noise from the same
generator, so those draws are unchanged). In step 2 an estimator with a method
``step_imu(u, imu, y)`` is handed, instead of ``predict`` and ``update_all``, the input
``u_{k-1}``, the IMU samples of ``(t_{k-1}, t_k]`` (rows of :attr:`ImuRecord.y`, the IMU set's
measurement) and ``y_k`` (the other sensors' measurement, as without the IMU); the others
ignore the IMU. The controllers still run every ``T``. The IMU samples are recorded
(:attr:`SimResult.imu`).

**Two threads.** With an IMU each estimator's step is ten filter samples, almost all of it
compiled code that releases the GIL; the loop then steps half of the estimators on a worker
thread (the in-loop one and every second one beside it stay on the loop's thread), which may
fall any number of steps behind, since nothing the loop does depends on an estimator beside
it. The records are the same, bit for bit; each estimator's ``update_us`` is its own call's
wall time, with the other thread running beside it. ``simulate(threads=...)`` chooses.

**Compiled stretches.** When the in-loop estimator runs alone (nothing beside it, no IMU) and
has a method ``compiled_stretch(loop)``, it is handed the run's :class:`LoopKernels`; the
callable it returns, ``run(k0, k1) -> k``, takes steps ``k0 .. k - 1`` whole (all five parts
above, recorded as the loop records them) inside one compiled call, and returns where it
stopped: ``k1``, or an earlier step it leaves to the loop (one its estimator must take in
Python). The loop takes that step as usual and calls it again. The experiment layer builds it
(:mod:`qukf.runs.closed_loop`); the records are the same, bit for bit, as the loop's own
(the timings aside).

An *estimator* is any object with ``predict(u)`` (``u`` (6,) = ``[F_b (N), M_b (N m)]``, the
rotors' body wrench over the last step, rebuilt from the measured rotor speeds) and
``update_all(y)`` (``y`` the full measurement of the simulated sensor set) and, after it, the
attributes ``name`` (str), ``q_wb`` (4,), ``r_w``
(3, m), ``v_w`` (3, m/s), ``omega_b`` (3, rad/s) and ``wrench`` (6,: ``F_h`` world N, then
``M_h`` body N m). It may also have ``estimate_into(out)``, which writes all five into ``out``
(19,) in that order (the layout ``E_*``) in one call, and ``step(u, y)``, which must equal
``predict(u)`` then ``update_all(y)``; the loop then uses them. The arrays handed
to ``predict``/``update_all`` are rows of the run's records: read them, do not modify them.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from tqdm import tqdm

from qukf._cores import local_cores
from qukf._io import write_atomic_with
from qukf._jit import compile_tally, entry_point_after_first_call, jit, jit_inline
from qukf._memory import RunTooLarge as RunTooLarge  # re-exported: simulate raises it
from qukf._memory import available_bytes, check_memory
from qukf._progress import compiling_notice
from qukf.control.admittance import (
    N_REF,
    REF_PSI,
    REF_PSI_DOT,
    REF_R,
    REF_V,
    admittance_accel_into,
    admittance_advance,
)
from qukf.control.admittance import initial_reference as _initial_reference
from qukf.control.backstepping import backstepping_into, desired_attitude_into
from qukf.control.fntsmc import fntsmc_into
from qukf.control.params import ControlParams, control_params
from qukf.dispatch import argument
from qukf.layout import PHYSICAL
from qukf.sensors.imu import IMU_TRUTH
from qukf.sim.allocation import (
    N_WRENCH,
    AllocationArrays,
    allocate_into,
    allocation_arrays,
    wrench_from_rotors_into,
)
from qukf.sim.config import SimConfig, imu_substeps
from qukf.sim.plant import (
    N_STATE,
    X_Q,
    X_R,
    X_V,
    X_W,
    PlantParams,
    initial_state,
    integrate_zoh,
    integrate_zoh_sampled,
    plant_params,
)
from qukf.sim.scenario import Scenario, wrench_at_into
from qukf.sim.sensors import (
    draw_faults,
    draw_imu,
    draw_noise,
    measure_into,
    measured_input_into,
    simulated_imu_set,
    simulated_set,
    with_faults,
)

# Columns of an estimator's record: the physical layout (qukf.layout.PHYSICAL), q_wb (4), r_w (3),
# v_w (3), omega_b (3), then the wrench (6: F_h, M_h).
E_Q, E_R, E_V, E_W = (PHYSICAL.offset(b) for b in ("q_wb", "r_w", "v_w", "omega_b"))
E_WRENCH = PHYSICAL.offset("F_h")
N_EST = PHYSICAL.nx
# Steps run before the progress bar starts (they compile every path of the loop).
WARM_STEPS = 2
ESTIMATE_FIELDS = (("q", E_Q, 4), ("r", E_R, 3), ("v", E_V, 3), ("omega", E_W, 3), ("wrench", E_WRENCH, 6))


class Estimator(Protocol):
    """What the loop needs of an estimator (see the module docstring)."""

    @property
    def name(self) -> str: ...

    @property
    def q_wb(self) -> np.ndarray: ...

    @property
    def r_w(self) -> np.ndarray: ...

    @property
    def v_w(self) -> np.ndarray: ...

    @property
    def omega_b(self) -> np.ndarray: ...

    @property
    def wrench(self) -> np.ndarray: ...

    def predict(self, u: np.ndarray) -> None: ...

    def update_all(self, y: np.ndarray) -> None: ...


class TruthEstimator:
    """The pass-through "estimator": reports the true state and the true human wrench.

    The loop calls :meth:`set_truth` before every ``update_all``; ``predict`` and
    ``update_all`` do nothing. With it in the loop, the controllers see perfect information.
    """

    name = "truth"

    def __init__(self, config: SimConfig | None = None) -> None:
        r0 = (config or SimConfig()).r0_m
        self._x = initial_state(r0)
        self._wrench = np.zeros(6)

    def set_truth(self, x: np.ndarray, wrench: np.ndarray) -> None:
        """Take the true state ``x`` (13,) and true wrench (6,) of the current sample."""
        self._x[:] = x
        self._wrench[:] = wrench

    def predict(self, u: np.ndarray) -> None:
        """Nothing to predict: the truth arrives with :meth:`set_truth`."""

    def update_all(self, y: np.ndarray) -> None:
        """Nothing to update: the truth arrives with :meth:`set_truth`."""

    @property
    def q_wb(self) -> np.ndarray:
        return self._x[X_Q : X_Q + 4]

    @property
    def r_w(self) -> np.ndarray:
        return self._x[X_R : X_R + 3]

    @property
    def v_w(self) -> np.ndarray:
        return self._x[X_V : X_V + 3]

    @property
    def omega_b(self) -> np.ndarray:
        return self._x[X_W : X_W + 3]

    @property
    def wrench(self) -> np.ndarray:
        return self._wrench

    def estimate_into(self, out: np.ndarray) -> None:
        """``out`` (19,) = ``[q_wb, r_w, v_w, omega_b, wrench]`` (layout ``E_*``)."""
        out[0:N_STATE] = self._x
        out[E_WRENCH : E_WRENCH + 6] = self._wrench


class LoopParams(NamedTuple):
    """What the kernels of a step read and never write: the run's numbers, models and noise."""

    sample_time_s: float  # T, the controllers' and the sensors' period
    rk4_substeps: int  # the plant's RK4 substeps per T
    plant: PlantParams
    control: ControlParams
    warmup_s: float  # the estimated wrench reaches the controllers ramped in over this (s)
    r0_w: np.ndarray  # (3,) m, world: the admittance's rest point
    alloc: AllocationArrays
    wrench_table: np.ndarray  # the scenario's human wrench (Scenario.table)
    ramp_s: float  # the scenario's ramp time (s)
    noise: np.ndarray  # (N, d) the sensors' noise, then the rotor speeds' (sim.sensors.draw_noise)
    rotor_noise: int  # the column of noise where the rotor speeds' starts
    sensors: np.ndarray  # the sensor set's record (qukf.dispatch.argument)


class LoopRecords(NamedTuple):
    """The loop's state and a run's records, row ``k`` written at step ``k`` (time along axis 0)."""

    x: np.ndarray  # (13,) the plant's state, advanced in place
    ref: np.ndarray  # (8,) the admittance reference, advanced in place
    truth: np.ndarray  # (19,) scratch: the physical truth the sensors measure
    x_log: np.ndarray  # (N, 13) the plant's state
    ref_log: np.ndarray  # (N, 8) the reference
    wrench_log: np.ndarray  # (N, 6) the human wrench
    y_log: np.ndarray  # (N, ny) the measurement
    cmd_log: np.ndarray  # (N, 4) the command [F_th, U_tau]
    f_log: np.ndarray  # (N, n) the clipped rotor thrusts (N)
    u_log: np.ndarray  # (N, 6) the applied body wrench
    u_meas_log: np.ndarray  # (N, 6) the body wrench rebuilt from the measured rotor speeds
    clip_log: np.ndarray  # (N,) int64, rotors clipped
    est_log: np.ndarray  # (N, 19) the in-loop estimator's posterior (layout E_*)
    update_us: np.ndarray  # (N,) the in-loop estimator's step time (µs)


class ImuBuffers(NamedTuple):
    """The IMU's draws and records (rows ``l`` of its samples, :class:`ImuRecord`)."""

    every: int  # plant substeps per IMU sample
    x: np.ndarray  # (M, 13) the plant's state at each sample
    f: np.ndarray  # (M, 3) the specific force there (m/s^2, body)
    bias: np.ndarray  # (M, 6) the accelerometer's and the gyro's bias
    noise: np.ndarray  # (M, d) the IMU's noise
    sensors: np.ndarray  # the IMU set's record
    truth: np.ndarray  # scratch, one row of IMU_TRUTH
    y: np.ndarray  # (M, ny) the IMU set's measurement


@jit
def cascade_into(est: np.ndarray, ref: np.ndarray, r0_w: np.ndarray, cp: ControlParams, acc_out: np.ndarray,
                 q_d_out: np.ndarray, w_cmd_out: np.ndarray) -> None:
    """The controller cascade on one estimate ``est`` (19,) (layout ``E_*``).

    Admittance accelerations ``acc_out`` (4,) of the reference ``ref`` (8,), backstepping thrust,
    desired attitude ``q_d_out`` (4,), FNTSMC moments; ``w_cmd_out`` = ``[F_th, U_tau]`` (4,).
    """
    admittance_accel_into(ref, est[E_WRENCH : E_WRENCH + 3], est[E_WRENCH + 5], r0_w, cp.admittance, acc_out)
    f_w = np.empty(3)
    w_cmd_out[0] = backstepping_into(est[E_R : E_R + 3], est[E_V : E_V + 3], est[E_Q : E_Q + 4],
                                     ref[REF_R : REF_R + 3], ref[REF_V : REF_V + 3], acc_out[0:3],
                                     est[E_WRENCH : E_WRENCH + 3], cp.backstepping, f_w)
    desired_attitude_into(f_w, ref[REF_PSI], q_d_out)
    fntsmc_into(est[E_Q : E_Q + 4], est[E_W : E_W + 3], q_d_out, ref[REF_PSI_DOT], acc_out[3],
                est[E_WRENCH + 3 : E_WRENCH + 6], cp.fntsmc, w_cmd_out[1:4])


@jit
def observe(k: int, c: LoopParams, r: LoopRecords) -> None:
    """Record the true state, reference and wrench at ``t_k``, and the measurement ``y_k`` of the
    sensor set from the physical truth."""
    x = r.x
    r.x_log[k] = x
    r.ref_log[k] = r.ref
    wrench_at_into(k * c.sample_time_s, c.wrench_table, c.ramp_s, r.wrench_log[k])
    truth = r.truth
    n = x.shape[0]
    for i in range(n):
        truth[i] = x[i]
    for i in range(6):
        truth[n + i] = r.wrench_log[k, i]
    measure_into(truth, c.noise[k], c.sensors, r.y_log[k])


@jit
def record_estimate(k: int, q_wb: np.ndarray, r_w: np.ndarray, v_w: np.ndarray, omega_b: np.ndarray,
                    wrench: np.ndarray, log: np.ndarray) -> None:
    """``log[k]`` (layout ``E_*``) = one estimator's posterior."""
    row = log[k]
    row[E_Q : E_Q + 4] = q_wb
    row[E_R : E_R + 3] = r_w
    row[E_V : E_V + 3] = v_w
    row[E_W : E_W + 3] = omega_b
    row[E_WRENCH : E_WRENCH + 6] = wrench


@jit
def actuate(k: int, c: LoopParams, r: LoopRecords) -> None:
    """Control on the in-loop estimate ``r.est_log[k]`` (its wrench ramped in over the first
    ``warmup_s``, :func:`_control_into`), allocate, then advance plant and reference one step.

    Writes row ``k`` of the command (4,), rotor-thrust (n,), applied-input (6,),
    measured-input (6,) and clipped-rotor records (the rotor-speed noise from
    ``noise[k, rotor_noise:]``).
    """
    T = c.sample_time_s
    acc = np.empty(4)
    r.clip_log[k] = _control_into(k, c, r, acc)
    integrate_zoh(r.x, r.u_log[k], k * T, T, c.rk4_substeps, c.wrench_table, c.ramp_s, c.plant)
    admittance_advance(r.ref, acc, T)


@jit_inline
def _control_into(k: int, c: LoopParams, r: LoopRecords, acc: np.ndarray) -> int:
    """The control part of a step of :func:`actuate` and :func:`actuate_imu`: the cascade on the
    estimate (the admittance's acceleration into ``acc`` (4,)), the allocation, the applied and
    the measured input, into row ``k`` of the records. Returns the rotors clipped.

    The controllers see the estimate ``r.est_log[k]`` with its wrench ramped in over the first
    ``warmup_s`` (``ControlConfig.wrench_warmup_s``): scaled by ``k T / warmup_s`` while
    ``k T < warmup_s`` (on a copy; the record is the estimator's)."""
    T = c.sample_time_s
    est = r.est_log[k]
    if k * T < c.warmup_s:
        est = est.copy()
        s = k * T / c.warmup_s
        for i in range(E_WRENCH, est.shape[0]):
            est[i] *= s
    q_d = np.empty(4)
    a = c.alloc
    cascade_into(est, r.ref, c.r0_w, c.control, acc, q_d, r.cmd_log[k])
    n_clip = allocate_into(r.cmd_log[k], a.B, a.unmix, a.f_min_n, a.f_max_n, r.f_log[k])
    wrench_from_rotors_into(r.f_log[k], a.mix, a.config, r.u_log[k])
    measured_input_into(r.f_log[k], c.noise[k], c.rotor_noise, a.k_t, a.mix, a.config, r.u_meas_log[k])
    return n_clip


@jit
def observe_imu(l0: int, t0: float, dt: float, n: int, c: LoopParams, imu: ImuBuffers) -> None:
    """The IMU set measuring the truth of the ``n`` samples ``l0 .. l0 + n - 1`` (at
    ``t0 + (j + 1) dt``): row ``l`` of ``imu.y`` from the truth row
    :data:`~qukf.sensors.imu.IMU_TRUTH` (``imu.truth``, scratch) made of the plant state
    ``imu.x[l]``, the human wrench, the specific force ``imu.f[l]`` and the biases
    ``imu.bias[l]``, with the noise row ``imu.noise[l]``."""
    truth = imu.truth
    ns = imu.x.shape[1]
    for j in range(n):
        l = l0 + j
        for i in range(ns):
            truth[i] = imu.x[l, i]
        wrench_at_into(t0 + (j + 1) * dt, c.wrench_table, c.ramp_s, truth[ns : ns + 6])
        for i in range(3):
            truth[ns + 6 + i] = imu.f[l, i]
        for i in range(6):
            truth[ns + 9 + i] = imu.bias[l, i]
        measure_into(truth, imu.noise[l], imu.sensors, imu.y[l])


@jit
def actuate_imu(k: int, c: LoopParams, r: LoopRecords, imu: ImuBuffers) -> None:
    """:func:`actuate`, the plant integrated by :func:`~qukf.sim.plant.integrate_zoh_sampled`
    (the same arithmetic), sampling the IMU every ``imu.every`` substeps: its samples of
    ``(t_k, t_k + T]`` are rows ``k L .. k L + L - 1`` (``L = n_sub / every``) of the IMU records
    (:func:`observe_imu`)."""
    T = c.sample_time_s
    n_sub = c.rk4_substeps
    acc = np.empty(4)
    r.clip_log[k] = _control_into(k, c, r, acc)
    L = n_sub // imu.every
    l0 = k * L
    integrate_zoh_sampled(r.x, r.u_log[k], k * T, T, n_sub, c.wrench_table, c.ramp_s, c.plant, imu.every,
                          imu.x[l0 : l0 + L], imu.f[l0 : l0 + L])
    observe_imu(l0, k * T, imu.every * T / n_sub, L, c, imu)
    admittance_advance(r.ref, acc, T)


@dataclass(frozen=True)
class LoopKernels:
    """What a compiled stretch of the loop takes (see the module docstring): a step ``k`` is
    ``observe(k, params, records)``, the in-loop estimator's step under
    ``records.u_meas_log[k - 1]`` with ``records.y_log[k]``, its estimate into
    ``records.est_log[k]`` (layout ``E_*``) and its time into ``records.update_us[k]`` (µs),
    then ``actuate(k, params, records)``. The arrays are the run's own records."""

    params: LoopParams
    records: LoopRecords


# Steps per call of a compiled stretch: the progress bar moves between calls.
STRETCH_STEPS = 500


class _Beside:
    """A worker thread that takes the calls of some estimators beside the loop, step by step
    in the order they are queued (``step(js, k, imu_rows)``), as far behind the loop as it
    falls. :meth:`finish` waits for the last and raises what a call raised; :meth:`stop`
    ends the thread early (after an error in the loop)."""

    def __init__(self, step: Callable[[Sequence[int], int, np.ndarray | None], None], js: Sequence[int]) -> None:
        self._step, self._js = step, list(js)
        self._queue: queue.SimpleQueue[tuple[int, np.ndarray | None] | None] = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._abort = False
        self._thread = threading.Thread(target=self._work, name="qukf-beside", daemon=True)
        self._thread.start()

    def put(self, k: int, imu_rows: np.ndarray | None) -> None:
        if self._error is not None:  # fail early: the loop stops at the next step
            self.finish()
        self._queue.put((k, imu_rows))

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None or self._abort:
                return
            try:
                self._step(self._js, *item)
            except BaseException as exc:  # handed to the loop's thread by finish()
                self._error = exc
                return

    def finish(self) -> None:
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error

    def stop(self) -> None:
        self._abort = True
        self._queue.put(None)
        self._thread.join()


def _threads(threads: int | None, n_estimators: int, imu: bool) -> int:
    """The threads a run steps its estimators on (see :func:`simulate`)."""
    if threads is None:
        return 2 if n_estimators > 1 and imu and local_cores() > 1 else 1
    if threads not in (1, 2):
        raise ValueError(f"threads: must be 1 or 2 (or None: chosen by the run), got {threads!r}")
    return threads


def _key(name: str) -> str:
    return name.replace("-", "_")


@dataclass
class ImuRecord:
    """A run's IMU samples ``l = 0..M-1``, at ``t[l] = (l + 1) dt`` (``M = N L``, ``L`` samples per
    step ``T``: those of ``(t_k, t_k + T]`` are rows ``k L .. (k + 1) L - 1``).

    ``y`` is the IMU set's measurement (its units ``names``, 3 numbers each, in order: the
    accelerometer's specific force (m/s^2, body), the gyro's rate (rad/s, body)); the truth:
    the plant state ``x`` ``[q_wb, r_w, v_w, omega_b]`` at each sample, the specific force
    ``specific_force_b`` (m/s^2, body) and the biases ``bias`` ``[b_a (m/s^2), b_g (rad/s)]``.
    """

    names: tuple[str, ...]
    rate_hz: float
    t: np.ndarray  # (M,) s
    y: np.ndarray  # (M, 3 per unit)
    x: np.ndarray  # (M, 13)
    specific_force_b: np.ndarray  # (M, 3) m/s^2, body
    bias: np.ndarray  # (M, 6) accelerometer (m/s^2) then gyro (rad/s) bias, body

    def columns(self, name: str) -> slice:
        """The columns of unit ``name`` in ``y``."""
        i = self.names.index(name)
        return slice(3 * i, 3 * i + 3)

    @property
    def accel_b(self) -> np.ndarray:
        """The accelerometer's readings (M, 3), m/s^2, body."""
        return self.y[:, self.columns("accelerometer")]

    @property
    def gyro_b(self) -> np.ndarray:
        """The gyro's readings (M, 3), rad/s, body."""
        return self.y[:, self.columns("gyro")]

    _ARRAYS = ("t", "y", "x", "specific_force_b", "bias")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The ``imu_*`` keys of a run's ``.npz``."""
        out = {f"imu_{k}": getattr(self, k) for k in self._ARRAYS}
        out["imu_names"] = np.array(list(self.names), dtype=str)
        out["imu_rate_hz"] = np.array(self.rate_hz)
        return out

    @staticmethod
    def from_arrays(data: dict[str, np.ndarray]) -> ImuRecord | None:
        """The record in a run's arrays, or None when the run had no IMU."""
        if "imu_t" not in data:
            return None
        return ImuRecord(names=tuple(data["imu_names"].tolist()), rate_hz=float(data["imu_rate_hz"]),
                         **{k: data[f"imu_{k}"] for k in ImuRecord._ARRAYS})


@dataclass
class EstimateSeries:
    """One estimator's posterior over a run; time along axis 0."""

    name: str
    q: np.ndarray  # (N, 4) q_wb
    r: np.ndarray  # (N, 3) m, world
    v: np.ndarray  # (N, 3) m/s, world
    omega: np.ndarray  # (N, 3) rad/s, body
    wrench: np.ndarray  # (N, 6) F_h (N, world), M_h (N m, body)
    update_us: np.ndarray  # (N,) wall time of predict + update (µs; see SimResult.compiled_steps)


@dataclass
class SimResult:
    """Everything recorded in one run; time along axis 0 of every series."""

    t: np.ndarray  # (N,) s
    r_true: np.ndarray  # (N, 3) m, world
    v_true: np.ndarray  # (N, 3) m/s, world
    q_true: np.ndarray  # (N, 4) q_wb
    omega_true: np.ndarray  # (N, 3) rad/s, body
    wrench_true: np.ndarray  # (N, 6) F_h (N, world), M_h (N m, body)
    r_ref: np.ndarray  # (N, 3) m, admittance reference
    v_ref: np.ndarray  # (N, 3) m/s
    psi_ref: np.ndarray  # (N,) rad, reference yaw
    u_command: np.ndarray  # (N, 4) controller's [F_th (N), U_tau (N m)] before saturation
    rotor_thrust: np.ndarray  # (N, n) clipped rotor thrusts (N), in the vehicle's rotor order
    u_applied: np.ndarray  # (N, 6) [F_b (N), M_b (N m)] (body) the plant felt over [t_k, t_k + T]
    u_measured: np.ndarray  # (N, 6) [F_b, M_b] rebuilt from measured rotor speeds
    y_meas: np.ndarray  # (N, 10) [q_meas, r_meas, omega_meas]
    estimates: dict[str, EstimateSeries] = field(default_factory=dict)
    in_loop: str = ""
    saturation_count: int = 0  # steps with at least one rotor clipped
    clipped_rotor_count: int = 0  # rotor-steps clipped
    rotor_limit_n: float = 0.0  # the largest rotor thrust limit (N)
    seed: int = 0
    vehicle: str = ""  # the vehicle's name
    # (N,) rotors clipped at each step (empty when read from a file written without it)
    clipped_rotors: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    sensor_set: str = "paper"  # the simulated sensor set
    imu: ImuRecord | None = None  # the IMU's samples, for a set with an IMU
    # Steps taken by compiled stretches (see the module docstring): their update_us is the
    # compiled filter step alone, the other steps' the estimator's Python call.
    compiled_steps: int = 0
    # Wall time (s) numba spent compiling during the run (0 once its cache is warm); not saved.
    compile_s: float = 0.0

    def tracking_error_rms_m(self) -> float:
        """RMS over the run of the position tracking error ``|r - r_ref|`` (m)."""
        return float(np.sqrt(np.mean(np.sum((self.r_true - self.r_ref) ** 2, axis=1))))

    def peak_rotor_thrust_n(self) -> float:
        """Largest rotor thrust over the run (N)."""
        return float(np.max(self.rotor_thrust))

    def last_saturation_s(self) -> float | None:
        """Time (s) of the last step with a clipped rotor; None if no rotor was ever clipped."""
        steps = np.flatnonzero(self.clipped_rotors)
        return float(self.t[steps[-1]]) if steps.size else None

    def saturation_steps_after(self, t_s: float) -> int:
        """Steps at or after ``t_s`` (s) with at least one rotor clipped."""
        return int(np.count_nonzero(self.clipped_rotors[self.t >= t_s - 1e-12]))

    _SERIES = ("t", "r_true", "v_true", "q_true", "omega_true", "wrench_true", "r_ref", "v_ref", "psi_ref",
               "u_command", "rotor_thrust", "u_applied", "u_measured", "y_meas")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The flat key -> array layout of :meth:`save_npz`."""
        out: dict[str, np.ndarray] = {k: getattr(self, k) for k in self._SERIES}
        for name, est in self.estimates.items():
            for part, _, _ in ESTIMATE_FIELDS:
                out[f"{_key(name)}_{part}"] = getattr(est, part)
            out[f"{_key(name)}_update_us"] = est.update_us
        out["estimator_names"] = np.array(list(self.estimates), dtype=str)
        out["in_loop"] = np.array(self.in_loop)
        out["saturation_count"] = np.array(self.saturation_count)
        out["clipped_rotor_count"] = np.array(self.clipped_rotor_count)
        out["rotor_limit_n"] = np.array(self.rotor_limit_n)
        out["seed"] = np.array(self.seed)
        out["vehicle"] = np.array(self.vehicle)
        out["clipped_rotors"] = self.clipped_rotors
        out["compiled_steps"] = np.array(self.compiled_steps)
        if self.imu is not None:
            out["sensor_set"] = np.array(self.sensor_set)
            out.update(self.imu.to_arrays())
        return out

    def save_npz(self, path: str | Path) -> None:
        """Write every series (keys as in :meth:`to_arrays`) to an uncompressed ``.npz``,
        atomically (:func:`qukf._io.write_atomic_with`)."""
        arrays = self.to_arrays()
        write_atomic_with(Path(path), lambda tmp: np.savez(tmp, **arrays))  # type: ignore[arg-type]


def load_npz(path: str | Path) -> SimResult:
    """Read a :class:`SimResult` written by :meth:`SimResult.save_npz`."""
    with np.load(Path(path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    estimates = {}
    for name in data["estimator_names"].tolist():
        kn = _key(name)
        parts = {part: data[f"{kn}_{part}"] for part, _, _ in ESTIMATE_FIELDS}
        estimates[name] = EstimateSeries(name=name, update_us=data[f"{kn}_update_us"], **parts)
    return SimResult(
        **{k: data[k] for k in SimResult._SERIES},
        estimates=estimates,
        in_loop=str(data["in_loop"]),
        saturation_count=int(data["saturation_count"]),
        clipped_rotor_count=int(data["clipped_rotor_count"]),
        rotor_limit_n=float(data["rotor_limit_n"]),
        seed=int(data["seed"]),
        vehicle=str(data["vehicle"]) if "vehicle" in data else "",
        clipped_rotors=data.get("clipped_rotors", np.zeros(0, dtype=np.int64)),
        sensor_set=str(data["sensor_set"]) if "sensor_set" in data else "paper",
        imu=ImuRecord.from_arrays(data),
        compiled_steps=int(data["compiled_steps"]) if "compiled_steps" in data else 0,
    )


def _check_estimate(est: Any) -> None:
    for attr, n in (("q_wb", 4), ("r_w", 3), ("v_w", 3), ("omega_b", 3), ("wrench", 6)):
        a = getattr(est, attr, None)
        if a is None or np.shape(a) != (n,):
            raise TypeError(f"estimator {getattr(est, 'name', est)!r}: {attr} must have shape ({n},), "
                            f"got {None if a is None else np.shape(a)}")


@runtime_checkable
class TakesTruth(Protocol):
    """An estimator handed the true state (13,) and wrench (6,) before each of its steps (the
    truth pass-through, :class:`TruthEstimator`)."""

    def set_truth(self, x: np.ndarray, wrench: np.ndarray) -> None: ...


@runtime_checkable
class WritesEstimate(Protocol):
    """An estimator that writes its whole estimate (19,) (layout ``E_*``) in one call."""

    def estimate_into(self, out: np.ndarray) -> None: ...


@runtime_checkable
class Steps(Protocol):
    """An estimator whose ``step(u, y)`` equals ``predict(u)`` then ``update_all(y)`` (one
    compiled filter call)."""

    def step(self, u: np.ndarray, y: np.ndarray) -> None: ...


@runtime_checkable
class StepsWithImu(Protocol):
    """An estimator that takes, with an IMU, the input ``u_{k-1}``, the IMU rows of
    ``(t_{k-1}, t_k]`` and the pose ``y_k`` in one call."""

    def step_imu(self, u: np.ndarray, imu: np.ndarray, y: np.ndarray) -> None: ...


@runtime_checkable
class TakesStretches(Protocol):
    """An in-loop estimator that may take compiled stretches of the loop (see the module
    docstring): the callable ``run(k0, k1) -> k``, or None when it cannot."""

    def compiled_stretch(self, loop: LoopKernels) -> Callable[[int, int], int] | None: ...


@dataclass
class _Setup:
    """A run's set-up (:func:`_setup`): the kernels' parameters and records, the IMU's, and each
    estimator's record (``est_logs[0]`` and ``dt_us[0]``, the in-loop one's, are also in
    ``records``)."""

    params: LoopParams
    records: LoopRecords
    imu: ImuBuffers | None
    imu_record: ImuRecord | None
    imu_per_step: int  # IMU samples per step T (0 without an IMU)
    est_logs: list[np.ndarray]  # (N, 19) each, layout E_*
    dt_us: np.ndarray  # (estimators, N) µs
    rotor_limit_n: float


# The estimators' own per-step bookkeeping and the temporaries of scoring a run, over and above
# the records counted by planned_bytes (measured at about 1.1; see the memory test).
MEMORY_MARGIN = 1.5


def planned_bytes(config: SimConfig, n_estimators: int) -> int:
    """An estimate from above of the memory (bytes) a run's records take: those :func:`_setup`
    allocates and the copies :func:`_result` makes, for ``n_estimators`` estimators, times
    :data:`MEMORY_MARGIN`."""
    N = config.n_steps
    n_rotors = config.vehicle.n_rotors
    sensors = simulated_set(config.sensors)
    noise = sensors.noise_dim + n_rotors
    # the loop's records, the noise (drawn, then scaled: twice), each estimator's record, its
    # copy in the result and its times, and the result's copies of the truth and reference
    per_step = (N_STATE + N_REF + 6 + sensors.ny + 4 + n_rotors + 2 * N_WRENCH + 1 + 2 * noise
                + n_estimators * (2 * N_EST + 2) + N_STATE + 7)
    imu_set = simulated_imu_set(config.sensors)
    if imu_set is not None:
        L = config.plant.rk4_substeps // imu_substeps(config.plant, config.sensors.imu)
        per_step += L * (N_STATE + 3 + 2 * 2 * 6 + 2 * imu_set.noise_dim + imu_set.ny + 1)
    return int(MEMORY_MARGIN * 8 * N * per_step)


def check_fits(config: SimConfig, n_estimators: int) -> None:
    """:class:`RunTooLarge` when the run's records (:func:`planned_bytes`) would take more than
    :data:`~qukf._memory.MEMORY_SHARE` of the memory available, naming both."""
    check_memory(planned_bytes(config, n_estimators),
                 f"the run's records ({config.n_steps} steps of {config.plant.sample_time_s:g} s, {n_estimators} "
                 f"estimators)", "shorten duration_s, or insist with --force", available_bytes())


def _setup(config: SimConfig, scenario: Scenario, n_estimators: int, gen: np.random.Generator) -> _Setup:
    """Draw the run's noise (the sensors' and rotor speeds', then the IMU's, then the sensors'
    faults, from ``gen``) and allocate its records."""
    plant = config.plant
    vehicle = config.vehicle
    N = config.n_steps
    alloc = allocation_arrays(vehicle, plant)
    sensors = simulated_set(config.sensors)
    noise = draw_noise(gen, N, config.sensors, alloc.n_rotors)
    gains = config.control_gains()
    assert gains.wrench_warmup_s is not None  # control_gains() fills every gain
    r0 = np.asarray(config.r0_m, dtype=float)
    params = LoopParams(
        sample_time_s=plant.sample_time_s, rk4_substeps=plant.rk4_substeps, plant=plant_params(vehicle, plant),
        control=control_params(gains, vehicle.mass_kg, plant.gravity_m_s2, vehicle.inertia),
        warmup_s=gains.wrench_warmup_s, r0_w=r0, alloc=alloc, wrench_table=scenario.table(),
        ramp_s=scenario.ramp_s, noise=noise, rotor_noise=sensors.noise_dim, sensors=argument(sensors.record))
    est_logs = [np.empty((N, N_EST)) for _ in range(n_estimators)]
    dt_us = np.empty((n_estimators, N))
    ref = _initial_reference(r0)
    records = LoopRecords(
        x=initial_state(r0), ref=ref, truth=np.empty(PHYSICAL.nx), x_log=np.empty((N, N_STATE)),
        ref_log=np.empty((N, ref.shape[0])), wrench_log=np.empty((N, 6)), y_log=np.empty((N, sensors.ny)),
        cmd_log=np.empty((N, 4)), f_log=np.empty((N, alloc.n_rotors)), u_log=np.empty((N, N_WRENCH)),
        u_meas_log=np.empty((N, N_WRENCH)), clip_log=np.zeros(N, dtype=np.int64), est_log=est_logs[0],
        update_us=dt_us[0])
    imu_set = simulated_imu_set(config.sensors)
    imu, imu_record, per_step = None, None, 0
    if imu_set is not None:
        every = imu_substeps(plant, config.sensors.imu)
        per_step = plant.rk4_substeps // every
        M = N * per_step
        dt_imu = every * plant.sample_time_s / plant.rk4_substeps
        draws = draw_imu(gen, M, config.sensors, dt_imu)
        imu = ImuBuffers(every=every, x=np.empty((M, N_STATE)), f=np.empty((M, 3)), bias=draws.bias,
                         noise=draws.noise, sensors=argument(imu_set.record), truth=np.empty(IMU_TRUTH.nx),
                         y=np.empty((M, imu_set.ny)))
        imu_record = ImuRecord(names=imu_set.names, rate_hz=config.sensors.imu.rate_hz,
                               t=(np.arange(M) + 1) * dt_imu, y=imu.y, x=imu.x, specific_force_b=imu.f,
                               bias=draws.bias)
    if config.sensors.faults is not None:  # drawn last: the other draws are those of a run without them
        faults = draw_faults(gen, N, config.sensors, plant.sample_time_s)
        params = params._replace(noise=with_faults(noise, faults, config.sensors))
    return _Setup(params, records, imu, imu_record, per_step, est_logs, dt_us, float(np.max(alloc.f_max_n)))


class _Stepper:
    """The steps of a run: the two kernels of a step and every estimator's call between them
    (see the module docstring), half of the estimators on a worker thread with ``threads=2``."""

    def __init__(self, run: _Setup, estimators: Sequence[Estimator], threads: int) -> None:
        self._run, self._estimators = run, list(estimators)
        with_imu = run.imu is not None
        self._setters = [e.set_truth if isinstance(e, TakesTruth) else None for e in estimators]
        self._writers = [e.estimate_into if isinstance(e, WritesEstimate) else None for e in estimators]
        self._steppers = [e.step if isinstance(e, Steps) else None for e in estimators]
        self._imu_steppers = [e.step_imu if with_imu and isinstance(e, StepsWithImu) else None
                              for e in estimators]
        # The two kernels of a step, called through their entry points after the first call (their
        # arguments are this run's buffers and numbers, whose types never change; qukf._jit).
        self._kernels: dict[str, Any] = {}

        def installer(name: str) -> Callable[[Callable[..., Any]], None]:
            return lambda entry_point: self._kernels.__setitem__(name, entry_point)

        for name, fn in (("observe", observe), ("actuate", actuate_imu if with_imu else actuate)):
            self._kernels[name] = entry_point_after_first_call(fn, installer(name))
        # Two threads: the in-loop estimator and every second one beside it on this thread, the
        # others on a worker thread (:class:`_Beside`). The filters' compiled steps release the
        # GIL, so the two halves run at once. The worker may lag behind this thread by any
        # number of steps: an estimator beside the loop feeds nothing back, and what it reads at
        # step k (y_k, u_{k-1}, the IMU rows of the interval, the truth) is written before step
        # k and never again; each estimator keeps to its own objects and records.
        n = len(estimators)
        self._here = [j for j in range(n) if threads == 1 or j % 2 == 0]
        there = [j for j in range(n) if j not in self._here]
        self._beside = _Beside(self._estimate_some, there) if there else None

    def _estimate_some(self, js: Sequence[int], k: int, imu_rows: np.ndarray | None) -> None:
        """The estimators ``js``' calls at step ``k`` (each timed) and their estimates recorded:
        the first measurement alone at ``k = 0``, then the prediction under the last measured
        input and the measurement (with the IMU rows ``imu_rows`` of the interval, for one
        that takes them)."""
        rec, perf = self._run.records, time.perf_counter_ns
        y = rec.y_log[k]
        u_prev = rec.u_meas_log[k - 1] if k > 0 else None
        for j in js:
            est = self._estimators[j]
            setter = self._setters[j]
            if setter is not None:
                setter(rec.x_log[k], rec.wrench_log[k])
            t0 = perf()
            stepper, imu_stepper = self._steppers[j], self._imu_steppers[j]
            if u_prev is None:
                est.update_all(y)
            elif imu_stepper is not None:
                imu_stepper(u_prev, imu_rows, y)  # type: ignore[arg-type]
            elif stepper is not None:
                stepper(u_prev, y)
            else:
                est.predict(u_prev)
                est.update_all(y)
            self._run.dt_us[j, k] = (perf() - t0) * 1e-3
            if k == 0:
                _check_estimate(est)
            writer = self._writers[j]
            if writer is not None:
                writer(self._run.est_logs[j][k])
            else:
                record_estimate(k, est.q_wb, est.r_w, est.v_w, est.omega_b, est.wrench, self._run.est_logs[j])

    def step(self, k: int) -> None:
        """Step ``k`` of the loop: observe, every estimator's call (those of the worker thread
        queued to it), actuate."""
        run = self._run
        self._kernels["observe"](k, run.params, run.records)
        imu_rows = None
        if run.imu is not None and k > 0:
            imu_rows = run.imu.y[(k - 1) * run.imu_per_step : k * run.imu_per_step]
        if self._beside is not None:
            self._beside.put(k, imu_rows)
        self._estimate_some(self._here, k, imu_rows)
        if run.imu is not None:
            self._kernels["actuate"](k, run.params, run.records, run.imu)
        else:
            self._kernels["actuate"](k, run.params, run.records)

    def finish(self) -> None:
        """Wait for the worker thread's last call (raising what it raised)."""
        if self._beside is not None:
            self._beside.finish()

    def stop(self) -> None:
        """End the worker thread (after an error, or after :meth:`finish`)."""
        if self._beside is not None:
            self._beside.stop()


def _result(config: SimConfig, run: _Setup, estimators: Sequence[Estimator], compiled_steps: int,
            compile_s: float) -> SimResult:
    """The records of a finished run."""
    rec = run.records
    N = rec.x_log.shape[0]
    estimates = {}
    for j, est in enumerate(estimators):
        log = run.est_logs[j]
        parts = {part: log[:, c : c + n].copy() for part, c, n in ESTIMATE_FIELDS}
        estimates[est.name] = EstimateSeries(name=est.name, update_us=run.dt_us[j].copy(), **parts)
    x_log, ref_log = rec.x_log, rec.ref_log
    return SimResult(
        t=np.arange(N) * run.params.sample_time_s,
        r_true=x_log[:, X_R : X_R + 3].copy(),
        v_true=x_log[:, X_V : X_V + 3].copy(),
        q_true=x_log[:, X_Q : X_Q + 4].copy(),
        omega_true=x_log[:, X_W : X_W + 3].copy(),
        wrench_true=rec.wrench_log,
        r_ref=ref_log[:, REF_R : REF_R + 3].copy(),
        v_ref=ref_log[:, REF_V : REF_V + 3].copy(),
        psi_ref=ref_log[:, REF_PSI].copy(),
        u_command=rec.cmd_log,
        rotor_thrust=rec.f_log,
        u_applied=rec.u_log,
        u_measured=rec.u_meas_log,
        y_meas=rec.y_log,
        estimates=estimates,
        in_loop=estimators[0].name,
        saturation_count=int(np.count_nonzero(rec.clip_log)),
        clipped_rotor_count=int(np.sum(rec.clip_log)),
        rotor_limit_n=run.rotor_limit_n,
        seed=config.seed,
        vehicle=config.vehicle.name,
        clipped_rotors=rec.clip_log,
        sensor_set=config.sensors.set,
        imu=run.imu_record,
        compiled_steps=compiled_steps,
        compile_s=compile_s,
    )


def simulate(config: SimConfig, scenario: Scenario, in_loop: Estimator, beside: tuple[Estimator, ...] = (),
             progress: bool = True, rng: np.random.Generator | None = None, stretches: bool = True,
             threads: int | None = None, force: bool = False) -> SimResult:
    """Run the closed loop with ``in_loop`` feeding the controllers and ``beside`` watching.

    ``config``: plant, sensors, gains, duration, start point and seed; ``scenario``: the human
    wrench over time. ``rng``: the generator of every random draw of the run (default
    ``numpy.random.default_rng(config.seed)``; a Monte Carlo campaign passes
    ``default_rng([seed, run])``). ``stretches``: let the in-loop estimator take compiled
    stretches of steps when it can (see the module docstring); False runs every step through
    the Python loop (the same records). ``threads``: 1 steps every estimator on this thread;
    2 steps half of them on a worker thread (see the module docstring); None (default): 2
    when there is more than one estimator, an IMU and more than one core to run on, else 1
    (without an IMU a step's Python, which holds the GIL, outweighs what a second thread
    could win: four filters at 100 Hz take 0.9 s on two threads against 0.53 s on one). The
    records are the same either way (the timings aside). ``force``: run even when its records
    would not fit in the memory available (:func:`check_fits`; :class:`RunTooLarge` otherwise).
    Returns the records of the run (:class:`SimResult`).

    The run is set up (:func:`_setup`), stepped (:class:`_Stepper`, with the optional hooks
    :class:`TakesTruth`, :class:`WritesEstimate`, :class:`Steps`, :class:`StepsWithImu` and
    :class:`TakesStretches`), and its records collected (:func:`_result`).
    """
    compiled_before = compile_tally()
    estimators = [in_loop, *beside]
    names = [e.name for e in estimators]
    if len(set(names)) != len(names):
        raise ValueError(f"estimator names must be unique, got {names}")
    if not force:
        check_fits(config, len(estimators))
    N = config.n_steps
    run = _setup(config, scenario, len(estimators), rng if rng is not None else np.random.default_rng(config.seed))
    stepper = _Stepper(run, estimators, _threads(threads, len(estimators), run.imu is not None))

    # The first two steps take every path (update only, then predict and update) and so
    # compile everything; the bar starts after them, so that its rate is the loop's.
    try:
        warm = min(N, WARM_STEPS)
        with compiling_notice("the simulation and its estimators", enabled=progress):
            for k in range(warm):
                stepper.step(k)
            stretch = None
            if stretches and isinstance(in_loop, TakesStretches) and not beside and run.imu is None:
                stretch = in_loop.compiled_stretch(LoopKernels(run.params, run.records))
        compiled_steps = 0
        with tqdm(initial=warm, total=N, disable=not progress, desc="simulate", unit="step", mininterval=0.25) as bar:
            k = warm
            while k < N:
                if stretch is not None:
                    k_stop = stretch(k, min(N, k + STRETCH_STEPS))
                    bar.update(k_stop - k)
                    compiled_steps += k_stop - k
                    k = k_stop
                    if k >= N:
                        break
                stepper.step(k)
                bar.update(1)
                k += 1
        stepper.finish()
    finally:
        stepper.stop()
    return _result(config, run, estimators, compiled_steps, compile_tally().seconds - compiled_before.seconds)
