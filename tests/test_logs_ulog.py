"""PX4 ULog: the SITL flight of ``../shared/data/px4-sitl/`` (rates, frames, parameters, the
rotor geometry and its yaw signs against the jMAVSim truth), PX4 rotor geometry from parameters,
and the errors (pyulog missing, not a ULog, a damaged file)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_DATA, hide_package
from qukf.logs import PYULOG_MISSING, FlightLog, LogError, px4_rotor_geometry, read_log
from qukf.logs.ulog import ULOG_MAGIC
from qukf.quaternion import conjugate, multiply, to_matrix, to_rotvec

ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
EXACT = 1e-12
G = 9.81
# README of the data: the topics' observed rates (Hz)
README_RATES_HZ = {"attitude": 20.0, "position": 10.0, "rate": 50.0, "gyro": 250.0, "accelerometer": 250.0,
                   "motor_command": 10.0}


def _jmavsim_like_parameters() -> dict[str, float]:
    """PX4 parameters of a quadrotor "x" laid out as jMAVSim's (README): rotor 0 front-right,
    1 rear-left, 2 front-left, 3 rear-right (FRD), KM +0.05 for rotors 0 and 1."""
    a = 0.1167
    layout = ((a, a, 0.05), (-a, -a, 0.05), (a, -a, -0.05), (-a, a, -0.05))
    p: dict[str, float] = {"CA_ROTOR_COUNT": 4}
    for i, (px, py, km) in enumerate(layout):
        p.update({f"CA_ROTOR{i}_PX": px, f"CA_ROTOR{i}_PY": py, f"CA_ROTOR{i}_KM": km, f"CA_ROTOR{i}_CT": 4.0})
    return p


def test_px4_geometry_in_our_frame_and_the_yaw_sign_of_km() -> None:
    g = px4_rotor_geometry(_jmavsim_like_parameters())
    a = 0.1167
    np.testing.assert_allclose(g.position_m[0], [a, -a, 0.0], atol=EXACT)  # front-right: y right is -y FLU
    np.testing.assert_allclose(g.axis, np.tile([0.0, 0.0, 1.0], (4, 1)), atol=EXACT)  # default FRD (0, 0, -1)
    np.testing.assert_array_equal(g.spin, [-1.0, -1.0, 1.0, 1.0])
    np.testing.assert_allclose(g.torque_per_thrust_m, 0.05)
    assert g.max_thrust_n is not None and np.all(g.max_thrust_n == 4.0)
    yaw_flu = g.effectiveness()[5]
    # PX4 (ActuatorEffectivenessRotors): moment = CT (p x a) - CT KM a, a = (0, 0, -1) FRD:
    # yaw about +z FRD = +KM per newton; about +z FLU it is -KM.
    np.testing.assert_allclose(yaw_flu, [-0.05, -0.05, 0.05, 0.05], atol=EXACT)
    roll_flu, pitch_flu = g.effectiveness()[3], g.effectiveness()[4]
    # the front-right rotor lifts the right wing and the nose: in FLU (p x e_z = (p_y, -p_x, 0))
    # that is a negative roll torque and a negative pitch torque
    np.testing.assert_allclose(roll_flu[0], -a, atol=EXACT)
    np.testing.assert_allclose(pitch_flu[0], -a, atol=EXACT)


def test_px4_geometry_names_a_missing_parameter() -> None:
    p = _jmavsim_like_parameters()
    del p["CA_ROTOR2_PY"]
    with pytest.raises(LogError, match="missing parameter CA_ROTOR2_PY"):
        px4_rotor_geometry(p)
    with pytest.raises(LogError, match="missing parameter CA_ROTOR_COUNT"):
        px4_rotor_geometry({})


def test_a_missing_pyulog_gives_the_install_hint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "flight.ulg"
    path.write_bytes(ULOG_MAGIC + b"\x01" + bytes(8))
    hide_package(monkeypatch, "pyulog")
    with pytest.raises(LogError) as exc:
        read_log(path)
    assert str(exc.value) == PYULOG_MISSING == "reading ULog needs pyulog: pip install qukf[ulog]"


def test_a_file_that_is_not_a_ulog_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("pyulog", reason="the ulog extra is not installed")
    path = tmp_path / "flight.ulg"
    path.write_text("t_s,q_wb_w\n")
    with pytest.raises(LogError, match="not a ULog"):
        read_log(path, format="ulog")


# --- the SITL flight ---
@pytest.fixture(scope="module")
def log() -> FlightLog:
    pytest.importorskip("pyulog", reason="the ulog extra is not installed")
    if not ULG.exists():
        pytest.skip(f"flight data not found: {ULG} (the shared data folder is absent)")
    return read_log(ULG)


def test_a_damaged_ulog_names_what_is_missing(tmp_path: Path, log: FlightLog) -> None:
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(ULG.read_bytes()[:3000])  # the definitions only, no data
    with pytest.raises(LogError, match="missing topic 'vehicle_attitude'"):
        read_log(cut)
    short = tmp_path / "short.ulg"
    short.write_bytes(ULG.read_bytes()[:200_000])  # cut mid-message: what was written is read
    part = read_log(short)
    assert 0 < part["attitude"].n < log["attitude"].n
    np.testing.assert_array_equal(part["attitude"].values, log["attitude"].values[: part["attitude"].n])


def test_the_streams_run_at_the_readmes_rates(log: FlightLog) -> None:
    assert log.format == "ulog" and log.metadata["ver_hw"] == "PX4_SITL"
    for name, hz in README_RATES_HZ.items():
        assert log[name].rate_hz(valid_only=False) == pytest.approx(hz, rel=0.02), name
        assert log[name].stale_count == 0, name
    t0, t1 = log.span_s
    assert t0 == 0.0 and t1 == pytest.approx(31.0, abs=0.5)  # README: 31 s


def test_the_parameters_are_the_readmes(log: FlightLog) -> None:
    p = log.parameters
    assert p["CA_ROTOR_COUNT"] == 4 and p["MPC_THR_HOVER"] == 0.5 and p["SYS_AUTOSTART"] == 10017
    for i in range(4):
        assert p[f"CA_ROTOR{i}_CT"] == 6.5
        assert abs(p[f"CA_ROTOR{i}_KM"]) == pytest.approx(0.05)
    g = px4_rotor_geometry(p)
    assert g.n_rotors == 4 and np.all(g.max_thrust_n == 6.5)  # type: ignore[operator]
    assert log["motor_command"].width == 4


def test_rotors_0_and_1_give_a_positive_frd_yaw_torque_as_in_jmavsim(log: FlightLog) -> None:
    g = px4_rotor_geometry(log.parameters)
    yaw_frd = -g.effectiveness()[5]  # about +z FRD (down) = -(about +z FLU)
    assert np.all(yaw_frd[[0, 1]] > 0) and np.all(yaw_frd[[2, 3]] < 0)  # README: the jMAVSim truth
    # and the layout: rotor 0 front-right, 1 rear-left, 2 front-left, 3 rear-right (FLU: y left)
    signs = np.sign(g.position_m[:, :2])
    np.testing.assert_array_equal(signs, [[1, -1], [-1, 1], [1, 1], [-1, -1]])


def test_the_commands_reproduce_pxs_own_torque_and_thrust_setpoints_through_the_geometry(log: FlightLog) -> None:
    # PX4 allocates its normalised torque / thrust set-points onto the motors with this geometry;
    # the logged commands must map back onto them, axis by axis, with a positive gain.
    from pyulog import ULog

    u = ULog(str(ULG), ["vehicle_torque_setpoint", "vehicle_thrust_setpoint"])
    tq, th = u.get_dataset("vehicle_torque_setpoint").data, u.get_dataset("vehicle_thrust_setpoint").data
    t_sp = tq["timestamp_sample"].astype(np.int64)
    torque_frd = np.stack([tq[f"xyz[{i}]"] for i in range(3)], axis=1).astype(float)
    thrust_frd = np.stack([th[f"xyz[{i}]"] for i in range(3)], axis=1).astype(float)
    cmd = log["motor_command"]
    t_cmd = np.round(cmd.t * 1e6).astype(np.int64) + int(log.metadata["time_origin_boot_us"])
    k = np.searchsorted(t_sp, t_cmd)
    same = (k < t_sp.size) & (t_sp[np.minimum(k, t_sp.size - 1)] == t_cmd)
    assert np.mean(same) > 0.99
    g = px4_rotor_geometry(log.parameters)
    w = g.wrench(cmd.values[same] * g.max_thrust_n)
    measured = np.concatenate([thrust_frd[k[same]] * [1, -1, -1], torque_frd[k[same]] * [1, -1, -1]], axis=1)
    air = cmd.values[same].sum(axis=1) > 0.5
    for axis in (2, 3, 4, 5):
        x, y = w[air, axis], measured[air, axis]
        assert np.corrcoef(x, y)[0, 1] > 0.999, axis
        assert np.dot(x, y) > 0, axis


def test_at_rest_the_accelerometer_reads_plus_g_along_body_z_up(log: FlightLog) -> None:
    t, acc = log["accelerometer"].valid_samples()
    rest = (t > 2.0) & (t < 15.0)  # README: on the ground until about 17 s
    np.testing.assert_allclose(acc[rest].mean(axis=0), [0.0, 0.0, G], atol=0.3)
    ta, q = log["attitude"].valid_samples()
    assert np.all(to_matrix(q[(ta > 2.0) & (ta < 15.0)])[:, 2, 2] > 0.99)
    t_gyro, gyro = log["gyro"].valid_samples()
    assert np.all(np.abs(gyro[(t_gyro > 2.0) & (t_gyro < 15.0)].mean(axis=0)) < 0.01)


def test_the_climb_goes_up_to_the_readmes_2_1_m(log: FlightLog) -> None:
    t, r = log["position"].valid_samples()
    before = float(np.median(r[(t > 12.0) & (t < 16.0), 2]))
    top = float(np.max(r[:, 2]))
    assert top - before == pytest.approx(2.1, abs=0.3)  # z up: a climb is positive
    tv, v = log["velocity"].valid_samples()
    climbing = (tv > 18.5) & (tv < 20.5)
    assert np.all(v[climbing, 2] > 0.0)


def test_invalid_position_is_nan_and_noted(log: FlightLog) -> None:
    pos = log["position"]
    assert 0 < pos.nan_count < pos.n
    assert np.all(np.isnan(pos.values[pos.t < 5.0, :2]))  # xy not valid until about 9.8 s
    assert any("xy_valid is 0" in n for n in log.notes)
    assert any("heading_reset_counter" in n for n in log.notes)


def test_the_body_rate_integrates_to_the_attitude(log: FlightLog) -> None:
    ta, q = log["attitude"].valid_samples()
    tr, w = log["rate"].valid_samples()
    edges = np.arange(17.5, 21.0, 0.5)  # in the air, before PX4's heading reset at about 21.4 s
    i0, i1 = np.searchsorted(ta, edges[:-1]), np.searchsorted(ta, edges[1:])
    rot_b = to_rotvec(multiply(conjugate(q[i0]), q[i1]))
    integ = np.array([np.trapezoid(w[(tr >= a) & (tr <= b)], tr[(tr >= a) & (tr <= b)], axis=0)
                      for a, b in zip(ta[i0], ta[i1])])
    for k in range(3):
        assert np.corrcoef(rot_b[:, k], integ[:, k])[0, 1] > 0.8, k
        gain = float(np.dot(rot_b[:, k], integ[:, k]) / np.dot(integ[:, k], integ[:, k]))
        assert 0.7 < gain < 1.3 and math.isfinite(gain), (k, gain)
