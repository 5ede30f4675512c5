"""``qukf replay ... --export-mcap FILE``: a replay's estimates as an MCAP file of ROS 2
messages, which Foxglove and PlotJuggler open directly.

The messages are ROS 2 messages serialised as CDR (message encoding ``cdr``), each channel with
its ``ros2msg`` schema (the message's definition and those of the messages inside it, the text
``ros2 bag`` writes), in the MCAP profile ``ros2``. It needs the ``bags`` extra
(``pip install qukf[bags]``: ``mcap`` writes the file, ``rosbags`` serialises the messages).

Channels, per estimator ``E`` (``-`` written ``_``: a ROS 2 name has none), under
``/qukf/<E>/``:

* ``wrench`` (``geometry_msgs/msg/WrenchStamped``, frame ``base_link``, body FLU): the force
  ``F_b = R(q_wb)^T F_h`` (N) and the torque ``M_h`` (N m);
* ``wrench_world`` (``WrenchStamped``, frame ``world``): the force ``F_h`` (N) and the torque
  ``R(q_wb) M_h`` (N m);
* ``wrench_covariance`` (``std_msgs/msg/Float64MultiArray``): the 6x6 covariance of
  ``[F_h (N, world), M_h (N m, body)]``, row-major, ``layout.dim`` ``rows`` and ``cols``;
* ``wrench_sigma`` (``Float64MultiArray``): its 6 standard deviations (the square roots of its
  diagonal);
* ``odometry`` (``nav_msgs/msg/Odometry``, frame ``world``, child frame ``base_link``): the
  pose ``r_w``, ``q_wb`` and, in the child frame as ROS has it, the twist ``R^T v_w`` (m/s) and
  ``omega_b`` (rad/s); its covariances are zeros (unknown: the replay keeps the covariance of
  the wrench only);
* ``nis/<sensor>`` (``std_msgs/msg/Float64``): the sensor's normalised innovation squared, at
  the updates it took part in.

And once for the log, ``/qukf/contact`` (``std_msgs/msg/Bool``), at every update: true where the
vehicle is on the ground or held (:mod:`qukf.replay.contact`), where the wrench estimated is that
contact's, not a push.

The wrench, covariance and odometry channels are at the recorded updates (``History.rows``:
every update with the default ``--record-every auto`` for a log of up to about 15 minutes at
100 Hz), where the estimated attitude the rotations need is known; the NIS at every update.
With ``--smooth-lag``, ``<E>_smoothed`` has ``wrench``, ``wrench_world`` and ``odometry`` of the
smoothed estimates (the smoother keeps no covariance and has no NIS).

Stamps (the header's, and each message's log and publish time, in ns): the log's
``time_origin_unix_us`` (unix time) plus the update's time ``t``; for a log without a unix
origin (CSV, PX4 ULog) they count from 0 at the log's ``t = 0``. A metadata record ``qukf``
holds the version, the log, the estimators, the frames and the time origin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from qukf._io import write_atomic_with
from qukf.layout import PHYSICAL
from qukf.logs import LogError
from qukf.quaternion import to_matrix
from qukf.replay.contact import in_contact
from qukf.replay.outputs import log_name
from qukf.replay.run import History, ReplayResult
from qukf.replay.stream import PROGRESS_MIN_EVENTS, _ns
from qukf.runs.smoothed_estimates import smoothed_name

Array = NDArray[np.float64]

BAGS_MISSING = "--export-mcap needs rosbags and mcap: pip install qukf[bags]"
WORLD_FRAME = "world"
BODY_FRAME = "base_link"
TOPIC_ROOT = "/qukf"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_NAME = "qukf"
NS_PER_S = 1_000_000_000
NS_PER_US = 1_000

WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
FLOAT64 = "std_msgs/msg/Float64"
BOOL = "std_msgs/msg/Bool"
CONTACT_CHANNEL = "contact"  # /qukf/contact, Bool, at every update
# The channels of one estimator: topic (under /qukf/<E>/) -> message type; the NIS ones are
# nis/<sensor>, Float64. A smoothed estimate has SMOOTHED_CHANNELS only.
CHANNELS = {"wrench": WRENCH_STAMPED, "wrench_world": WRENCH_STAMPED, "wrench_covariance": FLOAT64_MULTI_ARRAY,
            "wrench_sigma": FLOAT64_MULTI_ARRAY, "odometry": ODOMETRY}
SMOOTHED_CHANNELS = ("wrench", "wrench_world", "odometry")
NIS_CHANNEL = "nis"
# The components of the wrench's covariance and standard deviations, in their order.
WRENCH_COMPONENTS = "Fx,Fy,Fz (N, world),Mx,My,Mz (N m, body)"
WRENCH_SIZE = 6
# A ROS covariance of zeros: unknown (the replay does not keep the pose's and twist's).
ROS_COVARIANCE_SIZE = 36


def topic_name(estimator: str) -> str:
    """An estimator's name as a ROS 2 name (``qukf-coupled`` -> ``qukf_coupled``): ROS 2 names
    hold letters, digits and underscores."""
    return estimator.replace("-", "_")


def _bags() -> tuple[Any, Any]:
    """``(mcap.writer.Writer, the ROS 2 Humble typestore)``; :class:`LogError` naming the extra
    when ``mcap`` or ``rosbags`` is missing."""
    try:
        from mcap.writer import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise LogError(BAGS_MISSING) from None
    return Writer, get_typestore(Stores.ROS2_HUMBLE)


def check_bags() -> None:
    """:class:`LogError` naming ``pip install qukf[bags]`` unless ``mcap`` and ``rosbags`` import."""
    _bags()


def stamps_ns(result: ReplayResult, t: Array) -> NDArray[np.int64]:
    """The stamps (ns) of the times ``t`` (s, the log's time line): the log's unix origin plus
    ``t``, or ``t`` alone when the log has no unix origin. :class:`LogError` for a time before
    the stamps' zero (an MCAP time has no sign)."""
    origin_us = result.log.time_origin_unix_us
    ns = _ns(t) + (0 if origin_us is None else int(origin_us) * NS_PER_US)
    if ns.size and int(ns.min()) < 0:
        raise LogError(f"--export-mcap: {log_name(result.log)}: a time before the stamps' origin "
                       f"(t = {float(np.min(t)):.9g} s)")
    return ns


@dataclass(frozen=True)
class _State:
    """The recorded rows of one estimate, rotated as the channels need them: ``q_wb`` (R, 4),
    ``r_w``, ``v_b``, ``omega_b``, ``f_b``, ``f_w``, ``m_b``, ``m_w`` (R, 3)."""

    q_wb: Array
    r_w: Array
    v_b: Array
    omega_b: Array
    f_b: Array
    f_w: Array
    m_b: Array
    m_w: Array


def body_and_world(physical: Array) -> _State:
    """:class:`_State` of the physical states ``physical`` (R, 19) ``[q_wb, r_w, v_w, omega_b,
    F_h (world), M_h (body)]``: with ``R = R(q_wb)`` (body to world), ``F_b = R^T F_h``,
    ``M_w = R M_h``, ``v_b = R^T v_w``."""
    q = physical[:, PHYSICAL.slice("q_wb")]
    rot = to_matrix(q)
    f_w = physical[:, PHYSICAL.slice("F_h")]
    m_b = physical[:, PHYSICAL.slice("M_h")]
    v_w = physical[:, PHYSICAL.slice("v_w")]
    return _State(q, physical[:, PHYSICAL.slice("r_w")], np.einsum("kji,kj->ki", rot, v_w),
                  physical[:, PHYSICAL.slice("omega_b")], np.einsum("kji,kj->ki", rot, f_w), f_w, m_b,
                  np.einsum("kij,kj->ki", rot, m_b))


class _Messages:
    """The ROS 2 messages of the channels, built from numbers (Python floats) and serialised."""

    def __init__(self, store: Any) -> None:
        self.store = store
        t = store.types
        self._time, self._header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self._vec, self._wrench, self._wrench_stamped = (t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Wrench"],
                                                         t[WRENCH_STAMPED])
        self._point, self._quat, self._pose = (t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"],
                                               t["geometry_msgs/msg/Pose"])
        self._pose_cov, self._twist, self._twist_cov = (t["geometry_msgs/msg/PoseWithCovariance"],
                                                        t["geometry_msgs/msg/Twist"],
                                                        t["geometry_msgs/msg/TwistWithCovariance"])
        self._odometry, self._float64, self._bool = t[ODOMETRY], t[FLOAT64], t[BOOL]
        self._array, self._layout, self._dim = (t[FLOAT64_MULTI_ARRAY], t["std_msgs/msg/MultiArrayLayout"],
                                                t["std_msgs/msg/MultiArrayDimension"])
        self._zeros = np.zeros(ROS_COVARIANCE_SIZE)
        self.cov_layout = self._layout(dim=[self._dim(label="rows", size=WRENCH_SIZE, stride=WRENCH_SIZE ** 2),
                                            self._dim(label="cols", size=WRENCH_SIZE, stride=WRENCH_SIZE)],
                                       data_offset=0)
        self.sigma_layout = self._layout(dim=[self._dim(label=WRENCH_COMPONENTS, size=WRENCH_SIZE,
                                                        stride=WRENCH_SIZE)], data_offset=0)

    def schema(self, typename: str) -> bytes:
        """The ``ros2msg`` schema of ``typename``: its definition, then each message inside it."""
        text, _ = self.store.generate_msgdef(typename, ros_version=2)
        return str(text).encode("utf-8")

    def serialize(self, message: Any, typename: str) -> bytes:
        return bytes(self.store.serialize_cdr(message, typename, little_endian=True))

    def header(self, ns: int, frame: str) -> Any:
        return self._header(stamp=self._time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S), frame_id=frame)

    def _v(self, v: list[float]) -> Any:
        return self._vec(x=v[0], y=v[1], z=v[2])

    def wrench(self, ns: int, frame: str, force: list[float], torque: list[float]) -> bytes:
        msg = self._wrench_stamped(header=self.header(ns, frame),
                                   wrench=self._wrench(force=self._v(force), torque=self._v(torque)))
        return self.serialize(msg, WRENCH_STAMPED)

    def odometry(self, ns: int, r_w: list[float], q_wb: list[float], v_b: list[float], omega_b: list[float]) -> bytes:
        # ROS's quaternion is x, y, z, w; ours is scalar first.
        pose = self._pose(position=self._point(x=r_w[0], y=r_w[1], z=r_w[2]),
                          orientation=self._quat(x=q_wb[1], y=q_wb[2], z=q_wb[3], w=q_wb[0]))
        twist = self._twist(linear=self._v(v_b), angular=self._v(omega_b))
        msg = self._odometry(header=self.header(ns, WORLD_FRAME), child_frame_id=BODY_FRAME,
                             pose=self._pose_cov(pose=pose, covariance=self._zeros),
                             twist=self._twist_cov(twist=twist, covariance=self._zeros))
        return self.serialize(msg, ODOMETRY)

    def array(self, layout: Any, data: Array) -> bytes:
        return self.serialize(self._array(layout=layout, data=np.ascontiguousarray(data, dtype=np.float64)),
                              FLOAT64_MULTI_ARRAY)

    def scalar(self, value: float) -> bytes:
        return self.serialize(self._float64(data=value), FLOAT64)

    def flag(self, value: bool) -> bytes:
        return self.serialize(self._bool(data=value), BOOL)


