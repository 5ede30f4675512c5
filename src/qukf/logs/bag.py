"""ROS bags (rosbag2 folders, ``.db3`` and ``.mcap`` files; ROS 1 ``.bag`` files), read through
``rosbags`` (the ``bags`` extra: ``pip install qukf[bags]``; no ROS installation needed).

The topics read, and the streams they become (:data:`~qukf.logs.core.STANDARD_STREAMS`):

==========================================  =========================================================
message type                                streams
==========================================  =========================================================
``geometry_msgs/msg/PoseStamped``,          ``attitude`` (``pose.orientation``), ``position``
``PoseWithCovarianceStamped``               (``pose.position``)
``nav_msgs/msg/Odometry``                   ``attitude``, ``position``, ``velocity`` (the twist's
                                            linear part is in the child (body) frame: rotated into
                                            the world by the message's attitude), ``rate`` (the
                                            twist's angular part, body)
``sensor_msgs/msg/Imu``                     ``gyro`` (``angular_velocity``), ``accelerometer``
                                            (``linear_acceleration``: a specific force, body);
                                            mapped as ``attitude`` its ``orientation``, as ``rate``
                                            its ``angular_velocity``
``geometry_msgs/msg/TwistStamped``          mapped as ``velocity`` its linear part (a world-frame
                                            velocity), as ``rate`` its angular part (body)
``std_msgs/msg/Float64MultiArray``,         ``rotor_thrust`` (N per rotor, in the vehicle's rotor
``Float32MultiArray``                       order) or, mapped so, ``motor_command`` (0..1)
``px4_msgs/msg/VehicleAttitude``,           as in a ULog (:mod:`qukf.logs.ulog`): ``attitude``;
``VehicleLocalPosition``,                   ``position`` and ``velocity``; ``rate``; ``gyro`` and
``VehicleAngularVelocity``,                 ``accelerometer``; ``motor_command`` (NaN, a stopped
``SensorCombined``, ``ActuatorMotors``,     motor, is 0); ``land_detected``
``VehicleLandDetected``
``px4_msgs/msg/VehicleOdometry``            ``attitude`` (``q``), ``position``, ``velocity`` (in the
                                            frame ``velocity_frame`` says: NED, or body FRD rotated
                                            into the world), ``rate`` (``angular_velocity``)
==========================================  =========================================================

**Which topics.** A topic map (:func:`load_topic_map`, ``qukf replay --topics FILE``) names
them; without one: when the bag holds PX4's topics under their default names
(``[namespace/]fmu/out/<uORB name>``, with or without a ``_v<N>`` suffix), those are read
(PX4's ``vehicle_attitude``, ``vehicle_local_position``, ``vehicle_angular_velocity``, or
``vehicle_odometry`` for those it lacks; ``sensor_combined``; ``actuator_motors``;
``vehicle_land_detected``) and nothing else; otherwise the topics are picked by message type,
one per role (:data:`AUTO_ROLES`): ``pose``, ``odometry``, ``imu``, ``rotor_thrust`` and
``motor_command``, and a role with several candidates is a :class:`LogError` that lists them.
The attitude and position come from the pose when there is one, else from the odometry; the
body rate from the odometry, else (without a map only) from the IMU's angular velocity. A
``TwistStamped`` is never picked by type (its frame is not in the message): map it.

**The topic map** (TOML)::

    frame = "enu_flu"                      # optional: the topics' frames, enu_flu (default) or ned_frd
    [topics]
    pose = "/mocap/pose"                   # PoseStamped / PoseWithCovarianceStamped (or Odometry)
    imu = { topic = "/imu/data", frame = "ned_frd" }  # a table: the topic and its own frame
    rotor_thrust = "/rotors/thrust"        # Float64MultiArray / Float32MultiArray, N per rotor

Its keys (:data:`MAP_KEYS`): the bundles ``pose`` (attitude and position), ``odometry``
(attitude, position, velocity, rate) and ``imu`` (gyro and accelerometer), and the single
streams ``attitude``, ``position``, ``velocity``, ``rate``, ``gyro``, ``accelerometer``,
``rotor_thrust``, ``motor_command``; a single stream's key takes precedence over a bundle, and
``pose`` over ``odometry``. With a map, only the topics it names are read.

**Frames.** ``enu_flu`` is ROS's convention (REP 103: world x east, y north, z up; body x
forward, y left, z up) and ours: taken as it is. ``ned_frd`` (world north-east-down, body
forward-right-down, as PX4 and many flight controllers) is turned into ours by
:mod:`qukf.logs.frames`. ROS quaternions are ``(x, y, z, w)``; ours scalar first. px4_msgs
are NED/FRD by definition, whatever the map says.

**Stamps.** ``stamps="header"`` (the default) times each sample by its message's
``header.stamp``; ``std_msgs`` arrays have no header and are timed by their receive time, and
px4_msgs by their own ``timestamp_sample`` (else ``timestamp``) field, microseconds on PX4's
clock, as in a ULog (``sensor_combined``'s accelerometer at ``timestamp +
accelerometer_timestamp_relative``). PX4's clock is not ROS time: header-stamped topics and
px4_msgs in one replay need ``stamps="receive"``, which times every sample by the bag's
receive (log) time of its message. Times are in seconds from the earliest sample of the
streams read; :attr:`FlightLog.time_origin_unix_us` is the bag's receive time (unix, us) of
that sample's message. A message whose time equals the previous one's is not fresh; a time
earlier than the previous one's is a :class:`LogError` naming the topic and the message.

The bag's own message definitions are used where it has them (rosbag2 from ROS 2 Iron on,
ROS 1); the others come from rosbags' store of the standard messages and qukf's copies of
PX4's (``px4_msgs/*.msg`` beside this module, PX4 v1.14/v1.15 layouts).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from qukf.logs.core import Array, BoolArray, FlightLog, LogError
from qukf.logs.frames import (
    QUAT_EXACT_TOL,
    ned_frd_quaternions_to_ours,
    ned_frd_vectors_to_ours,
    unit_quaternions_or_nan,
)
from qukf.logs.text import read_bytes
from qukf.logs.ulog import PX4Topic, px4_streams, px4_topic_notes, streams_from_raw

BAGS_MISSING = "reading ROS bags needs rosbags: pip install qukf[bags]"
ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
# The file names rosbags tells the storage by (a rosbag2 folder holds metadata.yaml).
SUFFIX_OF_MAGIC = {ROS1_MAGIC: ".bag", MCAP_MAGIC: ".mcap", SQLITE_MAGIC: ".db3"}
METADATA_FILE = "metadata.yaml"

Frame = Literal["enu_flu", "ned_frd"]
FRAMES: tuple[Frame, ...] = ("enu_flu", "ned_frd")
Stamps = Literal["header", "receive"]
STAMPS: tuple[Stamps, ...] = ("header", "receive")

POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/TwistStamped"
F64_ARRAY = "std_msgs/msg/Float64MultiArray"
F32_ARRAY = "std_msgs/msg/Float32MultiArray"
# px4_msgs message type -> the uORB topic it carries (PX4's default ROS 2 topic: /fmu/out/<name>)
PX4_TYPES = {
    "px4_msgs/msg/VehicleAttitude": "vehicle_attitude",
    "px4_msgs/msg/VehicleLocalPosition": "vehicle_local_position",
    "px4_msgs/msg/VehicleAngularVelocity": "vehicle_angular_velocity",
    "px4_msgs/msg/SensorCombined": "sensor_combined",
    "px4_msgs/msg/ActuatorMotors": "actuator_motors",
    "px4_msgs/msg/VehicleLandDetected": "vehicle_land_detected",
    "px4_msgs/msg/VehicleOdometry": "vehicle_odometry",
}
PX4_ODOMETRY = "px4_msgs/msg/VehicleOdometry"
PX4_TOPIC = re.compile(r"(?:^|/)fmu/out/([a-z0-9_]+?)(?:_v[0-9]+)?$")

# Message type -> the streams it can give.
GIVES: dict[str, tuple[str, ...]] = {
    POSE: ("attitude", "position"),
    POSE_COV: ("attitude", "position"),
    ODOMETRY: ("attitude", "position", "velocity", "rate"),
    IMU: ("gyro", "accelerometer", "attitude", "rate"),
    TWIST: ("velocity", "rate"),
    F64_ARRAY: ("rotor_thrust", "motor_command"),
    F32_ARRAY: ("rotor_thrust", "motor_command"),
    "px4_msgs/msg/VehicleAttitude": ("attitude",),
    "px4_msgs/msg/VehicleLocalPosition": ("position", "velocity"),
    "px4_msgs/msg/VehicleAngularVelocity": ("rate",),
    "px4_msgs/msg/SensorCombined": ("gyro", "accelerometer"),
    "px4_msgs/msg/ActuatorMotors": ("motor_command",),
    "px4_msgs/msg/VehicleLandDetected": ("land_detected",),
    PX4_ODOMETRY: ("attitude", "position", "velocity", "rate"),
}
# A topic-map key -> the streams it stands for, in the order of precedence (a single stream's
# key first, then pose before odometry).
MAP_KEYS: dict[str, tuple[str, ...]] = {
    "attitude": ("attitude",), "position": ("position",), "velocity": ("velocity",), "rate": ("rate",),
    "gyro": ("gyro",), "accelerometer": ("accelerometer",), "rotor_thrust": ("rotor_thrust",),
    "motor_command": ("motor_command",),
    "pose": ("attitude", "position"),
    "odometry": ("attitude", "position", "velocity", "rate"),
    "imu": ("gyro", "accelerometer"),
}
# Without a map: a role -> the message types that fill it (one topic per role).
AUTO_ROLES: dict[str, tuple[str, ...]] = {
    "pose": (POSE, POSE_COV),
    "odometry": (ODOMETRY, PX4_ODOMETRY),
    "imu": (IMU, "px4_msgs/msg/SensorCombined"),
    "rotor_thrust": (F64_ARRAY, F32_ARRAY),
    "motor_command": ("px4_msgs/msg/ActuatorMotors",),
}
# Without a map, from PX4's default topics: stream -> the uORB topics that give it, preferred first.
PX4_AUTO: dict[str, tuple[str, ...]] = {
    "attitude": ("vehicle_attitude", "vehicle_odometry"),
    "position": ("vehicle_local_position", "vehicle_odometry"),
    "velocity": ("vehicle_local_position", "vehicle_odometry"),
    "rate": ("vehicle_angular_velocity", "vehicle_odometry"),
    "gyro": ("sensor_combined",), "accelerometer": ("sensor_combined",),
    "motor_command": ("actuator_motors",), "land_detected": ("vehicle_land_detected",),
}
# VehicleOdometry frames (its POSE_FRAME_* and VELOCITY_FRAME_* constants)
PX4_FRAME_UNKNOWN, PX4_FRAME_NED, PX4_FRAME_FRD, PX4_FRAME_BODY_FRD = 0, 1, 2, 3
# Imu.orientation_covariance[0] when the IMU gives no orientation (sensor_msgs/Imu's convention)
IMU_NO_ORIENTATION = -1.0


def _short(msgtype: str) -> str:
    return msgtype.rsplit("/", 1)[-1]


# --- the topic map ----------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicChoice:
    """One entry of a topic map: the map key, the topic, its frame (None: the map's default)."""

    key: str
    topic: str
    frame: Frame | None = None


@dataclass(frozen=True)
class TopicMap:
    """A topic map (the module docstring): its entries, the default frame, and where it came from."""

    entries: tuple[TopicChoice, ...]
    frame: Frame = "enu_flu"
    source: str = "the topic map"


def _frame(value: Any, where: str) -> Frame:
    if value not in FRAMES:
        raise LogError(f"{where}: frame must be one of {', '.join(FRAMES)}, got {value!r}")
    return value  # type: ignore[no-any-return]


def parse_topic_map(data: Mapping[str, Any], source: str = "the topic map") -> TopicMap:
    """A :class:`TopicMap` from the parsed TOML ``data`` (the module docstring's schema);
    :class:`LogError` naming ``source`` and the key for anything else."""
    unknown = sorted(set(data) - {"frame", "topics"})
    if unknown:
        raise LogError(f"{source}: unknown key {unknown[0]!r} (expected frame and a [topics] table)")
    frame = _frame(data["frame"], f"{source}: frame") if "frame" in data else "enu_flu"
    table = data.get("topics")
    if not isinstance(table, Mapping) or not table:
        raise LogError(f"{source}: needs a [topics] table naming at least one topic, e.g. pose = \"/mocap/pose\"")
    entries = []
    for key, value in table.items():
        where = f"{source}: topics.{key}"
        if key not in MAP_KEYS:
            raise LogError(f"{where}: unknown key (choose from: {', '.join(MAP_KEYS)})")
        own: Frame | None = None
        if isinstance(value, Mapping):
            extra = sorted(set(value) - {"topic", "frame"})
            if extra:
                raise LogError(f"{where}: unknown key {extra[0]!r} (a table holds topic and frame)")
            if "frame" in value:
                own = _frame(value["frame"], where)
            value = value.get("topic")
        if not isinstance(value, str) or not value:
            raise LogError(f"{where}: expected a topic name (a string) or a table {{ topic = ..., frame = ... }}")
        entries.append(TopicChoice(key, value, own))
    return TopicMap(tuple(entries), frame, source)


def load_topic_map(path: str | Path) -> TopicMap:
    """Read a topic map (TOML) from ``path``; :class:`LogError` naming the file for a missing,
    unreadable or malformed one."""
    raw = read_bytes(path)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise LogError(f"{path}: not a valid TOML topic map: {exc}") from None
    return parse_topic_map(data, str(path))


# --- opening the bag ------------------------------------------------------------------------------
def _import_rosbags() -> Any:
    try:
        from rosbags import highlevel, typesys
    except ImportError:
        raise LogError(BAGS_MISSING) from None
    return highlevel, typesys


def px4_msg_definitions() -> dict[str, str]:
    """The shipped px4_msgs definitions: message type -> its ``.msg`` text."""
    folder = resources.files("qukf.logs").joinpath("px4_msgs")
    return {f"px4_msgs/msg/{name}": folder.joinpath(f"{name}.msg").read_text(encoding="utf-8")
            for name in (t.rsplit("/", 1)[-1] for t in PX4_TYPES)}


def typestore() -> Any:
    """rosbags' store of the standard ROS 2 messages with PX4's messages registered
    (:func:`px4_msg_definitions`); needs rosbags."""
    _, typesys = _import_rosbags()
    store = typesys.get_typestore(typesys.Stores.LATEST)
    types: dict[str, Any] = {}
    for msgtype, text in px4_msg_definitions().items():
        types.update(typesys.get_types_from_msg(text, msgtype))
    store.register(types)
    return store


def bag_kind(path: str | Path) -> str | None:
    """``"rosbag2 folder"``, ``"ROS 1 bag"``, ``"MCAP file"`` or ``"SQLite (rosbag2 .db3) file"``
    by the folder's ``metadata.yaml`` or the file's first bytes; None for anything else."""
    p = Path(path)
    if p.is_dir():
        return "rosbag2 folder" if (p / METADATA_FILE).is_file() else None
    if not p.is_file():  # missing, or a FIFO, a device, a socket: never opened here (it could block)
        return None
    try:
        with p.open("rb") as f:
            head = f.read(16)
    except OSError:
        return None
    kinds = ((ROS1_MAGIC, "ROS 1 bag"), (MCAP_MAGIC, "MCAP file"), (SQLITE_MAGIC, "SQLite (rosbag2 .db3) file"))
    return next((kind for magic, kind in kinds if head.startswith(magic)), None)


def _check_name(path: Path) -> None:
    """rosbags tells a storage by its file name: a file must be named for what its bytes are."""
    if path.is_dir():
        if not (path / METADATA_FILE).is_file():
            raise LogError(f"{path}: a folder without {METADATA_FILE}: not a rosbag2 folder")
        return
    head = read_bytes(path, 16)
    for magic, suffix in SUFFIX_OF_MAGIC.items():
        if head.startswith(magic):
            if path.suffix != suffix:
                raise LogError(f"{path}: the file is a {suffix} bag by its content; name it *{suffix} to read it")
            return
    raise LogError(f"{path}: not a ROS bag (neither a rosbag2 folder, a .db3 or .mcap file, nor a ROS 1 .bag)")


# --- reading one topic ------------------------------------------------------------------------------
@dataclass
class _Topic:
    """One topic's messages: their receive times (ns) and the decoded messages, or, for a
    fixed-size px4_msgs type in a ROS 2 bag, ``table``: all of them at once as one numpy
    structured array (:func:`fixed_cdr_dtype`)."""

    name: str
    msgtype: str
    receive_ns: np.ndarray
    messages: list[Any] = field(default_factory=list)
    table: np.ndarray | None = None


# ROS 2's CDR encapsulation header of little-endian plain CDR, before every message's bytes.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
# The primitive types of ROS messages as little-endian numpy types (CDR's sizes).
CDR_PRIMITIVES = {"bool": "?", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1", "uint16": "<u2",
                  "int16": "<i2", "uint32": "<u4", "int32": "<i4", "uint64": "<u8", "int64": "<i8",
                  "float32": "<f4", "float64": "<f8"}


def fixed_cdr_dtype(store: Any, msgtype: str) -> np.dtype[Any] | None:
    """The numpy structured dtype of one little-endian CDR message of ``msgtype`` with its
    4-byte header, when every field is a primitive or a fixed-size array of one (px4_msgs are):
    each field at its CDR offset (aligned to its element's size, at most 8, counted from the
    end of the header). None for a type with strings, sequences or nested messages."""
    from rosbags.typesys.base import Nodetype

    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    pos = 0
    for name, (node, detail) in store.fielddefs[msgtype][1]:
        if node == Nodetype.BASE:
            typ, count = detail[0], 1
        elif node == Nodetype.ARRAY and detail[0][0] == Nodetype.BASE:
            typ, count = detail[0][1][0], int(detail[1])
        else:
            return None
        if typ not in CDR_PRIMITIVES:
            return None
        base = np.dtype(CDR_PRIMITIVES[typ])
        align = min(base.itemsize, 8)
        pos = -(-pos // align) * align
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(len(CDR_LE_HEADER) + pos)
        pos += base.itemsize * count
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": len(CDR_LE_HEADER) + pos})


def _read_topics(path: Path, wanted: Iterable[str], store: Any) -> tuple[dict[str, _Topic], dict[str, str], str]:
    """The messages of the topics ``wanted`` (name -> :class:`_Topic`), and every topic's type."""
    highlevel, _ = _import_rosbags()
    wanted = set(wanted)
    out: dict[str, _Topic] = {}
    try:
        with highlevel.AnyReader([path], default_typestore=store) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            if not wanted:
                return out, types, ""
            conns = [c for c in reader.connections if c.topic in wanted]
            deser: dict[str, Callable[[bytes, str], Any]] = {}
            # PX4's fixed-size messages in a ROS 2 bag are kept as bytes and decoded all at once
            # (one numpy view instead of a Python object per message: the same numbers)
            fixed: dict[str, np.dtype[Any]] = {}
            for c in conns:
                known = c.msgtype in reader.typestore.fielddefs
                own = reader.typestore if known else store
                deser[c.topic] = own.deserialize_cdr if reader.is2 else own.deserialize_ros1
                dtype = fixed_cdr_dtype(own, c.msgtype) if reader.is2 and c.msgtype in PX4_TYPES else None
                if dtype is not None:
                    fixed[c.topic] = dtype
            stamps: dict[str, list[int]] = {t: [] for t in wanted}
            msgs: dict[str, list[Any]] = {t: [] for t in wanted}
            raws: dict[str, list[bytes]] = {t: [] for t in fixed}
            counts: dict[str, int] = dict.fromkeys(wanted, 0)
            for conn, t_ns, raw in reader.messages(connections=conns):
                k = counts[conn.topic]
                counts[conn.topic] = k + 1
                dtype = fixed.get(conn.topic)
                if dtype is not None and len(raw) == dtype.itemsize and raw[:4] == CDR_LE_HEADER:
                    raws[conn.topic].append(bytes(raw))
                    stamps[conn.topic].append(int(t_ns))
                    continue
                if dtype is not None:  # not the layout expected: every message of the topic one by one
                    del fixed[conn.topic]
                    msgs[conn.topic] = [deser[conn.topic](r, conn.msgtype) for r in raws.pop(conn.topic)]
                try:
                    msgs[conn.topic].append(deser[conn.topic](raw, conn.msgtype))
                except Exception as exc:  # a damaged message: rosbags raises assorted errors
                    raise LogError(f"{path}: topic {conn.topic}: message {k} cannot be decoded as "
                                   f"{conn.msgtype}: {exc}") from None
                stamps[conn.topic].append(int(t_ns))
            kind = "ROS 1 bag" if not reader.is2 else "rosbag2"
    except LogError:
        raise
    except Exception as exc:  # rosbags raises assorted errors on a damaged bag
        raise LogError(f"{path}: cannot read the bag: {type(exc).__name__}: {exc}") from None
    for t in wanted:
        table = np.frombuffer(b"".join(raws[t]), dtype=fixed[t]) if t in fixed else None
        out[t] = _Topic(t, types[t], np.asarray(stamps[t], dtype=np.int64), msgs[t], table)
    return out, types, kind


def _header_ns(msgs: list[Any]) -> np.ndarray:
    return np.array([int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec) for m in msgs],
                    dtype=np.int64)


def _xyzw(qs: Iterable[Any]) -> Array:
    """ROS quaternions (x, y, z, w) -> (N, 4) scalar first."""
    return np.array([[q.w, q.x, q.y, q.z] for q in qs], dtype=np.float64).reshape(-1, 4)


def _vec(vs: Iterable[Any]) -> Array:
    return np.array([[v.x, v.y, v.z] for v in vs], dtype=np.float64).reshape(-1, 3)


def _decode_ros(topic: _Topic) -> dict[str, Array]:
    """A ROS message type's numbers, (N, k) arrays in the message's own frame convention."""
    m, t = topic.messages, topic.msgtype
    if t in (POSE, POSE_COV):
        poses = [x.pose for x in m] if t == POSE else [x.pose.pose for x in m]
        return {"q": _xyzw(p.orientation for p in poses), "p": _vec(p.position for p in poses)}
    if t == ODOMETRY:
        return {"q": _xyzw(x.pose.pose.orientation for x in m), "p": _vec(x.pose.pose.position for x in m),
                "v_child": _vec(x.twist.twist.linear for x in m), "w_child": _vec(x.twist.twist.angular for x in m)}
    if t == IMU:
        q = _xyzw(x.orientation for x in m)
        q[np.array([float(x.orientation_covariance[0]) == IMU_NO_ORIENTATION for x in m], dtype=bool)] = np.nan
        return {"q": q, "gyro": _vec(x.angular_velocity for x in m), "acc": _vec(x.linear_acceleration for x in m)}
    if t == TWIST:
        return {"lin": _vec(x.twist.linear for x in m), "ang": _vec(x.twist.angular for x in m)}
    # Float64MultiArray / Float32MultiArray
    widths = {len(x.data) for x in m}
    if len(widths) > 1:
        first = len(m[0].data)
        k = next(i for i, x in enumerate(m) if len(x.data) != first)
        raise LogError(f"topic {topic.name}: message {k} has {len(m[k].data)} numbers, message 0 has {first}")
    width = widths.pop() if widths else 1
    return {"data": np.array([np.asarray(x.data, dtype=np.float64) for x in m], dtype=np.float64).reshape(-1, width)}


def _flatten_px4(topic: _Topic) -> dict[str, np.ndarray]:
    """A px4_msgs topic's fields as a ULog's (``q[0]``, ``x``, ``control[3]``: arrays (N,))."""
    if topic.table is not None:
        table = topic.table
        assert table.dtype.names is not None
        out_t: dict[str, np.ndarray] = {}
        for n in table.dtype.names:
            col = table[n]
            if col.ndim == 2:
                for i in range(col.shape[1]):
                    out_t[f"{n}[{i}]"] = np.ascontiguousarray(col[:, i])
            else:
                out_t[n] = np.ascontiguousarray(col)
        return out_t
    if not topic.messages:
        return {}
    first = topic.messages[0]
    names = [n for n in first.__dataclass_fields__ if not n.startswith("__") and not n.isupper()]
    out: dict[str, np.ndarray] = {}
    for n in names:
        column = [getattr(x, n) for x in topic.messages]
        if isinstance(getattr(first, n), np.ndarray):
            arr = np.array(column)
            for i in range(arr.shape[1]):
                out[f"{n}[{i}]"] = arr[:, i]
        else:
            out[n] = np.array(column)
    return out


def _rotate(q_wb: Array, v_b: Array) -> Array:
    """Body vectors (N, 3) into the world by ``q_wb`` (N, 4) (NaN where either is)."""
    from qukf.quaternion import to_matrix

    out = np.full(v_b.shape, np.nan)
    ok = ~(np.any(np.isnan(q_wb), axis=1) | np.any(np.isnan(v_b), axis=1))
    if np.any(ok):
        out[ok] = np.einsum("nij,nj->ni", to_matrix(q_wb[ok]), v_b[ok])
    return out


def _ros_stream(name: str, topic: _Topic, dec: dict[str, Array], frame: Frame,
                notes: list[str]) -> tuple[Array, str]:
    """The stream ``name`` of a ROS topic in our conventions, and which fields it came from."""
    ned = frame == "ned_frd"

    def vec(v: Array) -> Array:
        return ned_frd_vectors_to_ours(v) if ned else v + 0.0

    def quat() -> Array:
        q = ned_frd_quaternions_to_ours(dec["q"]) if ned else dec["q"]
        q, n_bad = unit_quaternions_or_nan(q, normalise=True, unchanged_within=QUAT_EXACT_TOL)
        if n_bad:
            notes.append(f"{topic.name}: {n_bad} quaternion(s) not unit (norm off by more than 1 %): NaN")
        return q

    t = topic.msgtype
    if name == "attitude":
        if t == IMU and np.all(np.isnan(dec["q"])):
            raise LogError(f"topic {topic.name}: the IMU gives no orientation (orientation_covariance[0] = -1)")
        return quat(), "orientation"
    if name == "position":
        return vec(dec["p"]), "position"
    if name == "velocity":
        if t == ODOMETRY:
            return _rotate(quat(), vec(dec["v_child"])), "twist.linear (child frame) rotated into the world"
        return vec(dec["lin"]), "twist.linear (world)"
    if name == "rate":
        if t == ODOMETRY:
            return vec(dec["w_child"]), "twist.angular (body)"
        if t == IMU:
            return vec(dec["gyro"]), "angular_velocity (body)"
        return vec(dec["ang"]), "twist.angular (body)"
    if name == "gyro":
        return vec(dec["gyro"]), "angular_velocity"
    if name == "accelerometer":
        return vec(dec["acc"]), "linear_acceleration"
    return dec["data"], "data"  # rotor_thrust, motor_command: no frame


def _px4_odometry(topic: _Topic, data: Mapping[str, np.ndarray], wanted: Iterable[str],
                  notes: list[str]) -> dict[str, tuple[Array, str]]:
    """The streams of a px4_msgs VehicleOdometry topic (see the module docstring)."""
    def field3(n: str) -> Array:
        return np.stack([np.asarray(data[f"{n}[{i}]"], dtype=np.float64) for i in range(3)], axis=1)

    frame = np.asarray(data["pose_frame"])
    q = ned_frd_quaternions_to_ours(np.stack([np.asarray(data[f"q[{i}]"], dtype=np.float64) for i in range(4)], axis=1))
    q, n_bad = unit_quaternions_or_nan(q, normalise=True)
    unknown = frame == PX4_FRAME_UNKNOWN
    q[unknown] = np.nan
    pos = ned_frd_vectors_to_ours(field3("position"))
    pos[unknown] = np.nan
    if n_bad:
        notes.append(f"{topic.name}: {n_bad} quaternion(s) not unit (norm off by more than 1 %): NaN")
    if np.any(unknown):
        notes.append(f"{topic.name}: pose_frame unknown on {int(np.count_nonzero(unknown))} messages: NaN")
    vframe = np.asarray(data["velocity_frame"])
    v = ned_frd_vectors_to_ours(field3("velocity"))
    body = vframe == PX4_FRAME_BODY_FRD
    if np.any(body):
        v[body] = _rotate(q[body], v[body])
    v[vframe == PX4_FRAME_UNKNOWN] = np.nan
    out = {"attitude": (q, "q"), "position": (pos, "position"), "velocity": (v, "velocity (velocity_frame)"),
           "rate": (ned_frd_vectors_to_ours(field3("angular_velocity")), "angular_velocity")}
    return {k: out[k] for k in wanted}


# --- which topics ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Source:
    """Where a stream comes from: the topic, the map key (or role) that chose it, its frame."""

    topic: str
    key: str
    frame: Frame


def _candidates_text(types: Mapping[str, str], names: Iterable[str]) -> str:
    return ", ".join(f"{n} ({_short(types[n])})" for n in sorted(names))


def _from_map(tmap: TopicMap, types: Mapping[str, str]) -> dict[str, _Source]:
    chosen: dict[str, _Source] = {}
    order = {k: i for i, k in enumerate(MAP_KEYS)}
    for e in sorted(tmap.entries, key=lambda e: order[e.key]):
        where = f"{tmap.source}: topics.{e.key}"
        if e.topic not in types:
            raise LogError(f"{where}: no topic {e.topic!r} in the bag (it has: "
                           f"{_candidates_text(types, types) or 'none'})")
        msgtype = types[e.topic]
        gives = GIVES.get(msgtype, ())
        missing = [s for s in MAP_KEYS[e.key] if s not in gives]
        if missing:
            takes = sorted({_short(t) for t, g in GIVES.items() if all(s in g for s in MAP_KEYS[e.key])})
            raise LogError(f"{where}: {e.topic} is a {msgtype}, which gives no {missing[0]} "
                           f"({e.key} takes {', '.join(takes)})")
        if msgtype in PX4_TYPES and e.frame is not None and e.frame != "ned_frd":
            raise LogError(f"{where}: {e.topic} is a {msgtype}: PX4's messages are ned_frd by definition")
        frame: Frame = "ned_frd" if msgtype in PX4_TYPES else (e.frame or tmap.frame)
        for s in MAP_KEYS[e.key]:
            chosen.setdefault(s, _Source(e.topic, e.key, frame))
    return chosen


def _px4_defaults(types: Mapping[str, str]) -> dict[str, str]:
    """PX4's topics under their default names: uORB name -> topic. :class:`LogError` when a name
    is there twice (several vehicles' namespaces)."""
    found: dict[str, list[str]] = {}
    for topic, msgtype in types.items():
        m = PX4_TOPIC.search(topic)
        if m and PX4_TYPES.get(msgtype) == m.group(1):
            found.setdefault(m.group(1), []).append(topic)
    for name, topics in found.items():
        if len(topics) > 1:
            raise LogError(f"several topics carry PX4's {name}: {', '.join(sorted(topics))}; name the ones to read "
                           f"with a topic map (--topics FILE)")
    return {name: topics[0] for name, topics in found.items()}


def _automatic(types: Mapping[str, str], notes: list[str]) -> dict[str, _Source]:
    px4 = _px4_defaults(types)
    chosen: dict[str, _Source] = {}
    if px4:
        for stream, names in PX4_AUTO.items():
            name = next((n for n in names if n in px4), None)
            if name is not None:
                chosen[stream] = _Source(px4[name], name, "ned_frd")
        read = {s.topic for s in chosen.values()}
        notes.append("PX4's default topics found: read " + ", ".join(sorted(read)))
        return chosen
    roles: dict[str, str] = {}
    for role, accepted in AUTO_ROLES.items():
        cands = [t for t, m in types.items() if m in accepted]
        if len(cands) > 1:
            raise LogError(f"several topics could be the {role}: {_candidates_text(types, cands)}; name the one "
                           f"to read with a topic map (--topics FILE, e.g. [topics] {role} = \"{sorted(cands)[0]}\")")
        if cands:
            roles[role] = cands[0]
    order = ("rotor_thrust", "motor_command", "pose", "odometry", "imu")
    for role in order:
        if role in roles:
            topic = roles[role]
            frame: Frame = "ned_frd" if types[topic] in PX4_TYPES else "enu_flu"
            for s in MAP_KEYS[role]:
                chosen.setdefault(s, _Source(topic, role, frame))
    if "rate" not in chosen and "imu" in roles and types[roles["imu"]] == IMU:
        chosen["rate"] = _Source(roles["imu"], "imu", "enu_flu")
    return chosen


# --- the reader ------------------------------------------------------------------------------------
def _times(name: str, t_ns: np.ndarray, path: Path, topic: str, what: str) -> BoolArray:
    """Check a stream's times (ns): never backwards; ``fresh`` where they advance."""
    back = np.nonzero(np.diff(t_ns) < 0)[0]
    if back.size:
        k = int(back[0]) + 1
        hint = " (try --stamps receive)" if what != "receive time" else ""
        raise LogError(f"{path}: topic {topic}: {name} time goes backwards at message {k} ({what} "
                       f"{int(t_ns[k])} ns after {int(t_ns[k - 1])} ns){hint}")
    fresh = np.ones(t_ns.shape, dtype=np.bool_)
    fresh[1:] = t_ns[1:] > t_ns[:-1]
    return fresh


def read_bag(path: str | Path, topics: TopicMap | str | Path | None = None,
             stamps: str = "header") -> FlightLog:
    """Read a ROS bag (see the module docstring): a rosbag2 folder, a ``.db3`` or ``.mcap``
    file, or a ROS 1 ``.bag``. ``topics``: a :class:`TopicMap` or the path of one (TOML), None
    to pick the topics automatically; ``stamps``: ``"header"`` or ``"receive"``. Needs rosbags
    (``pip install qukf[bags]``). Errors are :class:`LogError` with one line."""
    p = Path(path)
    if stamps not in STAMPS:
        raise LogError(f"--stamps: choose header or receive, got {stamps!r}")
    tmap = load_topic_map(topics) if isinstance(topics, (str, Path)) else topics
    _check_name(p)
    store = typestore()
    _, types, _ = _read_topics(p, (), store)
    notes: list[str] = []
    chosen = _from_map(tmap, types) if tmap is not None else _automatic(types, notes)
    for need in ("attitude", "position"):
        if need not in chosen:
            have = _candidates_text(types, types) or "none"
            raise LogError(f"{p}: no topic gives the {need} (a PoseStamped, PoseWithCovarianceStamped, Odometry or "
                           f"px4_msgs topic; the bag has: {have})")
    wanted = {s.topic for s in chosen.values()}
    read, _, kind = _read_topics(p, wanted, store)
    for name in sorted(wanted):
        if read[name].receive_ns.size == 0:
            raise LogError(f"{p}: topic {name} has no message")
    unread = sorted(set(types) - wanted)
    if unread:
        notes.append(f"topics not read: {', '.join(unread)}")

    t_ns: dict[str, np.ndarray] = {}
    raw: dict[str, tuple[Array, BoolArray, str]] = {}
    receive: dict[str, np.ndarray] = {}  # stream -> the receive time (ns) of each row's message
    clocks: dict[str, str] = {}  # stream -> what times it
    decoded: dict[str, dict[str, Array]] = {}
    px4_found: dict[str, PX4Topic] = {}
    px4_data: dict[str, dict[str, np.ndarray]] = {}
    for stream, src in chosen.items():
        topic = read[src.topic]
        if topic.msgtype in PX4_TYPES:
            uorb = PX4_TYPES[topic.msgtype]
            if src.topic not in px4_data:
                px4_data[src.topic] = _flatten_px4(topic)
            data = px4_data[src.topic]
            if uorb == "vehicle_odometry":
                key = "timestamp_sample" if stamps == "header" else "receive time"
                tn = np.asarray(data[key], dtype=np.int64) * 1000 if stamps == "header" else topic.receive_ns
                values, fields = _px4_odometry(topic, data, [stream], notes)[stream]
                t_ns[stream] = tn
                raw[stream] = (values, _times(stream, tn, p, src.topic, key), f"{src.topic} {fields} ({key})")
                receive[stream] = topic.receive_ns
                clocks[stream] = "px4" if stamps == "header" else "receive"
                continue
            if uorb in px4_found and px4_found[uorb].path != src.topic:
                raise LogError(f"{p}: two topics carry PX4's {uorb}: {px4_found[uorb].path}, {src.topic}")
            rec = topic.receive_ns // 1000 if stamps == "receive" else None
            try:
                px4_found[uorb] = PX4Topic(src.topic, uorb, data, receive_us=rec)
            except LogError as exc:
                raise LogError(f"{p}: {exc} (try --stamps receive)" if rec is None else f"{p}: {exc}") from None
            continue
        if src.topic not in decoded:
            try:
                decoded[src.topic] = _decode_ros(topic)
            except LogError as exc:
                raise LogError(f"{p}: {exc}") from None
        if topic.msgtype in (F64_ARRAY, F32_ARRAY) or stamps == "receive":
            tn, key, clock = topic.receive_ns, "receive time", "receive"
        else:
            tn, key, clock = _header_ns(topic.messages), "header.stamp", "header"
            if np.all(tn == 0):
                raise LogError(f"{p}: topic {src.topic}: every header stamp is 0; use --stamps receive")
        values, fields = _ros_stream(stream, topic, decoded[src.topic], src.frame, notes)
        frame_text = f", {src.frame}" if stream not in ("rotor_thrust", "motor_command") else ""
        t_ns[stream] = tn
        raw[stream] = (values, _times(stream, tn, p, src.topic, key),
                       f"{src.topic} {_short(topic.msgtype)} {fields} ({key}{frame_text})")
        receive[stream] = topic.receive_ns
        clocks[stream] = clock

    if px4_found:
        wanted_px4 = {s for s, src in chosen.items() if read[src.topic].msgtype in PX4_TYPES
                      and PX4_TYPES[read[src.topic].msgtype] != "vehicle_odometry"}
        try:
            px4_t_us, px4_raw = px4_streams(str(p), px4_found, None, notes)
        except LogError as exc:
            raise LogError(f"{exc} (try --stamps receive)" if stamps == "header" else str(exc)) from None
        for stream in wanted_px4:
            values, fresh, source = px4_raw[stream]
            if stamps == "receive":  # the receive times in full (the PX4 topics hold them in us)
                t_ns[stream] = read[chosen[stream].topic].receive_ns
                fresh = _times(stream, t_ns[stream], p, chosen[stream].topic, "receive time")
            else:
                t_ns[stream] = px4_t_us[stream].astype(np.int64) * 1000
            raw[stream] = (values, fresh, f"{chosen[stream].topic} {source}")
            receive[stream] = read[chosen[stream].topic].receive_ns
            clocks[stream] = "px4" if stamps == "header" else "receive"
    if stamps == "header" and "px4" in clocks.values() and any(c != "px4" for c in clocks.values()):
        px4s = sorted(s for s, c in clocks.items() if c == "px4")
        others = sorted(s for s, c in clocks.items() if c != "px4")
        raise LogError(f"{p}: the streams {', '.join(px4s)} are timed by PX4's clock and {', '.join(others)} by ROS "
                       "time: use --stamps receive to time them all by the bag's receive times")

    origin_stream = min(t_ns, key=lambda s: int(t_ns[s][0]))
    origin_ns = int(t_ns[origin_stream][0])
    streams = streams_from_raw(raw, {k: (t - origin_ns) / 1e9 for k, t in t_ns.items()}, px4_found)
    notes.extend(px4_topic_notes(px4_found, origin_ns // 1000))
    stale = {s: st.stale_count for s, st in streams.items() if st.stale_count}
    if stale:
        notes.append("samples whose time repeats the previous one's (not fresh): "
                     + ", ".join(f"{s} {n}" for s, n in stale.items()))
    clock_text = {"header": "header stamps (ROS time)", "receive": "the bag's receive times",
                  "px4": "PX4's timestamp fields (PX4's clock)"}[clocks[origin_stream]]
    origin_receive_us = int(receive[origin_stream][0]) // 1000
    metadata = {"bag": kind, "stamps": stamps,
                "topics": ", ".join(f"{s}={src.topic}" for s, src in chosen.items()),
                "time_origin_ns": str(origin_ns)}
    return FlightLog(path=str(p), format="bag", streams=streams,
                     time_origin=f"the earliest sample of the streams read ({origin_stream}, "
                                 f"{chosen[origin_stream].topic}), {origin_ns} ns by {clock_text}",
                     time_origin_unix_us=origin_receive_us, metadata=metadata, notes=tuple(notes))

