"""The all-attitude study: its truth passes pitch +-90 deg, divergence counting, the
attitude.json layout, and the failure it exists to show."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.evaluation.stats import bootstrap_ci
from qukf.models.euler import quaternion_from_euler
from qukf.sim.config import SimConfig
from qukf.studies import attitude as A

T = SimConfig().plant.sample_time_s
# The truth passes within this of pitch +-90 deg: one sample turns the pitch by at most
# 1.8 rad/s x 0.01 s = 1.03 deg, so the nearest sample is within half of that plus the
# body's departure from its design.
PASS_TOL_DEG = 0.6
# The integrated body follows its design to within this (deg); measured 0.007 deg.
DESIGN_TOL_DEG = 0.05
# The integrated rates follow the designed ones to within this (rad/s); measured 2e-5.
RATE_TOL = 1e-3


@pytest.fixture(scope="module")
def truths() -> list[A.Truth]:
    return [A.loop_truth(np.random.default_rng([7, i]), 25.0, SimConfig()) for i in range(3)]


def test_the_truth_passes_pitch_plus_and_minus_90_deg(truths: list[A.Truth]) -> None:
    for truth in truths:
        pitch = A.pitch_deg(truth.x[:, 0:4])
        assert pitch.max() > 90.0 - PASS_TOL_DEG
        assert pitch.min() < -90.0 + PASS_TOL_DEG
        # It passes, not only approaches: the body x axis's horizontal part reverses across the
        # vertical (it points one way before the first pass and the other way after it).
        bx = qt.to_matrix(truth.x[:, 0:4])[:, :, 0]
        k = int(np.argmax(np.abs(pitch) > 90.0 - PASS_TOL_DEG))
        before, after = bx[k - 20, 0:2], bx[k + 20, 0:2]
        assert float(before @ after) < 0.0


def test_the_truth_is_a_torque_driven_free_body_that_follows_its_design(truths: list[A.Truth]) -> None:
    for i, truth in enumerate(truths):
        design = A.draw_loop_design(np.random.default_rng([7, i]))
        assert truth.design == design
        assert np.all(truth.u[:, 0:3] == 0.0)  # no rotor force
        np.testing.assert_allclose(truth.x[:, 4:7], np.tile([0.0, 0.0, 1.0], (truth.t.size, 1)), atol=1e-12)
        q_design = quaternion_from_euler(A.loop_angles(truth.t, design))
        err = np.degrees(np.linalg.norm(qt.boxminus(truth.x[:, 0:4], q_design), axis=1))
        assert err.max() < DESIGN_TOL_DEG
        np.testing.assert_allclose(truth.x[:, 10:13], A.body_rates(truth.t, design), atol=RATE_TOL)


def test_divergence_and_lost_track_follow_their_rules() -> None:
    n = 500
    ok = np.full(n, 0.3)
    spike = ok.copy()
    spike[200:230] = 40.0
    late = ok.copy()
    late[-50:] = 15.0  # the last 0.5 s at 15 deg: mean over the last 1 s is 7.65 deg
    later = ok.copy()
    later[-100:] = 15.0
    nan = ok.copy()
    nan[300] = np.nan
    assert not A.diverged(ok, T) and not A.lost_track(ok)
    assert not A.diverged(spike, T) and A.lost_track(spike)
    assert not A.diverged(late, T) and A.lost_track(late)
    assert A.diverged(later, T) and A.lost_track(later)
    assert A.diverged(nan, T) and A.lost_track(nan)


def test_near_singularity_selects_pitch_within_10_deg_of_90() -> None:
    pitch = np.array([-90.0, -80.5, -79.0, 0.0, 79.9, 80.0, 89.0])
    np.testing.assert_array_equal(A.near_singularity(pitch), [True, True, False, False, False, True, True])


@pytest.fixture(scope="module")
def small_study() -> A.AttitudeStudy:
    return A.run_attitude_study(2, seed=3, duration_s=6.0, progress=False)


def test_attitude_json_layout(small_study: A.AttitudeStudy, tmp_path: Path) -> None:
    path = A.run_and_write(2, 3, tmp_path, 6.0, progress=False)[1][0]
    data = json.loads(path.read_text())
    assert data["runs"] == 2 and data["seed"] == 3
    assert set(data["estimators"]) == {"qukf", "ekf", "euler-ukf"}
    assert set(data["without_gates"]["estimators"]) == {"qukf", "ekf", "euler-ukf"}
    for est in (*data["estimators"].values(), *data["without_gates"]["estimators"].values()):
        assert isinstance(est["diverged_runs"], int) and 0 <= est["diverged_runs"] <= 2
        a = est["att_rmse_deg"]
        assert a["ci95"][0] <= a["mean"] <= a["ci95"][1]
        assert a["n"] == 2
    assert (tmp_path / "attitude.png").stat().st_size > 0
    assert not list(tmp_path.glob(".*tmp*"))  # nothing left aside
    # The file is the study's summary (same seed, same numbers).
    assert data["estimators"]["qukf"]["att_rmse_deg"] == small_study.summary["estimators"]["qukf"]["att_rmse_deg"]


def test_the_summary_counts_and_averages_the_runs(small_study: A.AttitudeStudy) -> None:
    s = small_study.summary["estimators"]["qukf"]
    errs = [r.att_err_deg[A.GATED]["qukf"] for r in small_study.runs]
    rmses = [float(np.sqrt(np.mean(e**2))) for e in errs]
    assert s["att_rmse_deg"]["mean"] == pytest.approx(np.mean(rmses), rel=1e-12)
    assert s["diverged_runs"] == sum(A.diverged(e, T) for e in errs)
    lo, hi = bootstrap_ci(rmses, np.random.default_rng(0))
    assert lo <= np.mean(rmses) <= hi


def test_a_broken_filter_counts_as_diverged(small_study: A.AttitudeStudy) -> None:
    r = small_study.runs[0]
    r2 = A.RunResult(r.pitch_deg, {v: dict(d) for v, d in r.att_err_deg.items()}, r.status, r.design)
    e = r2.att_err_deg[A.GATED]["qukf"].copy()
    e[len(e) // 2 :] = np.nan  # what run_over_stream records after a breakdown
    r2.att_err_deg[A.GATED]["qukf"] = e
    s = A.summarise([r2, small_study.runs[1]], 3, 6.0, T)
    assert s["estimators"]["qukf"]["diverged_runs"] >= 1
    assert s["estimators"]["qukf"]["att_rmse_deg"]["n"] == 1  # the broken run is left out of the mean


def test_the_euler_ukf_loses_track_at_pitch_90_where_the_qukf_does_not() -> None:
    """Claim C4 on one seeded run, filters alone (no gates or resets): the Euler-angle UKF's
    attitude error exceeds 10 deg near pitch +-90 deg; the QUKF's and the EKF's stay near the
    sensor's noise."""
    study = A.run_attitude_study(1, seed=0, duration_s=A.DEFAULT_DURATION_S, progress=False)
    plain = study.summary[A.PLAIN]["estimators"]
    assert plain["euler-ukf"]["lost_track_runs"] == 1
    for key in ("qukf", "ekf"):
        assert plain[key]["lost_track_runs"] == 0
        assert plain[key]["att_max_deg"]["mean"] < 2.0
    r = study.runs[0]
    worst = int(np.argmax(r.att_err_deg[A.PLAIN]["euler-ukf"]))
    assert abs(r.pitch_deg[worst]) > 90.0 - A.NEAR_SINGULAR_DEG  # the failure is at the singularity
    assert math.isfinite(plain["euler-ukf"]["att_rmse_deg"]["mean"])
