"""A PX4 ULog sent as MAVLink messages over UDP, at real time or N times it: a stand-in for an
autopilot, to try ``qukf stream`` (and to test it) without a vehicle.

    python -m qukf.live.sender LOG.ulg --vehicle NAME|FILE [--to HOST:PORT] [--speed N]
                               [--silence T:S] [--outputs servo|status] [--start T] [--end T]

The log is read by :func:`qukf.logs.read_ulog` (into our frames) and sent in PX4's units and
frames, as PX4 sends them (:mod:`qukf.live.messages` reads them back):

* ``ATTITUDE_QUATERNION`` at each ``vehicle_attitude`` sample (``time_boot_ms``: its boot
  time floored to the millisecond), the rates the latest ``vehicle_angular_velocity`` sample
  at or before it (as PX4 fills the message);
* ``LOCAL_POSITION_NED`` at each ``vehicle_local_position`` sample (NED, m and m/s);
* ``HIGHRES_IMU`` at each ``sensor_combined`` sample (``time_usec``; specific force and rate, FRD);
* ``SERVO_OUTPUT_RAW`` (default; ``time_usec`` on 32 bits, the pulse widths rounded to the
  microsecond) or ``ACTUATOR_OUTPUT_STATUS`` (``--outputs status``: float pulse widths) at
  each ``actuator_motors`` sample: the motor commands through the vehicle's PWM mapping,
  inverted (:func:`qukf.live.messages.command_to_pwm`);
* a ``HEARTBEAT`` every second.

Boot times are the log's (its ``time_origin_boot_us`` plus each sample's time), or, where
those do not fit MAVLink's 32-bit ``time_boot_ms`` (PX4's simulator logs the unix time),
each sample's time plus :data:`SIMULATED_BOOT_US` (:func:`boot_origin_us`). ``--speed N``
sends N times faster than real time; ``--silence T:S`` sends nothing for the S seconds of
log time from T (a link that stops and resumes: those messages are lost). ``--listen``
counts the messages sent back (``qukf stream --publish``). At the end one line on stdout:
a JSON summary (messages sent per type, the ones received back).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.configio import ConfigError
from qukf.live import LiveError, import_mavutil
from qukf.live.messages import command_to_pwm
from qukf.logs import FlightLog, LogError, read_ulog
from qukf.logs.frames import ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours
from qukf.vehicles import Vehicle, resolve_vehicle

Array = NDArray[np.float64]
OUTPUT_KINDS = ("servo", "status")
# ACTUATOR_OUTPUT_STATUS carries 32 outputs.
STATUS_OUTPUTS = 32
HEARTBEAT_EVERY_S = 1.0
# The sender's MAVLink identity: PX4's autopilot (system 1, component 1).
SENDER_SYSTEM = 1
SENDER_COMPONENT = 1
# The boot time (µs) given to a log's first sample when its own times do not fit MAVLink's
# 32-bit millisecond clock (PX4's simulator in lockstep logs the unix time).
SIMULATED_BOOT_US = 10_000_000


@dataclass(frozen=True)
class Outgoing:
    """One message to send: at ``t_s`` (s, the log's time), ``name`` (the pymavlink send
    method's message, e.g. ``attitude_quaternion``) with ``fields`` in its order."""

    t_s: float
    name: str
    fields: tuple[Any, ...]


def boot_origin_us(log: FlightLog) -> int:
    """The boot time (µs) the sender gives the log's ``t = 0``: the log's own
    (``time_origin_boot_us``) where it fits MAVLink's 32-bit ``time_boot_ms``, else
    :data:`SIMULATED_BOOT_US` (a simulator that logs on the unix clock)."""
    origin = int(log.metadata.get("time_origin_boot_us", str(SIMULATED_BOOT_US)))
    end_ms = (origin + log.span_s[1] * 1e6) / 1e3
    return origin if 0 <= origin and end_ms < 1 << 32 else SIMULATED_BOOT_US


def _boot_us(log: FlightLog, t: Array) -> NDArray[np.int64]:
    return np.round(np.asarray(t) * 1e6).astype(np.int64) + boot_origin_us(log)


def messages_of(log: FlightLog, vehicle: Vehicle, outputs: str = "servo") -> list[Outgoing]:
    """The MAVLink messages of ``log`` (see the module docstring), in time order (at one time,
    in the order attitude, position, IMU, outputs)."""
    if outputs not in OUTPUT_KINDS:
        raise LiveError(f"--outputs: expected one of {', '.join(OUTPUT_KINDS)}, got {outputs!r}")
    out: list[tuple[float, int, Outgoing]] = []
    att = log.require("attitude")
    rate = log.require("rate")
    ta, qa = att.valid_samples()
    tr, wr = rate.valid_samples()
    boot = _boot_us(log, ta)
    q_ned = ned_frd_quaternions_to_ours(qa)  # the map is its own inverse
    w_frd = ned_frd_vectors_to_ours(wr)
    for i in range(ta.size):
        j = int(np.searchsorted(tr, ta[i], side="right")) - 1
        if j < 0:
            continue  # PX4 sends no attitude before it has a rate
        q = [float(x) for x in q_ned[i]]
        out.append((float(ta[i]), 0, Outgoing(float(ta[i]), "attitude_quaternion",
                                              (int(boot[i] // 1000), *q, *map(float, w_frd[j]), [0.0] * 4))))
    pos = log.require("position")
    tp, p = pos.t, pos.values
    v = log["velocity"].values if "velocity" in log else np.full_like(p, np.nan)
    boot = _boot_us(log, tp)
    p_ned, v_ned = ned_frd_vectors_to_ours(p), ned_frd_vectors_to_ours(v)
    for i in range(tp.size):
        if not pos.fresh[i]:
            continue
        out.append((float(tp[i]), 1, Outgoing(float(tp[i]), "local_position_ned",
                                              (int(boot[i] // 1000), *map(float, p_ned[i]), *map(float, v_ned[i])))))
    if "accelerometer" in log and "gyro" in log:
        tg, g = log["gyro"].valid_samples()
        tacc, acc = log["accelerometer"].valid_samples()
        boot = _boot_us(log, tg)
        g_frd = ned_frd_vectors_to_ours(g)
        a_frd = ned_frd_vectors_to_ours(acc) if acc.size else acc
        for i in range(tg.size):
            j = int(np.searchsorted(tacc, tg[i], side="right")) - 1
            a = a_frd[j] if j >= 0 else np.full(3, np.nan)
            out.append((float(tg[i]), 2, Outgoing(float(tg[i]), "highres_imu",
                                                  (int(boot[i]), *map(float, a), *map(float, g_frd[i]),
                                                   0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0b111111, 0))))
    mot = log.require("motor_command")
    tm, cmd = mot.valid_samples()
    if cmd.shape[1] != vehicle.n_rotors:
        raise LiveError(f"{log.path}: the vehicle {vehicle.name!r} has {vehicle.n_rotors} rotors, the log's "
                        f"motor_command has {cmd.shape[1]}")
    boot = _boot_us(log, tm)
    for i in range(tm.size):
        pwm = command_to_pwm(cmd[i], vehicle)
        if outputs == "servo":
            raw = [round(x) for x in pwm] + [0] * (16 - pwm.size)
            msg = Outgoing(float(tm[i]), "servo_output_raw", (int(boot[i]) & 0xFFFFFFFF, 0, *raw))
        else:
            vals = [float(x) for x in pwm] + [0.0] * (STATUS_OUTPUTS - pwm.size)
            msg = Outgoing(float(tm[i]), "actuator_output_status", (int(boot[i]), (1 << pwm.size) - 1, vals))
        out.append((float(tm[i]), 3, msg))
    out.sort(key=lambda e: (e[0], e[1]))
    return [m for _, _, m in out]


def parse_silence(text: str | None) -> tuple[float, float] | None:
    """``--silence T:S`` -> ``(T, S)`` s (S > 0), or None."""
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        t, s = float(a), float(b)
    except ValueError:
        raise LiveError(f"--silence: expected T:S in seconds, got {text!r}") from None
    if not sep or not (math.isfinite(t) and math.isfinite(s) and s > 0):
        raise LiveError(f"--silence: expected T:S with S > 0, got {text!r}")
    return t, s


def send(conn: Any, messages: Sequence[Outgoing], speed: float = 1.0, silence: tuple[float, float] | None = None,
         listen: bool = False) -> dict[str, Any]:
    """Send ``messages`` over ``conn`` at ``speed`` times real time (paced on the log's times
    from the first message), none inside ``silence`` ``(T, S)``; returns the counts sent per
    message type (and, with ``listen``, the ones received back)."""
    sent: Counter[str] = Counter()
    back: Counter[str] = Counter()
    dropped = 0
    if not messages:
        return {"sent": {}, "received": {}, "silenced": 0}
    t_first = messages[0].t_s
    start = time.perf_counter()
    next_beat = 0.0
    for m in messages:
        due = start + (m.t_s - t_first) / speed
        while True:
            now = time.perf_counter()
            if now >= next_beat:
                conn.mav.heartbeat_send(2, 12, 0, 0, 0)  # MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4
                sent["heartbeat"] += 1
                next_beat = now + HEARTBEAT_EVERY_S
            if listen:
                while (r := conn.recv_msg()) is not None:
                    back[r.get_type()] += 1
            if now >= due:
                break
            time.sleep(min(due - now, 0.001 if listen else due - now))
        if silence is not None and silence[0] <= m.t_s < silence[0] + silence[1]:
            dropped += 1
            continue
        getattr(conn.mav, m.name + "_send")(*m.fields)
        sent[m.name] += 1
    if listen:  # what is still on its way back
        t_end = time.perf_counter() + 0.5
        while time.perf_counter() < t_end:
            while (r := conn.recv_msg()) is not None:
                back[r.get_type()] += 1
            time.sleep(0.01)
    return {"sent": dict(sent), "received": dict(back), "silenced": dropped}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m qukf.live.sender``; exit 0, or 2 with one line on bad input."""
    p = argparse.ArgumentParser(prog="python -m qukf.live.sender", description=__doc__.split("\n\n")[0])
    p.add_argument("log", help="a PX4 ULog")
    p.add_argument("--vehicle", required=True, metavar="NAME|FILE", help="the vehicle (its PWM mapping and rotors)")
    p.add_argument("--to", default="127.0.0.1:14550", metavar="HOST:PORT",
                   help="where to send (udpout; default 127.0.0.1:14550)")
    p.add_argument("--speed", type=float, default=1.0, help="times real time (default 1)")
    p.add_argument("--silence", metavar="T:S", help="send nothing for S seconds of log time from T")
    p.add_argument("--outputs", default="servo", choices=OUTPUT_KINDS,
                   help="SERVO_OUTPUT_RAW (servo, default) or ACTUATOR_OUTPUT_STATUS (status)")
    p.add_argument("--start", type=float, default=-math.inf, help="send from this log time (s)")
    p.add_argument("--end", type=float, default=math.inf, help="send up to this log time (s)")
    p.add_argument("--listen", action="store_true", help="count the messages sent back")
    args = p.parse_args(argv)
    try:
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise LiveError(f"--speed: must be > 0, got {args.speed!r}")
        silence = parse_silence(args.silence)
        vehicle = resolve_vehicle(args.vehicle)
        log = read_ulog(args.log)
        msgs = [m for m in messages_of(log, vehicle, args.outputs) if args.start <= m.t_s <= args.end]
        mavutil: Any = import_mavutil()
        try:
            conn = mavutil.mavlink_connection(f"udpout:{args.to}", source_system=SENDER_SYSTEM,
                                              source_component=SENDER_COMPONENT)
        except Exception as exc:
            raise LiveError(f"--to {args.to!r}: cannot open: {exc}") from None
    except (LiveError, LogError, ConfigError, OSError) as exc:
        print(f"qukf.live.sender: error: {exc}", file=sys.stderr)
        return 2
    try:
        result = send(conn, msgs, args.speed, silence, args.listen)
    except KeyboardInterrupt:
        return 130
    finally:
        conn.close()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
