"""``qukf replay ... --export-mcap FILE``: the MCAP file read back with ``mcap``'s reader and
``rosbags``' CDR decoder, every channel against the replay's :class:`~qukf.replay.run.History`:
the topics and their types, the counts, the stamps (to the nanosecond), the wrench in both frames
(the rotations checked with scipy's, from the odometry's x, y, z, w quaternion), the covariance
and its standard deviations, the odometry and the NIS; the schemas alone decode the messages.
"""

from __future__ import annotations

import dataclasses
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import REPO, SHARED_DATA, simulate_to_csv
from qukf.cli import main
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, read_log
from qukf.replay.mcap_export import export_mcap
from qukf.replay.run import History, Recording, ReplayResult, replay
from qukf.replay.stream import replay_vehicle
from qukf.runs.run import load_run_config

pytest.importorskip("mcap", reason="the bags extra (mcap) is not installed")
pytest.importorskip("rosbags", reason="the bags extra (rosbags) is not installed")

from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STORE = get_typestore(Stores.ROS2_HUMBLE)
ESTIMATORS = ("qukf-coupled", "ekf-paper")
SENSORS = ("attitude", "position", "rate")
SMOOTH_LAG_S = 0.2
# One full record in RECORD_EVERY updates: the state channels are at those, the NIS at all.
RECORD_EVERY = 3
# A rotation's round off (relative, and absolute for a vector near zero): scipy's rotation
# against qukf's, a length kept by a rotation.
ROTATION_RTOL = 1e-12
ROTATION_ATOL = 1e-12
# The rotation checks must see something to rotate: somewhere a force component this large
# (N), and its body and world components this far apart (N, a tilted attitude).
SOME_FORCE_N = 0.1
SOME_TILT_N = 1e-3
NS_PER_S = 1_000_000_000
X8_DIR = SHARED_DATA / "acsl-x8"
PAYLOAD = "20240729_163817"
UNIX_ORIGIN_US = 1_718_279_793_123_456  # a time origin in unix microseconds (June 2024)


def _ns(t: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t) * 1e9).astype(np.int64)


def _prefix(name: str) -> str:
    return "/qukf/" + name.replace("-", "_")


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s seeded simulation exported as a CSV log."""
    return simulate_to_csv(tmp_path_factory.mktemp("sim"), "duration_s = 3.0\nseed = 5\n")


@pytest.fixture(scope="module")
def sim_log(sim_csv: Path) -> FlightLog:
    return read_log(sim_csv)


@pytest.fixture(scope="module")
def result(sim_log: FlightLog) -> ReplayResult:
    """Two estimators, smoothed, one full record in RECORD_EVERY updates."""
    return replay(sim_log, replay_vehicle(None, sim_log), ESTIMATORS, progress=False,
                  recording=Recording(smooth_lag_s=SMOOTH_LAG_S, record_every=RECORD_EVERY))


class Read:
    """An MCAP file read back: its header, schemas, channels, metadata and, per topic, each
    message's (log time, publish time, sequence, decoded message)."""

    def __init__(self, path: Path) -> None:
        with open(path, "rb") as f:
            reader = make_reader(f)
            self.header = reader.get_header()
            summary = reader.get_summary()
            assert summary is not None
            self.schemas = {s.id: s for s in summary.schemas.values()}
            self.channels = {c.topic: c for c in summary.channels.values()}
            self.counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0)  # type: ignore[union-attr]
                           for c in summary.channels.values()}
            self.messages: dict[str, list[tuple[int, int, int, Any]]] = defaultdict(list)
            self.raw: list[tuple[str, bytes]] = []
            for schema, channel, m in reader.iter_messages(log_time_order=False):
                assert schema is not None
                self.messages[channel.topic].append((m.log_time, m.publish_time, m.sequence,
                                                     STORE.deserialize_cdr(m.data, schema.name)))
                self.raw.append((schema.name, bytes(m.data)))
            self.metadata = {md.name: dict(md.metadata) for md in reader.iter_metadata()}

    def type_of(self, topic: str) -> str:
        return self.schemas[self.channels[topic].schema_id].name

    def times(self, topic: str) -> np.ndarray:
        """(n,) ns each message's log time (checked equal to its publish time)."""
        assert all(lt == pt for lt, pt, *_ in self.messages[topic]), topic
        return np.array([lt for lt, *_ in self.messages[topic]], dtype=np.int64)

    def stamps(self, topic: str) -> np.ndarray:
        """(n,) ns each message's header stamp (checked equal to its log and publish times)."""
        out = np.array([m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec for *_, m in self.messages[topic]],
                       dtype=np.int64)
        np.testing.assert_array_equal(out, self.times(topic), err_msg=topic)
        return out


