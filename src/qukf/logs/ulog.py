"""PX4 ULog files (a flight controller's or its simulator's log), read through ``pyulog``
(the ``ulog`` extra).

Topics (instance 0 of each) and the streams they become, all turned from NED/FRD into ours
(:mod:`qukf.logs.frames`):

* ``vehicle_attitude`` ``q[0..3]`` -> ``attitude`` (normalised; PX4's ``q`` rotates FRD body
  vectors into NED);
* ``vehicle_local_position`` ``x y z`` -> ``position``, ``vx vy vz`` -> ``velocity``; a
  component PX4 flags invalid (``xy_valid``, ``z_valid``, ``v_xy_valid``, ``v_z_valid`` 0)
  is NaN;
* ``vehicle_angular_velocity`` ``xyz[0..2]`` -> ``rate``;
* ``sensor_combined`` ``gyro_rad[0..2]`` -> ``gyro`` (at ``timestamp``) and
  ``accelerometer_m_s2[0..2]`` -> ``accelerometer`` (specific force, at ``timestamp +
  accelerometer_timestamp_relative``; NaN where that is PX4's "invalid" marker). Without it,
  ``vehicle_imu`` (calibrated): ``delta_angle[0..2] / delta_angle_dt`` -> ``gyro`` and
  ``delta_velocity[0..2] / delta_velocity_dt`` -> ``accelerometer``, the mean over each
  interval at its end (``timestamp_sample``), as ``sensor_combined`` gives the same samples
  (a test checks it on the shared PX4 log); without either, ``sensor_accel`` and
  ``sensor_gyro`` ``x y z`` (the drivers' samples in the body frame, not calibrated: their
  offsets are the bias states' to find);
* ``actuator_motors`` ``control[0..n-1]`` -> ``motor_command`` (normalised 0..1, ``n`` =
  ``CA_ROTOR_COUNT``); PX4 writes NaN for a stopped (disarmed) motor: it becomes 0;
* ``vehicle_land_detected`` ``landed``, ``ground_contact``, ``maybe_landed`` ->
  ``land_detected`` (0/1; optional).

``attitude``, ``position``, ``rate`` and ``motor_command`` are required (a missing topic is a
:class:`LogError` naming it); the others are read when the log has them. Times are each
message's ``timestamp_sample`` where the topic has one, else its ``timestamp`` (microseconds
of PX4's boot clock), in seconds from the earliest sample of the streams read
(:attr:`FlightLog.time_origin_unix_us` is ``None``: PX4's clock is not unix time). A message
whose sample time equals the previous one's republishes that sample: not fresh. A time
earlier than the previous message's is a :class:`LogError` naming the topic and message.

Parameters: all of the log's initial parameters (``FlightLog.parameters``), among them
``CA_ROTOR_COUNT``, ``CA_ROTOR{i}_PX/PY/PZ``, ``CA_ROTOR{i}_KM``, ``CA_ROTOR{i}_CT`` and
``MPC_THR_HOVER``; :func:`qukf.logs.geometry.px4_rotor_geometry` turns the ``CA_ROTOR*`` ones
into the rotors in our body frame. The notes list the estimator's resets (``*_reset_counter``)
and the stretches where its position is flagged invalid.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qukf.logs.core import Array, BoolArray, FlightLog, LogError, Stream, make_stream
from qukf.logs.frames import ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours, unit_quaternions_or_nan
from qukf.logs.text import read_bytes

PYULOG_MISSING = "reading ULog needs pyulog: pip install qukf[ulog]"
ULOG_MAGIC = b"ULog\x01\x12\x35"
# sensor_combined.accelerometer_timestamp_relative when the accelerometer sample is invalid.
RELATIVE_TIMESTAMP_INVALID = 2147483647
# The time key of a topic timed by a bag's receive times (qukf.logs.bag, --stamps receive).
RECEIVE_KEY = "receive time"

TOPICS = ("vehicle_attitude", "vehicle_local_position", "vehicle_angular_velocity", "sensor_combined",
          "vehicle_imu", "sensor_accel", "sensor_gyro", "actuator_motors", "vehicle_land_detected")

REQUIRED_TOPICS = ("vehicle_attitude", "vehicle_local_position", "vehicle_angular_velocity", "actuator_motors")
RESET_COUNTERS = {"vehicle_local_position": ("xy_reset_counter", "z_reset_counter", "vxy_reset_counter",
                                             "vz_reset_counter", "heading_reset_counter"),
                  "vehicle_attitude": ("quat_reset_counter",)}


def _import_ulog() -> Callable[..., Any]:
    try:
        from pyulog import ULog
    except ImportError:
        raise LogError(PYULOG_MISSING) from None
    return ULog  # type: ignore[no-any-return]


class PX4Topic:
    """One topic's fields (``data[name]`` arrays), its sample times (us) and checks."""

    def __init__(self, path: str, name: str, data: Mapping[str, np.ndarray],
                 receive_us: np.ndarray | None = None) -> None:
        self.path, self.name, self.data = path, name, data
        if receive_us is not None:  # a bag's receive times instead of PX4's own (qukf.logs.bag)
            key = RECEIVE_KEY
            self.t_us = np.asarray(receive_us, dtype=np.int64)
        else:
            key = "timestamp_sample" if "timestamp_sample" in data else "timestamp"
            self.t_us = np.asarray(data[key]).astype(np.int64)
        self.time_key = key
        back = np.nonzero(np.diff(self.t_us) < 0)[0]
        if back.size:
            k = int(back[0]) + 1
            raise LogError(f"{path}: {name}: time goes backwards at message {k} "
                           f"({key} {self.t_us[k]} us after {self.t_us[k - 1]} us)")

    def field(self, name: str) -> Array:
        if name not in self.data:
            raise LogError(f"{self.path}: {self.name}: missing field {name!r}")
        return np.asarray(self.data[name], dtype=np.float64)

    def fields(self, names: Sequence[str]) -> Array:
        return np.stack([self.field(n) for n in names], axis=1)

    def fresh(self) -> BoolArray:
        out = np.ones(self.t_us.shape, dtype=np.bool_)
        out[1:] = self.t_us[1:] > self.t_us[:-1]
        return out


