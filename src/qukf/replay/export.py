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
    rotor speeds) and the true human wrench at ``t_k``; every number in full precision. The
    simulation's measurement must be the paper's (attitude, position, rate) and its rotors'
    force along body z only. :class:`LogError` otherwise.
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
    write_csv(path, result.t, q_wb=cols["attitude"], r_w=cols["position"], omega_b=cols["rate"],
              thrust_torque=u[:, 2:6], true_wrench=result.wrench_true)
