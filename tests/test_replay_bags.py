"""``qukf replay`` of a ROS 2 bag made, here, from the PX4 ULog of ``../shared/data/px4-sitl/``
(skipped when it is absent): its topics become px4_msgs messages under PX4's default names
(``/fmu/out/<topic>``), float32 kept as float32, and the bag replays to the ULog replay's
estimates."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO, SHARED_DATA
from qukf.cli import main
from qukf.logs import FlightLog, read_log
from qukf.replay.run import replay
from qukf.replay.stream import replay_vehicle
from qukf.runs.run import load_run_config

pytest.importorskip("rosbags", reason="the bags extra (rosbags) is not installed")

from qukf.logs.bag import PX4_TYPES
from test_logs_bag import STORE2, px4_message, write_bag

ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
CONFIG = load_run_config(REPO / "examples" / "replay-real-flights.toml").estimator
# The bag holds the ULog's numbers as they are (float32 as float32, us as us): the replays are
# the same numbers.
AGREE_TOL = 1e-9
# The bag's receive times: PX4's timestamp from the log's start, on a unix clock.
BASE_NS = 1_766_000_000_000_000_000
# PX4 publishes a sample within this long of taking it (its timestamp after its timestamp_sample).
PUBLISH_LAG_US = 100_000
TOPICS = ("vehicle_attitude", "vehicle_local_position", "vehicle_angular_velocity", "sensor_combined",
          "actuator_motors", "vehicle_land_detected")


def ulog_to_bag(ulg: Path, out: Path, kind: str = "mcap") -> Path:
    """PX4's topics of the ULog ``ulg`` (instance 0) as px4_msgs messages in a rosbag2 at ``out``,
    each received at :data:`BASE_NS` plus its ``timestamp`` from the log's start."""
    from pyulog import ULog
    from rosbags.typesys.base import Nodetype

    ulog = ULog(str(ulg), list(TOPICS))
    topics: dict[str, tuple[str, list[tuple[int, Any]]]] = {}
    first_us = ulog.start_timestamp
    for d in ulog.data_list:
        if d.name not in TOPICS or d.multi_id != 0:
            continue
        msgtype = next(t for t, n in PX4_TYPES.items() if n == d.name)
        fields = STORE2.fielddefs[msgtype][1]
        n_msgs = d.data["timestamp"].shape[0]
        columns: dict[str, np.ndarray] = {}
        for name, (node, detail) in fields:
            if node == Nodetype.ARRAY:
                size = detail[1]
                if f"{name}[0]" in d.data:
                    columns[name] = np.stack([d.data[f"{name}[{i}]"] for i in range(size)], axis=1)
            elif name in d.data:
                columns[name] = d.data[name]
        msgs = [(BASE_NS + (int(d.data["timestamp"][k]) - first_us) * 1000,
                 px4_message(STORE2, msgtype, {name: col[k] for name, col in columns.items()}))
                for k in range(n_msgs)]
        topics[f"/fmu/out/{d.name}"] = (msgtype, msgs)
    return write_bag(out, kind, topics)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[FlightLog, FlightLog, Path]:
    if not ULG.exists():
        pytest.skip(f"the PX4 log is not there: {ULG}")
    pytest.importorskip("pyulog", reason="the ulog extra (pyulog) is not installed")
    bag = ulog_to_bag(ULG, tmp_path_factory.mktemp("px4bag") / "flight")
    return read_log(ULG), read_log(bag), bag


def test_the_bag_of_the_ulog_reads_to_the_same_streams(logs: tuple[FlightLog, FlightLog, Path]) -> None:
    ulog, bag, _ = logs
    for name in ("attitude", "position", "velocity", "rate", "gyro", "accelerometer", "motor_command",
                 "land_detected"):
        a, b = ulog[name], bag[name]
        np.testing.assert_array_equal(b.values, a.values, err_msg=name)
        np.testing.assert_array_equal(b.fresh, a.fresh, err_msg=name)
        np.testing.assert_allclose(b.t, a.t, rtol=0.0, atol=1e-12, err_msg=name)
        assert b.columns == a.columns
    # t = 0 is the same instant of PX4's clock; its unix time is the receive time of its message,
    # which PX4 published (timestamp) at or after it sampled it (timestamp_sample)
    origin_us = int(ulog.metadata["time_origin_boot_us"])
    assert int(bag.metadata["time_origin_ns"]) == origin_us * 1000
    assert "PX4's timestamp fields" in bag.time_origin
    assert bag.time_origin_unix_us is not None
    start_us = int(ulog.metadata["start_timestamp_us"])
    assert 0 <= bag.time_origin_unix_us - (BASE_NS // 1000 + origin_us - start_us) < PUBLISH_LAG_US


def test_the_bag_of_the_ulog_replays_to_the_ulog_replays_estimates(logs: tuple[FlightLog, FlightLog, Path]) -> None:
    ulog, bag, _ = logs
    vehicle = replay_vehicle("jmavsim-quad", ulog)
    ra = replay(ulog, vehicle, ["qukf-coupled"], config=CONFIG, progress=False)
    rb = replay(bag, vehicle, ["qukf-coupled"], config=CONFIG, progress=False)
    ha, hb = ra.histories["qukf-coupled"], rb.histories["qukf-coupled"]
    np.testing.assert_array_equal(np.round(hb.t * 1e9), np.round(ha.t * 1e9))
    np.testing.assert_allclose(hb.physical, ha.physical, rtol=0.0, atol=AGREE_TOL)
    np.testing.assert_allclose(hb.wrench, ha.wrench, rtol=0.0, atol=AGREE_TOL)


def test_qukf_replay_of_the_bag_needs_a_vehicle_and_runs_with_one(logs: tuple[FlightLog, FlightLog, Path],
                                                                  tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    _, _, bag = logs
    assert main(["replay", str(bag), "--out", str(tmp_path / "none"), "--no-progress"]) == 2
    assert "a bag log names no vehicle" in capsys.readouterr().err
    code = main(["replay", str(bag), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "rep"), "--no-progress",
                 "--no-figures", "--config", str(REPO / "examples" / "replay-real-flights.toml")])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "rep" / "replay.json").exists()
    mcap = tmp_path / "estimates.mcap"
    assert main(["replay", str(bag), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "rep2"), "--no-progress",
                 "--no-figures", "--export-mcap", str(mcap)]) == 0, capsys.readouterr().err
    assert mcap.read_bytes().startswith(b"\x89MCAP0\r\n")