# --- the topics into streams (shared with the px4_msgs topics of a ROS 2 bag, qukf.logs.bag) -------
Raw = dict[str, tuple[Array, BoolArray, str]]  # stream name -> (values, fresh, source)
LAND_FIELDS = ("landed", "ground_contact", "maybe_landed")


def _accelerometer_times(sc: PX4Topic) -> tuple[np.ndarray, np.ndarray]:
    """sensor_combined's accelerometer times (us) and the rows PX4 marks invalid (N,) bool."""
    rel = sc.data.get("accelerometer_timestamp_relative")
    rel_us = np.zeros(sc.t_us.shape, dtype=np.int64) if rel is None else np.asarray(rel).astype(np.int64)
    invalid = rel_us == RELATIVE_TIMESTAMP_INVALID
    rel_us[invalid] = 0
    if sc.time_key == RECEIVE_KEY:  # receive times: every sample of a message at its arrival
        rel_us[:] = 0
    return sc.t_us + rel_us, invalid


def px4_streams(path: str, found: Mapping[str, PX4Topic], rotor_count: float | None,
                notes: list[str]) -> tuple[dict[str, np.ndarray], Raw]:
    """The streams of PX4's topics ``found`` (uORB name -> :class:`PX4Topic`; each one optional):
    per stream its sample times (us) and ``(values, fresh, source)`` in our conventions (see the
    module docstring); ``rotor_count`` the motors of ``actuator_motors`` (``CA_ROTOR_COUNT``;
    None: the motors with a command). What is set to NaN or 0 is appended to ``notes``."""
    t_us: dict[str, np.ndarray] = {}
    raw: Raw = {}
    att = found.get("vehicle_attitude")
    if att is not None:
        q, n_bad = unit_quaternions_or_nan(ned_frd_quaternions_to_ours(att.fields([f"q[{i}]" for i in range(4)])),
                                           normalise=True)
        if n_bad:
            notes.append(f"{n_bad} vehicle_attitude quaternion(s) are not unit (norm off by more than 1 %): NaN")
        t_us["attitude"], raw["attitude"] = att.t_us, (q, att.fresh(), f"vehicle_attitude q[0..3] ({att.time_key})")

    lpos = found.get("vehicle_local_position")
    if lpos is not None:
        pos = lpos.fields(["x", "y", "z"])
        vel = lpos.fields(["vx", "vy", "vz"])
        for arr, flag_xy, flag_z in ((pos, "xy_valid", "z_valid"), (vel, "v_xy_valid", "v_z_valid")):
            if flag_xy in lpos.data:
                arr[np.asarray(lpos.data[flag_xy]) == 0, :2] = np.nan
            if flag_z in lpos.data:
                arr[np.asarray(lpos.data[flag_z]) == 0, 2] = np.nan
        src = f"vehicle_local_position ({lpos.time_key})"
        t_us["position"], raw["position"] = lpos.t_us, (ned_frd_vectors_to_ours(pos), lpos.fresh(), src + " x y z")
        t_us["velocity"], raw["velocity"] = lpos.t_us, (ned_frd_vectors_to_ours(vel), lpos.fresh(),
                                                        src + " vx vy vz")

    rate = found.get("vehicle_angular_velocity")
    if rate is not None:
        t_us["rate"], raw["rate"] = rate.t_us, (
            ned_frd_vectors_to_ours(rate.fields([f"xyz[{i}]" for i in range(3)])), rate.fresh(),
            f"vehicle_angular_velocity xyz[0..2] ({rate.time_key})")

    motors = found.get("actuator_motors")
    if motors is not None:
        if rotor_count is not None:
            n_rotors = int(rotor_count)
        else:
            n_rotors = sum(1 for i in range(16) if f"control[{i}]" in motors.data
                           and not np.all(np.isnan(np.asarray(motors.data[f"control[{i}]"], dtype=np.float64))))
            notes.append(f"no CA_ROTOR_COUNT parameter: {n_rotors} motors with commands")
        cmd = motors.fields([f"control[{i}]" for i in range(n_rotors)])
        stopped = np.isnan(cmd)
        if np.any(stopped):
            notes.append(f"actuator_motors: {int(np.count_nonzero(stopped))} NaN commands (PX4: motor stopped) "
                         "set to 0")
            cmd[stopped] = 0.0
        t_us["motor_command"], raw["motor_command"] = motors.t_us, (
            cmd, motors.fresh(), f"actuator_motors control[0..{n_rotors - 1}] ({motors.time_key})")

    sc = found.get("sensor_combined")
    if sc is None:
        _imu_fallback(path, found, t_us, raw, notes)
    else:
        gyro = ned_frd_vectors_to_ours(sc.fields([f"gyro_rad[{i}]" for i in range(3)]))
        t_us["gyro"], raw["gyro"] = sc.t_us, (gyro, sc.fresh(), f"sensor_combined gyro_rad[0..2] ({sc.time_key})")
        acc = ned_frd_vectors_to_ours(sc.fields([f"accelerometer_m_s2[{i}]" for i in range(3)]))
        t_acc, invalid = _accelerometer_times(sc)
        acc[invalid] = np.nan
        if np.any(np.diff(t_acc) < 0):
            k = int(np.argmax(np.diff(t_acc) < 0)) + 1
            raise LogError(f"{path}: sensor_combined: accelerometer time goes backwards at message {k}")
        fresh_acc = np.ones(t_acc.shape, dtype=np.bool_)
        fresh_acc[1:] = t_acc[1:] > t_acc[:-1]
        when = "receive time" if sc.time_key == RECEIVE_KEY else "timestamp + accelerometer_timestamp_relative"
        t_us["accelerometer"], raw["accelerometer"] = t_acc, (
            acc, fresh_acc, f"sensor_combined accelerometer_m_s2[0..2] ({when})")

    land = found.get("vehicle_land_detected")
    if land is not None:
        names = [n for n in LAND_FIELDS if n in land.data]
        t_us["land_detected"], raw["land_detected"] = land.t_us, (
            land.fields(names), land.fresh(), f"vehicle_land_detected {' '.join(names)} ({land.time_key})")
    return t_us, raw


