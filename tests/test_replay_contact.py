"""Where the rotors idle (``qukf.replay.contact``): the spans found from the logged input, the
default windows that leave them out (with a margin), and the warning for a window that holds
one; on a log whose first second stands on the ground."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from qukf.logs import read_log
from qukf.replay.calibration import AUTO_IDLE_WEIGHT_FRACTION
from qukf.replay.contact import (
    CONTACT_MARGIN_S,
    IDLE_REPORT_S,
    MIN_FLIGHT_WINDOW_S,
    flight_windows,
    idle_seconds,
    idle_spans,
    idle_warnings,
)
from qukf.replay.outputs import summary
from qukf.replay.run import replay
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
    assert idle_seconds(spans, 0.5, 5.0) == pytest.approx((t[100] - 0.5) + DT + (5.0 - t[450]), abs=SECONDS_TOL)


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
    assert idle_warnings(spans, [(1.0, 3.0)]) == []
    assert idle_warnings(spans, [(1.0 - 0.5 * IDLE_REPORT_S, 3.0)]) == []  # too short to tell
    (line,) = idle_warnings(spans, [(0.2, 3.0)])
    assert line.startswith("0.20..3.00 s: the rotors idle for 0.80 s of the window (from 0.20 s)")


def _grounded_copy(path: Path, until_s: float) -> Path:
    """The example log with its rotors off (every thrust 0) before ``until_s``."""
    with EXAMPLE.open(newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    thrust = [i for i, c in enumerate(head) if (c.startswith("T") and c.endswith("_n")) or c == "thrust_b_z_n"]
    assert thrust
    for r in rows[1:]:
        if float(r[0]) < until_s:
            for i in thrust:
                r[i] = "0"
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
    assert info["rotors_idle"] == [[float(log["rotor_thrust"].t[0]), first_running]]
    assert info["estimators"]["qukf-coupled"]["windows"][0]["rotors_idle_s"] == 0.0
    assert not any("rotors idle" in w for w in info["warnings"])
    given = replay(log, preset("transport"), ["qukf-coupled"], progress=False, windows=[(0.0, log.span_s[1])])
    ginfo = summary(given)
    w = ginfo["estimators"]["qukf-coupled"]["windows"][0]
    assert w["rotors_idle_s"] == pytest.approx(first_running - res.stream.t0, abs=SECONDS_TOL)
    assert sum("the rotors idle for" in line for line in ginfo["warnings"]) == 1
