"""Calibration of a logged flight's input (qukf.replay.calibration): the least-squares fit
recovers known parameters from a synthetic flight built from the rigid-body equations, what the
window cannot identify is not fitted, a calibrated replay sees no external wrench where the fit
holds, the file round-trips, and the rule of ``--calibrate auto`` picks the first hover.

The synthetic flights are exact: position, attitude and rate are analytic functions of time,
the logged input is what the rigid body needs (eqs. of the module docstring) with the
calibration's inverse applied, so the only errors are the fit's own (differentiation, grid).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import analytic_motion
from qukf import quaternion as qt
from qukf.logs import FlightLog, LogError
from qukf.logs.core import make_stream
from qukf.replay.calibration import (
    AUTO_SETTLE_S,
    DRAG_MIN_SPEED_STD_M_S,
    Calibration,
    auto_window,
    fit_calibration,
    load_calibration,
    write_calibration,
)
from qukf.replay.outputs import summary
from qukf.replay.run import replay
from qukf.vehicles import preset

G = 9.81
RATE_HZ = 100.0
# What the fit must recover on an exact synthetic flight: the Savitzky-Golay derivatives of
# sinusoids of about 1 rad/s over 0.5 s windows are exact to a few 1e-4 of the signal, the
# attitude's linear interpolation between 10 ms samples to 1e-6 rad.
SCALE_TOL = 2e-3
DRAG_TOL = 0.03  # N s/m
FORCE_TOL = 0.03  # N
TORQUE_TOL = 2e-3  # N m
# A calibrated replay of the exact flight: the external wrench estimate's mean over the window
# (the estimator's own errors: the input held over each 10 ms step while the truth varies).
REPLAY_FORCE_TOL = 0.05  # N
REPLAY_TORQUE_TOL = 0.005  # N m

X8 = preset("acsl-x8")
TRUE = {"s": 0.7, "d": (0.6, 0.9, 0.4), "f": (0.3, -0.2, 0.0), "t": (0.02, -0.01, 0.005)}


def rate_from_quaternions(q_fn, t: np.ndarray, h: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Body rate omega_b (N, 3) of the attitude q_fn(t) (N, 4), and its derivative: omega_b is
    the vector part of 2 q* dq/dt (central differences of the analytic attitude)."""
    def omega(tt: np.ndarray) -> np.ndarray:
        dq = (q_fn(tt + h) - q_fn(tt - h)) / (2 * h)
        return 2.0 * qt.multiply(qt.conjugate(q_fn(tt)), dq)[:, 1:]

    return omega(t), (omega(t + 1e-3) - omega(t - 1e-3)) / 2e-3


def flight_log(t: np.ndarray, q: np.ndarray, r: np.ndarray, w: np.ndarray, thrust_torque: np.ndarray | None = None,
               path: str = "synthetic") -> FlightLog:
    """A FlightLog of attitude, position and rate (and optionally the thrust_torque input)."""
    fresh = np.ones(t.shape, dtype=bool)
    streams = {n: make_stream(n, t, v, fresh, "synthetic") for n, v in (("attitude", q), ("position", r),
                                                                         ("rate", w))}
    if thrust_torque is not None:
        streams["thrust_torque"] = make_stream("thrust_torque", t, thrust_torque, fresh, "synthetic")
    return FlightLog(path=path, format="csv", streams=streams)


