"""Print the measured facts of the flight logs in ``../shared/data/`` through ``qukf.logs``.

Run from the repository root: ``.venv/bin/python examples/log_facts.py``. For each log: the
streams (rows, rates, stale and NaN counts, spans) and the reader's notes; for the ACSL X8
flights the mean total thrust ``U1`` in the air against ``m g`` and the residuals of the motor
geometry (``T1..T8`` -> ``U1..U4``); for the PX4 flight the parameters and the thrust the motor
commands imply. Nothing random: no seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qukf.logs import ACSL_X8_MASS_KG, acsl_x8_geometry, body_wrench_from_thrust_torque, px4_rotor_geometry, read_log
from qukf.quaternion import conjugate, multiply, to_rotvec

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
G = 9.81
AIRBORNE_M = 0.2  # above the mocap height on the ground (median of the first 5 s)
THRUST_LIMITS_N = (0.3, 9.5)  # each X8 motor


def acsl(flight: str) -> None:
    log = read_log(DATA / "acsl-x8" / f"log_{flight}.log", mocap=DATA / "acsl-x8" / f"mocap_log_{flight}.log")
    print(log.summary())
    tm, pos = log["position"].valid_samples()
    ground = float(np.median(pos[tm < 5.0, 2]))
    tt = log["thrust_torque"]
    height = np.interp(tt.t, tm, pos[:, 2]) - ground
    thrust = log["rotor_thrust"].values
    inside = np.all((thrust >= THRUST_LIMITS_N[0]) & (thrust <= THRUST_LIMITS_N[1]), axis=1)
    armed = tt.values[:, 0] > 0
    out = armed & ~inside
    # in the air, before the first motor leaves its limits (the second flight loses control then)
    first_out = tt.t[out][0] if np.any(out) else np.inf
    air = (height > AIRBORNE_M) & armed & (tt.t < first_out)
    print(f"  airborne (> {AIRBORNE_M} m above the ground): {tt.t[air][0]:.2f} .. {tt.t[air][-1]:.2f} s, "
          f"max height {height.max():.3f} m; mean U1 {tt.values[air, 0].mean():.3f} N "
          f"(std {tt.values[air, 0].std():.3f} N) against m g = {ACSL_X8_MASS_KG * G:.3f} N "
          f"(ratio {tt.values[air, 0].mean() / (ACSL_X8_MASS_KG * G):.3f})")
    if np.any(out):
        print(f"  motor thrusts outside {THRUST_LIMITS_N} N on {int(out.sum())} rows, first at {tt.t[out][0]:.3f} s")
    # the odometry against the motion capture: the lag of its position, the angle between attitudes
    to, po = log["position_odometry"].valid_samples()
    sel = (to > tt.t[air][0]) & (to < tt.t[air][-1])
    lags = np.arange(-0.1, 0.1001, 0.005)
    rms = []
    for lag in lags:
        d = np.stack([np.interp(to[sel] - lag, tm, pos[:, k]) for k in range(3)], axis=1) - po[sel]
        rms.append(float(np.sqrt(np.mean(np.sum((d - d.mean(axis=0)) ** 2, axis=1)))))
    best = int(np.argmin(rms))
    print(f"  odometry position = mocap position delayed by {1000 * lags[best]:.0f} ms (best of a 5 ms grid), "
          f"rms {1000 * rms[best]:.1f} mm after removing the constant offset (re-zeroed origin)")
    ta, qa = log["attitude"].valid_samples()
    tq, qo = log["attitude_odometry"].valid_samples()
    j = np.clip(np.searchsorted(ta, tq, side="right") - 1, 0, ta.size - 1)
    ang = np.degrees(np.linalg.norm(to_rotvec(multiply(qa[j], conjugate(qo))), axis=1))
    for lo, hi, what in ((1.0, 9.0, "on the ground"), (tt.t[air][0], tt.t[air][-1], "in the air")):
        k = (tq > lo) & (tq < hi)
        print(f"  angle between mocap and odometry attitude {what}: median {np.median(ang[k]):.2f} deg")
    res = acsl_x8_geometry().wrench(thrust) - body_wrench_from_thrust_torque(tt.values)
    for label, sel in (("all rows", np.ones(tt.n, dtype=bool)), ("armed, thrusts within limits", armed & inside)):
        r = res[sel][:, 2:]
        print(f"  geometry residual ({label}, {int(sel.sum())} rows): max |.| "
              f"F {np.abs(r[:, 0]).max():.2e} N, M {np.abs(r[:, 1:]).max(axis=0)} N m; "
              f"rms F {np.sqrt(np.mean(r[:, 0] ** 2)):.2e} N")
    print()


def px4() -> None:
    log = read_log(DATA / "px4-sitl" / "sample_px4_events.ulg")
    print(log.summary())
    p = log.parameters
    names = ["CA_ROTOR_COUNT", "MPC_THR_HOVER", "THR_MDL_FAC"] + [
        f"CA_ROTOR{i}_{k}" for i in range(int(p["CA_ROTOR_COUNT"])) for k in ("PX", "PY", "PZ", "KM", "CT")]
    print("  " + ", ".join(f"{n} {p[n]:g}" for n in names if n in p))
    g = px4_rotor_geometry(p)
    print(f"  rotor geometry (FLU): position_m {g.position_m.round(4).tolist()}, spin {g.spin.tolist()}, "
          f"torque_per_thrust_m {g.torque_per_thrust_m.round(4).tolist()}, max_thrust_n {g.max_thrust_n}")
    t, cmd = log["motor_command"].valid_samples()
    air = (t > 18.5) & (t < 26.0)
    s = cmd[air].sum(axis=1).mean()
    print(f"  in the air (18.5 .. 26 s): mean sum of commands {s:.4f}: x CT 6.5 N = {6.5 * s:.2f} N, "
          f"x jMAVSim's 4.0 N = {4.0 * s:.2f} N, against m g = {0.8 * G:.2f} N")
    ta, acc = log["accelerometer"].valid_samples()
    rest = (ta > 2.0) & (ta < 15.0)
    print(f"  accelerometer at rest (2 .. 15 s): {acc[rest].mean(axis=0).round(3).tolist()} m/s^2 (body FLU)")


if __name__ == "__main__":
    for flight in ("20240613_115633", "20240729_163817"):
        acsl(flight)
    px4()
