"""``qukf replay`` on the real flights of ``../shared/data/`` (skipped when they are absent),
with the defaults for real flights (:mod:`qukf.replay.defaults`), as the README's commands. Each
result is checked against a reference computed independently from the log itself (its mean
thrust against m g, its motor commands times the simulator's thrust coefficient) or from the
data's README (jMAVSim's 4.0 N per motor), not against numbers typed in from a run."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHARED_DATA
from qukf.logs import FlightLog, LogError, read_log
from qukf.replay.outputs import summary
from qukf.replay.run import Fitting, replay
from qukf.replay.stream import replay_vehicle
from qukf.replay.tuning import cut_log

X8_DIR = SHARED_DATA / "acsl-x8"
ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
NOMINAL, PAYLOAD = "20240613_115633", "20240729_163817"
CONFIG = None  # the defaults for real flights (qukf.replay.defaults)
G = 9.81
# The nominal flight's parts (s): the stadium-shaped trajectory, its fast second half, and the
# hover after it (README of the data; the heights and speeds are in examples/log_facts.py).
STADIUM, FAST, HOVER = (12.0, 20.0), (16.5, 21.0), (20.5, 26.5)
# jMAVSim's truth (README of the PX4 data): 4.0 N per motor at full command, 0.8 kg.
JMAVSIM_CT_N, JMAVSIM_MASS_KG = 4.0, 0.8
IN_THE_AIR = (20.0, 26.0)  # the PX4 flight: above 0.6 m, after the climb's first second


def _acsl(flight: str) -> FlightLog:
    log_path, mocap = X8_DIR / f"log_{flight}.log", X8_DIR / f"mocap_log_{flight}.log"
    if not (log_path.exists() and mocap.exists()):
        pytest.skip(f"the ACSL X8 logs are not there: {X8_DIR}")
    return read_log(log_path, mocap=mocap)


@pytest.fixture(scope="module")
def nominal() -> FlightLog:
    return _acsl(NOMINAL)


@pytest.fixture(scope="module")
def px4() -> FlightLog:
    if not ULG.exists():
        pytest.skip(f"the PX4 log is not there: {ULG}")
    pytest.importorskip("pyulog", reason="the ulog extra (pyulog) is not installed")
    return read_log(ULG)


def _window(log: FlightLog, vehicle: str | None = None, **kw) -> list[dict]:  # type: ignore[no-untyped-def, type-arg]
    res = replay(log, replay_vehicle(vehicle, log, kw.pop("mass_kg", None)), ["qukf-coupled"], config=CONFIG,
                 progress=False, **kw)
    return summary(res)["estimators"]["qukf-coupled"]["windows"], res  # type: ignore[return-value]


def _mean_u1(log: FlightLog, window: tuple[float, float]) -> float:
    tt = log["thrust_torque"]
    sel = (tt.t >= window[0]) & (tt.t < window[1])
    return float(tt.values[sel, 0].mean())


def test_the_nominal_x8_calibrated_on_its_stadium_is_free_of_force_in_its_hover(nominal: FlightLog) -> None:
    wins, res = _window(nominal, calibrate=STADIUM, windows=[FAST, HOVER])
    cal = res.calibration
    m = res.vehicle.mass_kg
    # the scale the hover's own mean thrust implies (m g / U1), 1 % (0.2 N of 26 N)
    assert cal.thrust_scale == pytest.approx(m * G / _mean_u1(nominal, HOVER), rel=0.01)
    assert cal.fitted["drag_n_per_m_s"][0]  # the stadium's long legs run along body x
    fast, hover = wins
    np.testing.assert_allclose(hover["force_mean_n"], 0.0, atol=0.3)
    # without calibration the hover shows the 40 % thrust excess as a downward force, and the
    # replay says so (the calibrated one does not)
    (raw_hover,), raw = _window(nominal, windows=[HOVER])
    assert raw_hover["force_mean_n"][2] == pytest.approx(m * G - _mean_u1(nominal, HOVER), abs=0.3)
    assert sum("with no calibration" in w for w in summary(raw)["warnings"]) == 1
    assert not any("with no calibration" in w for w in summary(res)["warnings"])
    # the drag term is what keeps the fast leg's force small: without it, drag is read as a push
    # along the legs (body x), twice the mean force along x (the mean, not the RMS: how much of
    # the drag a random walk follows, and so the RMS, depends on the tuning)
    (fast_nodrag, hover_nodrag), _ = _window(nominal, calibrate=STADIUM, windows=[FAST, HOVER],
                                             fitting=Fitting(fit_drag=False))
    assert abs(fast["force_mean_n"][0]) < 0.5 * abs(fast_nodrag["force_mean_n"][0])
    assert np.linalg.norm(hover["force_mean_n"][:2]) < 0.5 * np.linalg.norm(hover_nodrag["force_mean_n"][:2])


def test_the_payload_flight_with_the_nominal_calibration_shows_the_payloads_weight(nominal: FlightLog) -> None:
    _, res = _window(nominal, calibrate=STADIUM, windows=[HOVER])
    payload = _acsl(PAYLOAD)
    hover = (13.88, 16.40)  # its first hover (qukf replay --calibrate auto on it)
    (w,), pres = _window(payload, calibration=res.calibration, windows=[hover])
    s, m = res.calibration.thrust_scale, res.vehicle.mass_kg
    expected = m * G - s * _mean_u1(payload, hover)  # the calibrated thrust beyond the vehicle's weight
    assert w["force_mean_n"][2] == pytest.approx(expected, abs=0.5)
    assert -w["force_mean_n"][2] / G > 1.0  # kg: far more than the nominal vehicle's noise
    assert summary(pres)["calibration"]["window_s"] is None  # the window was another flight's


def test_the_px4_flight_with_the_true_thrust_model_feels_no_force_in_the_air(px4: FlightLog) -> None:
    (w,), _ = _window(px4, "jmavsim-quad", windows=[IN_THE_AIR])
    np.testing.assert_allclose(w["force_mean_n"], 0.0, atol=0.1)


def test_the_px4_flight_with_its_own_thrust_coefficient_needs_and_finds_its_calibration(px4: FlightLog) -> None:
    (raw,), res = _window(px4, "from-log", mass_kg=JMAVSIM_MASS_KG, windows=[IN_THE_AIR])
    ct = px4.parameters["CA_ROTOR0_CT"]
    t, cmd = px4["motor_command"].valid_samples()
    sel = (t >= IN_THE_AIR[0]) & (t < IN_THE_AIR[1])
    expected = JMAVSIM_MASS_KG * G - ct * float(cmd[sel].sum(axis=1).mean())
    assert raw["force_mean_n"][2] == pytest.approx(expected, abs=0.3)
    assert res.vehicle.n_rotors == 4 and np.all(res.vehicle.thrust_max_n == ct)
    (cal_w,), cres = _window(px4, "from-log", mass_kg=JMAVSIM_MASS_KG, calibrate="auto", windows=[IN_THE_AIR])
    assert ct * cres.calibration.thrust_scale == pytest.approx(JMAVSIM_CT_N, rel=0.05)
    np.testing.assert_allclose(cal_w["force_mean_n"], 0.0, atol=0.1)


def test_the_controller_logs_repeated_odometry_is_counted_stale() -> None:
    log_path = X8_DIR / f"log_{NOMINAL}.log"
    if not log_path.exists():
        pytest.skip(f"the ACSL X8 logs are not there: {X8_DIR}")
    log = read_log(log_path)
    _, res = _window(log, windows=[HOVER])
    info = summary(res)
    assert info["samples"] == sum(log[n].n for n in ("attitude", "position", "rate"))
    assert info["stale_samples"] == sum(log[n].stale_count for n in ("attitude", "position", "rate"))
    assert info["stale_samples"] > 1500  # about a fifth of the 100 Hz rows repeat the odometry


def test_auto_calibration_on_real_logs_that_start_in_the_air(nominal: FlightLog) -> None:
    from qukf.replay.calibration import auto_window
    from qukf.replay.kinematics import GRID_HZ
    from qukf.replay.stream import log_input

    vehicle = replay_vehicle("acsl-x8", nominal)
    weight = vehicle.mass_kg * G
    u_in = log_input(nominal, vehicle)
    whole, rule = auto_window(nominal, u_in.t, u_in.u, weight)
    assert "take-off" in rule
    # from 13 s on, the X8 is in the air (1.2 m, on its stadium-shaped path) and never lands
    # in the log: the same hover is found, to a grid step
    cut = cut_log(nominal, 13.0, 27.0)
    u_cut = log_input(cut, vehicle)
    window, rule = auto_window(cut, u_cut.t, u_cut.u, weight)
    assert "the log starts in the air" in rule
    np.testing.assert_allclose(window, (whole[0], min(whole[1], 27.0)), atol=1.5 / GRID_HZ)
    # cut before that hover, nothing qualifies (the stadium's turns accelerate it all along):
    # the message says how often each condition held
    short = cut_log(nominal, 13.0, 20.5)
    u_short = log_input(short, vehicle)
    with pytest.raises(LogError, match=r"no sample meets them all; over the 6\.\d s airborne, \|a\| < 0\.5 m/s\^2 "
                       r"on \d+ %, \|omega\| < 0\.5 rad/s on \d+ %, \|v\| < 1\.0 m/s on \d+ % of the samples"):
        auto_window(short, u_short.t, u_short.u, weight)


def test_the_px4_flights_default_window_is_its_time_in_the_air(px4: FlightLog) -> None:
    # the data's README: on the ground until about 17 s, landed after about 27.5 s
    wins, res = _window(px4, "jmavsim-quad")
    assert len(res.windows) == 1 and 17.0 < res.windows[0][0] < res.windows[0][1] < 27.5
    assert wins[0]["contact_s"] == 0.0
    np.testing.assert_allclose(wins[0]["force_mean_n"], 0.0, atol=0.1)  # no push, no ground: no force
    assert not any("with no calibration" in w for w in summary(res)["warnings"])  # the true thrust model
    # the whole log as a window: the ground's reaction (its weight) is in it, and is warned about
    (whole,), wres = _window(px4, "jmavsim-quad", windows=[(res.stream.t0, 31.0)])
    assert whole["contact_s"] > 10.0 and whole["force_mean_n"][2] > 1.0
    assert any("on the ground or held for" in w for w in summary(wres)["warnings"])