@dataclass
class _Estimate:
    """One estimate's channels: ``prefix`` (``/qukf/<E>``), its physical states at the recorded
    rows, and (not for a smoothed one) the wrench covariance and the history's NIS."""

    prefix: str
    physical: Array
    wrench_cov: Array | None
    history: History | None


def _estimates(result: ReplayResult) -> list[_Estimate]:
    out = []
    for name, h in result.histories.items():
        out.append(_Estimate(f"{TOPIC_ROOT}/{topic_name(name)}", h.physical, h.wrench_cov, h))
        if h.smoothed is not None:
            out.append(_Estimate(f"{TOPIC_ROOT}/{topic_name(smoothed_name(name))}", h.smoothed.physical, None, None))
    return out


def channel_types(result: ReplayResult) -> dict[str, str]:
    """Every channel of :func:`export_mcap` for ``result``: topic -> ROS 2 message type."""
    out: dict[str, str] = {}
    for e in _estimates(result):
        for topic in (CHANNELS if e.history is not None else SMOOTHED_CHANNELS):
            out[f"{e.prefix}/{topic}"] = CHANNELS[topic]
        if e.history is not None:
            for s in e.history.sensor_names:
                out[f"{e.prefix}/{NIS_CHANNEL}/{s}"] = FLOAT64
    out[f"{TOPIC_ROOT}/{CONTACT_CHANNEL}"] = BOOL
    return out


