"""The human-guidance scenario: its table of pushes, C1 raised-cosine ramps, TOML loading."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from qukf.configio import ConfigError, dump_toml
from qukf.sim.scenario import COMPONENTS, Scenario, Segment, default_scenario, load_scenario, ramp_profile

EXACT_TOL = 1e-12
GRID_DT_S = 1e-4  # sampling step for the continuity checks
RAMP_S = 1.0

# The default scenario's pushes: (start s, end s, {component: value}).
SCENARIO_TABLE = [
    (5.0, 13.0, {"Fx": 2.0}),
    (15.0, 23.0, {"Fy": 2.0}),
    (25.0, 29.0, {"Fz": 1.0}),
    (31.0, 35.0, {"Fz": -1.0}),
    (37.0, 45.0, {"Mz": 0.2}),
    (47.0, 55.0, {"Fx": -1.5, "Fy": -1.5, "Mz": -0.15}),
]


def _wrench(values: dict[str, float]) -> np.ndarray:
    return np.array([values.get(c, 0.0) for c in COMPONENTS])


def test_default_ships_as_package_data() -> None:
    ref = resources.files("qukf") / "data" / "default_scenario.toml"
    assert ref.is_file()


def test_default_matches_the_scenario_table() -> None:
    sc = default_scenario()
    assert sc.ramp_s == RAMP_S
    assert sc.end_s == 65.0
    active = [s for s in sc.segment if any(w != 0.0 for w in s.wrench)]
    assert [(s.start_s, s.end_s) for s in active] == [(a, b) for a, b, _ in SCENARIO_TABLE]
    for start, end, values in SCENARIO_TABLE:
        w = _wrench(values)
        hold = np.linspace(start + RAMP_S, end - RAMP_S, 11)
        np.testing.assert_allclose(sc.wrench(hold), np.broadcast_to(w, (11, 6)), atol=EXACT_TOL)
        # half-way up and down each ramp, and nothing at the segment's ends
        np.testing.assert_allclose(sc.wrench(start + RAMP_S / 2), w / 2, atol=EXACT_TOL)
        np.testing.assert_allclose(sc.wrench(end - RAMP_S / 2), w / 2, atol=EXACT_TOL)
        np.testing.assert_allclose(sc.wrench(np.array([start, end])), 0.0, atol=EXACT_TOL)
    # between segments, before the first and after the last push: zero
    gaps = np.array([0.0, 2.5, 4.99, 14.0, 24.0, 30.0, 36.0, 46.0, 55.5, 60.0, 65.0])
    np.testing.assert_array_equal(sc.wrench(gaps), 0.0)


def test_ramp_is_a_raised_cosine() -> None:
    tau = np.linspace(0.0, 1.0, 21)
    up = [ramp_profile(5.0 + t * RAMP_S, 5.0, 13.0, RAMP_S) for t in tau]
    down = [ramp_profile(13.0 - t * RAMP_S, 5.0, 13.0, RAMP_S) for t in tau]
    np.testing.assert_allclose(up, 0.5 * (1.0 - np.cos(np.pi * tau)), atol=EXACT_TOL)
    np.testing.assert_allclose(down, up, atol=EXACT_TOL)


def test_wrench_is_continuous_with_continuous_first_derivative() -> None:
    sc = default_scenario()
    t = np.arange(0.0, 66.0, GRID_DT_S)
    w = sc.wrench(t)
    amplitude = np.max(np.abs(w), axis=0)
    # |w'| <= A pi / (2 ramp) and |w''| <= A pi^2 / (2 ramp^2) for a raised-cosine ramp, so on a
    # grid of step dt the first differences are below A pi dt / (2 ramp) and the differences of
    # the difference quotients below A pi^2 dt / (2 ramp^2). A jump in w, or a kink (a jump in
    # w'), would break these bounds by orders of magnitude.
    slack = 1.01
    dw = np.diff(w, axis=0)
    assert np.all(np.abs(dw) <= slack * amplitude * np.pi * GRID_DT_S / (2 * RAMP_S) + EXACT_TOL)
    d2 = np.diff(dw / GRID_DT_S, axis=0)
    assert np.all(np.abs(d2) <= slack * amplitude * np.pi**2 * GRID_DT_S / (2 * RAMP_S**2) + 1e-6)


def test_a_linear_ramp_would_fail_the_c1_check() -> None:
    # The check above can fail: a kink of slope A/ramp gives a derivative jump of A/ramp.
    t = np.arange(0.0, 2.0, GRID_DT_S)
    w = np.clip(t - 0.5, 0.0, 1.0)
    d2 = np.diff(np.diff(w) / GRID_DT_S)
    assert np.max(np.abs(d2)) > 1e3 * np.pi**2 * GRID_DT_S / 2


def test_overlapping_segments_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(
        "[[segment]]\nname = 'a'\nstart_s = 0.0\nend_s = 5.0\nFx = 1.0\n"
        "[[segment]]\nname = 'b'\nstart_s = 4.0\nend_s = 8.0\nFy = 1.0\n"
    )
    with pytest.raises(ConfigError, match=r"segment\[1\]: 'b' \(4-8 s\) overlaps"):
        load_scenario(path)


def test_unknown_component_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[[segment]]\nstart_s = 0.0\nend_s = 5.0\nGx = 1.0\n")
    with pytest.raises(ConfigError, match=r"segment\[0\]\.Gx: unknown key"):
        load_scenario(path)


def test_negative_duration_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[[segment]]\nstart_s = 6.0\nend_s = 5.0\nFx = 1.0\n")
    with pytest.raises(ConfigError, match=r"segment\[0\]\.end_s: negative duration"):
        load_scenario(path)
    with pytest.raises(ConfigError, match=r"start_s: must be >= 0"):
        Segment(start_s=-1.0, end_s=2.0)


def test_segment_shorter_than_its_ramps_is_refused() -> None:
    msg = r"segment\[0\]: 'short' lasts 1.5 s, shorter than its two 1 s ramps"
    with pytest.raises(ConfigError, match=msg):
        Scenario(segment=(Segment(name="short", start_s=0.0, end_s=1.5, Fx=1.0),))
    Scenario(segment=(Segment(name="rest", start_s=0.0, end_s=0.5),))  # no wrench: any length


def test_bad_ramp_and_bad_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^ramp_s:"):
        Scenario(ramp_s=0.0)
    path = tmp_path / "s.toml"
    path.write_text("[[segment]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(path)
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "none.toml")


def test_toml_round_trip(tmp_path: Path) -> None:
    sc = Scenario(ramp_s=0.5, segment=(Segment(name="twist", start_s=1.0, end_s=3.0, Mx=0.1, My=-0.2),
                                       Segment(name="lift", start_s=3.0, end_s=4.0, Fz=1.0)))
    path = tmp_path / "s.toml"
    dump_toml(sc, path)
    assert load_scenario(path) == sc
    dump_toml(default_scenario(), path)
    assert load_scenario(path) == default_scenario()


def test_segments_may_touch_and_sum() -> None:
    sc = Scenario(segment=(Segment(start_s=0.0, end_s=2.0, Fx=1.0), Segment(start_s=2.0, end_s=4.0, Fx=1.0)))
    t = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    np.testing.assert_allclose(sc.wrench(t)[:, 0], [0.5, 1.0, 0.5, 0.0, 0.5, 1.0], atol=EXACT_TOL)


def test_the_default_scenario_is_scaled_to_the_vehicle() -> None:
    from qukf.vehicles import preset

    base = default_scenario()
    assert default_scenario(preset("transport")) == base  # factors exactly 1
    for name in ("acsl-x8", "jmavsim-quad"):
        v = preset(name)
        sc = default_scenario(v)
        m = v.mass_kg / 3.49
        jj = np.diag(v.inertia) / np.array([3.227, 0.061, 3.277])
        t = np.linspace(0.0, 65.0, 6501)
        np.testing.assert_allclose(sc.wrench(t)[:, :3], base.wrench(t)[:, :3] * m, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(sc.wrench(t)[:, 3:], base.wrench(t)[:, 3:] * jj, rtol=1e-14, atol=1e-15)
        turn = next(s for s in sc.segment if s.name == "turn")
        assert turn.Mz == pytest.approx(0.2 * v.inertia[2, 2] / 3.277)
        push = next(s for s in sc.segment if s.name == "push forward")
        assert push.Fx == pytest.approx(2.0 * v.mass_kg / 3.49)
        assert [(s.start_s, s.end_s) for s in sc.segment] == [(s.start_s, s.end_s) for s in base.segment]


def test_scaled_multiplies_each_component() -> None:
    sc = Scenario(segment=(Segment(name="a", start_s=0.0, end_s=3.0, Fx=1.0, Fy=-2.0, Fz=3.0, Mx=0.1, My=0.2,
                                   Mz=-0.3),))
    s = sc.scaled(0.5, (2.0, 3.0, 4.0)).segment[0]
    assert s.wrench == (1.0 * 0.5, -2.0 * 0.5, 3.0 * 0.5, 0.1 * 2.0, 0.2 * 3.0, -0.3 * 4.0)
    assert s.name == "a" and (s.start_s, s.end_s) == (0.0, 3.0)


def test_a_segment_with_ramp_0_is_a_step() -> None:
    sc = Scenario(ramp_s=1.0, segment=(Segment(name="shove", start_s=1.0, end_s=2.0, Fy=3.0, ramp_s=0.0),))
    t = np.array([0.99, 1.0, 1.0 + 1e-9, 1.5, 2.0 - 1e-9, 2.0, 2.01])
    np.testing.assert_array_equal(sc.wrench(t)[:, 1], [0.0, 0.0, 3.0, 3.0, 3.0, 0.0, 0.0])


def test_a_segment_may_have_its_own_ramp() -> None:
    sc = Scenario(ramp_s=1.0, segment=(Segment(name="slow", start_s=0.0, end_s=6.0, Mz=0.2, ramp_s=3.0),
                                       Segment(name="fast", start_s=6.0, end_s=10.0, Mz=0.2)))
    np.testing.assert_allclose(sc.wrench(np.array([1.5, 3.0, 6.5, 7.0]))[:, 5], [0.1, 0.2, 0.1, 0.2],
                               atol=EXACT_TOL)
    with pytest.raises(ConfigError, match=r"'slow' lasts 6 s, shorter than its two 4 s ramps"):
        Scenario(segment=(Segment(name="slow", start_s=0.0, end_s=6.0, Mz=0.2, ramp_s=4.0),))
    with pytest.raises(ConfigError, match=r"^ramp_s: must be a finite number of seconds >= 0"):
        Segment(start_s=0.0, end_s=1.0, ramp_s=-0.1)


def test_a_sinusoid_under_its_envelope() -> None:
    f, ramp = 0.3, 0.5
    sc = Scenario(ramp_s=1.0, segment=(Segment(name="wave", start_s=2.0, end_s=9.0, Fx=1.5, Mx=-0.1,
                                               frequency_hz=f, ramp_s=ramp),))
    t = np.linspace(0.0, 10.0, 1001)
    envelope = np.array([ramp_profile(x, 2.0, 9.0, ramp) for x in t])
    wave = np.sin(2.0 * np.pi * f * (t - 2.0)) * envelope
    w = sc.wrench(t)
    np.testing.assert_allclose(w[:, 0], 1.5 * wave, atol=EXACT_TOL)
    np.testing.assert_allclose(w[:, 3], -0.1 * wave, atol=EXACT_TOL)
    assert np.max(np.abs(w[:, 0])) > 1.4  # it does swing to its amplitude
    with pytest.raises(ConfigError, match=r"^frequency_hz: must be a finite number of Hz > 0"):
        Segment(start_s=0.0, end_s=1.0, frequency_hz=0.0)


def test_steps_and_sinusoids_round_trip(tmp_path: Path) -> None:
    sc = Scenario(segment=(Segment(name="step", start_s=0.5, end_s=1.0, Fz=-1.0, ramp_s=0.0),
                           Segment(name="wave", start_s=1.0, end_s=4.0, My=0.05, frequency_hz=0.7)))
    path = tmp_path / "s.toml"
    dump_toml(sc, path)
    assert load_scenario(path) == sc
