"""``qukf replay`` fusing the logged IMU (accelerometer and gyro) at its own rate, with bias
states: a simulation with the in-loop IMU exported as a CSV and replayed (the round trip),
``--sensors``, the per-estimator sensor lists, and the PX4 SITL ULog.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, SHARED_DATA, simulate_to_csv
from qukf.cli import main
from qukf.logs import FlightLog, LogError, read_log
from qukf.logs.core import make_stream
from qukf.models.params import EstimatorConfig
from qukf.replay.fused import REPLAY_SENSORS, estimator_sensors, parse_sensors, replay_sensors
from qukf.replay.outputs import summary, timeseries
from qukf.replay.run import replay
from qukf.replay.tuning import base_values, scaled_config
from qukf.sensors import UNITS
from qukf.sensors.imu import IMU_RATE_HZ
from qukf.sim.loop import load_npz
from qukf.vehicles import preset

EXAMPLE = REPO / "examples" / "flight-example.csv"
ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
TRANSPORT = preset("transport")
IMU_RUN = 'duration_s = 8.0\nseed = 3\n[sensors]\nset = "paper+imu"\n'
POSE = ("attitude", "position", "rate")
ALL = (*POSE, "accelerometer", "gyro")
# The IMU round trip's criterion, on the force over the run at the simulation's instants: the
# RMS of (replay - in-loop) within this share of the RMS of the true force, and each axis's
# RMSE against the truth within this share of the in-loop estimate's.
IMU_ROUND_TRIP_RTOL = 0.02
# The IMU instants of the export: (l + 1) / rate on the nanosecond clock.
NS = 1e9


@pytest.fixture(scope="module")
def imu_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated run with the IMU fused in the loop, exported as a CSV (the folder)."""
    folder = tmp_path_factory.mktemp("imu-run")
    simulate_to_csv(folder, IMU_RUN)
    return folder


def _replay_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["replay", *args, "--no-progress"])
    out, err = capsys.readouterr()
    return code, out, err


def _with_stream(log: FlightLog, name: str, t: np.ndarray, values: np.ndarray) -> FlightLog:
    streams = dict(log.streams)
    streams[name] = make_stream(name, t, values, np.ones(t.size, dtype=bool), "modified")
    return dataclasses.replace(log, streams=streams)


def test_the_export_writes_the_imu_at_its_rate(imu_run: Path) -> None:
    sim = load_npz(imu_run / "sim" / "timeseries.npz")
    assert sim.imu is not None
    log = read_log(imu_run / "run.csv")
    keep = np.round(sim.imu.t * NS) <= np.round(sim.t[-1] * NS)  # the IMU's samples within the run
    for name in ("accelerometer", "gyro"):
        t, v = log[name].valid_samples()
        np.testing.assert_array_equal(v, sim.imu.y[keep][:, sim.imu.columns(name)])  # every number, exactly
        np.testing.assert_array_equal(np.round(t * NS), np.round(sim.imu.t[keep] * NS))
        assert np.median(np.diff(t)) == pytest.approx(1.0 / IMU_RATE_HZ)
    # the pose and the input stay at the step's rate, on the step's instants
    t_att, _ = log["attitude"].valid_samples()
    np.testing.assert_array_equal(t_att, sim.t)
    np.testing.assert_array_equal(log["thrust_torque"].valid_samples()[1], sim.u_measured[:, 2:6])


