"""ROS bags (``qukf.logs.bag``): bags written here with rosbags (rosbag2 with sqlite3 and MCAP
storage, bare ``.db3`` and ``.mcap`` files, ROS 1 ``.bag``) from a seeded simulated run, in
both frame conventions, replay to the estimates of the run's CSV; the float32 messages
(``Float32MultiArray``, px4_msgs) read back to the float32 values written, and the float32
thrusts replay to the run's CSV holding the same float32 numbers (px4_msgs replay to the
ULog's estimates in tests/test_replay_bags.py); header stamps and
receive times; and the bad input (several candidates, an unknown topic, a damaged bag, no
pose), each one line."""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO, hide_package, simulate_to_csv
from qukf.cli import main
from qukf.logs import BAGS_MISSING, FlightLog, LogError, detect_format, read_csv, read_log, write_csv
from qukf.logs.frames import ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours
from qukf.replay.fused import POSE_SENSORS
from qukf.replay.run import Fitting, replay
from qukf.vehicles import preset

pytest.importorskip("rosbags", reason="the bags extra (rosbags) is not installed")

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from qukf.logs.bag import PX4_TYPES, px4_msg_definitions

VEHICLE = preset("jmavsim-quad")
# A bag's estimates against those of the CSV of the same run (float64 all through: the same
# numbers; the rotor thrusts go through the effectiveness matrix and back).
AGREE_TOL = 1e-9
SIM_SECONDS = 5.0
SEED = 7
# The bags' header stamps: unix ns of an instant (odd nanoseconds on purpose), plus the run's t.
BASE_NS = 1_766_000_000_123_456_789
KINDS = ("sqlite3", "mcap", "db3-file", "mcap-file", "ros1")


# --- the simulated run -------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def run_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A seeded 5 s simulated run of the 4-rotor jmavsim-quad, as ``qukf simulate --export-csv`` writes it."""
    return simulate_to_csv(tmp_path_factory.mktemp("sim"),
                         f'duration_s = {SIM_SECONDS}\nseed = {SEED}\nvehicle = "jmavsim-quad"\n')


class Run:
    """The run's numbers in our conventions: ``t`` (N,) s, ``q`` (N, 4), ``r``, ``v``, ``w`` (N, 3),
    ``thrust`` (N, 4) N per rotor (from the CSV's thrust and torques through E^-1), ``ns`` (N,)
    header stamps."""

    def __init__(self, log: FlightLog) -> None:
        self.log = log
        self.t = log["attitude"].t
        self.q = log["attitude"].values
        self.r = log["position"].values
        self.w = log["rate"].values
        tt = log["thrust_torque"].values
        E4 = VEHICLE.effectiveness()[2:6]
        self.thrust = np.ascontiguousarray(np.linalg.solve(E4, tt.T).T)
        # a velocity for the messages that carry one (the position's differences): it sets x0's v_w
        self.v = np.gradient(self.r, self.t, axis=0)
        self.ns = BASE_NS + np.round(self.t * 1e9).astype(np.int64)

    def csv_with_velocity(self, path: Path) -> Path:
        """The run's CSV again, with its velocity column (the reference of the bags with one)."""
        log = self.log
        write_csv(path, self.t, q_wb=self.q, r_w=self.r, omega_b=self.w, v_w=self.v,
                  thrust_torque=log["thrust_torque"].values, true_wrench=log["true_wrench"].values)
        return path


@pytest.fixture(scope="session")
def run(run_csv: Path) -> Run:
    out = Run(read_csv(run_csv))
    assert np.all((out.thrust > 0.0) & (out.thrust < VEHICLE.thrust_max_n))  # nothing the replay would clip
    return out


# --- writing bags with rosbags -------------------------------------------------------------------------
def stores() -> tuple[Any, Any]:
    """rosbags' ROS 2 and ROS 1 stores, both with the shipped px4_msgs registered."""
    from rosbags.typesys import get_types_from_msg

    out = []
    for which in (Stores.LATEST, Stores.ROS1_NOETIC):
        store = get_typestore(which)
        types: dict[str, Any] = {}
        for msgtype, text in px4_msg_definitions().items():
            types.update(get_types_from_msg(text, msgtype))
        store.register(types)
        out.append(store)
    return out[0], out[1]


STORE2, STORE1 = stores()
Topics = dict[str, tuple[str, list[tuple[int, Any]]]]  # topic -> (msgtype, [(receive ns, message)])


def write_bag(path: Path, kind: str, topics: Topics) -> Path:
    """Write ``topics`` as a bag of ``kind`` (:data:`KINDS`) at ``path`` (no suffix); the path to read."""
    if kind == "ros1":
        bag = path.with_suffix(".bag")
        with Writer1(bag) as w:
            conns = {t: w.add_connection(t, mt, typestore=STORE1) for t, (mt, _) in topics.items()}
            for t, ns, msg in sorted(((t, ns, m) for t, (_, ms) in topics.items() for ns, m in ms),
                                     key=lambda x: x[1]):
                w.write(conns[t], ns, STORE1.serialize_ros1(msg, topics[t][0]))
        return bag
    plugin = StoragePlugin.SQLITE3 if kind in ("sqlite3", "db3-file") else StoragePlugin.MCAP
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, mt, typestore=STORE2) for t, (mt, _) in topics.items()}
        for t, ns, msg in sorted(((t, ns, m) for t, (_, ms) in topics.items() for ns, m in ms), key=lambda x: x[1]):
            w.write(conns[t], ns, STORE2.serialize_cdr(msg, topics[t][0]))
    if kind.endswith("-file"):  # the storage file alone, out of its folder
        suffix = ".db3" if kind == "db3-file" else ".mcap"
        (inner,) = path.glob(f"*{suffix}")
        bare = path.parent / f"{path.name}-bare{suffix}"
        shutil.move(inner, bare)
        shutil.rmtree(path)
        return bare
    return path


