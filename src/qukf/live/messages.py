"""The MAVLink messages a live stream reads, and what each becomes (:class:`Sample`).

Every vector is turned from NED/FRD into ours (world z up, body FLU) by
:mod:`qukf.logs.frames`; every time is the message's own stamp on the autopilot's boot clock,
in integer microseconds (``time_boot_ms`` x 1000, or ``time_usec``; MAVLink allows
``time_usec`` to be unix time, PX4 and ArduPilot send the boot time, which is what is read).

==========================  ====================================================================
message                     samples
==========================  ====================================================================
``ATTITUDE_QUATERNION``     ``attitude`` (``q1..q4``, scalar first, normalised) and ``rate``
                            (``rollspeed pitchspeed yawspeed``, rad/s, body), at ``time_boot_ms``
``LOCAL_POSITION_NED``      ``position`` (``x y z``, m) and ``velocity`` (``vx vy vz``, m/s)
``ODOMETRY``                the same, from ``x y z`` (``frame_id`` LOCAL_NED or LOCAL_FRD) and
                            ``vx vy vz`` (``child_frame_id`` BODY_FRD: rotated into the world by
                            the message's ``q``; LOCAL_NED: as they are), at ``time_usec``
``HIGHRES_IMU``             ``accelerometer`` (``xacc yacc zacc``, specific force, m/s^2, body)
                            and ``gyro`` (``xgyro ygyro zgyro``, rad/s, body), at ``time_usec``
``SCALED_IMU``              the same from mG and mrad/s, at ``time_boot_ms``
``SERVO_OUTPUT_RAW``        ``input``: the rotor thrusts (N) of ``servo1_raw ..`` (µs, one per
                            rotor in the vehicle's rotor order), at ``time_usec`` (32 bits,
                            unwrapped)
``ACTUATOR_OUTPUT_STATUS``  ``input``: the same from ``actuator[0 ..]`` (µs)
==========================  ====================================================================

A PWM output becomes a command ``clip((pwm - pwm_min_us) / (pwm_max_us - pwm_min_us), 0, 1)``
(the vehicle file's pulse widths, default 1000 and 2000 µs) and a thrust through
:func:`qukf.replay.stream.command_thrust_n`, the rule a replay applies to PX4's motor commands.
Of the two sources of position (``LOCAL_POSITION_NED``, ``ODOMETRY``) and of the two of the
input (``SERVO_OUTPUT_RAW``, ``ACTUATOR_OUTPUT_STATUS``), the first one to arrive is read and
the other counted unused. A sample with a non-finite or implausible number (the CSV reader's
limits, :data:`qukf.logs.csvlog.IMPLAUSIBLE_ABOVE`), or a quaternion far from unit norm, is no
sample (counted ``invalid``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.logs.csvlog import IMPLAUSIBLE_ABOVE
from qukf.logs.frames import ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours, unit_quaternions_or_nan
from qukf.replay.stream import command_thrust_n
from qukf.vehicles import Vehicle

Array = NDArray[np.float64]

ATTITUDE = "ATTITUDE_QUATERNION"
POSITION_SOURCES = ("LOCAL_POSITION_NED", "ODOMETRY")
IMU_SOURCES = ("HIGHRES_IMU", "SCALED_IMU")
OUTPUT_SOURCES = ("SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS")
USED_MESSAGES: tuple[str, ...] = (ATTITUDE, *POSITION_SOURCES, *IMU_SOURCES, *OUTPUT_SOURCES)
# MAV_FRAME values of ODOMETRY's frame_id / child_frame_id that are read.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
# SERVO_OUTPUT_RAW's time_usec is 32 bits: it wraps every 2^32 µs (71.6 minutes).
USEC32 = 1 << 32
# The number of servoN_raw fields of SERVO_OUTPUT_RAW (MAVLink 2: 16).
SERVO_FIELDS = 16
# SCALED_IMU's units: mG and mrad/s.
STANDARD_GRAVITY_PER_MG = 9.80665e-3
RAD_PER_MRAD = 1e-3


@dataclass(frozen=True)
class Sample:
    """One sensor's (or the input's) sample: ``kind`` (``attitude`` (4,) q_wb, ``rate`` (3,)
    rad/s body, ``position`` (3,) m world, ``velocity`` (3,) m/s world, ``input`` (k,) rotor
    thrusts N, ``accelerometer`` (3,) specific force m/s^2 body, ``gyro`` (3,) rad/s body); ``t_us`` the
    autopilot's boot clock, µs."""

    kind: str
    t_us: int
    value: Array