def moving_flight(duration_s: float = 20.0, amplitude: float = 1.0) -> tuple[FlightLog, np.ndarray, np.ndarray]:
    """A flight with a generic body force (x and y components allowed), the logged input built
    from TRUE: returns (log, u_t, u (N, 6) logged [F_b, M_b])."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    a_ = amplitude

    def r_fn(tt: np.ndarray) -> np.ndarray:
        return np.stack([1.5 * a_ * np.sin(0.8 * tt), 1.0 * a_ * np.sin(1.1 * tt + 0.3),
                         1.0 + 0.8 * a_ * np.sin(1.3 * tt)], axis=1)

    def q_fn(tt: np.ndarray) -> np.ndarray:
        return qt.from_rotvec(np.stack([0.1 * np.sin(0.7 * tt), 0.08 * np.sin(0.9 * tt + 1.0),
                                        0.5 * np.sin(0.3 * tt)], axis=1))

    r, v, a, q, R = analytic_motion(r_fn, q_fn, t)
    w, w_dot = rate_from_quaternions(q_fn, t)
    m, J = X8.mass_kg, X8.inertia
    s, d, f, tb = TRUE["s"], np.array(TRUE["d"]), np.array(TRUE["f"]), np.array(TRUE["t"])
    v_b = np.einsum("nji,nj->ni", R, v)
    F_true = np.einsum("nji,nj->ni", R, m * (a + [0.0, 0.0, G])) + d * v_b
    M_true = w_dot @ J.T + np.cross(w, w @ J.T)
    u = np.concatenate([(F_true - f) / s, (M_true - tb) / s], axis=1)
    return flight_log(t, q, r, w), t, u


def test_the_fit_recovers_the_thrust_scale_drag_and_offsets() -> None:
    log, u_t, u = moving_flight()
    cal = fit_calibration(log, u_t, u, X8, (2.0, 18.0), G)
    assert cal.thrust_scale == pytest.approx(TRUE["s"], abs=SCALE_TOL)
    np.testing.assert_allclose(cal.drag_n_per_m_s, TRUE["d"], atol=DRAG_TOL)
    np.testing.assert_allclose(cal.force_offset_n, TRUE["f"], atol=FORCE_TOL)
    np.testing.assert_allclose(cal.torque_offset_nm, TRUE["t"], atol=TORQUE_TOL)
    assert cal.fitted["drag_n_per_m_s"] == [True, True, True]
    assert cal.fitted["force_offset_n"] == [True, True, False]
    # the fit explains the motion: its residual is far below the uncalibrated one
    assert max(cal.residual_rms_after["force_n"]) < 0.05 * min(cal.residual_rms_before["force_n"][2], 1e9)
    assert cal.window_s == (2.0, 18.0) and cal.points == 1601


def test_without_varying_speed_no_drag_is_fitted_and_the_offset_along_z_never_is() -> None:
    log, u_t, u = moving_flight(amplitude=0.1)  # body speeds of about 0.1 m/s: a near hover
    cal = fit_calibration(log, u_t, u, X8, (2.0, 18.0), G)
    std = cal.residual_rms_after["body_speed_std_m_s"]
    assert max(std) < DRAG_MIN_SPEED_STD_M_S
    assert cal.fitted["drag_n_per_m_s"] == [False, False, False]
    assert cal.drag_n_per_m_s == tuple(X8.drag_n_per_m_s)  # the vehicle's (zero)
    assert cal.force_offset_n[2] == 0.0 and cal.fitted["force_offset_n"][2] is False
    assert cal.standard_error["drag_n_per_m_s"] == [None, None, None]
    # no_drag keeps the vehicle's drag on a moving flight too
    log, u_t, u = moving_flight()
    cal = fit_calibration(log, u_t, u, X8, (2.0, 18.0), G, fit_drag=False)
    assert cal.fitted["drag_n_per_m_s"] == [False, False, False] and cal.drag_n_per_m_s == (0.0, 0.0, 0.0)


def test_a_window_with_too_few_samples_is_refused() -> None:
    log, u_t, u = moving_flight()
    with pytest.raises(LogError, match="usable samples"):
        fit_calibration(log, u_t, u, X8, (5.0, 5.5), G)
    with pytest.raises(LogError, match="T0 < T1"):
        fit_calibration(log, u_t, u, X8, (5.0, 4.0), G)


def thrust_only_flight(s: float, tb: tuple[float, float, float], duration_s: float = 20.0) -> FlightLog:
    """A flight a flat multirotor can fly (thrust along body z only): the attitude follows the
    needed force; no drag, no force offset; the logged thrust and torques with the scale ``s``
    and the torque offset ``tb`` undone."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)

    def r_fn(tt: np.ndarray) -> np.ndarray:
        return np.stack([1.2 * np.sin(0.6 * tt), 0.8 * np.sin(0.9 * tt + 0.3), 1.0 + 0.3 * np.sin(1.1 * tt)], axis=1)

    def q_fn(tt: np.ndarray) -> np.ndarray:
        h = 1e-4
        a = (r_fn(tt + h) - 2 * r_fn(tt) + r_fn(tt - h)) / h**2
        z = a + [0.0, 0.0, G]
        z /= np.linalg.norm(z, axis=1, keepdims=True)
        psi = 0.3 * np.sin(0.5 * tt)
        xc = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
        y = np.cross(z, xc)
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        x = np.cross(y, z)
        return qt.from_matrix(np.stack([x, y, z], axis=2))

    h = 1e-4
    r = r_fn(t)
    a = (r_fn(t + h) - 2 * r + r_fn(t - h)) / h**2
    q = q_fn(t)
    w, w_dot = rate_from_quaternions(q_fn, t)
    m, J = X8.mass_kg, X8.inertia
    thrust = m * np.linalg.norm(a + [0.0, 0.0, G], axis=1)
    M_true = w_dot @ J.T + np.cross(w, w @ J.T)
    tt4 = np.concatenate([(thrust / s)[:, None], (M_true - np.array(tb)) / s], axis=1)
    return flight_log(t, q, r, w, thrust_torque=tt4)