def metadata(result: ReplayResult) -> dict[str, str]:
    """The MCAP metadata record ``qukf`` (strings): the version, the log, the estimators, the
    frames, the time origin and the record's thinning."""
    from qukf import __version__

    log = result.log
    origin = log.time_origin_unix_us
    names = list(result.histories)
    names += [smoothed_name(n) for n, h in result.histories.items() if h.smoothed is not None]
    return {"qukf_version": __version__, "log": log_name(log), "log_format": log.format,
            "vehicle": result.vehicle.name, "estimators": ",".join(names),
            "topics": ",".join(f"{TOPIC_ROOT}/{topic_name(n)}" for n in names),
            "frames": f"{WORLD_FRAME}: world, z up (ENU-like); {BODY_FRAME}: body, FLU (x forward, y left, z up)",
            "time_origin": log.time_origin,
            "time_origin_unix_us": "" if origin is None else str(int(origin)),
            "stamps": ("unix time: time_origin_unix_us + t" if origin is not None
                       else "from 0 at the log's t = 0 (the log has no unix time)"),
            "record_every": str(result.record_every)}


def _messages(result: ReplayResult, msgs: _Messages, channel: Callable[[str], int],
              progress: bool = False) -> Iterator[tuple[int, int, bytes]]:
    """``(channel id, stamp ns, data)`` of every message, in time order (update by update), with
    a progress bar over the updates when ``progress`` and they are many."""
    from tqdm import tqdm

    ests = _estimates(result)
    h0 = next(iter(result.histories.values()))
    for name, h in result.histories.items():
        if h.t.shape != h0.t.shape or np.any(h.t != h0.t) or np.any(h.rows != h0.rows):
            raise RuntimeError(f"{name}: its updates are not at the times of the others")
    ns_all = stamps_ns(result, h0.t).tolist()
    rows = h0.rows.tolist()
    states = [body_and_world(e.physical) for e in ests]
    lists = [{f: getattr(s, f).tolist() for f in ("q_wb", "r_w", "v_b", "omega_b", "f_b", "f_w", "m_b", "m_w")}
             for s in states]
    ids = [{topic: channel(f"{e.prefix}/{topic}") for topic in CHANNELS if e.history is not None
            or topic in SMOOTHED_CHANNELS} for e in ests]
    nis_ids = [[channel(f"{e.prefix}/{NIS_CHANNEL}/{s}") for s in e.history.sensor_names]
               if e.history is not None else [] for e in ests]
    nis: list[list[list[float]]] = [e.history.nis.tolist() if e.history is not None else [] for e in ests]
    sigma = [np.sqrt(np.diagonal(e.wrench_cov, axis1=1, axis2=2)) if e.wrench_cov is not None else None
             for e in ests]
    contact_id = channel(f"{TOPIC_ROOT}/{CONTACT_CHANNEL}")
    contact = in_contact(h0.t, result.contact, result.log.span_s[1]).tolist()
    j = 0
    bar = tqdm(total=len(ns_all), desc="export mcap", unit="update", mininterval=0.25,
               disable=not progress or len(ns_all) < PROGRESS_MIN_EVENTS)
    for k, ns in enumerate(ns_all):
        bar.update()
        recorded = j < len(rows) and rows[j] == k
        yield contact_id, ns, msgs.flag(contact[k])
        for i, e in enumerate(ests):
            if recorded:
                v, c = lists[i], ids[i]
                yield c["wrench"], ns, msgs.wrench(ns, BODY_FRAME, v["f_b"][j], v["m_b"][j])
                yield c["wrench_world"], ns, msgs.wrench(ns, WORLD_FRAME, v["f_w"][j], v["m_w"][j])
                cov, sig = e.wrench_cov, sigma[i]
                if cov is not None and sig is not None:
                    yield c["wrench_covariance"], ns, msgs.array(msgs.cov_layout, cov[j].reshape(-1))
                    yield c["wrench_sigma"], ns, msgs.array(msgs.sigma_layout, sig[j])
                yield c["odometry"], ns, msgs.odometry(ns, v["r_w"][j], v["q_wb"][j], v["v_b"][j], v["omega_b"][j])
            for g, value in enumerate(nis[i][k] if nis[i] else ()):
                if not math.isnan(value):
                    yield nis_ids[i][g], ns, msgs.scalar(value)
        if recorded:
            j += 1
    bar.close()


