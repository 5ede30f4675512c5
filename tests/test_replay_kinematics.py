"""The log on its grid a block at a time is the whole grid's: every field of every point, for
blocks far shorter than the log, with a gap in the position, irregular sample times and noise;
a span's kinematics are the whole grid's points in it; and the reference force made a block at
a time is the one made at once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qukf.logs import FlightLog, LogError
from qukf.logs.core import make_stream
from qukf.models.params import ModelParams
from qukf.replay.calibration import Calibration
from qukf.replay.kinematics import WINDOW_POINTS, Kinematics, kinematics, kinematics_blocks
from qukf.replay.reference import reference_force
from qukf.replay.stream import LogInput
from qukf.vehicles import preset
from test_calibration import G, flight_log, moving_flight

X8 = preset("acsl-x8")
# Blocks of this many grid points (with a 20 s log at 100 Hz: 2001 points, eight blocks and a
# short last one), far fewer than the spline's knots.
SMALL_BLOCK = 257
# The blocks' numbers against the whole grid's, relative to each field's largest value: the
# spline's cut knots reach in by 0.27 per knot (1e-36 at the margin), so only round-off is
# left, amplified by the second derivative's gain (1e4 / s^2 at 100 Hz on metres).
BLOCK_REL_TOL = 1e-9
POSITION_NOISE_M = 1e-3


def _noisy_log(seed: int) -> tuple[FlightLog, np.ndarray, np.ndarray]:
    """The calibration tests' moving flight, its sample times jittered by up to 2 ms, its
    position noisy and missing for 0.4 s (NaN), its rate at 1/3 of the samples."""
    log, u_t, u = moving_flight()
    rng = np.random.default_rng(seed)
    t = log["position"].t + rng.uniform(-2e-3, 2e-3, log["position"].t.size)
    t.sort()
    r = log["position"].values + rng.normal(0.0, POSITION_NOISE_M, log["position"].values.shape)
    r[(t > 7.3) & (t < 7.7)] = np.nan
    noisy = flight_log(t, log["attitude"].values, r, log["rate"].values)
    rate = make_stream("rate", t[::3], log["rate"].values[::3], np.ones(t[::3].shape, dtype=bool), "synthetic")
    return FlightLog(noisy.path, noisy.format, {**noisy.streams, "rate": rate}), u_t, u


def _joined(log: FlightLog, u_t: np.ndarray, u: np.ndarray, margin: int, block: int) -> Kinematics:
    parts = [k.part(keep) for k, keep, _ in kinematics_blocks(log, u_t, u, margin, block)]
    assert len(parts) > 1
    fields = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
              for f in dataclasses.fields(Kinematics) if f.name != "window_points"}
    return Kinematics(**fields, window_points=parts[0].window_points)


def _assert_same(a: Kinematics, b: Kinematics) -> None:
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.ok, b.ok)
    for name in ("r_w", "v_w", "a_w", "R", "omega_b", "omega_dot_b", "u"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=0.0, atol=BLOCK_REL_TOL * float(np.max(np.abs(y))), err_msg=name)


@pytest.mark.parametrize("seed", [0, 1])
def test_blocks_give_the_whole_grid(seed: int) -> None:
    log, u_t, u = _noisy_log(seed)
    whole = kinematics(log, u_t, u)
    assert whole.t.size > 7 * SMALL_BLOCK  # about 20 s at 100 Hz: eight blocks or more
    assert not np.all(whole.ok)  # the gap is left out
    for margin in (WINDOW_POINTS // 2, 2 * (WINDOW_POINTS // 2)):
        _assert_same(_joined(log, u_t, u, margin, SMALL_BLOCK), whole)
    # one block holding the whole grid is the whole grid, bit for bit
    (k, keep, start), = kinematics_blocks(log, u_t, u, block_points=whole.t.size)
    assert start == 0
    for f in dataclasses.fields(Kinematics):
        np.testing.assert_array_equal(getattr(k.part(keep), f.name), getattr(whole, f.name))


def test_a_span_is_the_whole_grids_points_in_it() -> None:
    log, u_t, u = _noisy_log(2)
    whole = kinematics(log, u_t, u)
    span = kinematics(log, u_t, u, (5.004, 11.0))
    inside = (whole.t >= 5.004) & (whole.t <= 11.0)
    assert span.t[0] >= 5.004 and span.t.size == np.count_nonzero(inside)
    _assert_same(span, whole.part(slice(int(np.argmax(inside)), int(np.argmax(inside)) + span.t.size)))
    with pytest.raises(LogError, match="too short"):
        kinematics(log, u_t, u, (5.0, 5.3))


def test_the_reference_made_in_blocks_is_the_one_made_at_once() -> None:
    log, u_t, u = _noisy_log(3)
    u_in = LogInput(u_t, u, "synthetic", "thrust_torque")
    params = ModelParams.from_vehicle(X8, G, 0.01, (0.5, 0.7, 0.3))
    cal = Calibration(thrust_scale=0.9, force_offset_n=(0.2, -0.1, 0.0))
    whole = reference_force(log, u_in, cal, params, block_points=10**6)
    blocks = reference_force(log, u_in, cal, params, block_points=SMALL_BLOCK)
    np.testing.assert_array_equal(blocks.t, whole.t)
    np.testing.assert_array_equal(blocks.ok, whole.ok)
    np.testing.assert_array_equal(blocks.sigma_n, whole.sigma_n)
    np.testing.assert_allclose(blocks.f_w, whole.f_w, rtol=0.0, atol=BLOCK_REL_TOL * float(np.max(np.abs(whole.f_w))))
