"""The independent check of a replay's force estimate (qukf.replay.reference): the reference
force recovers a known applied force from an exact synthetic flight (through the calibration
and the drag the estimators assume), the band coverage counts what it says, and replay.json
carries it for every window.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import analytic_motion
from qukf import quaternion as qt
from qukf.logs import FlightLog
from qukf.logs.core import make_stream
from qukf.models.params import ModelParams
from qukf.replay.calibration import Calibration
from qukf.replay.kinematics import SMOOTH_S
from qukf.replay.reference import (
    BAND_COVERAGE_MIN,
    BAND_SIGMAS,
    ReferenceForce,
    band_coverage,
    band_warnings,
    reference_blocks,
    reference_force,
    second_derivative_gain,
    try_band_coverages,
)
from qukf.replay.run import History
from qukf.replay.stream import LogInput
from qukf.vehicles import preset

G = 9.81
RATE_HZ = 100.0
X8 = preset("acsl-x8")
# The Savitzky-Golay derivatives of sinusoids of about 1 rad/s over 0.5 s are exact to a few
# 1e-4 of the signal; the applied force's 2 rad/s wave loses about 1 % of its amplitude in the
# smoothing of both sides (N).
REFERENCE_TOL_N = 0.03
# Sums of the same numbers in another order agree to round-off.
SUM_ORDER_RTOL = 1e-12
EDGE_S = SMOOTH_S  # the filter's ends (interpolated, not centred) are left out


def _flight(drag: np.ndarray, cal: Calibration) -> tuple[FlightLog, LogInput, np.ndarray, np.ndarray]:
    """An exact flight under the applied force ``F_ext,w(t)``: the logged input is what the rotors
    must give, with ``cal``'s inverse applied and the drag ``drag`` (N s/m, body). Returns the
    log, its input, the grid times and ``F_ext,w`` (N, 3) at them."""
    t = np.arange(0.0, 12.0, 1.0 / RATE_HZ)

    def r_fn(tt: np.ndarray) -> np.ndarray:
        return np.stack([1.2 * np.sin(0.8 * tt), 0.9 * np.sin(1.1 * tt + 0.3), 1.0 + 0.5 * np.sin(1.3 * tt)], axis=1)

    def q_fn(tt: np.ndarray) -> np.ndarray:
        return qt.from_rotvec(np.stack([0.1 * np.sin(0.7 * tt), 0.08 * np.sin(0.9 * tt + 1.0),
                                        0.5 * np.sin(0.3 * tt)], axis=1))

    def f_ext(tt: np.ndarray) -> np.ndarray:
        return np.stack([1.5 + 0.5 * np.sin(2.0 * tt), -0.8 * np.ones_like(tt), -3.0 + np.cos(0.5 * tt)], axis=1)

    r, v, a, q, R = analytic_motion(r_fn, q_fn, t)
    v_b = np.einsum("nji,nj->ni", R, v)
    # m (a + g e_z) = R F_b' - R (d v_b) + F_ext  ->  F_b' = R^T (m (a + g e_z) - F_ext) + d v_b
    F_b = np.einsum("nji,nj->ni", R, X8.mass_kg * (a + [0.0, 0.0, G]) - f_ext(t)) + drag * v_b
    u = np.concatenate([(F_b - np.asarray(cal.force_offset_n)) / cal.thrust_scale, np.zeros((t.size, 3))], axis=1)
    fresh = np.ones(t.shape, dtype=bool)
    w = np.zeros((t.size, 3))
    streams = {n: make_stream(n, t, x, fresh, "synthetic") for n, x in (("attitude", q), ("position", r), ("rate", w))}
    return FlightLog(path="synthetic", format="csv", streams=streams), LogInput(t, u, "synthetic", "thrust_torque"), \
        t, f_ext(t)


def test_the_reference_recovers_the_applied_force() -> None:
    drag = np.array([0.6, 0.9, 0.4])
    cal = Calibration(thrust_scale=0.7, force_offset_n=(0.3, -0.2, 0.0))
    log, u_in, t, f_true = _flight(drag, cal)
    params = ModelParams.from_vehicle(X8, G, 0.01, tuple(drag))
    ref = reference_force(log, u_in, cal, params)
    inner = ref.ok & (ref.t > EDGE_S) & (ref.t < t[-1] - EDGE_S)
    f_at = np.stack([np.interp(ref.t, t, f_true[:, k]) for k in range(3)], axis=1)
    np.testing.assert_allclose(ref.f_w[inner], f_at[inner], atol=REFERENCE_TOL_N)
    # noise-free positions: no noise of its own beyond the motion's leak (|a| h^2, m, times the
    # derivative's gain and the mass: a few mN)
    r = log["position"].values
    leak_m = np.max(np.abs(r[2:] - 2 * r[1:-1] + r[:-2]), axis=0)
    assert np.all(ref.sigma_n <= X8.mass_kg * leak_m * second_derivative_gain(1.0 / RATE_HZ))
    # without the calibration the estimators would have been fed another input: the reference
    # says so (its error is the calibration's effect, far above the tolerance)
    uncal = reference_force(log, u_in, None, params)
    assert np.max(np.abs(uncal.f_w[inner] - f_at[inner])) > 10 * REFERENCE_TOL_N
    # and without the drag the estimators assume
    nodrag = reference_force(log, u_in, cal, ModelParams.from_vehicle(X8, G, 0.01, (0.0, 0.0, 0.0)))
    assert np.max(np.abs(nodrag.f_w[inner] - f_at[inner])) > 10 * REFERENCE_TOL_N


def _history(t: np.ndarray, force: np.ndarray, sigma: np.ndarray) -> History:
    K = t.size
    wrench = np.concatenate([force, np.zeros((K, 3))], axis=1)
    cov = np.zeros((K, 6, 6))
    cov[:, [0, 1, 2], [0, 1, 2]] = sigma**2
    cov[:, [3, 4, 5], [3, 4, 5]] = 1.0
    return History(t=t, wrench=wrench, nis=np.full((K, 1), np.nan), rows=np.arange(K), physical=np.zeros((K, 19)),
                   wrench_cov=cov, innovation=np.zeros((K, 1)), innovation_var=np.zeros((K, 1)), gates=np.ones(1),
                   sensor_names=("position",), residual_slices={"position": slice(0, 3)})


def test_band_coverage_counts_the_points_inside_the_band() -> None:
    tg = np.arange(0.0, 10.0, 0.01)
    ref = ReferenceForce(tg, np.zeros((tg.size, 3)), np.ones(tg.size, dtype=bool), np.zeros(3))
    sigma = np.array([0.1, 0.2, 0.5])
    # the estimate is off by 1 sigma before 4 s and by 3 sigma after, along x; y always inside;
    # z always outside
    off = np.where(tg[:, None] < 4.0, 1.0, 3.0) * sigma
    force = np.stack([off[:, 0], 0.5 * sigma[1] * np.ones_like(tg), (BAND_SIGMAS + 0.5) * sigma[2] * np.ones_like(tg)],
                     axis=1)
    h = _history(tg, force, np.tile(sigma, (tg.size, 1)))
    out = band_coverage(h, ref, 2.0, 8.0)
    assert out["points"] == np.count_nonzero((tg >= 2.0) & (tg < 8.0))
    assert out["band_coverage"]["Fx"] == pytest.approx(2.0 / 6.0, abs=1.5 / out["points"])
    assert out["band_coverage"]["Fy"] == 1.0 and out["band_coverage"]["Fz"] == 0.0
    np.testing.assert_allclose(out["difference_rms_n"][2], (BAND_SIGMAS + 0.5) * sigma[2])
    # where the reference is undefined nothing is counted; an empty window gives NaN
    ref_gap = ReferenceForce(tg, ref.f_w, tg >= 5.0, np.zeros(3))
    assert band_coverage(h, ref_gap, 2.0, 8.0)["points"] == np.count_nonzero((tg >= 5.0) & (tg < 8.0))
    empty = band_coverage(h, ref, 20.0, 30.0)
    assert empty["points"] == 0 and math.isnan(empty["band_coverage"]["Fx"])
    # the warning names the axes below the share expected, and only those
    (line,) = band_warnings("qukf-coupled", [{"t0": 2.0, "t1": 8.0, "reference": out}, {"t0": 20.0, "t1": 30.0,
                                                                                       "reference": empty}])
    assert out["band_coverage"]["Fx"] < BAND_COVERAGE_MIN and "Fx 33 %" in line and "Fz 0 %" in line
    assert "Fy" not in line and "2.00..8.00 s" in line
    # the reference's own noise widens the band: with it as large as the estimate's spread along
    # z, the estimate 2.5 sigma off lies inside sqrt(2) * 2 sigma
    wide = band_coverage(h, ReferenceForce(tg, ref.f_w, ref.ok, sigma), 2.0, 8.0)
    assert wide["band_coverage"]["Fz"] == 1.0 and wide["reference_sigma_n"] == sigma.tolist()


def test_replay_json_carries_the_reference_for_every_window(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "r"
    subprocess.run([sys.executable, "-m", "qukf.cli", "replay", str(repo / "examples" / "flight-example.csv"),
                    "--vehicle", "transport", "--window", "0.5:2", "--window", "2:3.4", "--out", str(out),
                    "--no-figures", "--no-progress"], check=True, capture_output=True)
    data = json.loads((out / "replay.json").read_text())
    for entry in data["estimators"].values():
        assert len(entry["windows"]) == 2
        for w in entry["windows"]:
            ref = w["reference"]
            assert ref["points"] > 0 and ref["sigmas"] == BAND_SIGMAS
            assert set(ref["band_coverage"]) == {"Fx", "Fy", "Fz"}
            assert all(0.0 <= v <= 1.0 for v in ref["band_coverage"].values())
            assert all(math.isfinite(v) for v in ref["difference_rms_n"] + ref["reference_mean_n"])
            # the example's positions have 10 mm of noise: the reference's own, about 0.1 N per kg
            assert all(0.0 < v < 2.0 for v in ref["reference_sigma_n"])


def test_band_coverage_a_block_at_a_time_is_that_of_the_window_at_once(monkeypatch: pytest.MonkeyPatch,
                                                                       rng: np.random.Generator) -> None:
    import qukf.replay.reference as reference

    tg = np.arange(0.0, 10.0, 0.01)
    ref = ReferenceForce(tg, rng.normal(size=(tg.size, 3)), rng.uniform(size=tg.size) > 0.2, np.full(3, 0.3))
    t_est = np.sort(rng.uniform(0.0, 10.0, 700))
    h = _history(t_est, rng.normal(size=(t_est.size, 3)), rng.uniform(0.5, 1.5, (t_est.size, 3)))
    whole = band_coverage(h, ref, 1.234, 8.9)
    sel = ref.ok & (tg >= max(1.234, t_est[0])) & (tg < 8.9)
    assert whole["points"] == np.count_nonzero(sel)
    monkeypatch.setattr(reference, "REFERENCE_BLOCK_POINTS", 7)  # many blocks, the last one short
    blocks = band_coverage(h, ref, 1.234, 8.9)
    assert blocks["points"] == whole["points"] and blocks["band_coverage"] == whole["band_coverage"]
    for k in ("difference_rms_n", "reference_mean_n"):
        np.testing.assert_allclose(blocks[k], whole[k], rtol=SUM_ORDER_RTOL)
    np.testing.assert_allclose(whole["reference_mean_n"], ref.f_w[sel].mean(axis=0), rtol=SUM_ORDER_RTOL)


def test_the_coverages_of_the_reference_made_a_block_at_a_time_are_those_of_the_whole(
        rng: np.random.Generator) -> None:
    drag = np.array([0.6, 0.9, 0.4])
    cal = Calibration(thrust_scale=0.7, force_offset_n=(0.3, -0.2, 0.0))
    log, u_in, t, f_true = _flight(drag, cal)
    params = ModelParams.from_vehicle(X8, G, 0.01, tuple(drag))
    ref = reference_force(log, u_in, cal, params)
    sigma, blocks = reference_blocks(log, u_in, cal, params, block_points=97)
    pieces = list(blocks)
    assert len(pieces) > 3 and np.array_equal(sigma, ref.sigma_n)
    np.testing.assert_array_equal(np.concatenate([b.t for b in pieces]), ref.t)
    np.testing.assert_array_equal(np.concatenate([b.ok for b in pieces]), ref.ok)
    t_est = np.sort(rng.uniform(0.0, 12.0, 300))
    force = np.stack([np.interp(t_est, t, f_true[:, k]) for k in range(3)], axis=1) + rng.normal(0.0, 0.05, (300, 3))
    h = _history(t_est, force, np.full((t_est.size, 3), 0.05))
    windows = [(h, 1.0, 11.0), (h, 3.3, 3.9), (h, 20.0, 30.0)]
    got, why = try_band_coverages(log, u_in, cal, params, windows)
    assert got is not None and why == ""
    for (hh, a, b), g in zip(windows, got, strict=True):
        want = band_coverage(hh, ref, a, b)
        assert g["points"] == want["points"] and g["band_coverage"] == pytest.approx(want["band_coverage"], nan_ok=True)
        for k in ("difference_rms_n", "reference_mean_n"):
            np.testing.assert_allclose(g[k], want[k], rtol=SUM_ORDER_RTOL)
    assert try_band_coverages(log, u_in, cal, None, windows) == (None, "no model parameters")


def test_a_log_too_short_to_differentiate_gives_no_coverage_and_says_why() -> None:
    cal = Calibration()
    log, u_in, _, _ = _flight(np.zeros(3), cal)
    short = FlightLog(path="short", format="csv", streams={n: make_stream(n, s.t[:30], s.values[:30], s.fresh[:30],
                                                                            "synthetic")
                                                           for n, s in log.streams.items()})
    params = ModelParams.from_vehicle(X8, G, 0.01, (0.0, 0.0, 0.0))
    h = _history(short["position"].t, np.zeros((30, 3)), np.ones((30, 3)))
    got, why = try_band_coverages(short, u_in, cal, params, [(h, 0.0, 1.0)])
    assert got is None and "too short" in why and "short" in why