def export_mcap(result: ReplayResult, path: str | Path, progress: bool = False) -> Path:
    """Write the estimates of ``result`` to the MCAP file ``path`` (atomically: the file is
    written beside it and moved into place), the channels of the module docstring, with a
    progress bar when ``progress`` and the updates are many. Returns ``path``. :class:`LogError`
    when the ``bags`` extra is missing."""
    writer_cls, store = _bags()
    msgs = _Messages(store)
    types = channel_types(result)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            _write(writer_cls, f, msgs, types, result, progress)

    return write_atomic_with(path, write)


def _write(writer_cls: Any, f: BinaryIO, msgs: _Messages, types: dict[str, str], result: ReplayResult,
           progress: bool) -> None:
    writer = writer_cls(f)
    writer.start(profile=PROFILE, library=f"qukf {metadata(result)['qukf_version']}")
    schemas = {ty: writer.register_schema(name=ty, encoding=SCHEMA_ENCODING, data=msgs.schema(ty))
               for ty in dict.fromkeys(types.values())}
    ids = {topic: writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schemas[ty])
           for topic, ty in types.items()}
    seq = dict.fromkeys(ids.values(), 0)
    for cid, ns, data in _messages(result, msgs, ids.__getitem__, progress):
        writer.add_message(channel_id=cid, log_time=ns, data=data, publish_time=ns, sequence=seq[cid])
        seq[cid] += 1
    writer.add_metadata(METADATA_NAME, metadata(result))
    writer.finish()
