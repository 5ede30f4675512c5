"""``qukf simulate --export-csv FILE``: a simulated run written as a flight-log CSV, which
``qukf replay`` reads back.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qukf.logs import LogError, write_csv
from qukf.sim.sensors import measured_set

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult

# The sensors whose measurements the CSV log holds (its q_wb, r_w and omega_b columns).
CSV_SENSORS = ("attitude", "position", "rate")


# --- the round trip: a simulation as a CSV log ------------------------------------------------------
def export_csv(result: SimResult, path: str | Path) -> None:
    """Write the simulated run ``result`` as a flight-log CSV (:mod:`qukf.logs.csvlog`).

    Row ``k`` (``t_s`` = ``t_k``) holds the measurement the estimators got at ``t_k``
    (``y_meas``: attitude, position, body rate), the measured input they were fed over
    ``[t_k, t_k+1]`` (``u_measured``: total thrust and torques, rebuilt from the measured
    rotor speeds) and the true human wrench at ``t_k``; every number in full precision. A run
    with an IMU (``--sensors paper+imu``) also writes its samples (``acc_b_*``, ``gyro_b_*``)
    at the IMU's rate, up to the run's last ``t_k``: a row at each IMU instant, the IMU
    sample at ``t_k`` on row ``k``'s, the other columns empty in the rows between (no
    sample; the input held). The simulation's measurement must be the paper's (attitude,
    position, rate) and its rotors' force along body z only. :class:`LogError` otherwise.
    """
    y, u = result.y_meas, result.u_measured
    sensors = measured_set(result.sensor_set)
    if set(sensors.names) != set(CSV_SENSORS):
        raise LogError(f"--export-csv: the run measured {', '.join(sensors.names)}; the CSV holds the paper's sensor "
                       "set (attitude 4, position 3, rate 3)")
    cols = {name: y[:, sensors.y_slices[name]] for name in CSV_SENSORS}
    if np.any(u[:, :2] != 0.0):
        raise LogError("--export-csv: the rotors' body force has x or y components (tilted rotors): the CSV "
                       "schema's input is a thrust along body z and three torques")
    imu = getattr(result, "imu", None)
    if imu is None:
        write_csv(path, result.t, q_wb=cols["attitude"], r_w=cols["position"], omega_b=cols["rate"],
                  thrust_torque=u[:, 2:6], true_wrench=result.wrench_true)
        return
    t, rows, imu_rows = _merged_times(result.t, imu.t)
    n = t.size

    def spread(a: np.ndarray, at: np.ndarray) -> np.ndarray:
        out = np.full((n, a.shape[1]), np.nan)
        out[at] = a
        return out

    imu_y = imu.y[: imu_rows.size]
    write_csv(path, t, q_wb=spread(cols["attitude"], rows), r_w=spread(cols["position"], rows),
              omega_b=spread(cols["rate"], rows), thrust_torque=spread(u[:, 2:6], rows),
              accelerometer=spread(imu_y[:, imu.columns("accelerometer")], imu_rows),
              gyro=spread(imu_y[:, imu.columns("gyro")], imu_rows), true_wrench=spread(result.wrench_true, rows))


def _merged_times(t: np.ndarray, t_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a CSV of the run's steps ``t`` (N,) s and its IMU instants ``t_imu`` (M,) s
    up to ``t[-1]``, one per distinct instant on the nanosecond clock of the estimators (an
    IMU instant ``(l + 1) dt`` and a step ``k T`` that differ by rounding are one row, at the
    step's time): ``(t of each row, the row of each step, the row of each IMU sample kept)``."""
    ns = np.round(t * 1e9).astype(np.int64)
    ns_imu = np.round(t_imu * 1e9).astype(np.int64)
    ns_imu = ns_imu[ns_imu <= ns[-1]] if ns.size else ns_imu[:0]
    keys = np.union1d(ns, ns_imu)
    rows = np.searchsorted(keys, ns)
    imu_rows = np.searchsorted(keys, ns_imu)
    out = keys / 1e9
    out[rows] = t  # a step's own time, exactly
    return out, rows, imu_rows
