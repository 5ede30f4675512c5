"""A ULog without ``sensor_combined``: the IMU from ``vehicle_imu``'s integrals (the same
samples), else from ``sensor_accel`` and ``sensor_gyro``, in our frame (qukf.logs.ulog)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from conftest import SHARED_DATA
from qukf.logs.ulog import TOPICS, PX4Topic, px4_streams

ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
# vehicle_imu's mean over its interval against sensor_combined's sample at the interval's end:
# both are float32 in the log (the quotient's rounding, m/s^2 and rad/s).
FLOAT32_MEAN_ATOL = 1e-5


def _topics(drop: tuple[str, ...]) -> dict[str, PX4Topic]:
    pytest.importorskip("pyulog", reason="the ulog extra is not installed")
    if not ULG.exists():
        pytest.skip(f"flight data not found: {ULG} (the shared data folder is absent)")
    from pyulog import ULog

    ulog = ULog(str(ULG), list(TOPICS))
    return {d.name: PX4Topic(str(ULG), d.name, d.data) for d in ulog.data_list
            if d.multi_id == 0 and d.name not in drop}


def test_vehicle_imu_gives_the_samples_of_sensor_combined() -> None:
    found = _topics(drop=())
    t_sc, raw_sc = px4_streams(str(ULG), found, 4.0, [])
    found.pop("sensor_combined")
    notes: list[str] = []
    t_vi, raw_vi = px4_streams(str(ULG), found, 4.0, notes)
    assert any("from vehicle_imu" in n for n in notes)
    for stream in ("gyro", "accelerometer"):
        assert "vehicle_imu" in raw_vi[stream][2]
        t, v = t_vi[stream], raw_vi[stream][0]
        k = np.searchsorted(t_sc[stream], t)
        ok = (k < t_sc[stream].size) & (t_sc[stream][np.minimum(k, t_sc[stream].size - 1)] == t)
        assert np.count_nonzero(ok) >= 0.9 * t.size  # each logged integral ends at a sample of sensor_combined
        np.testing.assert_allclose(v[ok], raw_sc[stream][0][k[ok]], rtol=0, atol=FLOAT32_MEAN_ATOL)


def test_without_either_the_raw_sensors_are_read() -> None:
    found = _topics(drop=("sensor_combined", "vehicle_imu"))
    notes: list[str] = []
    t_us, raw = px4_streams(str(ULG), found, 4.0, notes)
    for stream, topic in (("accelerometer", "sensor_accel"), ("gyro", "sensor_gyro")):
        tp = found[topic]
        assert np.array_equal(t_us[stream], tp.t_us) and raw[stream][2].startswith(topic)
        np.testing.assert_array_equal(raw[stream][0], tp.fields(["x", "y", "z"]) * [1.0, -1.0, -1.0])
    assert any("from sensor_accel and sensor_gyro (not calibrated)" in n for n in notes)
    found = _topics(drop=("sensor_combined", "vehicle_imu", "sensor_accel", "sensor_gyro"))
    notes = []
    _, raw = px4_streams(str(ULG), found, 4.0, notes)
    assert "gyro" not in raw and any("no accelerometer or gyro stream" in n for n in notes)


def _topic(name: str, t_us: np.ndarray, **fields: Any) -> PX4Topic:
    return PX4Topic("synthetic.ulg", name, {"timestamp_sample": t_us, **fields})


def test_raw_sensors_on_the_boot_clock_are_read_in_our_frame() -> None:
    t = np.arange(100, dtype=np.int64) * 4000 + 1_000_000
    rng = np.random.default_rng(7)
    acc, gyr = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    found = {"vehicle_attitude": _topic("vehicle_attitude", t, **{f"q[{i}]": np.eye(4)[0, i] * np.ones(100)
                                                                  for i in range(4)}),
             "sensor_accel": _topic("sensor_accel", t, x=acc[:, 0], y=acc[:, 1], z=acc[:, 2]),
             "sensor_gyro": _topic("sensor_gyro", t + 1000, x=gyr[:, 0], y=gyr[:, 1], z=gyr[:, 2])}
    notes: list[str] = []
    t_us, raw = px4_streams("synthetic.ulg", found, 4.0, notes)
    flip = np.array([1.0, -1.0, -1.0])  # FRD -> FLU
    np.testing.assert_array_equal(raw["accelerometer"][0], acc * flip)
    np.testing.assert_array_equal(raw["gyro"][0], gyr * flip)
    assert np.array_equal(t_us["gyro"], t + 1000) and "not calibrated" in raw["gyro"][2]
    assert any("from sensor_accel and sensor_gyro" in n for n in notes)