def pwm_to_command(pwm_us: ArrayLike, vehicle: Vehicle) -> Array:
    """Normalised commands (k,) 0..1 of PWM outputs ``pwm_us`` (k,) µs through the vehicle's
    ``pwm_min_us`` and ``pwm_max_us`` (clipped)."""
    lo, hi = vehicle.pwm_min_us, vehicle.pwm_max_us
    return np.clip((np.asarray(pwm_us, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)


def command_to_pwm(command: ArrayLike, vehicle: Vehicle) -> Array:
    """PWM outputs (k,) µs of normalised commands (k,) 0..1 (the inverse of
    :func:`pwm_to_command` inside 0..1), not rounded."""
    lo, hi = vehicle.pwm_min_us, vehicle.pwm_max_us
    return lo + np.clip(np.asarray(command, dtype=np.float64), 0.0, 1.0) * (hi - lo)


def _plausible(kind: str, v: Array) -> bool:
    limit = IMPLAUSIBLE_ABOVE.get(kind, np.inf)
    return bool(np.all(np.isfinite(v)) and np.all(np.abs(v) <= limit))


@dataclass
class Decoder:
    """Turns MAVLink messages into :class:`Sample` s for ``vehicle`` (see the module
    docstring), counting what it receives: ``received`` per message type read, ``unused`` per
    type not read (including the second source of position or input), ``invalid`` per sample
    kind."""

    vehicle: Vehicle
    received: Counter[str] = field(default_factory=Counter)
    unused: Counter[str] = field(default_factory=Counter)
    invalid: Counter[str] = field(default_factory=Counter)
    position_source: str | None = None
    output_source: str | None = None
    _usec32_last: int | None = None
    _usec32_epochs: int = 0

    def decode(self, msg: Any) -> list[Sample]:
        """The samples of one message (pymavlink's message object); ``[]`` for a message not read."""
        kind = msg.get_type()
        if kind not in USED_MESSAGES:
            self.unused[kind] += 1
            return []
        if kind in POSITION_SOURCES:
            self.position_source = self.position_source or kind
            if kind != self.position_source:
                self.unused[kind] += 1
                return []
        if kind in OUTPUT_SOURCES:
            self.output_source = self.output_source or kind
            if kind != self.output_source:
                self.unused[kind] += 1
                return []
        self.received[kind] += 1
        out: list[Sample] = []
        if kind == ATTITUDE:
            t = int(msg.time_boot_ms) * 1000
            q, n_bad = unit_quaternions_or_nan(ned_frd_quaternions_to_ours(
                np.array([[msg.q1, msg.q2, msg.q3, msg.q4]], dtype=np.float64)), normalise=True)
            self._add(out, "attitude", t, q[0], ok=n_bad == 0)
            self._add(out, "rate", t, ned_frd_vectors_to_ours([msg.rollspeed, msg.pitchspeed, msg.yawspeed]))
        elif kind == "LOCAL_POSITION_NED":
            t = int(msg.time_boot_ms) * 1000
            self._add(out, "position", t, ned_frd_vectors_to_ours([msg.x, msg.y, msg.z]))
            self._add(out, "velocity", t, ned_frd_vectors_to_ours([msg.vx, msg.vy, msg.vz]))
        elif kind == "ODOMETRY":
            self._odometry(msg, out)
        elif kind == "HIGHRES_IMU":
            self._imu(out, int(msg.time_usec), [msg.xacc, msg.yacc, msg.zacc], [msg.xgyro, msg.ygyro, msg.zgyro])
        elif kind == "SCALED_IMU":
            self._imu(out, int(msg.time_boot_ms) * 1000,
                      np.array([msg.xacc, msg.yacc, msg.zacc], dtype=np.float64) * STANDARD_GRAVITY_PER_MG,
                      np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=np.float64) * RAD_PER_MRAD)
        else:
            self._output(kind, msg, out)
        return out

    def _add(self, out: list[Sample], kind: str, t_us: int, value: ArrayLike, ok: bool = True) -> None:
        v = np.asarray(value, dtype=np.float64)
        if ok and _plausible(kind, v):
            out.append(Sample(kind, t_us, v))
        else:
            self.invalid[kind] += 1

    def _imu(self, out: list[Sample], t_us: int, acc_frd: ArrayLike, gyro_frd: ArrayLike) -> None:
        """An IMU message's two samples, ``accelerometer`` and ``gyro``, each checked on its own."""
        acc, gyro = ned_frd_vectors_to_ours(np.array([acc_frd, gyro_frd], dtype=np.float64))
        self._add(out, "accelerometer", t_us, acc)
        self._add(out, "gyro", t_us, gyro)

    def _odometry(self, msg: Any, out: list[Sample]) -> None:
        t = int(msg.time_usec)
        if int(msg.frame_id) in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self._add(out, "position", t, ned_frd_vectors_to_ours([msg.x, msg.y, msg.z]))
        else:
            self.invalid["position"] += 1
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        child = int(msg.child_frame_id)
        if child == MAV_FRAME_BODY_FRD:
            from qukf.quaternion import normalize, to_matrix

            q = np.asarray(msg.q, dtype=np.float64)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                v = to_matrix(normalize(q)) @ v  # body FRD -> world NED
            else:
                v = np.full(3, np.nan)
        elif child != MAV_FRAME_LOCAL_NED:
            v = np.full(3, np.nan)
        self._add(out, "velocity", t, ned_frd_vectors_to_ours(v))

    def _output(self, kind: str, msg: Any, out: list[Sample]) -> None:
        k = self.vehicle.n_rotors
        if kind == "SERVO_OUTPUT_RAW":
            raw = int(msg.time_usec)
            if self._usec32_last is not None and raw < self._usec32_last - USEC32 // 2:
                self._usec32_epochs += 1
            self._usec32_last = raw
            t = raw + self._usec32_epochs * USEC32
            if int(getattr(msg, "port", 0)) != 0 or k > SERVO_FIELDS:
                self.invalid["input"] += 1
                return
            pwm = [float(getattr(msg, f"servo{i + 1}_raw", 0) or 0) for i in range(k)]
        else:
            t = int(msg.time_usec)
            values = list(msg.actuator)
            if len(values) < k:
                self.invalid["input"] += 1
                return
            pwm = [float(x) for x in values[:k]]
        p = np.asarray(pwm, dtype=np.float64)
        if not np.all(np.isfinite(p)):
            self.invalid["input"] += 1
            return
        self._add(out, "input", t, command_thrust_n(pwm_to_command(p, self.vehicle), self.vehicle))