def _expected_topics(result: ReplayResult) -> dict[str, str]:
    """Every channel the docs list, for ``result``: topic -> message type."""
    out = {}
    for name, h in result.histories.items():
        p = _prefix(name)
        out |= {f"{p}/wrench": "geometry_msgs/msg/WrenchStamped",
                f"{p}/wrench_world": "geometry_msgs/msg/WrenchStamped",
                f"{p}/wrench_covariance": "std_msgs/msg/Float64MultiArray",
                f"{p}/wrench_sigma": "std_msgs/msg/Float64MultiArray", f"{p}/odometry": "nav_msgs/msg/Odometry"}
        out |= {f"{p}/nis/{s}": "std_msgs/msg/Float64" for s in h.sensor_names}
        if h.smoothed is not None:
            ps = _prefix(name + "-smoothed")
            out |= {f"{ps}/wrench": "geometry_msgs/msg/WrenchStamped",
                    f"{ps}/wrench_world": "geometry_msgs/msg/WrenchStamped", f"{ps}/odometry": "nav_msgs/msg/Odometry"}
    out["/qukf/contact"] = "std_msgs/msg/Bool"
    return out


def _vec(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _check_state_channels(read: Read, prefix: str, h: History, physical: np.ndarray, origin_ns: int) -> None:
    """wrench, wrench_world and odometry of ``prefix`` against the physical states (R, 19) at
    ``h``'s recorded rows."""
    q = physical[:, PHYSICAL.slice("q_wb")]
    r_w, v_w = physical[:, PHYSICAL.slice("r_w")], physical[:, PHYSICAL.slice("v_w")]
    omega_b = physical[:, PHYSICAL.slice("omega_b")]
    f_w, m_b = physical[:, PHYSICAL.slice("F_h")], physical[:, PHYSICAL.slice("M_h")]
    stamps = origin_ns + _ns(h.t_recorded)
    for topic in ("wrench", "wrench_world", "odometry"):
        assert read.counts[f"{prefix}/{topic}"] == h.rows.size, topic
        np.testing.assert_array_equal(read.stamps(f"{prefix}/{topic}"), stamps, err_msg=topic)
        assert [s for _, _, s, _ in read.messages[f"{prefix}/{topic}"]] == list(range(h.rows.size))
    odo = [m for *_, m in read.messages[f"{prefix}/odometry"]]
    assert {m.header.frame_id for m in odo} == {"world"} and {m.child_frame_id for m in odo} == {"base_link"}
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in odo])
    quat_xyzw = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                           m.pose.pose.orientation.w] for m in odo])
    lin = np.array([_vec(m.twist.twist.linear) for m in odo])
    ang = np.array([_vec(m.twist.twist.angular) for m in odo])
    np.testing.assert_array_equal(pos, r_w)
    np.testing.assert_array_equal(quat_xyzw, q[:, [1, 2, 3, 0]])  # ROS: x, y, z, w
    np.testing.assert_array_equal(ang, omega_b)
    for m in odo:  # the pose's and twist's covariances are unknown: zeros
        assert not np.any(m.pose.covariance) and not np.any(m.twist.covariance)
        assert m.pose.covariance.shape == m.twist.covariance.shape == (36,)
    rot = Rotation.from_quat(quat_xyzw)  # scipy: scalar last, body -> world
    np.testing.assert_allclose(rot.apply(lin), v_w, rtol=ROTATION_RTOL, atol=ROTATION_ATOL)  # twist in the child frame

    body = [m for *_, m in read.messages[f"{prefix}/wrench"]]
    world = [m for *_, m in read.messages[f"{prefix}/wrench_world"]]
    assert {m.header.frame_id for m in body} == {"base_link"} and {m.header.frame_id for m in world} == {"world"}
    f_b = np.array([_vec(m.wrench.force) for m in body])
    np.testing.assert_array_equal(np.array([_vec(m.wrench.torque) for m in body]), m_b)
    np.testing.assert_allclose(np.linalg.norm(f_b, axis=1), np.linalg.norm(f_w, axis=1), rtol=ROTATION_RTOL,
                               atol=ROTATION_ATOL)
    np.testing.assert_allclose(rot.apply(f_b), f_w, rtol=ROTATION_RTOL, atol=ROTATION_ATOL)
    np.testing.assert_array_equal(np.array([_vec(m.wrench.force) for m in world]), f_w)
    m_w = np.array([_vec(m.wrench.torque) for m in world])
    np.testing.assert_allclose(rot.inv().apply(m_w), m_b, rtol=ROTATION_RTOL, atol=ROTATION_ATOL)
    assert np.any(np.abs(f_w) > SOME_FORCE_N), "a wrench of zeros would check no rotation"
    assert np.any(np.abs(f_b - f_w) > SOME_TILT_N), "an attitude of identity would check no rotation"


