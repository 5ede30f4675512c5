"""The replay's routine stretches (``qukf.replay.routine``) against the replay of every event in
Python: the same history, bit for bit, for every estimator, on logs whose events leave the
stretches often (rejected outliers and the resets they lead to, a sensor's missing sample, a
stale one, a gap in the rows, the IMU at its own rate, a PX4 log's five rates), and they must
take most events.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, SHARED_DATA, simulate_to_csv
from qukf.estimators import ESTIMATOR_NAMES
from qukf.logs import FlightLog, read_log
from qukf.logs.core import make_stream
from qukf.models.params import EstimatorConfig, FaultConfig, ModelParams
from qukf.replay import routine
from qukf.replay import run as replay_run
from qukf.replay.fused import replay_sensors
from qukf.replay.run import History, run_estimator
from qukf.replay.stream import build_stream, log_input
from qukf.vehicles import STANDARD_GRAVITY_M_S2, preset

EXAMPLE = REPO / "examples" / "flight-example.csv"
FIELDS = ("t", "wrench", "force_var", "nis", "rows", "physical", "wrench_cov", "innovation", "innovation_var")
# The share of the events the stretches must take on these logs (the rest are their faults).
MIN_STRETCH_SHARE = 0.5
# Rejections in a row that reset a sensor here (fewer than the default, to fit the example's 3.5 s).
RESET_AFTER = 5
SAMPLE_TIME_S = 0.01  # the example flight's interval
IMU_RUN = 'duration_s = 3.0\nseed = 5\n[sensors]\nset = "paper+imu"\n'
# With the IMU at its own rate most events bring only the IMU's samples (a pose sensor's now and
# then): the stretches take those too, all but the events where a fault or a rejection ends one.
MIN_IMU_STRETCH_SHARE = 0.9
PX4_LOG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"


def _faulty_example() -> FlightLog:
    """The example flight with faults that a stretch must leave to Python: position outliers
    (rejected; RESET_AFTER in a row reset it), a NaN in a rate sample, a stale attitude, and a
    gap of three rows (the interval changes, then changes back)."""
    log = read_log(EXAMPLE)
    keep = np.ones(log["position"].n, dtype=np.bool_)
    keep[200:203] = False
    streams = {}
    for name, s in log.streams.items():
        values, fresh = s.values[keep].copy(), s.fresh[keep].copy()
        if name == "position":
            values[[40, 250, *range(90, 90 + RESET_AFTER)]] += 5.0
        if name == "rate":
            values[120] = np.nan
        if name == "attitude":
            fresh[150] = False
        streams[name] = make_stream(name, s.t[keep], values, fresh, s.source, columns=s.columns)
    return dataclasses.replace(log, streams=streams)


def _histories(log: FlightLog, name: str, record_every: int, monkeypatch: pytest.MonkeyPatch,
               vehicle_name: str = "transport") -> tuple[History, History, int]:
    """The history with every event in Python, the one with stretches, and the events the
    stretches took."""
    vehicle = preset(vehicle_name)
    sensors = replay_sensors(log, None)
    stream = build_stream(log, log_input(log, vehicle), None, sensors)
    params = ModelParams.from_vehicle(vehicle, STANDARD_GRAVITY_M_S2, SAMPLE_TIME_S)
    config = EstimatorConfig(faults=FaultConfig(reset_after=RESET_AFTER))
    taken = []

    class Counting(routine.StretchRunner):
        def take(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            n, r = super().take(*args, **kwargs)
            taken.append(n)
            return n, r

    monkeypatch.setattr(replay_run, "StretchRunner", Counting)
    python = run_estimator(name, stream, params, config, progress=False, record_every=record_every, stretches=False)
    compiled = run_estimator(name, stream, params, config, progress=False, record_every=record_every)
    return python, compiled, sum(taken)


def _assert_same(a: History, b: History) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.health == b.health


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_the_stretches_record_what_the_python_path_records(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    log = _faulty_example()
    python, compiled, taken = _histories(log, name, 3, monkeypatch)
    _assert_same(python, compiled)
    assert python.health["rejected"]["position"] >= RESET_AFTER and python.health["resets"]["position"] >= 1
    assert taken >= MIN_STRETCH_SHARE * python.t.size


def test_the_stretches_with_the_imu_at_its_own_rate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = read_log(simulate_to_csv(tmp_path, IMU_RUN))
    assert "accelerometer" in log and "gyro" in log
    for name in ("qukf-coupled", "ekf-paper"):  # the paper model leaves the accelerometer out
        python, compiled, taken = _histories(log, name, 1, monkeypatch)
        _assert_same(python, compiled)
        assert python.health["missing"]["position"] > 0  # counted in the stretches too
        assert taken >= MIN_IMU_STRETCH_SHARE * python.t.size


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_the_stretches_on_a_px4_log_with_its_imu(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # PX4's topics at five rates, on a 4 ms grid: most events bring a part of the sensors
    if not PX4_LOG.exists():
        pytest.skip(f"the PX4 log is not there: {PX4_LOG}")
    pytest.importorskip("pyulog", reason="the ulog extra (pyulog) is not installed")
    log = read_log(PX4_LOG)
    python, compiled, taken = _histories(log, name, 2, monkeypatch, "jmavsim-quad")
    _assert_same(python, compiled)
    assert taken >= MIN_STRETCH_SHARE * python.t.size


def _steady_runs_by_loop(t: np.ndarray, eligible: np.ndarray) -> np.ndarray:
    """The reference: from each event on, the eligible events one interval (its own arrival's)
    apart, counted one by one."""
    n = t.size
    out = np.zeros(n, dtype=np.int64)
    for j in range(n):
        L = 1
        while (j + L < n and j + L >= 2 and eligible[j + L] and eligible[j + L - 1]
               and t[j + L] - t[j + L - 1] == t[j + L - 1] - t[j + L - 2]):
            L += 1
        out[j] = L
    return out


def test_a_stretch_is_started_only_where_a_steady_run_of_events_follows(rng: np.random.Generator) -> None:
    # runs of steady intervals broken by jitter (a motion capture's clock) and ineligible events
    dt = rng.choice([4_000_000, 4_000_000, 4_000_000, 5_000_000], size=400)
    t = np.cumsum(dt).astype(np.int64)
    eligible = rng.random(400) > 0.05

    class Fake:
        _events = type("E", (), {"t_ns": t})()

    fake = Fake()
    fake.eligible = eligible  # type: ignore[attr-defined]
    runs = routine.StretchRunner._steady_runs(fake)  # type: ignore[arg-type]
    np.testing.assert_array_equal(runs, _steady_runs_by_loop(t, eligible))
    assert runs.max() >= routine.STRETCH_MIN_RUN and runs.min() == 1