def test_the_imu_replayed_from_the_csv_gives_the_in_loop_estimates_again(
        imu_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    # the simulation's own tuning: its configuration, the declared values for the rest
    code, text, err = _replay_cli([str(imu_run / "run.csv"), "--config", str(imu_run / "run.toml"),
                                   "--defaults", "simulation", "--out", str(out),
                                   "--estimators", "qukf-coupled,ekf-paper"], capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    assert info["estimators"]["qukf-coupled"]["sensors"] == list(ALL)
    assert info["estimators"]["ekf-paper"]["sensors"] == [*POSE, "gyro"]  # the paper model has no F_h
    sim = np.load(imu_run / "sim" / "timeseries.npz")
    rep = np.load(out / "timeseries.npz")
    t_sim, t_rep = np.round(sim["t"] * NS), np.round(rep["t"] * NS)
    at = np.searchsorted(t_rep, t_sim)
    np.testing.assert_array_equal(t_rep[at], t_sim)  # every step of the run is an update of the replay
    f_true = sim["wrench_true"][:, :3]
    rms_true = np.sqrt(np.mean(np.sum(f_true**2, axis=1)))
    assert rms_true > 0.5  # the run holds a push to be estimated
    for name in ("qukf_coupled", "ekf_paper"):
        f_sim, f_rep = sim[f"{name}_wrench"][:, :3], rep[f"{name}_wrench"][at, :3]
        diff = np.sqrt(np.mean(np.sum((f_rep - f_sim) ** 2, axis=1)))
        assert diff <= IMU_ROUND_TRIP_RTOL * rms_true, name
        rmse_sim = np.sqrt(np.mean((f_sim - f_true) ** 2, axis=0))
        rmse_rep = np.sqrt(np.mean((f_rep - f_true) ** 2, axis=0))
        np.testing.assert_allclose(rmse_rep, rmse_sim, rtol=IMU_ROUND_TRIP_RTOL, err_msg=name)
    # everything downstream follows the sensors: the self-check, the arrays, the report
    for est, names in (("qukf-coupled", ALL), ("ekf-paper", (*POSE, "gyro"))):
        assert set(info["estimators"][est]["consistency"]) == set(names)
        k = est.replace("-", "_")
        assert tuple(rep[f"{k}_sensor_names"].tolist()) == names
        assert rep[f"{k}_nis"].shape[1] == len(names)
        stop = rep[f"{k}_sensor_residual_stop"]
        assert rep[f"{k}_innovation"].shape[1] == int(stop[-1]) == sum(UNITS[n].m for n in names)
    assert set(info["coverage"]) >= {"accelerometer", "gyro"}
    assert "qukf-coupled (attitude+position+rate+accelerometer+gyro)" in text
    assert (out / "replay_innovations.png").stat().st_size > 0


def test_sensors_chooses_what_is_fused(imu_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pose"
    code, _, err = _replay_cli([str(imu_run / "run.csv"), "--out", str(out), "--no-figures", "--sensors",
                                "attitude,position,rate"], capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    assert info["estimators"]["qukf-coupled"]["sensors"] == list(POSE)
    assert set(info["estimators"]["qukf-coupled"]["consistency"]) == set(POSE)
    assert not {"accelerometer", "gyro"} & set(info["coverage"])
    # the pose alone: one update per step (the IMU's rows are no sample of the pose: not dropped)
    assert info["updates"] == 8.0 / 0.01 - 1 and info["dropped_samples"] == 0
    ts = np.load(out / "timeseries.npz")
    assert tuple(ts["sensor_names"].tolist()) == POSE


def test_the_default_is_every_sensor_the_log_has(imu_run: Path) -> None:
    assert replay_sensors(read_log(imu_run / "run.csv")) == ALL
    assert replay_sensors(read_log(EXAMPLE)) == POSE  # no IMU columns
    log = read_log(EXAMPLE)
    assert replay_sensors(log, ["rate", "attitude"]) == ("attitude", "rate")  # in the replay's order
    r = replay(log, TRANSPORT, ["qukf-coupled"], progress=False)
    assert r.sensors == POSE and r.histories["qukf-coupled"].sensor_names == POSE


@pytest.mark.parametrize(("value", "message"), [
    ("attitude,compass", "--sensors: unknown sensor 'compass' (choose from: " + ", ".join(REPLAY_SENSORS) + ")"),
    (" , ", "--sensors: give at least one sensor"),
    ("gyro,rate,gyro", "--sensors: a sensor is named twice in gyro,rate,gyro"),
])
def test_a_bad_sensor_list_is_one_line(value: str, message: str, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(LogError, match=r"^--sensors: "):
        parse_sensors(value)
    code, _, err = _replay_cli([str(EXAMPLE), "--out", str(tmp_path / "o"), "--sensors", value], capsys)
    assert code == 2 and err.startswith(f"qukf: error: {message}") and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_a_sensor_the_log_lacks_names_it_and_the_logs_streams(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _replay_cli([str(EXAMPLE), "--out", str(tmp_path / "o"), "--sensors", "attitude,gyro"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "--sensors: the log has no gyro stream (its sensor streams: attitude, position, rate;" in err
    assert "thrust_torque" in err and "flight-example.csv" in err


def test_an_estimator_that_can_fuse_none_of_the_sensors_is_refused() -> None:
    assert estimator_sensors("qukf-paper", ALL) == (*POSE, "gyro")
    with pytest.raises(LogError, match="the qukf-paper estimator can fuse none of accelerometer"):
        estimator_sensors("qukf-paper", ["accelerometer"])


def test_imu_samples_at_their_own_instants_keep_every_estimator_on_the_same_updates(imu_run: Path) -> None:
    """The accelerometer 0.5 ms after the gyro: its samples are events of their own, which the
    paper model (no accelerometer) takes as predictions, so that its history has the rows of
    the coupled one's, its NIS NaN there."""
    log = read_log(imu_run / "run.csv")
    log = _with_stream(log, "accelerometer", *(lambda t, v: (t + 0.0005, v))(*log["accelerometer"].valid_samples()))
    log = _with_stream(log, "gyro", *log["gyro"].valid_samples())
    r = replay(log, TRANSPORT, ["qukf-coupled", "qukf-paper"], progress=False)
    hc, hp = r.histories["qukf-coupled"], r.histories["qukf-paper"]
    np.testing.assert_array_equal(hc.t, hp.t)
    acc_only = np.isfinite(hc.nis[:, hc.sensor_names.index("accelerometer")]) & np.all(
        np.isnan(np.delete(hc.nis, hc.sensor_names.index("accelerometer"), axis=1)), axis=1)
    assert acc_only.sum() > 0.9 * log["accelerometer"].n
    assert np.all(np.isnan(hp.nis[acc_only]))
    assert np.all(np.isfinite(hp.nis[~acc_only][1:]).any(axis=1))  # every other row an update of the paper model
    info = summary(r)
    assert info["estimators"]["qukf-paper"]["sensors"] == [*POSE, "gyro"]
    ts = timeseries(r)
    assert tuple(ts["qukf_paper_sensor_names"].tolist()) == (*POSE, "gyro")


def test_tune_auto_fits_a_scale_on_each_imu_sensors_r() -> None:
    cfg = EstimatorConfig()
    base = base_values("qukf-coupled", cfg, ALL)
    assert list(base) == ["F_h.q", "M_h.q", *(f"sensors.{n}.variance" for n in ALL)]
    assert base["sensors.accelerometer.variance"].value == UNITS["accelerometer"].variance
    assert base["sensors.gyro.variance"].source == "default"
    scales = [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    out = scaled_config("qukf-coupled", cfg, base, scales)
    assert out.sensors["accelerometer"].variance == tuple(7.0 * v for v in UNITS["accelerometer"].variance)
    assert out.sensors["gyro"].variance == tuple(8.0 * v for v in UNITS["gyro"].variance)
    paper = base_values("qukf-paper", cfg, ALL)
    assert "sensors.accelerometer.variance" not in paper and "sensors.gyro.variance" in paper


def test_the_imu_noise_is_the_configurations(imu_run: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "noise.toml"
    cfg.write_text("[estimator.sensors.accelerometer]\nvariance = [0.5, 0.5, 0.5]\n")
    out = tmp_path / "rep"
    code, _, err = _replay_cli([str(imu_run / "run.csv"), "--config", str(cfg), "--out", str(out), "--no-figures"],
                               capsys)
    assert code == 0, err
    tuning = json.loads((out / "replay.json").read_text())["estimators"]["qukf-coupled"]["tuning"]
    assert tuning["sensors.accelerometer.variance"] == {"value": [0.5, 0.5, 0.5], "unit": "(m/s^2)^2",
                                                        "source": "config"}
    assert tuning["sensors.gyro.variance"]["source"] == "log"  # what the configuration leaves out
    ts = np.load(out / "timeseries.npz")
    g = ts["qukf_coupled_sensor_names"].tolist().index("accelerometer")
    a = int(ts["qukf_coupled_sensor_residual_start"][g])
    var = ts["qukf_coupled_innovation_var"][:, a]
    assert np.all(var[np.isfinite(var)] > 0.5)  # S = H P H^T + R with this R


def test_the_mcap_export_has_a_nis_channel_per_fused_sensor(imu_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("mcap", reason="the bags extra (mcap) is not installed")
    pytest.importorskip("rosbags", reason="the bags extra (rosbags) is not installed")
    from mcap.reader import make_reader

    from qukf.replay.mcap_export import export_mcap

    r = replay(read_log(imu_run / "run.csv"), TRANSPORT, ["qukf-coupled", "ekf-paper"], progress=False)
    path = export_mcap(r, tmp_path / "r.mcap", progress=False)
    with path.open("rb") as f:
        summary_ = make_reader(f).get_summary()
    assert summary_ is not None
    topics = {c.topic for c in summary_.channels.values()}
    nis = {t for t in topics if "/nis/" in t}
    assert {t.rsplit("/", 1)[1] for t in nis if "qukf_coupled" in t or "qukf-coupled" in t} == set(ALL)
    assert {t.rsplit("/", 1)[1] for t in nis if "ekf_paper" in t or "ekf-paper" in t} == {*POSE, "gyro"}


@pytest.mark.skipif(not ULG.exists(), reason="the shared flight logs (../shared/data/px4-sitl) are not here")
def test_the_px4_ulog_fuses_its_imu_by_default(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pyulog", reason="the ulog extra is not installed")
    out = tmp_path / "px4"
    code, _, err = _replay_cli([str(ULG), "--vehicle", "jmavsim-quad", "--out", str(out), "--no-figures",
                                "--window", "20:26", "--config", str(REPO / "examples" / "replay-real-flights.toml")],
                               capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    e = info["estimators"]["qukf-coupled"]
    assert e["sensors"] == list(ALL) and set(e["consistency"]) == set(ALL)
    assert set(info["coverage"]) >= {"accelerometer", "gyro"}
    # every gyro sample of the window is an update (sensor_combined, 250 Hz)
    t_gyro, _ = read_log(ULG)["gyro"].valid_samples()
    assert e["consistency"]["gyro"]["samples"] == np.count_nonzero((t_gyro >= 20.0) & (t_gyro <= 26.0))