def _imu_fallback(path: str, found: Mapping[str, PX4Topic], t_us: dict[str, np.ndarray], raw: Raw,
                  notes: list[str]) -> None:
    """The accelerometer and gyro streams of a log without ``sensor_combined``: from
    ``vehicle_imu``'s integrals, else from ``sensor_accel`` and ``sensor_gyro`` (module
    docstring); added to ``t_us`` and ``raw``, what is left out said in ``notes``."""
    vi = found.get("vehicle_imu")
    if vi is not None:
        for stream, delta in (("gyro", "delta_angle"), ("accelerometer", "delta_velocity")):
            dt_s = vi.field(f"{delta}_dt") * 1e-6
            values = vi.fields([f"{delta}[{i}]" for i in range(3)])
            with np.errstate(divide="ignore", invalid="ignore"):
                mean = np.where(dt_s[:, None] > 0.0, values / dt_s[:, None], np.nan)
            t_us[stream], raw[stream] = vi.t_us, (ned_frd_vectors_to_ours(mean), vi.fresh(),
                                                  f"vehicle_imu {delta}[0..2] / {delta}_dt ({vi.time_key})")
        notes.append("no sensor_combined topic: the accelerometer and the gyro from vehicle_imu")
        return
    taken = []
    for stream, topic in (("accelerometer", "sensor_accel"), ("gyro", "sensor_gyro")):
        tp = found.get(topic)
        if tp is None:
            continue
        t_us[stream], raw[stream] = tp.t_us, (ned_frd_vectors_to_ours(tp.fields(["x", "y", "z"])), tp.fresh(),
                                              f"{topic} x y z ({tp.time_key}; not calibrated)")
        taken.append(topic)
    if taken:
        notes.append(f"no sensor_combined or vehicle_imu topic: the IMU from {' and '.join(taken)} (not calibrated)")
    else:
        notes.append("no sensor_combined, vehicle_imu, sensor_accel or sensor_gyro topic: no accelerometer or "
                     "gyro stream")