def _check(read: Read, result: ReplayResult, origin_ns: int) -> None:
    """Every channel of ``read`` against ``result``'s histories; the stamps from ``origin_ns``."""
    expected = _expected_topics(result)
    assert read.header.profile == "ros2"
    assert {t: read.type_of(t) for t in read.channels} == expected
    assert {s.encoding for s in read.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in read.channels.values()} == {"cdr"}
    assert set(read.messages) <= set(expected)
    for name, h in result.histories.items():
        p = _prefix(name)
        _check_state_channels(read, p, h, h.physical, origin_ns)
        if h.smoothed is not None:
            _check_state_channels(read, _prefix(name + "-smoothed"), h, h.smoothed.physical, origin_ns)
        stamps = origin_ns + _ns(h.t_recorded)
        cov = [m for *_, m in read.messages[f"{p}/wrench_covariance"]]
        sig = [m for *_, m in read.messages[f"{p}/wrench_sigma"]]
        assert read.counts[f"{p}/wrench_covariance"] == read.counts[f"{p}/wrench_sigma"] == h.rows.size
        np.testing.assert_array_equal(read.times(f"{p}/wrench_covariance"), stamps)  # no header: the log time
        np.testing.assert_array_equal(read.times(f"{p}/wrench_sigma"), stamps)
        for m in cov:
            assert [(d.label, d.size, d.stride) for d in m.layout.dim] == [("rows", 6, 36), ("cols", 6, 6)]
            assert m.layout.data_offset == 0
        got = np.array([m.data for m in cov]).reshape(-1, 6, 6)  # row-major
        np.testing.assert_array_equal(got, h.wrench_cov)
        np.testing.assert_array_equal(np.array([m.data for m in sig]),
                                      np.sqrt(np.diagonal(h.wrench_cov, axis1=1, axis2=2)))
        assert all([d.size for d in m.layout.dim] == [6] for m in sig)
        assert np.any(got != got[:1]), "a covariance that never changes would check little"
        for g, s in enumerate(h.sensor_names):
            present = ~np.isnan(h.nis[:, g])
            topic = f"{p}/nis/{s}"
            assert read.counts[topic] == int(np.count_nonzero(present)) > 0, topic
            np.testing.assert_array_equal(read.times(topic), origin_ns + _ns(h.t[present]))  # no header
            np.testing.assert_array_equal(np.array([m.data for *_, m in read.messages[topic]]), h.nis[present, g])
    # contact: a flag at every update, true in the replay's contact spans (held to their ends)
    h = next(iter(result.histories.values()))
    flags = np.array([m.data for *_, m in read.messages["/qukf/contact"]])
    np.testing.assert_array_equal(read.times("/qukf/contact"), origin_ns + _ns(h.t))  # no header
    t_end = result.log.span_s[1]
    np.testing.assert_array_equal(flags, [any(a <= t < b or t == b == t_end for a, b in result.contact) for t in h.t])
    # The counts of the summary are the messages there are.
    assert {t: len(v) for t, v in read.messages.items()} == {t: n for t, n in read.counts.items() if n}


def _check_schemas_alone_decode(read: Read) -> None:
    """A type store made of nothing but the file's schema texts decodes every message into what
    it was (re-serialised, the same bytes) and defines each type as ROS 2 does."""
    own = get_typestore(Stores.EMPTY)
    for s in read.schemas.values():
        own.register(get_types_from_msg(s.data.decode("utf-8"), s.name))
        for typename in get_types_from_msg(s.data.decode("utf-8"), s.name):
            assert own.fielddefs[typename] == STORE.fielddefs[typename], typename
    for typename, data in read.raw:
        assert bytes(own.serialize_cdr(own.deserialize_cdr(data, typename), typename, little_endian=True)) == data


def test_every_channel_holds_the_histories_numbers(result: ReplayResult, tmp_path: Path) -> None:
    assert result.log.time_origin_unix_us is None  # a CSV log: the stamps count from its t = 0
    assert result.record_every == RECORD_EVERY and all(h.smoothed is not None for h in result.histories.values())
    h = result.histories["qukf-coupled"]
    assert h.rows.size < h.t.size  # thinned: the state channels are fewer than the NIS's updates
    path = export_mcap(result, tmp_path / "replay.mcap")
    assert path == tmp_path / "replay.mcap" and [p.name for p in tmp_path.iterdir()] == ["replay.mcap"]
    read = Read(path)
    _check(read, result, 0)
    _check_schemas_alone_decode(read)
    meta = read.metadata["qukf"]
    from qukf import __version__

    assert meta["qukf_version"] == __version__ and meta["log"] == "run.csv" and meta["time_origin_unix_us"] == ""
    assert meta["estimators"].split(",") == [*ESTIMATORS, *(e + "-smoothed" for e in ESTIMATORS)]
    assert "base_link" in meta["frames"] and "world" in meta["frames"]


