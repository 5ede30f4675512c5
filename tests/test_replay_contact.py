"""Where the vehicle is on the ground or held (``qukf.replay.contact``): the spans found from
the logged input (idle rotors) and the position (the ground height), the default windows that
leave them out (with a margin) and the calibration window, and the warning for a window that
holds one; on a log whose first second stands on the ground."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from qukf.logs import read_log
from qukf.replay.calibration import AUTO_IDLE_WEIGHT_FRACTION
from qukf.replay.contact import (
    CONTACT_MARGIN_S,
    CONTACT_REPORT_S,
    MIN_FLIGHT_WINDOW_S,
    ContactMonitor,
    contact_seconds,
    contact_spans,
    contact_warnings,
    flight_windows,
    ground_height,
    idle_spans,
    in_contact,
    merge,
    without,
)
from qukf.replay.outputs import summary
from qukf.replay.run import replay
from qukf.replay.stream import log_input
from qukf.vehicles import preset

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "flight-example.csv"
WEIGHT_N = 10.0
DT = 0.01
# The sums of a few spans' lengths: exact to a few ulps of the times involved.
SECONDS_TOL = 1e-12


def _input(force_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(force_n.size) * DT
    u = np.zeros((force_n.size, 6))
    u[:, 2] = force_n
    return t, u


def test_the_idle_spans_are_the_inputs_below_half_the_weight_held_to_the_next_sample() -> None:
    force = np.full(500, WEIGHT_N)
    force[:100] = 0.0  # on the ground
    force[250] = AUTO_IDLE_WEIGHT_FRACTION * WEIGHT_N * 0.99  # one sample just below the line
    force[251] = AUTO_IDLE_WEIGHT_FRACTION * WEIGHT_N  # ... and one on it: not idle
    force[450:] = 0.0  # landed, until the log's end
    t, u = _input(force)
    spans = idle_spans(t, u, WEIGHT_N, t_end=6.0)
    assert spans == [(0.0, t[100]), (t[250], t[251]), (t[450], 6.0)]
    assert idle_spans(t[:0], u[:0], WEIGHT_N, 6.0) == []
    assert contact_seconds(spans, 0.5, 5.0) == pytest.approx((t[100] - 0.5) + DT + (5.0 - t[450]), abs=SECONDS_TOL)


def test_the_flight_windows_keep_clear_of_the_contact() -> None:
    spans = [(0.0, 1.0), (2.5, 2.51), (4.0, 6.0)]
    m = CONTACT_MARGIN_S
    got = flight_windows(0.0, 6.0, spans)
    expected = [(a, b) for a, b in [(1.0 + m, 2.5 - m), (2.51 + m, 4.0 - m)] if b - a >= MIN_FLIGHT_WINDOW_S]
    assert got == expected
    assert flight_windows(0.0, 10.0, []) == [(0.0, 10.0)]  # never idle: the whole
    assert flight_windows(0.0, 6.0, [(0.0, 6.0)]) == []  # always idle: none
    # a stretch shorter than MIN_FLIGHT_WINDOW_S between two contacts is left out
    short = 2 * m + 0.5 * MIN_FLIGHT_WINDOW_S
    assert flight_windows(0.0, 20.0, [(0.0, 1.0), (1.0 + short, 20.0)]) == []


def test_a_window_holding_idle_rotors_is_warned_about() -> None:
    spans = [(0.0, 1.0)]
    assert contact_warnings(spans, [(1.0, 3.0)]) == []
    assert contact_warnings(spans, [(1.0 - 0.5 * CONTACT_REPORT_S, 3.0)]) == []  # too short to tell
    (line,) = contact_warnings(spans, [(0.2, 3.0)])
    assert line.startswith("0.20..3.00 s: the vehicle is on the ground or held for 0.80 s of the window (from 0.20 s")


def test_spans_merge_and_a_window_loses_them_without_margin() -> None:
    assert merge([(3.0, 4.0), (0.0, 1.0), (0.5, 2.0), (2.0, 2.5)]) == [(0.0, 2.5), (3.0, 4.0)]
    assert without((0.0, 10.0), [(2.0, 5.0)]) == [(0.0, 2.0), (5.0, 10.0)]
    assert without((0.0, 10.0), [(0.5, 9.5)]) == []  # the pieces left are shorter than MIN_FLIGHT_WINDOW_S


GROUND_DROP_M = 1.0  # the example hovers at 1 m: this far down is its ground


def _grounded_copy(path: Path, until_s: float, landed_s: float = np.inf) -> Path:
    """The example log standing on the ground, its rotors off (every thrust 0), before
    ``until_s``, and back at the ground with its rotors running from ``landed_s`` on."""
    with EXAMPLE.open(newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    thrust = [i for i, c in enumerate(head) if (c.startswith("T") and c.endswith("_n")) or c == "thrust_b_z_n"]
    z = head.index("r_w_z_m")
    assert thrust
    for r in rows[1:]:
        if float(r[0]) < until_s:
            for i in thrust:
                r[i] = "0"
        if float(r[0]) < until_s or float(r[0]) >= landed_s:
            r[z] = repr(float(r[z]) - GROUND_DROP_M)
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


def test_a_replay_judges_the_flight_after_the_ground_by_default(tmp_path: Path) -> None:
    log = read_log(_grounded_copy(tmp_path / "grounded.csv", 1.0))
    res = replay(log, preset("transport"), ["qukf-coupled"], progress=False)
    (a, b), = res.windows
    first_running = float(log["rotor_thrust"].t[np.searchsorted(log["rotor_thrust"].t, 1.0)])
    assert a == pytest.approx(first_running + CONTACT_MARGIN_S) and b == log.span_s[1]
    info = summary(res)
    assert info["contact"] == [[float(log["rotor_thrust"].t[0]), first_running]]
    assert info["estimators"]["qukf-coupled"]["windows"][0]["contact_s"] == 0.0
    assert not any("on the ground or held" in w for w in info["warnings"])
    given = replay(log, preset("transport"), ["qukf-coupled"], progress=False, windows=[(0.0, log.span_s[1])])
    ginfo = summary(given)
    w = ginfo["estimators"]["qukf-coupled"]["windows"][0]
    assert w["contact_s"] == pytest.approx(first_running - res.stream.t0, abs=SECONDS_TOL)
    assert sum("on the ground or held for" in line for line in ginfo["warnings"]) == 1


def test_back_at_its_ground_height_with_the_rotors_running_is_contact(tmp_path: Path) -> None:
    # a flight stack that keeps the rotors running after landing (the X8's): the height tells
    log = read_log(_grounded_copy(tmp_path / "landed.csv", 1.0, landed_s=3.0))
    res = replay(log, preset("transport"), ["qukf-coupled"], progress=False)
    t = log["position"].t
    landed = float(t[np.searchsorted(t, 3.0)])
    assert res.contact[-1] == (landed, log.span_s[1])
    # nothing of at least MIN_FLIGHT_WINDOW_S is left clear of the two contacts: the whole is judged, and warned about
    assert res.windows == [(res.stream.t0, log.span_s[1])]
    assert any("on the ground or held for" in line for line in summary(res)["warnings"])


@pytest.mark.parametrize("landed_s", [3.0, np.inf])
def test_the_live_rule_says_contact_where_the_replay_finds_it(tmp_path: Path, landed_s: float) -> None:
    # the samples in time order, one instant at a time (the input before the height, as a
    # live session takes an instant), against the spans a replay finds in the whole log
    log = read_log(_grounded_copy(tmp_path / "log.csv", 1.0, landed_s=landed_s))
    vehicle = preset("transport")
    weight_n = vehicle.mass_kg * 9.81
    u_in = log_input(log, vehicle)
    t_end = log.span_s[1]
    spans = contact_spans(log, u_in.t, u_in.u, weight_n, t_end)
    tp, r = log["position"].valid_samples()
    inputs, heights = dict(zip(u_in.t.tolist(), u_in.u, strict=True)), dict(zip(tp.tolist(), r[:, 2], strict=True))
    monitor = ContactMonitor(weight_n)
    live = []
    times = sorted(inputs.keys() | heights.keys())
    for t in times:
        if t in inputs:
            monitor.input(t, inputs[t])
        if t in heights:
            monitor.position(t, float(heights[t]))
        live.append(monitor.in_contact)
    offline = in_contact(np.array(times), spans, t_end).tolist()
    assert live == offline
    assert sum(live) > 50 and not all(live)  # both kinds of instant are there
    assert monitor.ground_m == ground_height(log, idle_spans(u_in.t, u_in.u, weight_n, t_end))


def test_a_time_is_in_contact_from_a_spans_start_until_its_end_and_at_the_logs_end() -> None:
    spans = [(1.0, 2.0), (3.0, 5.0)]
    t = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.999, 5.0])
    np.testing.assert_array_equal(in_contact(t, spans, t_end=6.0), [0, 1, 1, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(in_contact(t, spans, t_end=5.0), [0, 1, 1, 0, 0, 1, 1, 1])  # held to the log's end
    assert in_contact(np.array([1.5]), [], 6.0).tolist() == [False]