def _load(path: str, ulog_class: Callable[..., Any]) -> tuple[Any, str]:
    """The parsed ULog and the first line pyulog printed (it reports damage on stdout)."""
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            ulog = ulog_class(path, list(TOPICS))
    except Exception as exc:  # pyulog raises assorted errors on a damaged file
        raise LogError(f"{path}: cannot parse the ULog: {exc}") from None
    lines = [ln.strip() for ln in printed.getvalue().splitlines() if ln.strip()]
    return ulog, lines[0] if lines else ""


def _flag_notes(topic: PX4Topic, origin_us: int) -> list[str]:
    notes = []
    for counter in RESET_COUNTERS.get(topic.name, ()):
        if counter not in topic.data:
            continue
        c = np.asarray(topic.data[counter]).astype(np.int64)
        for k in np.nonzero(np.diff(c) != 0)[0]:
            notes.append(f"{topic.name}.{counter} changes at t = {(topic.t_us[k + 1] - origin_us) / 1e6:.3f} s "
                         f"(a reset of PX4's estimator)")
    return notes


def _invalid_note(topic: PX4Topic, flag: str, origin_us: int) -> list[str]:
    if flag not in topic.data:
        return []
    bad = np.asarray(topic.data[flag]) == 0
    if not np.any(bad):
        return []
    t = (topic.t_us[bad] - origin_us) / 1e6
    return [f"{topic.name}.{flag} is 0 on {int(np.count_nonzero(bad))} messages ({t[0]:.3f} .. {t[-1]:.3f} s): NaN"]


