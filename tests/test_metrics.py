"""The metrics of SPEC §9 on synthetic series whose answers are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.experiments import metrics as mx
from qukf.experiments.report import table_iii_markdown

T = 0.01


def raised_cosine(t: np.ndarray, t0: float, height: float) -> np.ndarray:
    s = np.clip(t - t0, 0.0, 1.0)
    return height * 0.5 * (1.0 - np.cos(np.pi * s))


def synthetic(n: int = 1001) -> dict[str, np.ndarray]:
    t = np.arange(n) * T
    wrench = np.zeros((n, 6))
    wrench[:, 0] = raised_cosine(t, 1.0, 2.0) - raised_cosine(t, 6.0, 2.0)  # up 1-2 s, down 6-7 s
    z3 = np.zeros((n, 3))
    q = qt.identity((n,))
    ts = {"t": t, "r_true": z3, "v_true": z3, "omega_true": z3, "q_true": q, "wrench_true": wrench}
    return ts


def test_find_ramps_on_the_raised_cosine() -> None:
    ts = synthetic()
    ramps = mx.find_ramps(ts["t"], ts["wrench_true"])
    assert [(r.component, round(r.t_start, 2), round(r.t_end, 2), round(r.height, 9)) for r in ramps] == [
        ("Fx", 1.0, 2.0, 2.0), ("Fx", 6.0, 7.0, -2.0)]
    assert ramps[0].t_window == pytest.approx(6.0)
    assert ramps[1].t_window == pytest.approx(ts["t"][-1])


def test_convergence_time_of_a_first_order_lag() -> None:
    """An estimate lagging with time constant tau leaves the 10 % band at tau ln(10) after
    the step; the ramp's own lag adds to it, so t_c lies between the two."""
    ts = synthetic()
    t, true = ts["t"], ts["wrench_true"][:, 0]
    tau = 0.2
    est = np.zeros_like(true)
    for i in range(1, len(t)):
        est[i] = est[i - 1] + (1 - np.exp(-T / tau)) * (true[i - 1] - est[i - 1])
    ts["x_wrench"] = np.zeros((len(t), 6))
    ts["x_wrench"][:, 0] = est
    summary, per_ramp = mx.convergence_times(ts, "x")
    for r in per_ramp:
        assert 0.0 < float(r["t_c"]) < tau * np.log(10) + 1e-9
    assert summary["Fx"] == pytest.approx(np.mean([r["t_c"] for r in per_ramp]))
    assert summary["mean"] == summary["Fx"]


def test_convergence_time_is_inf_when_never_inside() -> None:
    ts = synthetic()
    ts["x_wrench"] = np.zeros((len(ts["t"]), 6))  # an estimate stuck at zero
    _, per_ramp = mx.convergence_times(ts, "x")
    assert per_ramp[0]["t_c"] == float("inf")  # the up-ramp: error 2 N until the down-ramp
    assert per_ramp[1]["t_c"] == 0.0  # after the down-ramp, zero is right


def test_rmse_components_and_attitude_angle() -> None:
    ts = synthetic()
    n = len(ts["t"])
    ts["x_r"] = np.tile([0.003, -0.004, 0.0], (n, 1))
    ts["x_v"] = np.zeros((n, 3))
    ts["x_omega"] = np.zeros((n, 3))
    ts["x_q"] = qt.from_rotvec(np.tile([0.0, np.radians(2.0), 0.0], (n, 1)))
    ts["x_wrench"] = ts["wrench_true"] + np.array([0.1, 0, 0, 0, 0, -0.01])
    e = mx.rmse(ts, "x")
    assert list(e) == list(mx.RMSE_UNITS)
    assert e["x"] == pytest.approx(0.003) and e["y"] == pytest.approx(0.004) and e["z"] == 0.0
    assert e["att_deg"] == pytest.approx(2.0)
    assert e["Fx"] == pytest.approx(0.1) and e["Mz"] == pytest.approx(0.01) and e["Fy"] == 0.0


def test_table_lists_every_component_with_improvement() -> None:
    filters = {name: {"rmse": {c: v for c in mx.RMSE_UNITS}} for name, v in
               (("ekf-paper", 2.0), ("qukf-paper", 1.0), ("ekf-coupled", 1.0), ("qukf-coupled", 2.0))}
    md = table_iii_markdown(filters)
    lines = md.strip().splitlines()
    assert len(lines) == 2 + len(mx.RMSE_UNITS)
    mz = next(row for row in lines if row.startswith("| Mz (N m)"))
    assert "0.0374" in mz and "+50.0 %" in mz and "-100.0 %" in mz
    assert "| Mx (N m) | — | — |" in md
