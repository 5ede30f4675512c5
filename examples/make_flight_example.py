"""Write ``examples/flight-example.csv``: a short qukf simulation in the flight-log CSV schema.

Run from the repository root: ``.venv/bin/python examples/make_flight_example.py``. It simulates
the default human-guidance scenario for 8 s (seed 0, the true state in the control loop, no
estimator beside it) and writes the rows from 4.5 s to 8 s, across the start of the first push
(2 N forward, ramping up from 5 s to 6 s), with times from 0 and six significant digits:

* ``q_wb``, ``r_w``, ``omega_b``: the simulated sensors' noisy measurements (``y_meas``);
* ``T1_n .. T8_n``: the eight rotor thrusts applied (UAV 1 rotors 1-4, then UAV 2 rotors 1-4);
* ``thrust_b_z_n, torque_b_*``: ``[F_th, U_tau]`` rebuilt from the measured rotor speeds
  (``u_measured``, what the estimators are fed);
* ``f_h_*``, ``m_h_*``: the true human wrench.

The simulation has no velocity sensor or accelerometer, so those optional columns are absent.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from qukf.runs.run import RunConfig, run_scenario
from qukf.logs import write_csv
from qukf.sim.scenario import default_scenario

DURATION_S = 8.0
WINDOW_S = (4.5, 8.0)
SEED = 0
SIGNIFICANT_DIGITS = 6
OUT = Path(__file__).resolve().parent / "flight-example.csv"


def main(out: Path = OUT) -> None:
    config = RunConfig(duration_s=DURATION_S, seed=SEED)
    result, _ = run_scenario(config, default_scenario(), in_loop="truth", estimators=[], progress=False,
                             rng=np.random.default_rng(SEED))
    keep = (result.t >= WINDOW_S[0] - 1e-9) & (result.t < WINDOW_S[1] - 1e-9)
    y = result.y_meas[keep]
    write_csv(out, result.t[keep] - result.t[keep][0], q_wb=y[:, 0:4], r_w=y[:, 4:7], omega_b=y[:, 7:10],
              rotor_thrust_n=result.rotor_thrust[keep], thrust_torque=result.u_measured[keep],
              true_wrench=result.wrench_true[keep], significant_digits=SIGNIFICANT_DIGITS)
    print(f"wrote {out} ({out.stat().st_size} bytes, {int(keep.sum())} rows)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