def test_a_unix_time_origin_is_added_to_every_stamp(result: ReplayResult, tmp_path: Path) -> None:
    dated = dataclasses.replace(result, log=dataclasses.replace(result.log, time_origin_unix_us=UNIX_ORIGIN_US))
    read = Read(export_mcap(dated, tmp_path / "dated.mcap"))
    _check(read, dated, UNIX_ORIGIN_US * 1000)
    assert read.metadata["qukf"]["time_origin_unix_us"] == str(UNIX_ORIGIN_US)


def test_the_cli_writes_it_beside_the_outputs(sim_csv: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out, mcap_path = tmp_path / "rep", tmp_path / "est.mcap"
    code = main(["replay", str(sim_csv), "--out", str(out), "--estimators", "qukf-coupled", "--no-figures",
                 "--no-progress", "--export-mcap", str(mcap_path)])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    assert str(mcap_path) in stdout.splitlines()[-1] and stdout.splitlines()[-1].startswith("wrote ")
    ts = np.load(out / "timeseries.npz")
    assert ts["record_every"][0] == 1  # auto: every update of a short log
    read = Read(mcap_path)
    # one estimator's channels, and the log's contact flag
    assert {t for t in read.channels if t.startswith("/qukf/qukf_coupled/")} == set(read.channels) - {"/qukf/contact"}
    assert "/qukf/contact" in read.channels
    world = [m for *_, m in read.messages["/qukf/qukf_coupled/wrench_world"]]
    np.testing.assert_array_equal(np.array([_vec(m.wrench.force) for m in world]),
                                  ts["qukf_coupled_wrench"][:, :3])
    np.testing.assert_array_equal(read.stamps("/qukf/qukf_coupled/wrench_world"), _ns(ts["t"]))
    np.testing.assert_array_equal(np.array([m.data for *_, m in read.messages["/qukf/qukf_coupled/wrench_covariance"]]),
                                  ts["qukf_coupled_wrench_cov"].reshape(-1, 36))


def test_an_acsl_log_is_stamped_in_unix_time(tmp_path: Path) -> None:
    log_path, mocap = X8_DIR / f"log_{PAYLOAD}.log", X8_DIR / f"mocap_log_{PAYLOAD}.log"
    if not (log_path.exists() and mocap.exists()):
        pytest.skip(f"the ACSL X8 logs are not there: {X8_DIR}")
    log = read_log(log_path, mocap=mocap)
    assert log.time_origin_unix_us is not None  # the ACSL reader sets it
    cfg = load_run_config(REPO / "examples" / "replay-real-flights.toml").estimator
    res = replay(log, replay_vehicle(None, log), ["qukf-coupled"], config=cfg, progress=False)
    read = Read(export_mcap(res, tmp_path / "acsl.mcap"))
    _check(read, res, log.time_origin_unix_us * 1000)
    flags = {m.data for *_, m in read.messages["/qukf/contact"]}
    assert flags == {True, False}  # the flight stands on the ground at its ends: the flag checks both
    first = read.stamps("/qukf/qukf_coupled/odometry")[0]
    assert first == log.time_origin_unix_us * 1000 + _ns(np.array([res.stream.t0]))[0]


@pytest.mark.parametrize("where", ["missing-folder", "a-folder", "under-a-file"])
def test_a_path_that_cannot_be_written_is_one_line_before_any_work(
        where: str, sim_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    target = {"missing-folder": tmp_path / "no" / "est.mcap", "a-folder": tmp_path / "dir",
              "under-a-file": tmp_path / "file" / "est.mcap"}[where]
    out = tmp_path / "rep"
    code = main(["replay", str(sim_csv), "--out", str(out), "--no-progress", "--export-mcap", str(target)])
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1 and "--export-mcap" in err and str(target) in err, err
    assert not out.exists()  # nothing computed, nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file"]


def test_without_the_bags_extra_it_names_it_before_any_work(
        sim_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mcap.writer", None)  # import mcap.writer -> ImportError
    out = tmp_path / "rep"
    code = main(["replay", str(sim_csv), "--out", str(out), "--no-progress", "--export-mcap", str(tmp_path / "e.mcap")])
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1 and "pip install qukf[bags]" in err, err
    assert not out.exists() and not (tmp_path / "e.mcap").exists()