def test_a_calibrated_replay_sees_no_external_wrench_where_the_fit_holds() -> None:
    s, tb = 0.7, (0.02, -0.015, 0.004)
    log = thrust_only_flight(s, tb)
    res = replay(log, X8, ["qukf-coupled"], calibrate=(2.0, 18.0), windows=[(3.0, 18.0)], progress=False)
    cal = res.calibration
    assert cal is not None and cal.thrust_scale == pytest.approx(s, abs=SCALE_TOL)
    np.testing.assert_allclose(cal.torque_offset_nm, tb, atol=TORQUE_TOL)
    w = summary(res)["estimators"]["qukf-coupled"]["windows"][0]
    np.testing.assert_allclose(w["force_mean_n"], 0.0, atol=REPLAY_FORCE_TOL)
    np.testing.assert_allclose(w["torque_mean_nm"], 0.0, atol=REPLAY_TORQUE_TOL)
    # Without the calibration the thrust the log claims beyond the truth, (1/s - 1) of it, comes
    # out as a downward external force; the torque the log misses, M_true - M_log =
    # (s - 1) M_log + t_b, as an external torque.
    raw = replay(log, X8, ["qukf-coupled"], windows=[(3.0, 18.0)], progress=False)
    w_raw = summary(raw)["estimators"]["qukf-coupled"]["windows"][0]
    tt = log["thrust_torque"]
    sel = (tt.t >= 3.0) & (tt.t < 18.0)
    R = qt.to_matrix(log["attitude"].values[sel])
    expected_fz = -np.mean((1.0 / s - 1.0) * s * tt.values[sel, 0] * R[:, 2, 2])
    assert w_raw["force_mean_n"][2] == pytest.approx(expected_fz, abs=0.1)
    assert expected_fz < -7.0
    expected_m = np.mean((s - 1.0) * tt.values[sel, 1:] + np.array(tb), axis=0)
    np.testing.assert_allclose(w_raw["torque_mean_nm"], expected_m, atol=REPLAY_TORQUE_TOL)