def streams_from_raw(raw: Raw, t_s: Mapping[str, np.ndarray], found: Mapping[str, PX4Topic]) -> dict[str, Stream]:
    """The :class:`Stream` s of ``raw`` (name -> values, fresh, source: :func:`px4_streams`'s
    output, or a bag's streams), each timed by ``t_s[name]`` (s from the log's origin); the PX4
    topics ``found`` name the land detector's columns."""
    streams = {}
    for name, (values, fresh, source) in raw.items():
        cols = unit = frame = None
        if name == "motor_command":
            cols = tuple(f"m{i}" for i in range(values.shape[1]))
        if name == "land_detected":
            cols = tuple(n for n in LAND_FIELDS if n in found["vehicle_land_detected"].data)
            unit, frame = "0/1", "PX4 land detector flags"
        streams[name] = make_stream(name, t_s[name], values, fresh, source, columns=cols, unit=unit, frame=frame)
    return streams


def px4_topic_notes(found: Mapping[str, PX4Topic], origin_us: int) -> list[str]:
    """The notes of PX4's flags in ``found``: position flagged invalid, estimator resets."""
    notes: list[str] = []
    lpos, att = found.get("vehicle_local_position"), found.get("vehicle_attitude")
    if lpos is not None:
        notes.extend(_invalid_note(lpos, "xy_valid", origin_us) + _invalid_note(lpos, "z_valid", origin_us))
    if att is not None:
        notes.extend(_flag_notes(att, origin_us))
    if lpos is not None:
        notes.extend(_flag_notes(lpos, origin_us))
    return notes


def read_ulog(path: str | Path) -> FlightLog:
    """Read a PX4 ULog (see the module docstring); needs ``pyulog`` (``pip install qukf[ulog]``)."""
    path = str(path)
    ulog_class = _import_ulog()
    head = read_bytes(path, len(ULOG_MAGIC))
    if head != ULOG_MAGIC:
        raise LogError(f"{path}: not a ULog (the file does not start with the ULog magic bytes)")
    ulog, complaint = _load(path, ulog_class)
    damaged = bool(getattr(ulog, "file_corruption", False))
    found: dict[str, PX4Topic] = {}
    others: dict[str, int] = {}
    for d in ulog.data_list:
        if d.name not in TOPICS:
            continue
        if d.multi_id == 0:
            found[d.name] = PX4Topic(path, d.name, d.data)
        else:
            others[d.name] = others.get(d.name, 0) + 1
    for name in REQUIRED_TOPICS:
        if name not in found:
            why = f" (pyulog reports the file damaged: {complaint or 'file corruption'})" if damaged else ""
            raise LogError(f"{path}: missing topic {name!r}{why}")
    params = {k: float(v) for k, v in ulog.initial_parameters.items()}
    notes: list[str] = [f"{name} has {n} more instance(s); instance 0 is read" for name, n in others.items()]
    changed = sorted({name for _, name, _ in ulog.changed_parameters
                      if name.startswith("CA_") or name.startswith("MPC_THR")})
    if changed:
        notes.append(f"parameters changed during the log (initial values kept): {', '.join(changed)}")
    if damaged:
        notes.append(f"pyulog reports a damaged stretch in the file (messages skipped): {complaint}")

    t_us, raw = px4_streams(path, found, params.get("CA_ROTOR_COUNT"), notes)
    origin_us = int(min(int(t[0]) for t in t_us.values() if t.size))
    streams = streams_from_raw(raw, {k: (t - origin_us) / 1e6 for k, t in t_us.items()}, found)
    notes.extend(px4_topic_notes(found, origin_us))
    info = ulog.msg_info_dict
    metadata = {k: str(info[k]) for k in ("ver_hw", "ver_sw", "sys_name") if k in info}
    metadata["start_timestamp_us"] = str(ulog.start_timestamp)
    metadata["time_origin_boot_us"] = str(origin_us)
    return FlightLog(path=path, format="ulog", streams=streams, parameters=params,
                     time_origin=f"the earliest sample of the streams read, {origin_us} us on PX4's boot clock "
                                 f"({(origin_us - ulog.start_timestamp) / 1e6:+.3f} s from the log's start)",
                     time_origin_unix_us=None, metadata=metadata, notes=tuple(notes))