class Msgs:
    """Message builders of one store (ROS 2, or ROS 1 with its Header's seq)."""

    def __init__(self, ros1: bool) -> None:
        self.s = STORE1 if ros1 else STORE2
        self.ros1 = ros1

    def T(self, name: str) -> Any:
        return self.s.types[name]

    def header(self, ns: int) -> Any:
        stamp = self.T("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        H = self.T("std_msgs/msg/Header")
        return H(seq=0, stamp=stamp, frame_id="world") if self.ros1 else H(stamp=stamp, frame_id="world")

    def vec(self, v: np.ndarray, name: str = "geometry_msgs/msg/Vector3") -> Any:
        return self.T(name)(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q: np.ndarray) -> Any:
        return self.T("geometry_msgs/msg/Quaternion")(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))

    def pose(self, q: np.ndarray, r: np.ndarray) -> Any:
        return self.T("geometry_msgs/msg/Pose")(position=self.vec(r, "geometry_msgs/msg/Point"),
                                                orientation=self.quat(q))

    def twist(self, lin: np.ndarray, ang: np.ndarray) -> Any:
        return self.T("geometry_msgs/msg/Twist")(linear=self.vec(lin), angular=self.vec(ang))

    def pose_stamped(self, ns: int, q: np.ndarray, r: np.ndarray) -> Any:
        return self.T("geometry_msgs/msg/PoseStamped")(header=self.header(ns), pose=self.pose(q, r))

    def pose_cov(self, ns: int, q: np.ndarray, r: np.ndarray) -> Any:
        pc = self.T("geometry_msgs/msg/PoseWithCovariance")(pose=self.pose(q, r), covariance=np.zeros(36))
        return self.T("geometry_msgs/msg/PoseWithCovarianceStamped")(header=self.header(ns), pose=pc)

    def odometry(self, ns: int, q: np.ndarray, r: np.ndarray, v_body: np.ndarray, w: np.ndarray) -> Any:
        pc = self.T("geometry_msgs/msg/PoseWithCovariance")(pose=self.pose(q, r), covariance=np.zeros(36))
        tc = self.T("geometry_msgs/msg/TwistWithCovariance")(twist=self.twist(v_body, w), covariance=np.zeros(36))
        return self.T("nav_msgs/msg/Odometry")(header=self.header(ns), child_frame_id="body", pose=pc, twist=tc)

    def imu(self, ns: int, q: np.ndarray | None, w: np.ndarray, acc: np.ndarray) -> Any:
        cov = np.zeros(9)
        if q is None:
            q, cov = np.array([1.0, 0.0, 0.0, 0.0]), np.array([-1.0] + [0.0] * 8)
        return self.T("sensor_msgs/msg/Imu")(header=self.header(ns), orientation=self.quat(q),
                                             orientation_covariance=cov, angular_velocity=self.vec(w),
                                             angular_velocity_covariance=np.zeros(9),
                                             linear_acceleration=self.vec(acc),
                                             linear_acceleration_covariance=np.zeros(9))

    def twist_stamped(self, ns: int, lin: np.ndarray, ang: np.ndarray) -> Any:
        return self.T("geometry_msgs/msg/TwistStamped")(header=self.header(ns), twist=self.twist(lin, ang))

    def array(self, values: np.ndarray, f32: bool = False) -> Any:
        layout = self.T("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        name = "std_msgs/msg/Float32MultiArray" if f32 else "std_msgs/msg/Float64MultiArray"
        return self.T(name)(layout=layout, data=np.ascontiguousarray(values, dtype=np.float32 if f32 else np.float64))


def in_frame(run: Run, frame: str) -> dict[str, np.ndarray]:
    """The run's attitude and vectors as a ``frame`` (enu_flu or ned_frd) bag holds them (the
    map is its own inverse)."""
    if frame == "enu_flu":
        return {"q": run.q, "r": run.r, "v": run.v, "w": run.w}
    return {"q": ned_frd_quaternions_to_ours(run.q), "r": ned_frd_vectors_to_ours(run.r),
            "v": ned_frd_vectors_to_ours(run.v), "w": ned_frd_vectors_to_ours(run.w)}


def body_velocity(run: Run) -> np.ndarray:
    """The run's velocity in the body frame (FLU): what an Odometry's twist carries."""
    from qukf.quaternion import to_matrix

    return np.einsum("nji,nj->ni", to_matrix(run.q), run.v)


def imu_values(run: Run, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Seeded stand-ins for an IMU's rate and specific force (body FLU)."""
    return run.w + rng.normal(0.0, 0.01, run.w.shape), np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.1, run.w.shape)


def thrust_topic(m: Msgs, run: Run, f32: bool = False, receive_ns: np.ndarray | None = None) -> tuple[str, list]:
    ns = run.ns if receive_ns is None else receive_ns
    name = "std_msgs/msg/Float32MultiArray" if f32 else "std_msgs/msg/Float64MultiArray"
    return name, [(int(n), m.array(T, f32)) for n, T in zip(ns, run.thrust)]


def write_map(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --- the bags of the run, each against the run's CSV ----------------------------------------------
Case = Callable[[Run, Msgs, str, np.random.Generator], tuple[Topics, str | None, bool]]


def pose_twist(run: Run, m: Msgs, frame: str, rng: np.random.Generator) -> tuple[Topics, str | None, bool]:
    """PoseStamped, a TwistStamped mapped as velocity (world) and rate (body), Float64 thrusts."""
    f = in_frame(run, frame)
    topics: Topics = {
        "/mocap/pose": ("geometry_msgs/msg/PoseStamped", [(int(n), m.pose_stamped(n, q, r))
                                                           for n, q, r in zip(run.ns, f["q"], f["r"])]),
        "/twist": ("geometry_msgs/msg/TwistStamped", [(int(n), m.twist_stamped(n, v, w))
                                                       for n, v, w in zip(run.ns, f["v"], f["w"])]),
        "/rotors/thrust": thrust_topic(m, run),
    }
    tmap = (f'frame = "{frame}"\n[topics]\npose = "/mocap/pose"\nvelocity = "/twist"\nrate = "/twist"\n'
            'rotor_thrust = "/rotors/thrust"\n')
    return topics, tmap, True


def pose_cov_imu(run: Run, m: Msgs, frame: str, rng: np.random.Generator) -> tuple[Topics, str | None, bool]:
    """PoseWithCovarianceStamped, an Imu whose angular velocity is the rate, Float64 thrusts."""
    f = in_frame(run, frame)
    _, acc = imu_values(run, rng)
    acc_f = ned_frd_vectors_to_ours(acc) if frame == "ned_frd" else acc
    topics: Topics = {
        "/vicon/pose": ("geometry_msgs/msg/PoseWithCovarianceStamped",
                        [(int(n), m.pose_cov(n, q, r)) for n, q, r in zip(run.ns, f["q"], f["r"])]),
        "/imu": ("sensor_msgs/msg/Imu", [(int(n), m.imu(n, None, w, a)) for n, w, a in zip(run.ns, f["w"], acc_f)]),
        "/rotors/thrust": thrust_topic(m, run),
    }
    # enu_flu: no map (one candidate per role; the rate from the IMU); ned_frd: a map with its frame
    tmap = None if frame == "enu_flu" else (
        '[topics]\npose = { topic = "/vicon/pose", frame = "ned_frd" }\nimu = { topic = "/imu", frame = "ned_frd" }\n'
        'rate = { topic = "/imu", frame = "ned_frd" }\nrotor_thrust = "/rotors/thrust"\n')
    return topics, tmap, False


def odometry(run: Run, m: Msgs, frame: str, rng: np.random.Generator) -> tuple[Topics, str | None, bool]:
    """Odometry (its twist in the child frame), Float64 thrusts."""
    f = in_frame(run, frame)
    vb = body_velocity(run)
    vb = ned_frd_vectors_to_ours(vb) if frame == "ned_frd" else vb
    topics: Topics = {
        "/odom": ("nav_msgs/msg/Odometry", [(int(n), m.odometry(n, q, r, v, w))
                                            for n, q, r, v, w in zip(run.ns, f["q"], f["r"], vb, f["w"])]),
        "/rotors/thrust": thrust_topic(m, run),
    }
    tmap = None if frame == "enu_flu" else \
        'frame = "ned_frd"\n[topics]\nodometry = "/odom"\nrotor_thrust = "/rotors/thrust"\n'
    return topics, tmap, True


CASES: dict[str, Case] = {"pose_twist": pose_twist, "pose_cov_imu": pose_cov_imu, "odometry": odometry}
# Each message set in each frame, each in one of the storages (every storage is used).
MATRIX = [("pose_twist", "enu_flu", "sqlite3"), ("pose_twist", "ned_frd", "mcap-file"),
          ("pose_cov_imu", "enu_flu", "db3-file"), ("pose_cov_imu", "ned_frd", "mcap"),
          ("odometry", "enu_flu", "ros1"), ("odometry", "ned_frd", "sqlite3")]


def histories_agree(a: FlightLog, b: FlightLog) -> None:
    # the pose sensors, what the run's CSV holds (a bag with sensor_msgs/Imu also has the IMU)
    ra = replay(a, VEHICLE, ["qukf-coupled"], progress=False, fitting=Fitting(sensors=POSE_SENSORS))
    rb = replay(b, VEHICLE, ["qukf-coupled"], progress=False, fitting=Fitting(sensors=POSE_SENSORS))
    ha, hb = ra.histories["qukf-coupled"], rb.histories["qukf-coupled"]
    np.testing.assert_array_equal(np.round(ha.t * 1e9), np.round(hb.t * 1e9))  # the same instants
    np.testing.assert_allclose(ha.physical, hb.physical, rtol=0.0, atol=AGREE_TOL)
    np.testing.assert_allclose(ha.wrench, hb.wrench, rtol=0.0, atol=AGREE_TOL)
    assert ha.physical.shape[0] > 400  # the whole run, not a few updates


@pytest.mark.parametrize(("case", "frame", "kind"), MATRIX)
def test_a_bag_of_the_run_replays_to_the_estimates_of_its_csv(run: Run, run_csv: Path, tmp_path: Path, case: str,
                                                             frame: str, kind: str, rng: np.random.Generator) -> None:
    m = Msgs(ros1=kind == "ros1")
    topics, tmap, with_velocity = CASES[case](run, m, frame, rng)
    bag = write_bag(tmp_path / "flight", kind, topics)
    assert detect_format(bag) == "bag"
    mp = write_map(tmp_path / "map.toml", tmap) if tmap is not None else None
    log = read_log(bag, topics=mp)
    assert log.format == "bag" and log.time_origin_unix_us == BASE_NS // 1000
    ref = read_csv(run.csv_with_velocity(tmp_path / "v.csv")) if with_velocity else read_csv(run_csv)
    # the kinematics read back to the run's numbers
    np.testing.assert_array_equal(log["attitude"].values, run.q)
    np.testing.assert_array_equal(log["position"].values, run.r)
    np.testing.assert_allclose(log["rate"].values, run.w, rtol=0.0, atol=1e-15)
    if with_velocity:
        np.testing.assert_allclose(log["velocity"].values, run.v, rtol=0.0, atol=AGREE_TOL)
    else:
        assert "velocity" not in log
    np.testing.assert_allclose(log["rotor_thrust"].values, run.thrust, rtol=0.0, atol=0.0)
    histories_agree(log, ref)


def test_the_imu_reads_as_the_body_rate_and_the_specific_force_in_both_frames(run: Run, tmp_path: Path,
                                                                              rng: np.random.Generator) -> None:
    gyro, acc = imu_values(run, rng)
    for frame in ("enu_flu", "ned_frd"):
        m = Msgs(ros1=False)
        g_f, a_f = (gyro, acc) if frame == "enu_flu" else (ned_frd_vectors_to_ours(gyro), ned_frd_vectors_to_ours(acc))
        q_f = in_frame(run, frame)["q"]
        topics: Topics = {
            "/imu": ("sensor_msgs/msg/Imu", [(int(n), m.imu(n, q, g, a)) for n, q, g, a in zip(run.ns, q_f, g_f, a_f)]),
        }
        bag = write_bag(tmp_path / f"imu-{frame}", "mcap", topics)
        mp = write_map(tmp_path / f"{frame}.toml", f'frame = "{frame}"\n[topics]\nimu = "/imu"\nattitude = "/imu"\n'
                       'position = "/imu"\n')
        with pytest.raises(LogError, match=r"topics.position: /imu is a sensor_msgs/msg/Imu, which gives no position"):
            read_log(bag, topics=mp)
        mp.write_text(f'frame = "{frame}"\n[topics]\nimu = "/imu"\n')
        with pytest.raises(LogError, match="no topic gives the attitude"):
            read_log(bag, topics=mp)
        # an IMU with an orientation, and a pose beside it, read as mapped
        r_f = in_frame(run, frame)["r"]
        topics["/pose"] = ("geometry_msgs/msg/PoseStamped",
                           [(int(n), m.pose_stamped(n, q, r)) for n, q, r in zip(run.ns, q_f, r_f)])
        bag = write_bag(tmp_path / f"imu-pose-{frame}", "sqlite3", topics)
        mp.write_text(f'frame = "{frame}"\n[topics]\nimu = "/imu"\nattitude = "/imu"\nposition = "/pose"\n')
        log = read_log(bag, topics=mp)
        np.testing.assert_array_equal(log["gyro"].values, gyro)
        np.testing.assert_array_equal(log["accelerometer"].values, acc)
        np.testing.assert_array_equal(log["attitude"].values, run.q)
        assert "sensor_msgs" not in log["attitude"].source or "Imu" in log["attitude"].source


def test_float32_thrusts_read_as_the_float32_values_written(run: Run, tmp_path: Path) -> None:
    # float32 is not float64: the replay of these is not the CSV's to 1e-9, so the test is that
    # every number comes back as the float32 written (and the stream is the rotor thrust).
    m = Msgs(ros1=False)
    topics: Topics = {
        "/mocap/pose": ("geometry_msgs/msg/PoseStamped", [(int(n), m.pose_stamped(n, q, r))
                                                           for n, q, r in zip(run.ns, run.q, run.r)]),
        "/thrust32": thrust_topic(m, run, f32=True),
    }
    bag = write_bag(tmp_path / "f32", "mcap", topics)
    log = read_log(bag)
    s = log["rotor_thrust"]
    np.testing.assert_array_equal(s.values, run.thrust.astype(np.float32).astype(np.float64))
    assert s.width == 4 and "Float32MultiArray" in s.source and "receive time" in s.source
    np.testing.assert_array_equal(np.round(s.t * 1e9), np.round(run.t * 1e9))
    mp = write_map(tmp_path / "m.toml", '[topics]\npose = "/mocap/pose"\nmotor_command = "/thrust32"\n')
    assert "motor_command" in read_log(bag, topics=mp) and "rotor_thrust" not in read_log(bag, topics=mp)


# --- px4_msgs ----------------------------------------------------------------------------------------
def test_float32_thrusts_replay_to_the_csv_of_the_same_numbers(run: Run, tmp_path: Path,
                                                              rng: np.random.Generator) -> None:
    # The float32 thrusts carry less than the run's float64 ones; the run's CSV holding the same
    # float32-rounded thrusts is the reference they replay to, to 1e-9.
    m = Msgs(ros1=False)
    topics, _, _ = pose_cov_imu(run, m, "enu_flu", rng)
    topics["/rotors/thrust"] = thrust_topic(m, run, f32=True)
    log = read_log(write_bag(tmp_path / "f32", "mcap", topics))
    thrust32 = run.thrust.astype(np.float32).astype(np.float64)
    write_csv(tmp_path / "f32.csv", run.t, q_wb=run.q, r_w=run.r, omega_b=run.w, rotor_thrust_n=thrust32)
    histories_agree(log, read_csv(tmp_path / "f32.csv"))


def px4_message(store: Any, msgtype: str, values: Mapping[str, Any]) -> Any:
    """A px4_msgs message: ``values`` by field name (arrays for array fields), every other field 0."""
    from rosbags.typesys.base import Nodetype

    kw: dict[str, Any] = {}
    for name, (node, detail) in store.fielddefs[msgtype][1]:
        if node == Nodetype.ARRAY:
            (_, (base, _)), n = detail
            dtype = np.dtype("bool" if base == "bool" else base)
            kw[name] = np.asarray(values.get(name, np.zeros(n)), dtype=dtype)
        else:
            base = detail[0]
            v = values.get(name, 0)
            kw[name] = bool(v) if base == "bool" else (float(v) if base.startswith("float") else int(v))
    return store.types[msgtype](**kw)


def px4_run_topics(run: Run, namespace: str = "") -> tuple[Topics, np.ndarray]:
    """The run as PX4's topics (NED/FRD, float32, times in us), and each message's timestamp (us)."""
    t_us = 1_000_000 + np.round(run.t * 1e6).astype(np.int64)  # PX4's boot clock
    recv = BASE_NS + np.round(run.t * 1e9).astype(np.int64) + 2_000_000  # 2 ms later, on the bag's clock
    q, r, v, w = (in_frame(run, "ned_frd")[k] for k in ("q", "r", "v", "w"))
    vb = ned_frd_vectors_to_ours(body_velocity(run))
    cmd = run.thrust / VEHICLE.thrust_max_n
    control = np.full((run.t.size, 12), np.nan)
    control[:, :4] = cmd

    def topic(name: str, rows: Callable[[int], dict[str, Any]]) -> tuple[str, list]:
        mt = next(t for t, n in PX4_TYPES.items() if n == name)
        return mt, [(int(recv[k]), px4_message(STORE2, mt, {"timestamp": t_us[k] + 100, "timestamp_sample": t_us[k],
                                                             **rows(k)})) for k in range(run.t.size)]

    topics: Topics = {
        f"{namespace}/fmu/out/vehicle_attitude": topic("vehicle_attitude", lambda k: {"q": q[k]}),
        f"{namespace}/fmu/out/vehicle_local_position": topic("vehicle_local_position", lambda k: {
            "x": r[k, 0], "y": r[k, 1], "z": r[k, 2], "vx": v[k, 0], "vy": v[k, 1], "vz": v[k, 2],
            "xy_valid": True, "z_valid": True, "v_xy_valid": True, "v_z_valid": True}),
        f"{namespace}/fmu/out/vehicle_angular_velocity": topic("vehicle_angular_velocity", lambda k: {"xyz": w[k]}),
        f"{namespace}/fmu/out/sensor_combined": topic("sensor_combined", lambda k: {
            "gyro_rad": w[k], "accelerometer_m_s2": [0.0, 0.0, -9.81], "accelerometer_timestamp_relative": 50}),
        f"{namespace}/fmu/out/actuator_motors": topic("actuator_motors", lambda k: {"control": control[k]}),
        f"{namespace}/fmu/out/vehicle_odometry_v1": topic("vehicle_odometry", lambda k: {
            "pose_frame": 1, "q": q[k], "position": r[k], "velocity_frame": 3, "velocity": vb[k],
            "angular_velocity": w[k]}),
    }
    return topics, t_us


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def test_px4_topics_under_their_default_names_read_as_in_a_ulog(run: Run, tmp_path: Path) -> None:
    topics, t_us = px4_run_topics(run)
    bag = write_bag(tmp_path / "px4", "mcap", topics)
    log = read_log(bag)
    t = (t_us - t_us[0]) / 1e6
    ned = in_frame(run, "ned_frd")
    q = ned_frd_quaternions_to_ours(_f32(ned["q"]))
    np.testing.assert_allclose(log["attitude"].values, q / np.linalg.norm(q, axis=1, keepdims=True), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(log["position"].values, ned_frd_vectors_to_ours(_f32(ned["r"])))
    np.testing.assert_array_equal(log["velocity"].values, ned_frd_vectors_to_ours(_f32(ned["v"])))
    np.testing.assert_array_equal(log["rate"].values, ned_frd_vectors_to_ours(_f32(ned["w"])))
    np.testing.assert_array_equal(log["gyro"].values, ned_frd_vectors_to_ours(_f32(ned["w"])))
    np.testing.assert_array_equal(log["accelerometer"].values, _f32(np.tile([0.0, 0.0, 9.81], (t.size, 1))))
    np.testing.assert_array_equal(log["motor_command"].values, _f32(run.thrust / VEHICLE.thrust_max_n))
    for name in ("attitude", "position", "rate", "motor_command", "gyro"):  # timestamp_sample (gyro: timestamp)
        np.testing.assert_allclose(log[name].t, t + (1e-4 if name == "gyro" else 0.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(log["accelerometer"].t, t + 1.5e-4, rtol=0, atol=1e-12)  # + the relative 50 us
    assert "vehicle_odometry" not in log.metadata["topics"]  # the uORB topics PX4's own estimator feeds come first
    assert log.time_origin_unix_us == (BASE_NS + 2_000_000) // 1000  # the origin message's receive time
    assert any("NaN commands" in n for n in log.notes) is False  # the rotors of control[4..11] are not read

    # VehicleOdometry mapped: its body-frame velocity rotated into the world
    mp = write_map(tmp_path / "odo.toml", '[topics]\nodometry = "/fmu/out/vehicle_odometry_v1"\n'
                   'motor_command = "/fmu/out/actuator_motors"\n')
    odo = read_log(bag, topics=mp)
    np.testing.assert_allclose(odo["velocity"].values, run.v, rtol=0, atol=1e-5)  # float32 numbers
    np.testing.assert_array_equal(odo["rate"].values, ned_frd_vectors_to_ours(_f32(ned["w"])))
    with pytest.raises(LogError, match="ned_frd by definition"):
        read_log(bag, topics=write_map(tmp_path / "bad.toml", '[topics]\nodometry = { topic = '
                                       '"/fmu/out/vehicle_odometry_v1", frame = "enu_flu" }\n'))


def test_px4_beside_header_stamped_topics_needs_receive_times(run: Run, tmp_path: Path) -> None:
    topics, _ = px4_run_topics(run)
    m = Msgs(ros1=False)
    topics["/mocap/pose"] = ("geometry_msgs/msg/PoseStamped", [(int(n), m.pose_stamped(n, q, r))
                                                                for n, q, r in zip(run.ns, run.q, run.r)])
    bag = write_bag(tmp_path / "mixed", "sqlite3", topics)
    # PX4's default topics only: the pose is listed as not read
    assert any(n.startswith("topics not read") and "/mocap/pose" in n for n in read_log(bag).notes)
    mp = write_map(tmp_path / "m.toml", '[topics]\npose = "/mocap/pose"\nrate = "/fmu/out/vehicle_angular_velocity"\n'
                   'motor_command = "/fmu/out/actuator_motors"\n')
    with pytest.raises(LogError, match=r"PX4's clock .* --stamps receive"):
        read_log(bag, topics=mp)
    log = read_log(bag, topics=mp, stamps="receive")
    origin = int(run.ns[0])  # the pose's receive time, 2 ms before PX4's messages arrive
    np.testing.assert_allclose(log["rate"].t, (run.ns + 2_000_000 - origin) / 1e9, rtol=0, atol=1e-12)


def test_several_px4_namespaces_are_named(run: Run, tmp_path: Path) -> None:
    a, _ = px4_run_topics(run, "/px4_1")
    b, _ = px4_run_topics(run, "/px4_2")
    bag = write_bag(tmp_path / "two", "mcap", {**a, **b})
    with pytest.raises(LogError, match=r"vehicle_attitude: /px4_1/fmu/out/vehicle_attitude, "
                                       r"/px4_2/fmu/out/vehicle_attitude; .*--topics"):
        read_log(bag)


# --- stamps --------------------------------------------------------------------------------------------
def test_header_stamps_and_receive_times_give_their_own_time_lines(run: Run, tmp_path: Path,
                                                                   rng: np.random.Generator) -> None:
    m = Msgs(ros1=False)
    latency = np.cumsum(rng.integers(0, 200_000, run.t.size)) // run.t.size + rng.integers(1_000_000, 3_000_000)
    recv = run.ns + latency  # later than the stamps, by a varying latency (still in order)
    assert np.all(np.diff(recv) > 0)
    topics: Topics = {
        "/mocap/pose": ("geometry_msgs/msg/PoseStamped", [(int(rv), m.pose_stamped(n, q, r))
                                                           for rv, n, q, r in zip(recv, run.ns, run.q, run.r)]),
        "/rotors/thrust": thrust_topic(m, run, receive_ns=recv),
    }
    bag = write_bag(tmp_path / "lat", "mcap", topics)
    header = read_log(bag)
    receive = read_log(bag, stamps="receive")
    np.testing.assert_array_equal(header["attitude"].t, (run.ns - run.ns[0]) / 1e9)
    np.testing.assert_array_equal(receive["attitude"].t, (recv - recv[0]) / 1e9)
    # the thrusts have no header: the receive times in both, from each log's own origin
    np.testing.assert_array_equal(header["rotor_thrust"].t, (recv - run.ns[0]) / 1e9)
    np.testing.assert_array_equal(receive["rotor_thrust"].t, (recv - recv[0]) / 1e9)
    assert header.time_origin_unix_us == receive.time_origin_unix_us == int(recv[0]) // 1000
    assert "header.stamp" in header["attitude"].source and "receive time" in receive["attitude"].source
    assert str(int(run.ns[0])) in header.time_origin and str(int(recv[0])) in receive.time_origin
    assert not np.array_equal(header["attitude"].t, receive["attitude"].t)

    # a stamp that goes back is named, with the way out
    ns = run.ns.copy()
    ns[10] = ns[8]
    topics["/mocap/pose"] = ("geometry_msgs/msg/PoseStamped", [(int(rv), m.pose_stamped(n, q, r))
                                                               for rv, n, q, r in zip(recv, ns, run.q, run.r)])
    bag = write_bag(tmp_path / "back", "mcap", topics)
    with pytest.raises(LogError, match=r"/mocap/pose: attitude time goes backwards at message 10 .*--stamps receive"):
        read_log(bag)
    assert read_log(bag, stamps="receive")["attitude"].n == run.t.size


# --- bad input: one line each ------------------------------------------------------------------------
_BAG_NUMBER = itertools.count()


def _pose_bag(tmp_path: Path, run: Run, names: tuple[str, ...] = ("/mocap/pose",), kind: str = "mcap",
              thrust: bool = True) -> Path:
    m = Msgs(ros1=kind == "ros1")
    topics: Topics = {n: ("geometry_msgs/msg/PoseStamped", [(int(ns), m.pose_stamped(ns, q, r))
                                                            for ns, q, r in zip(run.ns, run.q, run.r)]) for n in names}
    if thrust:
        topics["/rotors/thrust"] = thrust_topic(m, run)
    return write_bag(tmp_path / f"bag-{next(_BAG_NUMBER)}", kind, topics)


def _cli_fails(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    code = main(["replay", *argv, "--no-progress"])
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert captured.err.startswith("qukf: error: ") and captured.err.count("\n") == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    for n in needles:
        assert n in captured.err, (n, captured.err)
    return captured.err


def test_several_candidates_without_a_map_are_listed(run: Run, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    bag = _pose_bag(tmp_path, run, ("/mocap/pose", "/ekf/pose"))
    _cli_fails([str(bag), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "o")], capsys,
               "several topics could be the pose", "/ekf/pose (PoseStamped)", "/mocap/pose (PoseStamped)", "--topics")
    mp = write_map(tmp_path / "m.toml", '[topics]\npose = "/ekf/pose"\nrotor_thrust = "/rotors/thrust"\n')
    assert read_log(bag, topics=mp)["attitude"].source.startswith("/ekf/pose")


def test_a_bad_topic_map_is_one_line(run: Run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = _pose_bag(tmp_path, run)
    out = ["--vehicle", "jmavsim-quad", "--out", str(tmp_path / "o")]
    cases = {
        '[topics]\npose = "/vicon/pose"\n': ("topics.pose: no topic '/vicon/pose' in the bag", "/mocap/pose"),
        '[topics]\nposes = "/mocap/pose"\n': ("topics.poses: unknown key", "odometry"),
        '[topics]\npose = "/rotors/thrust"\n': ("/rotors/thrust is a std_msgs/msg/Float64MultiArray", "PoseStamped"),
        'frame = "nwu"\n[topics]\npose = "/mocap/pose"\n': ("frame must be one of enu_flu, ned_frd",),
        '[topics\npose = 1\n': ("not a valid TOML topic map",),
        'frame = "enu_flu"\n': ("needs a [topics] table",),
        '[topics]\npose = { topic = "/mocap/pose", frames = "ned_frd" }\n': ("unknown key 'frames'",),
        '[topics]\npose = 3\n': ("topics.pose: expected a topic name",),
    }
    for i, (text, needles) in enumerate(cases.items()):
        mp = write_map(tmp_path / f"m{i}.toml", text)
        _cli_fails([str(bag), "--topics", str(mp), *out], capsys, f"m{i}.toml", *needles)
    _cli_fails([str(bag), "--topics", str(tmp_path / "absent.toml"), *out], capsys, "absent.toml", "cannot read")
    _cli_fails([str(REPO / "examples" / "flight-example.csv"), "--topics", str(tmp_path / "m0.toml"), *out], capsys,
               "--topics names the topics of a ROS bag")
    _cli_fails([str(REPO / "examples" / "flight-example.csv"), "--stamps", "receive", *out], capsys,
               "--stamps receive goes with a ROS bag")


def test_a_bag_without_a_pose_or_a_vehicle_is_one_line(run: Run, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    m = Msgs(ros1=False)
    gyro, acc = imu_values(run, np.random.default_rng(1))
    bag = write_bag(tmp_path / "nopose", "sqlite3", {
        "/imu": ("sensor_msgs/msg/Imu", [(int(n), m.imu(n, None, g, a)) for n, g, a in zip(run.ns, gyro, acc)]),
        "/rotors/thrust": thrust_topic(m, run)})
    _cli_fails([str(bag), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "o")], capsys,
               "no topic gives the attitude", "/imu (Imu)")
    _cli_fails([str(_pose_bag(tmp_path, run)), "--out", str(tmp_path / "o")], capsys, "a bag log names no vehicle",
               "--vehicle")
    # a pose but no rate: the replay fuses what the bag has, and a rate asked for is named missing
    assert main(["replay", str(_pose_bag(tmp_path, run)), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "p"),
                 "--no-progress", "--no-figures"]) == 0
    capsys.readouterr()
    sensors = json.loads((tmp_path / "p" / "replay.json").read_text())["estimators"]["qukf-coupled"]["sensors"]
    assert sensors == ["attitude", "position"]
    _cli_fails([str(_pose_bag(tmp_path, run)), "--vehicle", "jmavsim-quad", "--sensors", "attitude,position,rate",
                "--out", str(tmp_path / "o")], capsys, "rate")


@pytest.mark.parametrize("kind", ["mcap-file", "db3-file", "ros1", "mcap"])
def test_a_damaged_bag_is_one_line(run: Run, tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    bag = _pose_bag(tmp_path, run, kind=kind)
    target = next(bag.glob("*.mcap")) if bag.is_dir() else bag
    data = bytearray(target.read_bytes())
    if kind == "db3-file":  # garbage over the database's pages, the header left intact
        data[100:] = bytes(len(data) - 100)
    else:  # cut short in the middle
        data = data[: len(data) // 2]
    target.write_bytes(bytes(data))
    _cli_fails([str(bag), "--vehicle", "jmavsim-quad", "--out", str(tmp_path / "o")], capsys, bag.name)


def test_formats_are_told_from_the_content(tmp_path: Path, run: Run) -> None:
    for kind in KINDS:
        bag = _pose_bag(tmp_path, run, kind=kind)
        assert detect_format(bag) == "bag", kind
    folder = tmp_path / "plain"
    folder.mkdir()
    with pytest.raises(LogError, match="not a rosbag2 folder"):
        detect_format(folder)
    renamed = tmp_path / "flight.dat"
    shutil.copy(_pose_bag(tmp_path, run, kind="ros1"), renamed)
    with pytest.raises(LogError, match=r"a \.bag bag by its content; name it \*\.bag"):
        read_log(renamed)


def test_a_missing_rosbags_gives_the_install_hint(tmp_path: Path, run: Run, monkeypatch: pytest.MonkeyPatch) -> None:
    bag = _pose_bag(tmp_path, run)
    hide_package(monkeypatch, "rosbags")
    with pytest.raises(LogError) as exc:
        read_log(bag)
    assert str(exc.value) == BAGS_MISSING == "reading ROS bags needs rosbags: pip install qukf[bags]"


def test_the_px4_msg_definitions_are_package_data() -> None:
    text = (REPO / "pyproject.toml").read_text()
    assert '"logs/px4_msgs/*.msg"' in text
    defs = px4_msg_definitions()
    assert set(defs) == set(PX4_TYPES)
    shipped = sorted(p.stem for p in (REPO / "src" / "qukf" / "logs" / "px4_msgs").glob("*.msg"))
    assert sorted(t.rsplit("/", 1)[1] for t in PX4_TYPES) == shipped


def test_the_topic_map_of_the_docs_loads_as_it_says(tmp_path: Path) -> None:
    import re

    from qukf.logs import load_topic_map

    page = (REPO / "docs" / "ros2.md").read_text(encoding="utf-8")
    (block,) = [b for b in re.findall(r"```text\n(.*?)```", page, flags=re.S) if b.startswith("# a topic map")]
    tmap = load_topic_map(write_map(tmp_path / "map.toml", block))
    assert tmap.frame == "enu_flu"
    assert {(e.key, e.topic, e.frame) for e in tmap.entries} == {
        ("pose", "/mocap/pose", None), ("imu", "/imu/data", "ned_frd"), ("rate", "/imu/data", "ned_frd"),
        ("rotor_thrust", "/rotors/thrust", None)}


@pytest.mark.parametrize("msgtype", sorted(PX4_TYPES))
def test_the_fixed_layout_decode_of_a_px4_message_is_rosbags_own(msgtype: str) -> None:
    # a ROS 2 bag's px4_msgs are decoded all at once through a numpy dtype of their CDR layout:
    # every field (and every element of an array field) equals rosbags' per-message decode
    from rosbags.typesys.base import Nodetype

    from qukf.logs.bag import fixed_cdr_dtype

    rng = np.random.default_rng(abs(hash(msgtype)) % 2**32)
    values: dict[str, Any] = {}
    for name, (node, detail) in STORE2.fielddefs[msgtype][1]:
        base = detail[0][1][0] if node == Nodetype.ARRAY else detail[0]
        n = detail[1] if node == Nodetype.ARRAY else None
        draw = (lambda size: rng.integers(0, 2, size).astype(bool)) if base == "bool" else \
            (lambda size: rng.normal(0.0, 100.0, size)) if base.startswith("float") else \
            (lambda size: rng.integers(0, 120, size))
        values[name] = draw(n) if n is not None else draw(None)
    msg = px4_message(STORE2, msgtype, values)
    raw = bytes(STORE2.serialize_cdr(msg, msgtype))
    dtype = fixed_cdr_dtype(STORE2, msgtype)
    assert dtype is not None and dtype.itemsize == len(raw), msgtype
    table = np.frombuffer(raw * 3, dtype=dtype)  # three messages back to back
    back = STORE2.deserialize_cdr(raw, msgtype)
    for name in dtype.names or ():
        for row in table:
            np.testing.assert_array_equal(row[name], np.asarray(getattr(back, name)), err_msg=f"{msgtype}.{name}")


def test_a_message_type_with_a_string_has_no_fixed_layout() -> None:
    from qukf.logs.bag import fixed_cdr_dtype

    assert fixed_cdr_dtype(STORE2, "std_msgs/msg/String") is None
    assert fixed_cdr_dtype(STORE2, "geometry_msgs/msg/PoseStamped") is None  # a header, a nested message