def test_a_calibration_file_round_trips_and_bad_ones_are_named(tmp_path: Path) -> None:
    log, u_t, u = moving_flight()
    cal = fit_calibration(log, u_t, u, X8, (2.0, 18.0), G)
    p = tmp_path / "calibration.json"
    write_calibration(cal, p)
    back = load_calibration(p)
    for name in ("thrust_scale", "drag_n_per_m_s", "force_offset_n", "torque_offset_nm", "window_s", "vehicle",
                 "rule", "points"):
        assert getattr(back, name) == getattr(cal, name), name
    data = json.loads(p.read_text())
    del data["force_offset_n"]
    p.write_text(json.dumps(data))
    with pytest.raises(LogError, match="missing field 'force_offset_n'"):
        load_calibration(p)
    p.write_text("{not json")
    with pytest.raises(LogError, match="not JSON"):
        load_calibration(p)
    with pytest.raises(LogError, match="cannot read"):
        load_calibration(tmp_path / "absent.json")
    with pytest.raises(LogError, match="drag_n_per_m_s must be >= 0"):
        Calibration(drag_n_per_m_s=(0.1, -0.2, 0.0))
    with pytest.raises(LogError, match="thrust_scale"):
        Calibration(thrust_scale=0.0)


def test_applying_is_the_scale_then_the_offsets_in_the_body_frame() -> None:
    cal = Calibration(thrust_scale=0.5, force_offset_n=(1.0, 2.0, 0.0), torque_offset_nm=(0.1, 0.2, 0.3))
    np.testing.assert_allclose(cal.apply([0.0, 0.0, 10.0, 1.0, -1.0, 2.0]), [1.0, 2.0, 5.0, 0.6, -0.3, 1.3])


def hover_profile(t: np.ndarray, kind: str) -> np.ndarray:
    """Heights: on the ground (0.05 m) until 3 s, a 2 s raised-cosine climb to 1.5 m, then a
    hover until 10 s and a sideways swing (``"hover"``), or a climb at a steady 0.6 m/s
    from 5 s to 9 s (``"climb"``), or never leaving the ground (``"ground"``)."""
    z = np.full(t.shape, 0.05)
    if kind == "ground":
        return np.stack([np.zeros_like(t), np.zeros_like(t), z], axis=1)
    up = (t >= 3.0) & (t < 5.0)
    z[up] = 0.05 + 1.45 * 0.5 * (1 - np.cos(np.pi * (t[up] - 3.0) / 2.0))
    z[t >= 5.0] = 1.5
    x = np.zeros_like(t)
    if kind == "hover":
        late = t >= 10.0
        x[late] = 1.0 * np.sin(1.5 * (t[late] - 10.0)) ** 2
    else:  # a steady climb from 5 s (whose start is no hover: 0.6 m/s), then a swing
        c = (t >= 5.0) & (t < 9.0)
        z[c] = 1.5 + 0.6 * (t[c] - 5.0)
        z[t >= 9.0] = 1.5 + 2.4
        late = t >= 9.0
        x[late] = 1.0 * np.sin(1.5 * (t[late] - 9.0)) ** 2
    return np.stack([x, np.zeros_like(t), z], axis=1)


def _still_log(kind: str, t0: float = 0.0, idle_until_s: float = 3.0,
               thrust_n: float | None = None) -> tuple[FlightLog, np.ndarray, np.ndarray]:
    """The profile ``kind`` logged from ``t0`` on, with the rotors idle (no thrust) until
    ``idle_until_s`` and at ``thrust_n`` (default the hover's ``m g``) after: the vehicle stands on
    the ground with its rotors off, spins them up at 3 s as it climbs."""
    t = np.arange(t0, 14.0, 1.0 / RATE_HZ)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    log = flight_log(t, q, hover_profile(t, kind), np.zeros((t.size, 3)))
    u = np.tile([0.0, 0.0, X8.mass_kg * G if thrust_n is None else thrust_n, 0.0, 0.0, 0.0], (t.size, 1))
    u[t < idle_until_s, 2] = 0.0
    return log, t, u


WEIGHT_N = X8.mass_kg * G


