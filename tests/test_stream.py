"""``qukf stream``: live estimation from MAVLink, against a sender of the PX4 SITL ULog over UDP
on localhost (``python -m qukf.live.sender``).

The stream's estimates are those of ``qukf replay`` of its own CSV (one implementation of the
per-event step: :class:`qukf.replay.run.EventStep`), and close to the ULog's own replay (the
difference: MAVLink's float32 fields, its millisecond time stamps, the rates sent with the
attitude as PX4 sends them, the 1 µs steps of the PWM outputs); a silence in the link is
survived; SIGINT ends the stream with its files whole; bad input is one line and exit 2.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import SHARED_DATA
from qukf.live.messages import command_to_pwm, pwm_to_command
from qukf.replay.contact import in_contact
from qukf.vehicles import preset

SRC = Path(__file__).resolve().parents[1] / "src"
ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
VEHICLE = "jmavsim-quad"
ESTIMATOR = "qukf-coupled"
# The stream's estimates against qukf replay of its own CSV: the same events through the same
# step, the CSV holding every number exactly (measured: 2e-13 N, the matrix products' rounding).
STREAM_VS_CSV_REPLAY = 1e-9
# The stream's estimates against the replay of the ULog itself, RMS over the flight (N, N m):
# what MAVLink does to the samples (float32 fields, time_boot_ms floored to the millisecond,
# the rates sent with each attitude as PX4 sends them, the PWM's 1 µs steps). Measured at 10x
# with the IMU fused (two runs, the same to the digits shown): force 0.00095 N, torque
# 0.00022 N m (the flight's own estimates are 3.1 N and 0.0044 N m RMS); the bounds are about
# twice and four times those.
ULOG_FORCE_RMS_N = 2e-3
ULOG_TORQUE_RMS_NM = 1e-3
# A --group-wait (s) longer than any pause of a loaded machine: the updates are made by the stamps.
GROUPED_BY_STAMPS_S = 1.0
# The longest a stream takes to start listening (s): its warm-up loads the compiled filter
# steps, or compiles them on a cold cache.
START_TIMEOUT_S = 900.0
RUN_TIMEOUT_S = 300.0
# The stream has taken every message sent once its output has not grown for this long (s): at
# 10x real time it may still be working through the messages queued on its socket when the
# sender ends (the IMU's 2000 a second, each an update).
QUIET_S = 2.0
# How much of the flight (s of the log's time) a stream has estimated when it is interrupted.
MID_FLIGHT_S = 1.0


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _need_data() -> None:
    pytest.importorskip("pymavlink", reason="the live extra is not installed")
    pytest.importorskip("pyulog", reason="the ulog extra is not installed")
    if not ULG.exists():
        pytest.skip(f"flight data not found: {ULG} (the shared data folder is absent)")


class Stream:
    """A ``qukf stream`` process listening on a free UDP port of localhost."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "qukf.cli", "stream", "--mavlink", "udpin:127.0.0.1:0", "--vehicle", VEHICLE,
             "--estimator", ESTIMATOR, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
        self.err: list[str] = []
        self._bound = threading.Event()
        self.port = 0
        self._out: list[str] = []
        threading.Thread(target=self._read_err, daemon=True).start()
        threading.Thread(target=self._read_out, daemon=True).start()
        if not self._bound.wait(START_TIMEOUT_S):
            self.proc.kill()
            raise AssertionError(f"the stream did not start listening: {self.err}")

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.err.append(line.rstrip("\n"))
            if "bound to" in line:
                self.port = int(line.rsplit(":", 1)[1].rstrip(")\n"))
                self._bound.set()
        self._bound.set()

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._out.append(line)

    def drain(self) -> None:
        """Wait until the stream's output has not grown for :data:`QUIET_S` (it has taken what was sent)."""
        deadline = time.monotonic() + RUN_TIMEOUT_S
        seen = -1
        while len(self._out) != seen:
            assert time.monotonic() < deadline, "the stream's output kept growing"
            seen = len(self._out)
            time.sleep(QUIET_S)

    def wait_for_log_seconds(self, seconds: float) -> None:
        """Wait until the estimates span ``seconds`` of the log's time (at most :data:`RUN_TIMEOUT_S`)."""
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while True:
            t = [json.loads(s)["t_s"] for s in self._out[:1] + self._out[-1:]]
            if len(t) == 2 and t[1] - t[0] >= seconds:
                return
            assert time.monotonic() < deadline and self.proc.poll() is None, f"no {seconds} s estimated: {self.err}"
            time.sleep(0.05)

    def stop(self) -> int:
        """SIGINT, then the exit status."""
        self.proc.send_signal(signal.SIGINT)
        rc = self.proc.wait(RUN_TIMEOUT_S)
        time.sleep(0.2)  # the readers take the last lines
        return rc

    @property
    def lines(self) -> list[dict[str, Any]]:
        return [json.loads(s) for s in self._out]

    @property
    def summary(self) -> dict[str, Any]:
        tagged = [s for s in self.err if s.startswith("qukf stream: summary ")]
        assert len(tagged) == 1, self.err
        return json.loads(tagged[0][len("qukf stream: summary "):])  # type: ignore[no-any-return]


