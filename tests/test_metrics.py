"""The metrics (RMSE, convergence time, update time) on synthetic series whose answers are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.runs import metrics as mx
from qukf.runs.report import convergence_markdown, table_iii_markdown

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
        assert 0.0 < float(r["t_c_raw"]) < tau * np.log(10) + 1e-9
        # The trailing mean of a decaying error lies above the error itself: it enters later.
        assert float(r["t_c_raw"]) <= float(r["t_c"]) < float(r["t_c_raw"]) + mx.CONVERGENCE_SMOOTHING_S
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
    assert md.startswith("| state (unit) | published EKF (paper's Table III) | published QUKF (paper's Table III) | "
                         "this run: ekf-paper | this run: qukf-paper |")
    other = table_iii_markdown(filters, published=False)
    assert "published" not in other and other.startswith("| state (unit) | this run: ekf-paper |")
    assert len(other.strip().splitlines()) == len(lines)


# --- t_c: causal, with a dwell, judged in a window that ends at the next ramp (hand-computed) ---

def two_ramps() -> dict[str, np.ndarray]:
    """0-10 s at 100 Hz: Fx up by 2 N over 1-2 s, Fy up by 1 N over 6-7 s. The Fx ramp's window
    is [2, 6] s (it ends where the Fy ramp starts), the Fy ramp's [7, 10] s; bands 0.2 N, 0.1 N."""
    t = np.arange(1001) * T
    wrench = np.zeros((t.size, 6))
    wrench[:, 0] = raised_cosine(t, 1.0, 2.0)
    wrench[:, 1] = raised_cosine(t, 6.0, 1.0)
    z3 = np.zeros((t.size, 3))
    return {"t": t, "r_true": z3, "v_true": z3, "omega_true": z3, "q_true": qt.identity((t.size,)),
            "wrench_true": wrench}


def with_fx_error(ts: dict[str, np.ndarray], fx_err: np.ndarray) -> dict[str, np.ndarray]:
    """``ts`` with an estimator ``x`` whose only error is ``fx_err`` (N,) on Fx."""
    est = ts["wrench_true"].copy()
    est[:, 0] += fx_err
    return {**ts, "x_wrench": est}


def fx_ramp(ts: dict[str, np.ndarray]) -> mx.Ramp:
    return next(r for r in mx.find_ramps(ts["t"], ts["wrench_true"]) if r.component == "Fx")


def test_windows_end_at_the_next_ramp_of_any_component() -> None:
    ts = two_ramps()
    ramps = mx.find_ramps(ts["t"], ts["wrench_true"])
    assert [(r.component, round(r.t_end, 9), round(r.t_window, 9)) for r in ramps] == [
        ("Fx", 2.0, 6.0), ("Fy", 7.0, 10.0)]
    _, per_ramp = mx.convergence_times(with_fx_error(ts, np.zeros(ts["t"].size)), "x")
    assert [r["window_end_s"] for r in per_ramp] == pytest.approx([6.0, 10.0])


def test_error_after_the_window_does_not_count() -> None:
    """Fx's error is 1 N (outside) until 2.5 s, zero until 6 s, then 1 N again during and after
    the Fy ramp: the Fx ramp converged at 0.5 s, since its window ended at 6 s."""
    ts = two_ramps()
    t = ts["t"]
    err = np.where((t >= 2.5 - 1e-9) & (t <= 6.0 + 1e-9), 0.0, 1.0)
    ramp = fx_ramp(ts)
    assert mx.convergence_time(t, err, ramp) == pytest.approx(0.5)
    # Judged until the end of the run instead, it would never have converged.
    longer = mx.Ramp(ramp.component, ramp.t_start, ramp.t_end, ramp.height, float(t[-1]))
    assert mx.convergence_time(t, err, longer) == float("inf")


def test_entering_at_the_last_sample_of_the_window_is_not_converged() -> None:
    """Outside the band until 6.0 s, inside at 6.0 s only: the window's last sample."""
    ts = two_ramps()
    t = ts["t"]
    err = np.where(t < 6.0 - 1e-9, 1.0, 0.0)
    assert mx.convergence_time(t, err, fx_ramp(ts)) == float("inf")
    assert mx.convergence_time(t, err, fx_ramp(ts), dwell_s=0.0) == pytest.approx(4.0)  # the old rule's answer
    _, per_ramp = mx.convergence_times(with_fx_error(ts, err), "x")
    assert per_ramp[0]["t_c_raw"] == float("inf") and per_ramp[0]["t_c"] == float("inf")