def test_auto_picks_the_first_hover_after_the_take_off_and_its_settling() -> None:
    log, u_t, u = _still_log("hover")
    (t0, t1), rule = auto_window(log, u_t, u, WEIGHT_N)
    # take-off (0.3 m above the ground) at about 3.6 s, the first second after it skipped; the
    # raised-cosine climb decelerates at 1.8 m/s^2 until it stops at 5 s: the smoothed
    # acceleration falls below 0.5 m/s^2 within the filter's half length (0.25 s) after
    assert 3.6 + AUTO_SETTLE_S <= 5.0 <= t0 <= 5.25
    assert 9.5 <= t1 <= 10.3  # until the swing starts (its acceleration exceeds 0.5 m/s^2 at once)
    assert "hover" in rule and "no hover" not in rule
    assert "ground height 0.050 m" in rule and "take-off at 3.6" in rule


def test_auto_falls_back_to_steady_flight_when_the_flight_never_hovers() -> None:
    log, u_t, u = _still_log("climb")
    (t0, t1), rule = auto_window(log, u_t, u, WEIGHT_N)
    assert 5.0 <= t0 <= 5.5 and 8.5 <= t1 <= 9.1
    assert "no hover" in rule


def test_auto_on_a_log_that_starts_in_the_air() -> None:
    # The hover at 1.5 m logged from 6 s on (never landing): no ground stretch, the log's start
    # is the take-off, and its first second is skipped.
    log, u_t, u = _still_log("hover", t0=6.0)
    (t0, t1), rule = auto_window(log, u_t, u, WEIGHT_N)
    assert 6.0 + AUTO_SETTLE_S <= t0 <= 7.05 and 9.5 <= t1 <= 10.3
    assert "the rotors above idle, at 6.00 s" in rule and "the log starts in the air" in rule


def test_auto_on_a_log_that_takes_off_at_once() -> None:
    # Rotors idle for 0.3 s only (shorter than a ground stretch) before the climb: the log is
    # read as starting in the air; the climb is not steady, the hover after it is.
    log, u_t, u = _still_log("hover", t0=2.7)
    (t0, t1), rule = auto_window(log, u_t, u, WEIGHT_N)
    assert 5.0 <= t0 <= 5.25 and 9.5 <= t1 <= 10.3
    assert "the rotors above idle, at 3.0" in rule  # the rotors spin up at 3 s
    # with 0.6 s idle on the ground the height is known and the take-off is the climb's 0.3 m
    log, u_t, u = _still_log("hover", t0=2.4)
    (t0b, _), rule = auto_window(log, u_t, u, WEIGHT_N)
    assert t0b == t0 and "take-off at 3.6" in rule and "ground height 0.050 m" in rule


def test_auto_needs_a_take_off() -> None:
    log, u_t, u = _still_log("ground", idle_until_s=14.0)
    with pytest.raises(LogError, match="never runs its rotors above idle"):
        auto_window(log, u_t, u, WEIGHT_N)
    # rotors above idle (0.6 of the weight: too little to lift) while it stands still after a
    # ground stretch: it never rises
    log, u_t, u = _still_log("ground", thrust_n=0.6 * WEIGHT_N)
    with pytest.raises(LogError, match=r"never rises 0\.3 m above its ground height"):
        auto_window(log, u_t, u, WEIGHT_N)
    with pytest.raises(LogError, match="weight must be > 0"):
        auto_window(log, u_t, u, 0.0)


def test_auto_names_the_best_candidate_when_none_qualifies() -> None:
    # The hover lasts 1.6 s (5 s to the swing at 6.6 s): too short.
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    p = hover_profile(t + 3.4 * (t >= 6.6), "hover")  # the swing starts at 6.6 s instead of 10 s
    p[:, 2] = hover_profile(t, "hover")[:, 2]
    log = flight_log(t, np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1)), p, np.zeros((t.size, 3)))
    u = np.tile([0.0, 0.0, WEIGHT_N, 0.0, 0.0, 0.0], (t.size, 1))
    u[t < 3.0, 2] = 0.0
    with pytest.raises(LogError, match=r"the best candidate, 5\.\d\d-6\.\d\d s, lasts 1\.\d\d s; over the") as info:
        auto_window(log, t, u, WEIGHT_N)
    assert "|a| < 0.5 m/s^2 on" in str(info.value) and "--calibrate T0:T1" in str(info.value)
