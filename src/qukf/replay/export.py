"""``qukf simulate --export-csv FILE``: a simulated run written as a flight-log CSV, which
``qukf replay`` reads back.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qukf.logs import LogError, write_csv

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult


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
    if y.shape[1] != 10:
        raise LogError(f"--export-csv: the measurement has {y.shape[1]} numbers; the CSV holds the paper's sensor "
                       "set (attitude 4, position 3, rate 3)")
    if np.any(u[:, :2] != 0.0):
        raise LogError("--export-csv: the rotors' body force has x or y components (tilted rotors): the CSV "
                       "schema's input is a thrust along body z and three torques")
    write_csv(path, result.t, q_wb=y[:, 0:4], r_w=y[:, 4:7], omega_b=y[:, 7:10], thrust_torque=u[:, 2:6],
              true_wrench=result.wrench_true)