@contextmanager
def stream(*args: str) -> Iterator[Stream]:
    s = Stream(*args)
    try:
        yield s
    finally:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait()


def send(port: int, *args: str, wait: bool = True) -> subprocess.Popen[str]:
    """The sender of the ULog to ``port``; waits for it unless ``wait`` is False."""
    proc = subprocess.Popen([sys.executable, "-m", "qukf.live.sender", str(ULG), "--vehicle", VEHICLE,
                             "--to", f"127.0.0.1:{port}", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=_env())
    if wait:
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        assert proc.returncode == 0, err
        proc.result = json.loads(out.strip().splitlines()[-1])  # type: ignore[attr-defined]
    return proc


def _replay_result(log_path: Path, sensors: tuple[str, ...] | None = None) -> Any:
    from qukf.logs import read_log
    from qukf.replay.run import Fitting, replay

    # what a live stream runs with: the sensors it fused (by default every one the log has), the
    # wrench's noise from the vehicle and the sensors' declared variances (as --defaults vehicle)
    return replay(read_log(log_path), preset(VEHICLE), [ESTIMATOR], progress=False,
                  fitting=Fitting(sensors=sensors, defaults="vehicle"))


def _replay(log_path: Path, sensors: tuple[str, ...] | None = None) -> Any:
    return _replay_result(log_path, sensors).histories[ESTIMATOR]


def _estimates(lines: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([ln["t_s"] for ln in lines])
    boot = np.array([ln["t_boot_s"] for ln in lines])
    w = np.array([ln["wrench"] for ln in lines])
    return t, boot, w


def _check_against_csv_replay(s: Stream, csv: Path) -> None:
    lines = s.lines
    assert lines, s.err
    t, _, w = _estimates(lines)
    res = _replay_result(csv)
    h = res.histories[ESTIMATOR]
    assert h.t.size - 1 == t.size  # row 0 is the replay's start, before the first update
    np.testing.assert_allclose(h.t[1:], t, rtol=0, atol=STREAM_VS_CSV_REPLAY)
    np.testing.assert_allclose(h.wrench[1:], w, rtol=0, atol=STREAM_VS_CSV_REPLAY)
    # each line's contact flag is the replay's rule on the same samples
    assert [ln["contact"] for ln in lines] == in_contact(h.t[1:], res.contact, res.log.span_s[1]).tolist()


def _check_mcap(s: Stream, path: Path) -> None:
    """The stream's MCAP holds its estimates: one world-frame wrench per estimate, equal to the
    JSON lines' (the samples taken, replayed), and the file is where the summary says."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    topic = f"/qukf/{ESTIMATOR.replace('-', '_')}/wrench_world"
    with open(path, "rb") as f:
        msgs = [store.deserialize_cdr(m.data, sch.name) for sch, ch, m in make_reader(f).iter_messages()
                if ch.topic == topic]
    w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for m in msgs])
    _, _, w_json = _estimates(s.lines)
    assert w.shape == (len(s.lines) + 1, 3)  # the replay's start row, then one per estimate
    np.testing.assert_allclose(w[1:], w_json[:, :3], rtol=0, atol=STREAM_VS_CSV_REPLAY)
    assert s.summary["mcap"] == str(path) and not any(p.name.startswith(".") for p in path.parent.iterdir())


def _latency_reported(s: Stream) -> None:
    lat = s.summary["latency_us"]
    assert all(np.isfinite(lat[k]) and lat[k] >= 0 for k in ("p50", "p90", "p99", "max")), lat
    assert any("latency (receipt to estimate) p50" in line for line in s.err)
    assert all(np.isfinite(ln["latency_us"]) for ln in s.lines)


# --- end to end over UDP -----------------------------------------------------------------------
def test_ten_times_real_time_equals_the_replays(tmp_path: Path) -> None:
    _need_data()
    from qukf.live.sender import boot_origin_us
    from qukf.logs import read_ulog

    csv = tmp_path / "stream.csv"
    mcap = tmp_path / "stream.mcap"
    # updates made by the stamps alone (a long --group-wait): a pause of the sender or of the
    # stream on a loaded machine then drops no sample as late, and the stream sees the ULog's samples
    with stream("--csv", str(csv), "--export-mcap", str(mcap), "--group-wait", str(GROUPED_BY_STAMPS_S)) as s:
        sent = send(s.port, "--speed", "10").result["sent"]  # type: ignore[attr-defined]
        s.drain()
        assert s.stop() == 0
    _check_against_csv_replay(s, csv)
    _latency_reported(s)
    _check_mcap(s, mcap)
    info = s.summary
    assert info["end"] == "interrupted" and info["reinits"] == 0 and info["gaps"] == []
    assert info["dropped"] == {"late": 0, "duplicate": 0}
    # the flight stands on the ground before it takes off: its first estimates are flagged, and
    # clear of the ground the mean force is small (the simulated vehicle has no push and no mismatch)
    assert s.lines[0]["contact"] and not all(ln["contact"] for ln in s.lines)
    assert info["contact_s"] > 1.0 and info["ground_m"] is not None
    assert info["warnings"] == [] and not any("warning:" in line for line in s.err)
    assert info["messages"] == {k.upper(): n for k, n in sent.items() if k != "heartbeat"}  # every one
    assert info["messages"]["ATTITUDE_QUATERNION"] > 500 and info["messages"]["SERVO_OUTPUT_RAW"] > 250
    assert info["sensors"] == ["attitude", "position", "rate", "accelerometer", "gyro"]  # the link sent an IMU
    assert info["samples"]["accelerometer"] > 5000 and info["samples"]["gyro"] > 5000
    assert any(ln["sensors"] == ["accelerometer", "gyro"] for ln in s.lines)

    # against the ULog's own replay, on the ULog's time line (the sender's boot clock)
    log = read_ulog(ULG)
    h = _replay(ULG)
    _, boot, w = _estimates(s.lines)
    t_log = boot - boot_origin_us(log) / 1e6
    k = np.searchsorted(h.t, t_log + 1e-9, side="right") - 1  # the ULog replay's estimate held there
    assert np.all(k >= 1)
    d = w - h.wrench[k]
    assert np.sqrt(np.mean(d[:, :3] ** 2)) < ULOG_FORCE_RMS_N
    assert np.sqrt(np.mean(d[:, 3:] ** 2)) < ULOG_TORQUE_RMS_NM


def test_real_time_stretch_interrupted_by_sigint(tmp_path: Path) -> None:
    _need_data()
    from qukf.logs import read_csv

    csv = tmp_path / "live.csv"
    with stream("--csv", str(csv)) as s:
        sender = send(s.port, "--speed", "1", "--start", "16", "--end", "20", wait=False)
        # mid-flight: once the stream has estimated a second of the 4 s sent (the sender's own
        # start, reading the ULog, takes a while on a loaded machine), the sender still sends
        s.wait_for_log_seconds(MID_FLIGHT_S)
        assert sender.poll() is None
        assert s.stop() == 0
        sender.kill()
        sender.wait()
    assert s.summary["end"] == "interrupted"
    log = read_csv(csv)  # whole and readable
    assert log["attitude"].n > 10
    _check_against_csv_replay(s, csv)
    _latency_reported(s)


@pytest.mark.parametrize(("reinit_gap_s", "action"), [(None, "re-initialised"), ("5", "predicted through")])
def test_a_silence_of_two_seconds_is_survived(tmp_path: Path, reinit_gap_s: str | None, action: str) -> None:
    _need_data()
    extra = ("--reinit-gap", reinit_gap_s, "--publish") if reinit_gap_s is not None else ()
    with stream(*extra) as s:
        sender = send(s.port, "--speed", "10", "--silence", "20:2", *(("--listen",) if extra else ()))
        s.drain()
        assert s.stop() == 0
    info = s.summary
    if extra:  # --publish: the estimates came back to the sender as NAMED_VALUE_FLOAT
        assert info["published"] == len(s.lines)
        assert sender.result["received"].get("NAMED_VALUE_FLOAT", 0) > 0  # type: ignore[attr-defined]
    assert len(info["gaps"]) == 1, info["gaps"]
    gap = info["gaps"][0]
    assert 2.0 <= gap["length_s"] < 2.2 and gap["action"] == action
    assert info["reinits"] == (1 if action == "re-initialised" else 0)
    assert any(f"a gap of {gap['length_s']:.3f} s" in line for line in s.err)
    t, _, w = _estimates(s.lines)
    assert np.all(np.isfinite(w))
    after = t > gap["t_s"]
    assert np.count_nonzero(after) > 100  # the run goes on after the gap
    assert t[after][-1] > gap["t_s"] + 8.0


# --- bad input ------------------------------------------------------------------------------------
def _run(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "qukf.cli", "stream", *args], capture_output=True, text=True,
                          env=_env(), timeout=timeout)


def _one_line_exit_2(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("qukf: error:")]
    assert len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in errors[0], errors[0]


@pytest.mark.parametrize("url", ["udpin:127.0.0.1", "udpin:127.0.0.1:99999", "bogus:1.2.3.4:5", "/no/such/tty"])
def test_a_bad_url_is_one_line(url: str) -> None:
    pytest.importorskip("pymavlink", reason="the live extra is not installed")
    _one_line_exit_2(_run("--mavlink", url, "--vehicle", VEHICLE), "--mavlink", url)


def test_a_bad_vehicle_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = (Path(__file__).resolve().parents[1] / "src" / "qukf" / "vehicles" / "presets" / f"{VEHICLE}.toml")
    bad.write_text("pwm_min_us = 2100.0\n" + text.read_text(encoding="utf-8"), encoding="utf-8")
    _one_line_exit_2(_run("--mavlink", "udpin:127.0.0.1:0", "--vehicle", str(bad)), "pwm_max_us")
    _one_line_exit_2(_run("--mavlink", "udpin:127.0.0.1:0", "--vehicle", str(tmp_path / "none.toml")), "none.toml")


def test_no_messages_within_the_timeout_is_one_line() -> None:
    pytest.importorskip("pymavlink", reason="the live extra is not installed")
    proc = _run("--mavlink", "udpin:127.0.0.1:0", "--vehicle", VEHICLE, "--timeout", "1")
    _one_line_exit_2(proc, "did not start within 1 s", "no MAVLink message")


# --- the PWM mapping -------------------------------------------------------------------------------
def test_the_pwm_mapping_is_the_vehicle_files(tmp_path: Path) -> None:
    import dataclasses

    v = dataclasses.replace(preset(VEHICLE), pwm_min_us=1100.0, pwm_max_us=1900.0)
    assert pwm_to_command([1100.0, 1500.0, 1900.0, 2500.0, 900.0], v).tolist() == [0.0, 0.5, 1.0, 1.0, 0.0]
    c = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(pwm_to_command(command_to_pwm(c, v), v), c, rtol=0, atol=1e-15)
    d = preset(VEHICLE)
    assert (d.pwm_min_us, d.pwm_max_us) == (1000.0, 2000.0)  # the documented defaults


# --- the session, in process (no link) -------------------------------------------------------------
def _session(record: Path | None = None, sensors: tuple[str, ...] | None = None,
             config: Any = None) -> tuple[Any, list[dict[str, Any]]]:
    from qukf.live.session import LiveSession
    from qukf.models.params import EstimatorConfig, ModelParams
    from qukf.vehicles import STANDARD_GRAVITY_M_S2

    v = preset(VEHICLE)
    lines: list[dict[str, Any]] = []
    params = ModelParams.from_vehicle(v, STANDARD_GRAVITY_M_S2, 0.01)
    return LiveSession(ESTIMATOR, v, params, config if config is not None else EstimatorConfig(), lines.append,
                       record=record, sensors=sensors), lines


def _samples(t_us: int, *kinds: str) -> list[Any]:
    from qukf.live.messages import Sample
    from qukf.vehicles import STANDARD_GRAVITY_M_S2
    from qukf.vehicles.model import hover_thrusts_n

    hover = hover_thrusts_n(preset(VEHICLE), STANDARD_GRAVITY_M_S2)
    values = {"attitude": np.array([1.0, 0.0, 0.0, 0.0]), "rate": np.array([0.0, 0.0, 0.01 * t_us / 1e6]),
              "position": np.array([0.0, 0.0, 1.0 + 0.02 * t_us / 1e6]), "velocity": np.zeros(3),
              "input": hover * (1.0 + 0.01 * np.sin(t_us / 1e5)),
              "accelerometer": np.array([0.02, -0.01, STANDARD_GRAVITY_M_S2 * (1.0 + 0.01 * np.cos(t_us / 1e5))]),
              "gyro": np.array([0.001, 0.0, 0.01 * t_us / 1e6])}
    return [Sample(k, t_us, values[k]) for k in kinds]


def test_the_session_groups_drops_and_replays_as_its_csv(tmp_path: Path) -> None:
    csv = tmp_path / "session.csv"
    s, lines = _session(record=csv)
    s.add(_samples(0, "attitude", "rate", "position", "velocity", "input"), 0)
    assert s.est is None  # the instant is still open
    s.add(_samples(10_000, "attitude", "rate"), 1)  # a later stamp closes t = 0: the start
    assert s.est is not None and lines == []
    s.add(_samples(10_000, "position", "input"), 2)  # the same instant
    s.add(_samples(20_000, "attitude", "rate"), 3)
    s.add(_samples(20_000, "attitude"), 4)  # a second attitude at one stamp: the first holds
    s.add(_samples(5_000, "position"), 5)  # older than the instant last taken (10 ms): late
    s.idle(5 + 10**9)  # no sample for a second: the open instant is taken
    s.add(_samples(30_000, "position", "input"), 6)
    s.flush()
    assert [ln["sensors"] for ln in lines] == [["attitude", "position", "rate"], ["attitude", "rate"], ["position"]]
    assert (s.counts.late, s.counts.duplicate, s.counts.updates) == (1, 1, 3)
    # the rows go to disk as they are taken: nothing at the path until the CSV is closed
    assert not csv.exists() and len(list(tmp_path.iterdir())) == 1
    assert s.close_csv() == 4 and [p.name for p in tmp_path.iterdir()] == ["session.csv"]
    h = _replay(csv)
    np.testing.assert_allclose(h.t[1:], [ln["t_s"] for ln in lines], rtol=0, atol=STREAM_VS_CSV_REPLAY)
    np.testing.assert_allclose(h.wrench[1:], [ln["wrench"] for ln in lines], rtol=0, atol=STREAM_VS_CSV_REPLAY)


POSE = ("attitude", "position", "rate")
IMU = ("accelerometer", "gyro")


def _imu_flight(s: Any, steps: int) -> None:
    """A pose and input at every 10 ms, and an IMU sample at its own stamps between them (one
    before the start: the link sends an IMU)."""
    s.add(_samples(0, *IMU), 0)
    for k in range(steps):
        t = 10_000 * k
        s.add(_samples(t + 321, *IMU), 2 * k)
        s.add(_samples(t + 5_321, *IMU), 2 * k)
        s.add(_samples(t + 10_000, "attitude", "rate", "position", "velocity", "input"), 2 * k + 1)
    s.flush()


def test_the_session_fuses_the_imu_the_link_sends_and_replays_as_its_csv(tmp_path: Path) -> None:
    csv = tmp_path / "imu.csv"
    s, lines = _session(record=csv)
    _imu_flight(s, 40)
    assert s.sensors == POSE + IMU and s.summary()["sensors"] == list(POSE + IMU)
    assert lines[0]["sensors"] == list(IMU)  # the IMU samples after the start are fused
    assert {tuple(ln["sensors"]) for ln in lines} == {POSE, IMU}
    assert all(set(ln["nis"]) == set(POSE + IMU) for ln in lines)
    assert s.close_csv() == 3 + 1 + len(lines)  # the IMU's 3 instants before the start, the start, the updates
    h = _replay(csv)  # every sensor the CSV has: the IMU's too
    np.testing.assert_allclose(h.t[1:], [ln["t_s"] for ln in lines], rtol=0, atol=STREAM_VS_CSV_REPLAY)
    np.testing.assert_allclose(h.wrench[1:], [ln["wrench"] for ln in lines], rtol=0, atol=STREAM_VS_CSV_REPLAY)

    # the pose sensors alone: the IMU's samples are counted, make no update, and are not in the CSV
    pose_csv = tmp_path / "pose.csv"
    p, pose_lines = _session(record=pose_csv, sensors=POSE)
    _imu_flight(p, 40)
    assert p.sensors == POSE and all(ln["sensors"] == list(POSE) for ln in pose_lines)
    assert p.counts.samples["accelerometer"] == p.counts.samples["gyro"] == 81
    p.close_csv()
    from qukf.logs import read_csv

    log = read_csv(pose_csv)
    assert "accelerometer" not in log or log["accelerometer"].valid_samples()[0].size == 0
    # the IMU moved the estimate: the same pose samples give another wrench with it
    with_imu = np.array([ln["wrench"] for ln in lines if ln["sensors"] == list(POSE)])
    without = np.array([ln["wrench"] for ln in pose_lines])
    assert with_imu.shape == without.shape and np.max(np.abs(with_imu - without)) > 1e-3


GROUND_M = 1.0  # the height (m) a hover that starts on the ground stands at
CLIMB_M_S = 0.5  # ... and climbs from at take-off (m/s)


def _hover(s: Any, steps: int, thrust_scale: float, idle_steps: int = 0) -> list[float]:
    """A pose and input every 10 ms, the thrusts ``thrust_scale`` times what holds the vehicle up
    (a thrust or mass the vehicle file has wrong); with ``idle_steps``, on the ground first
    (rotors off, at :data:`GROUND_M`), then climbing at :data:`CLIMB_M_S`. Returns the heights sent."""
    heights = []
    for k in range(steps):
        samples = _samples(10_000 * k, "attitude", "rate", "position", "velocity", "input")
        idle = k < idle_steps
        for x in samples:
            if x.kind == "input":
                x.value[:] *= 0.0 if idle else thrust_scale
            if x.kind == "position" and idle_steps:
                x.value[2] = GROUND_M + CLIMB_M_S * 0.01 * max(0, k - idle_steps)
                heights.append(float(x.value[2]))
        s.add(samples, k)
    s.flush()
    return heights


# The hover's mean vertical force (N) with the thrusts right: the estimate's start-up transient,
# well under the tenth of the weight the check warns above.
RIGHT_THRUST_FZ_N = 0.05


@pytest.mark.parametrize("thrust_scale", [1.0, 1.4])
def test_the_session_warns_of_a_steady_vertical_force_with_no_calibration(thrust_scale: float) -> None:
    s, lines = _session(sensors=POSE)
    _hover(s, 400, thrust_scale)
    info = s.summary()
    assert info["contact_s"] == 0.0 and not any(ln["contact"] for ln in lines)
    fz = info["force_mean_n"][2]
    assert fz == pytest.approx(np.mean([ln["wrench"][2] for ln in lines]))  # every line is clear of contact
    if thrust_scale == 1.0:
        assert abs(fz) < RIGHT_THRUST_FZ_N and info["warnings"] == []
    else:  # 40 % more thrust than the weight: a push downwards of up to 40 % of it, on the mean
        assert fz < -0.1 * s.weight_n
        (w,) = info["warnings"]
        assert "with no calibration" in w and w.startswith(f"{ESTIMATOR}: 0.00..3.99 s: a mean vertical force of")


def test_the_session_flags_the_estimates_on_the_ground() -> None:
    from qukf.replay.calibration import AUTO_AIRBORNE_M
    from qukf.replay.contact import CONTACT_MARGIN_S

    s, lines = _session(sensors=POSE)
    z = np.array(_hover(s, 400, 1.0, idle_steps=100))[1:]  # on the ground, rotors off, for the first second
    t = np.array([ln["t_s"] for ln in lines])  # the updates after the start (at 0 s)
    flagged = np.array([ln["contact"] for ln in lines])
    # the rotors idle until 0.99 s; from 1 s they run, and (the ground known) the height tells
    # until it is AUTO_AIRBORNE_M above the ground
    airborne = GROUND_M + AUTO_AIRBORNE_M
    np.testing.assert_array_equal(flagged, (t < 0.995) | (z < airborne))
    info = s.summary()
    clear_s = float(t[np.argmax(z >= airborne)])
    assert info["ground_m"] == GROUND_M and info["contact_s"] == pytest.approx(clear_s, abs=1e-9)
    assert flagged.sum() > 100 and not flagged[-1]
    clear = (~flagged) & (t >= clear_s + CONTACT_MARGIN_S - 1e-9)  # the estimates the mean is taken over
    assert info["force_mean_n"] == pytest.approx(np.mean([ln["wrench"][:3] for ln in np.array(lines)[clear]], axis=0))


@pytest.mark.parametrize(("kind", "sent"), [
    ("named", [("named", "fx"), ("named", "fy"), ("named", "fz"), ("named", "mx"), ("named", "my"),
               ("named", "mz"), ("named", "contact")]),
    ("debug", [("debug", "force"), ("debug", "torque"), ("named", "contact")])])
def test_publish_sends_the_wrench_and_the_contact_flag(kind: str, sent: list[tuple[str, str]]) -> None:
    from qukf.commands.stream import _publish

    calls: list[tuple[str, str, tuple[float, ...]]] = []

    class Mav:
        def named_value_float_send(self, boot_ms: int, name: bytes, value: float) -> None:
            calls.append(("named", name.decode(), (value,)))

        def debug_vect_send(self, name: bytes, usec: int, *xyz: float) -> None:
            calls.append(("debug", name.decode(), xyz))

    class Conn:
        mav = Mav()

    w = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    counter = [0, 0]
    for contact in (True, False):
        calls.clear()
        _publish(Conn(), kind, {"wrench": w, "t_boot_s": 12.5, "contact": contact}, counter)
        assert [c[:2] for c in calls] == sent
        assert calls[-1][2] == (1.0 if contact else 0.0,)
        assert [v for c in calls[:-1] for v in c[2]] == w
    assert counter == [2, 0]


def test_a_sensor_the_session_cannot_fuse_is_one_line() -> None:
    from qukf.logs import LogError

    with pytest.raises(LogError, match="unknown sensor 'sonar'"):
        _session(sensors=("attitude", "sonar"))
    with pytest.raises(LogError, match="qukf-paper estimator can fuse none of accelerometer"):
        from qukf.live.session import LiveSession
        from qukf.models.params import EstimatorConfig, ModelParams
        from qukf.vehicles import STANDARD_GRAVITY_M_S2

        v = preset(VEHICLE)
        LiveSession("qukf-paper", v, ModelParams.from_vehicle(v, STANDARD_GRAVITY_M_S2, 0.01), EstimatorConfig(),
                    print, sensors=("accelerometer",))


def _replay_json(csv: Path, out: Path) -> Path:
    """The replay.json of ``qukf replay CSV --vehicle jmavsim-quad`` (the noise read off the log)."""
    from qukf.cli import main

    assert main(["replay", str(csv), "--vehicle", VEHICLE, "--estimators", ESTIMATOR, "--out", str(out),
                 "--no-figures", "--no-progress"]) == 0
    return out / "replay.json"


def test_a_replays_tuning_is_the_sessions_and_a_config_overrides_it(tmp_path: Path) -> None:
    from qukf.models.params import EstimatorConfig, SensorNoise
    from qukf.replay.tuning import load_replay_tuning, with_tuning

    first = tmp_path / "first.csv"
    s, plain = _session(record=first)
    _imu_flight(s, 60)
    s.close_csv()
    path = _replay_json(first, tmp_path / "replay")
    recorded = json.loads(path.read_text(encoding="utf-8"))["estimators"][ESTIMATOR]["tuning"]
    values = load_replay_tuning(path, ESTIMATOR, VEHICLE)
    assert set(values) == set(recorded) - {"fit"} and "sensors.gyro.variance" in values
    for name, v in values.items():
        assert list(v.value) == recorded[name]["value"] and v.unit == recorded[name]["unit"]
    cfg = with_tuning(EstimatorConfig(), ESTIMATOR, values)
    assert cfg.sensors["accelerometer"].variance == tuple(recorded["sensors.accelerometer.variance"]["value"])
    assert cfg.coupled.q["F_h"] == tuple(recorded["F_h.q"]["value"])
    assert cfg.coupled.sigma0["M_h"] == tuple(recorded["M_h.sigma0"]["value"])
    # a configuration's own value holds over the replay's
    mine = EstimatorConfig(sensors={"gyro": SensorNoise((1e-4,) * 3, 0.99)})
    kept = with_tuning(mine, ESTIMATOR, values).sensors
    assert kept["gyro"] == SensorNoise((1e-4,) * 3, 0.99) and kept["rate"].variance == cfg.sensors["rate"].variance

    # the session with the replay's tuning: its CSV replays to its estimates under that tuning,
    # and the tuning moved them (the log's noise is not the sensors' declared noise)
    csv = tmp_path / "tuned.csv"
    t, tuned = _session(record=csv, config=cfg)
    _imu_flight(t, 60)
    t.close_csv()
    from qukf.logs import read_log
    from qukf.replay.run import Fitting, replay

    h = replay(read_log(csv), preset(VEHICLE), [ESTIMATOR], config=cfg, progress=False,
               fitting=Fitting(defaults="vehicle")).histories[ESTIMATOR]
    np.testing.assert_allclose(h.wrench[1:], [ln["wrench"] for ln in tuned], rtol=0, atol=STREAM_VS_CSV_REPLAY)
    a = np.array([ln["wrench_sigma"] for ln in plain])
    b = np.array([ln["wrench_sigma"] for ln in tuned])
    assert a.shape == b.shape and np.max(np.abs(a - b) / a) > 0.01


def test_a_tuning_that_cannot_be_used_is_one_line(tmp_path: Path) -> None:
    from qukf.logs import LogError
    from qukf.replay.tuning import load_replay_tuning

    csv = tmp_path / "flight.csv"
    s, _ = _session(record=csv)
    _imu_flight(s, 20)
    s.close_csv()
    good = json.loads(_replay_json(csv, tmp_path / "replay").read_text(encoding="utf-8"))

    def bad(data: Any, *words: str, estimator: str = ESTIMATOR, vehicle: str = VEHICLE) -> None:
        f = tmp_path / "bad.json"
        f.write_text(data if isinstance(data, str) else json.dumps(data), encoding="utf-8")
        with pytest.raises(LogError) as info:
            load_replay_tuning(f, estimator, vehicle)
        assert str(f) in str(info.value) and all(w in str(info.value) for w in words), info.value

    bad("{", "not JSON")
    bad({"estimators": []}, "no 'estimators' table")
    bad(good, "the vehicle 'jmavsim-quad', not 'acsl-x8'", vehicle="acsl-x8")
    bad(good, "no ekf-paper estimator (it ran: qukf-coupled)", estimator="ekf-paper")
    broken = json.loads(json.dumps(good))
    broken["estimators"][ESTIMATOR]["tuning"]["sensors.gyro.variance"]["value"] = [1e-4, -1.0, 1e-4]
    bad(broken, "tuning.sensors.gyro.variance: expected 3 finite numbers > 0 in (rad/s)^2")
    broken = json.loads(json.dumps(good))
    broken["estimators"][ESTIMATOR]["tuning"]["upsilon_f.q"] = {"value": [1.0] * 3, "unit": "(N)^2/s"}
    bad(broken, "'upsilon_f.q' is not a value of the coupled model's tuning")
    missing = _run("--mavlink", "udpin:127.0.0.1:0", "--vehicle", VEHICLE, "--tuning", str(tmp_path / "none.json"))
    _one_line_exit_2(missing, "none.json", "cannot read the replay's tuning")


def test_a_long_gap_and_a_clock_restart_start_the_estimator_again() -> None:
    s, lines = _session()
    all_kinds = ("attitude", "rate", "position", "velocity", "input")
    s.add(_samples(0, *all_kinds), 0)
    s.add(_samples(10_000, *all_kinds), 1)
    s.add(_samples(400_000, "attitude", "rate"), 2)  # 0.39 s: no gap
    s.add(_samples(1_100_000, "attitude", "rate"), 3)  # 0.7 s: predicted through
    s.add(_samples(2_500_000, "attitude", "rate"), 4)  # 1.4 s: the estimator starts again ...
    assert s.est is not None
    s.flush()
    assert s.est is None and s.counts.reinits == 1
    s.add(_samples(2_600_000, *all_kinds), 5)  # ... from the samples after it
    s.add(_samples(2_610_000, *all_kinds), 6)
    assert s.est is not None
    s.add(_samples(5_000, *all_kinds), 7)  # the autopilot rebooted: its clock starts again
    s.add(_samples(15_000, *all_kinds), 8)
    s.add(_samples(25_000, *all_kinds), 9)
    s.flush()
    assert s.counts.clock_restarts == 1 and s.counts.reinits == 2
    assert [g.action for g in s.gaps] == ["predicted through", "re-initialised", "clock restart"]
    t = [ln["t_s"] for ln in lines]
    assert t == sorted(t) and all(np.all(np.isfinite(ln["wrench"])) for ln in lines)
    assert lines[-1]["t_boot_s"] == pytest.approx(0.025)