@pytest.mark.parametrize(("enter_s", "expected"), [(5.8, 3.8), (5.81, float("inf")), (5.5, 3.5)])
def test_the_dwell_must_fit_in_the_window(enter_s: float, expected: float) -> None:
    """Inside from ``enter_s`` to the window's end at 6.0 s: 0.2 s of dwell counts (t_c =
    enter_s - 2 s), 0.19 s does not."""
    ts = two_ramps()
    t = ts["t"]
    err = np.where(t < enter_s - 1e-9, 1.0, 0.0)
    tc = mx.convergence_time(t, err, fx_ramp(ts))
    assert tc == (pytest.approx(expected) if np.isfinite(expected) else expected)
    assert mx.CONVERGENCE_DWELL_S == 0.2  # the cases above are computed for this dwell


def test_a_visit_shorter_than_the_dwell_then_leaving_does_not_count() -> None:
    """Inside 3.0-3.5 s, outside 3.5-4.0 s, inside from 4.0 s on: t_c = 4.0 - 2.0 = 2.0 s; the
    visit at 3.0 s does not count because the error left again."""
    ts = two_ramps()
    t = ts["t"]
    err = np.ones(t.size)
    err[(t >= 3.0 - 1e-9) & (t < 3.5 - 1e-9)] = 0.0
    err[t >= 4.0 - 1e-9] = 0.0
    assert mx.convergence_time(t, err, fx_ramp(ts)) == pytest.approx(2.0)


def test_a_non_finite_error_is_outside_the_band() -> None:
    ts = two_ramps()
    t = ts["t"]
    err = np.zeros(t.size)
    err[t >= 5.0 - 1e-9] = np.nan
    assert mx.convergence_time(t, err, fx_ramp(ts)) == float("inf")


def test_trailing_mean_against_a_loop_and_is_causal() -> None:
    t = np.arange(50) * T
    err = np.random.default_rng(0).normal(size=t.size)
    n = round(mx.CONVERGENCE_SMOOTHING_S / T)
    assert n == 10
    loop = np.array([np.mean(err[max(0, k - n + 1): k + 1]) for k in range(t.size)])
    got = mx.trailing_mean(err, t, mx.CONVERGENCE_SMOOTHING_S)
    np.testing.assert_allclose(got, loop, rtol=0, atol=1e-14)
    changed = err.copy()
    changed[30:] += 100.0  # the future does not reach the past
    np.testing.assert_array_equal(mx.trailing_mean(changed, t, mx.CONVERGENCE_SMOOTHING_S)[:30], got[:30])


def test_the_trailing_filter_delays_a_step_by_n_minus_2_samples() -> None:
    """A raw error of 1.5 N that drops to zero at 3.0 s (sample 300): the raw t_c is 1.0 s. The
    10-sample trailing mean at sample k >= 300 holds 309 - k samples of 1.5 N: 0.15 N (inside the
    0.2 N band) first at k = 308, so the filtered t_c is 1.08 s; a centred filter would have
    entered earlier than the raw error does."""
    ts = two_ramps()
    t = ts["t"]
    err = np.where(t < 3.0 - 1e-9, 1.5, 0.0)
    _, per_ramp = mx.convergence_times(with_fx_error(ts, err), "x")
    fx = per_ramp[0]
    assert fx["t_c_raw"] == pytest.approx(1.0)
    assert fx["t_c"] == pytest.approx(1.08)


def test_metrics_entry_holds_both_summaries() -> None:
    ts = two_ramps()
    t = ts["t"]
    err = np.where(t < 3.0 - 1e-9, 1.5, 0.0)
    m = mx.convergence_metrics(with_fx_error(ts, err), "x")
    assert set(m) == {"t_c", "t_c_raw", "t_c_ramps"}
    assert m["t_c_raw"]["Fx"] == pytest.approx(1.0) and m["t_c"]["Fx"] == pytest.approx(1.08)
    assert m["t_c_raw"]["Fy"] == 0.0 and m["t_c"]["Fy"] == 0.0
    assert m["t_c"]["mean"] == pytest.approx(0.54) and m["t_c_raw"]["mean"] == pytest.approx(0.5)
    assert set(m["t_c_ramps"][0]) == {"component", "t_end", "height", "window_end_s", "t_c", "t_c_raw"}


def test_convergence_table_shows_filtered_and_raw() -> None:
    ts = two_ramps()
    err = np.where(ts["t"] < 3.0 - 1e-9, 1.5, 0.0)
    md = convergence_markdown({"x": {**mx.convergence_metrics(with_fx_error(ts, err), "x"),
                                     "update_us_median": 20.0}})
    header, _, row = md.strip().splitlines()
    assert "t_c Fx (s), filtered / raw" in header
    # Fx: 1.08 s filtered, 1.0 s raw (neither below 1 s); Fy: 0 s both.
    assert row == "| x | 1.08 / 1 | 0 / 0 | 0.54 / 0.5 | 1 / 1 of 2 | 20 |"
