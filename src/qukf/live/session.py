"""A live estimator: samples as they arrive -> the replay's events -> the replay's own step.

:class:`LiveSession` takes :class:`~qukf.live.messages.Sample` s in the order they arrive and
turns them into what a replay of the same samples would run on:

* **Instants.** Samples with one time stamp form one instant, as a replay groups a log's
  rows. An instant is taken once a stamp :data:`REORDER_US` later has arrived (of any
  message, the IMU's too: the millisecond stamps are floored, so messages within one
  millisecond may arrive out of order), or when no sample has arrived for ``group_wait_s``
  (wall clock). In an instant the first sample of each sensor is its measurement (a second
  is counted ``duplicate``), the last input holds (a replay's rules). A sample not newer
  than the instant last taken is dropped and counted ``late``; one *far* older (more than
  ``reinit_gap_s``) is the autopilot's clock starting again (a reboot): counted
  ``clock_restarts``, the stream's time runs on from where it was (so that it never goes
  back) and the estimator starts again.
* **The sensors.** ``sensors`` names those fused (:data:`qukf.replay.fused.REPLAY_SENSORS`);
  by default (None) the pose sensors, and the IMU's two (``accelerometer``, ``gyro``, with
  their bias states) when the link has sent an IMU sample by the start: every sensor the link
  sends, as a replay fuses every sensor its log has. An IMU sample the session does not fuse
  is counted, and its stamp moves time on.
* **The start.** Like a replay: at the first instant by which each fused sensor that measures a
  state (attitude, position, rate) and the input have had a sample, the estimator starts
  from their latest samples (:func:`qukf.estimators.initial_state`, the velocity from the
  latest velocity sample, the wrench and the biases zero); the instants after it are its
  events (the IMU's samples are fused from the first after the start, as in a replay).
* **Each event** goes through :class:`qukf.replay.run.EventStep`, the replay's step: the
  update with the sensors sampled then, an estimate out, then the new input held from then on.
* **Contact.** Each estimate says whether the vehicle is on the ground or held
  (:class:`qukf.replay.contact.ContactMonitor`: the replay's rule, applied online, from the
  instant's own input and height, before its update), so that a controller can tell the
  ground's reaction from a push; the summary gives the time in contact, the ground height and
  the mean force clear of contact.
* **Gaps.** A jump of the sample time above :data:`GAP_REPORT_S` between two instants is a
  gap, reported (``gaps``). Up to ``reinit_gap_s`` (default :data:`REINIT_GAP_S`) the
  estimator predicts through it under the held input and goes on by its own rules (a sensor
  whose samples now fail their gate ``reset_after`` times in a row is reset to them,
  :attr:`qukf.estimators.Estimator.health`); beyond it the estimator is dropped and starts
  again from the next samples, as at the start (``reinits``).

With ``record`` the samples taken are written as the rows of a qukf CSV as they are taken
(memory does not grow with them; :meth:`close_csv` moves the file into place): one row per
instant, in seconds from the first instant (the stream's ``t_s``), so that ``qukf replay
FILE.csv --vehicle V`` runs the same events through the same step. (After a re-initialisation
the replay predicts through instead: its estimates differ from then on.)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.estimators import Estimator, initial_state, make_estimator
from qukf.layout import PHYSICAL
from qukf.live.messages import Sample
from qukf.logs.csvlog import CsvWriter
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.names import IMU_SENSORS, POSE_SENSORS
from qukf.replay.calibration import Calibration
from qukf.replay.contact import CONTACT_MARGIN_S, ContactMonitor
from qukf.replay.defaults import flight_config
from qukf.replay.fused import (
    estimator_sensors,
    fused_set,
    parse_sensors,
    replay_order,
    starting_sensors,
)
from qukf.replay.selfcheck import uncalibrated_warnings
from qukf.replay.stream import Event, EventStep
from qukf.vehicles import Vehicle

Array = NDArray[np.float64]

# A jump of the sample time between two instants above this (s) is reported as a gap (the
# fastest stream PX4 and ArduPilot send by default is above 10 Hz; half a second is a link
# that stopped).
GAP_REPORT_S = 0.5
# Up to this gap (s) the estimator predicts through it under the held input; beyond, it starts
# again from the next samples. A person holding a vehicle moves it by decimetres in a second:
# the prediction under the held input, with no sample, has then lost the pose it would be
# gated against.
REINIT_GAP_S = 1.0
# An instant is taken once a stamp this much later (µs) has arrived: MAVLink's millisecond
# stamps (time_boot_ms) are floored, so a message stamped T ms was sampled in [T, T + 1) ms
# and may arrive after one stamped in microseconds within that millisecond.
REORDER_US = 1000
# ... or when no sample at all has arrived for this long (s, wall clock): the autopilot sends
# one instant's messages back to back. The default for an estimate's latency; on a loaded
# computer a pause of the sender or of this process longer than it takes an instant before
# all of its samples have come, and the rest are dropped as late (``--group-wait``).
GROUP_WAIT_S = 0.001
# The streams of the CSV a session writes (the rotor thrusts as the input; the IMU's columns
# empty where it is not fused).
CSV_GROUPS = ("attitude", "position", "velocity", "rate", "rotor_thrust", *IMU_SENSORS)
WRENCH = PHYSICAL.slice("F_h").start


@dataclass
class _Instant:
    t_us: int  # the stream's time, µs (the boot clock plus the offset of any clock restart)
    boot_us: int
    samples: dict[str, Array]
    first_ns: int  # the receipt of its first sample (the latency's start)
    last_ns: int


@dataclass
class Gap:
    """A gap in the samples: at the stream's ``t_s`` (s, the instant after it), ``length_s``
    long; ``action``: ``predicted through``, ``re-initialised`` or ``clock restart``."""

    t_s: float
    length_s: float
    action: str

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "length_s": self.length_s, "action": self.action}


@dataclass
class Counts:
    """What a session took and dropped: ``samples`` taken per kind, ``late``, ``duplicate``,
    ``updates`` (estimates out), ``reinits``, ``clock_restarts``."""

    samples: dict[str, int] = field(default_factory=dict)
    late: int = 0
    duplicate: int = 0
    updates: int = 0
    reinits: int = 0
    clock_restarts: int = 0


class LiveSession:
    """The live estimator (see the module docstring).

    ``estimator``: its name (:data:`qukf.estimators.ESTIMATOR_NAMES`); ``vehicle``, ``params``
    and ``config`` as for a replay (:class:`~qukf.models.params.ModelParams`,
    :class:`~qukf.models.params.EstimatorConfig`); ``emit(line)``: called with each estimate
    (:meth:`estimate_line`) and its latency; ``calibration``: applied to the input, as
    ``qukf replay --calibration``; ``record``: the path of a qukf CSV to write the samples taken
    into, row by row as they are taken (:class:`~qukf.logs.csvlog.CsvWriter`; moved into place by
    :meth:`close_csv`); ``clock``: the wall clock, ns; ``sensors``: the sensors fused (see the
    module docstring; None: every one the link sends by the start).
    """

    def __init__(self, estimator: str, vehicle: Vehicle, params: ModelParams, config: EstimatorConfig,
                 emit: Callable[[dict[str, Any]], None], calibration: Calibration | None = None,
                 reinit_gap_s: float = REINIT_GAP_S, record: str | Path | None = None,
                 clock: Callable[[], int] = time.perf_counter_ns, group_wait_s: float = GROUP_WAIT_S,
                 sensors: Sequence[str] | None = None) -> None:
        self.name = estimator
        # in the order a replay's events name them
        self.requested = replay_order(parse_sensors(",".join(sensors))) if sensors is not None else None
        if self.requested is not None:
            estimator_sensors(estimator, self.requested)  # one it can fuse, or the line that says why not
        self.sensors: tuple[str, ...] = ()  # those fused since the last start (none before it)
        self._imu_seen = False
        # the replay's rule for what the configuration leaves out, from the vehicle alone (a
        # live stream has no log to read its sensors' noise from): replay --defaults vehicle
        self.vehicle, self.params = vehicle, params
        self.config, _ = flight_config(config, vehicle, params.gravity_m_s2, None, POSE_SENSORS, "vehicle")
        self.calibration = calibration
        self.emit = emit
        self.reinit_gap_us = round(reinit_gap_s * 1e6)
        self.group_wait_s = group_wait_s
        self.clock = clock
        self.counts = Counts()
        self.gaps: list[Gap] = []
        self.latency_us: list[float] = []
        self.est: Estimator | None = None
        self.step: EventStep | None = None
        self._E = vehicle.effectiveness()
        self._latest: dict[str, Array] = {}
        self._open: dict[int, _Instant] = {}  # the instants not taken yet, by stream time
        self._newest_us: int | None = None  # the latest stamp seen
        self._arrival_ns = 0  # the receipt of the last sample
        self._restarted = False
        self._last_us: int | None = None  # the stream time of the last instant taken
        self._offset_us = 0
        self.origin_us: int | None = None
        self.origin_boot_us: int | None = None
        self._row = np.empty(PHYSICAL.nx)
        self._first_ns = 0
        self._boot_us = 0
        self._csv = CsvWriter(record, CSV_GROUPS, vehicle.n_rotors) if record is not None else None
        # contact (a replay's rule, on the uncalibrated input as there): each estimate says
        # whether its wrench is a contact's; the time in contact, and the mean force (N, world)
        # of the estimates clear of it by CONTACT_MARGIN_S after its end, as a replay's default
        # windows are (for the uncalibrated check at the end)
        self.weight_n = vehicle.mass_kg * params.gravity_m_s2
        self.contact = ContactMonitor(self.weight_n)
        self._contact_done_s = 0.0  # the contact spans ended so far (s)
        self._contact_from: float | None = None  # the stream time (s) when the contact under way began
        self._contact_end_s: float | None = None  # ... and when the last one ended
        self._force_sum = np.zeros(3)
        self._force_n = 0
        self._now_s = 0.0  # the stream time (s) of the last instant taken

    # --- taking samples ---------------------------------------------------------------------
    def add(self, samples: Sequence[Sample], received_ns: int) -> None:
        """Take the samples of one message, received at ``received_ns`` (the wall clock, ns).
        The instants its stamp makes due are taken after all of its samples have joined, so that
        a start cannot fall between the two samples of one IMU message."""
        newest: int | None = None
        for s in samples:
            self._arrival_ns = received_ns
            t = s.t_us + self._offset_us
            if s.kind in IMU_SENSORS:
                self._imu_seen = True
                if not self._fuses(s.kind):  # counted; its stamp moves time on
                    self._count(s.kind)
                    newest = t if newest is None else max(newest, t)
                    continue
            last = self._last_us
            if last is not None and t <= last:
                if last - t <= self.reinit_gap_us:
                    self.counts.late += 1
                    continue
                # the autopilot's clock started again: the stream's time runs on from the last instant
                self.flush()
                assert self._last_us is not None
                self._offset_us = self._last_us + self.reinit_gap_us + 1 - s.t_us
                t = s.t_us + self._offset_us
                self._newest_us = t
                self.counts.clock_restarts += 1
                self._restarted = True
            inst = self._open.get(t)
            if inst is None:
                inst = self._open[t] = _Instant(t, s.t_us, {}, received_ns, received_ns)
            self._join(inst, s, received_ns)
            newest = t if newest is None else max(newest, t)
        if newest is not None:
            self._advance(newest)

    def _advance(self, t_us: int) -> None:
        """A stamp ``t_us`` has arrived: take the open instants :data:`REORDER_US` or more before it."""
        if self._newest_us is None or t_us > self._newest_us:
            self._newest_us = t_us
        due = self._newest_us - REORDER_US
        while self._open:
            first = min(self._open)
            if first > due:
                break
            self._take(self._open.pop(first))

    def _fuses(self, kind: str) -> bool:
        """Whether an IMU sample of ``kind`` joins the instants: after the start, when the session
        fuses it; before it, unless ``sensors`` leaves it out (the start decides; the samples
        before it set no state)."""
        if self.est is not None:
            return kind in self.sensors
        return self.requested is None or kind in self.requested

    def _count(self, kind: str) -> None:
        self.counts.samples[kind] = self.counts.samples.get(kind, 0) + 1

    def _join(self, p: _Instant, s: Sample, received_ns: int) -> None:
        p.last_ns = received_ns
        if s.kind in p.samples and s.kind != "input":
            self.counts.duplicate += 1  # one instant, one measurement per sensor: the first
            return
        if s.kind == "input" and s.kind in p.samples:
            self.counts.duplicate += 1  # the last input of an instant holds
        p.samples[s.kind] = s.value
        self._count(s.kind)

    def idle(self, now_ns: int) -> float:
        """Take the open instants when no sample has come for ``group_wait_s`` (wall clock);
        returns how long (s) until they are due (infinity when none is open)."""
        if not self._open:
            return math.inf
        left = self.group_wait_s - (now_ns - self._arrival_ns) / 1e9
        if left <= 0.0:
            self.flush()
            return math.inf
        return left

    def flush(self) -> None:
        """Take every open instant now, in time order (at the end of a run, after a silence)."""
        for t in sorted(self._open):
            self._take(self._open.pop(t))

    def _take(self, p: _Instant) -> None:
        """Take one instant: a gap before it, the CSV row, the start or the event."""
        if self.origin_us is None:
            self.origin_us, self.origin_boot_us = p.t_us, p.boot_us
        if self._last_us is not None and p.t_us - self._last_us > GAP_REPORT_S * 1e6:
            length_s = (p.t_us - self._last_us) / 1e6
            if self._restarted:
                action = "clock restart"
            elif p.t_us - self._last_us > self.reinit_gap_us:
                action = "re-initialised"
            else:
                action = "predicted through"
            if action != "predicted through":
                if self.est is not None:
                    self.counts.reinits += 1
                self.est, self.step = None, None
                self._latest, self._imu_seen = {}, False
            self.gaps.append(Gap(self.t_s(p.t_us), length_s, action))
        self._restarted = False
        self._last_us = p.t_us
        t_s = self.t_s(p.t_us)
        u_body = self._body_input(p.samples["input"]) if "input" in p.samples else None
        self._watch_contact(p, t_s, u_body)
        if self._csv is not None:
            self._csv.write(t_s, {("rotor_thrust" if k == "input" else k): v for k, v in p.samples.items()})
        if self.est is None:
            self._start(p, t_s)
            return
        assert self.step is not None
        names = tuple(n for n in self.sensors if n in p.samples)
        y = np.concatenate([p.samples[n] for n in names]) if names else None
        u = self._calibrated(u_body) if u_body is not None else None
        t_ev = (p.t_us - self.origin_us) * 1000 / 1e9  # the replay's Event time: its ns over 1e9
        self._first_ns, self._boot_us = p.first_ns, p.boot_us
        self.step.take(Event(t_ev, names, y, u))

    def _watch_contact(self, p: _Instant, t_s: float, u_body: Array | None) -> None:
        """The instant's input (uncalibrated, as a replay's rule takes it) and height to the
        contact rule; the contact time (s) summed."""
        if u_body is not None:
            self.contact.input(t_s, u_body)
        if "position" in p.samples:
            self.contact.position(t_s, float(p.samples["position"][2]))
        now = self.contact.in_contact
        if now and self._contact_from is None:
            self._contact_from = t_s
        elif not now and self._contact_from is not None:
            self._contact_done_s += t_s - self._contact_from
            self._contact_from, self._contact_end_s = None, t_s
        self._now_s = t_s

    def t_s(self, t_us: int) -> float:
        """The stream's time (s from its first instant) of the stream time ``t_us``."""
        assert self.origin_us is not None
        return (t_us - self.origin_us) / 1e6

    def _body_input(self, thrust_n: Array) -> Array:
        """The body input ``u = [F_b, M_b]`` (6,) of the rotor thrusts (k,) N, as
        :func:`qukf.replay.stream.log_input` makes it."""
        u: Array = (thrust_n[None, :] @ self._E.T)[0]  # a row, as the replay's (N, k) @ E^T
        return u

    def _calibrated(self, u_body: Array) -> Array:
        """The body input (6,) calibrated as a replay does."""
        if self.calibration is None:
            return u_body
        u: Array = self.calibration.apply(u_body[None, :])[0]
        return u

    def _start(self, p: _Instant, t_s: float) -> None:
        self._latest.update(p.samples)
        if self.requested is not None:
            fused = self.requested
        else:
            fused = POSE_SENSORS + (IMU_SENSORS if self._imu_seen else ())
        starters = starting_sensors(fused)
        if not all(k in self._latest for k in (*starters, "input")):
            return
        s = fused_set(fused)
        y0 = np.zeros(s.ny)
        for name in starters:
            y0[s.y_slices[name]] = self._latest[name]
        x0 = initial_state(s, y0)
        if "velocity" in self._latest:
            x0[PHYSICAL.slice("v_w")] = self._latest["velocity"]
        u0 = self._calibrated(self._body_input(self._latest["input"]))
        t0 = (p.t_us - (self.origin_us or 0)) * 1000 / 1e9
        own = estimator_sensors(self.name, fused)
        self.est = make_estimator(self.name, self.params, self.config, x0, sensors=own, t0=t0)
        self.sensors = fused
        self.step = EventStep(self.est, u0, self._updated, sensors=own)
        self.step.start(t0)

    # --- estimates out ----------------------------------------------------------------------
    def _updated(self, names: tuple[str, ...]) -> None:
        line = self.estimate_line(names)
        end = self._contact_end_s
        if not line["contact"] and (end is None or self._now_s - end >= CONTACT_MARGIN_S):
            self._force_sum += line["wrench"][:3]
            self._force_n += 1
        latency_us = (self.clock() - self._first_ns) / 1e3
        line["latency_us"] = latency_us
        self.counts.updates += 1
        self.latency_us.append(latency_us)
        self.emit(line)

    def estimate_line(self, names: tuple[str, ...]) -> dict[str, Any]:
        """The current estimate as a JSON-ready dict: ``t_s`` (s from the first instant),
        ``t_boot_s`` (the autopilot's boot clock, s), ``wrench`` ``[F_h (N, world), M_h (N m,
        body)]``, ``wrench_sigma`` their standard deviations, ``nis`` per fused sensor (null
        for a sensor absent from this update), ``sensors`` the sensors of this update,
        ``contact`` whether the vehicle is in contact now (its rotors idle, or it stands at its
        ground height: :class:`~qukf.replay.contact.ContactMonitor`), where the wrench is that
        contact's and not a push (and,
        added by the session, ``latency_us``: from the receipt of the instant's first sample to
        this estimate, before it is written)."""
        est = self.est
        assert est is not None
        est.estimate_into(self._row)
        cov = est.wrench_cov
        nis = est.nis
        return {"t_s": est.t_ns / 1e9, "t_boot_s": self._boot_us / 1e6, "wrench": self._row[WRENCH:].tolist(),
                "wrench_sigma": np.sqrt(np.clip(np.diag(cov), 0.0, None)).tolist(),
                "nis": {n: (float(nis[g]) if n in names and math.isfinite(nis[g]) else None)
                        for g, n in enumerate(est.sensors.names)},
                "sensors": list(names), "contact": self.contact.in_contact}

    def latency_percentiles(self) -> dict[str, float | None]:
        """Receipt of an instant's first sample to its estimate out, µs: p50, p90, p99, max."""
        if not self.latency_us:
            return {"p50": None, "p90": None, "p99": None, "max": None}
        a = np.asarray(self.latency_us)
        p50, p90, p99 = np.percentile(a, [50, 90, 99])
        return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(a.max())}

    def contact_seconds(self) -> float:
        """How long (s of stream time) the vehicle has been in contact so far."""
        running = self._now_s - self._contact_from if self._contact_from is not None else 0.0
        return self._contact_done_s + running

    def force_mean_n(self) -> list[float] | None:
        """The mean force (N, world) of the estimates clear of contact so far (and
        :data:`~qukf.replay.contact.CONTACT_MARGIN_S` after its end), or None (none yet)."""
        return (self._force_sum / self._force_n).tolist() if self._force_n else None

    def warnings(self) -> list[str]:
        """What the user should know about the estimates: with no calibration, a mean vertical
        force of the estimates clear of contact above a tenth of the weight (the replay's
        check, :func:`qukf.replay.selfcheck.uncalibrated_warnings`)."""
        mean = self.force_mean_n()
        if self.calibration is not None or mean is None:
            return []
        span = {"t0": 0.0, "t1": self._now_s, "force_mean_n": mean}
        return uncalibrated_warnings(self.name, [span], self.weight_n)

    def summary(self) -> dict[str, Any]:
        """What the session did, JSON-ready."""
        c = self.counts
        return {"updates": c.updates, "samples": dict(c.samples), "dropped": {"late": c.late,
                "duplicate": c.duplicate}, "reinits": c.reinits, "clock_restarts": c.clock_restarts,
                "gaps": [g.to_json() for g in self.gaps], "latency_us": self.latency_percentiles(),
                "started": self.est is not None or c.reinits > 0, "sensors": list(self.sensors),
                "health": self.est.health if self.est is not None else None,
                "contact_s": self.contact_seconds(), "ground_m": self.contact.ground_m,
                "force_mean_n": self.force_mean_n(), "warnings": self.warnings()}

    # --- the CSV ------------------------------------------------------------------------------
    def close_csv(self) -> int:
        """Move the CSV of the samples taken into place (the ``record`` path); returns its rows."""
        assert self._csv is not None, "the session was made without record"
        return self._csv.close()

    def abort_csv(self) -> None:
        """Remove the CSV being written (nothing is left at the ``record`` path)."""
        if self._csv is not None:
            self._csv.abort()
