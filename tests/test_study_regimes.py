"""The regimes study: the paired bootstrap, what it names, the regimes' set-ups, regimes.json."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.models import COUPLED
from qukf.models.euler import quaternion_from_euler
from qukf.models.params import EstimatorConfig
from qukf.runs.run import RunConfig
from qukf.sim.config import SimConfig
from qukf.sim.scenario import default_scenario
from qukf.studies import regimes as Rg
from qukf.studies.common import mean_ci_json

# The percentile bootstrap's interval of a mean of n normal draws has width close to
# 2 * 1.96 sigma / sqrt(n); with n = 400 and 10 000 resamples, within a few percent.
WIDTH_RTOL = 0.1
# The fast truth follows its design to within these (rad/s, deg); measured 0.01 rad/s and
# 0.1 deg at 5 rad/s over 65 s (the gyroscopic term changes over a step; the tracking holds it).
FAST_RATE_TOL = 0.03
FAST_ATT_TOL_DEG = 0.3


def test_bootstrap_interval_of_a_mean_has_the_normal_width(rng: np.random.Generator) -> None:
    v = rng.normal(3.0, 2.0, size=400)
    entry = mean_ci_json(v, np.random.default_rng(1))
    mean, (lo, hi) = entry["mean"], entry["ci95"]
    assert mean == pytest.approx(np.mean(v), rel=1e-12)
    assert lo < mean < hi
    assert hi - lo == pytest.approx(2 * 1.959964 * np.std(v) / math.sqrt(v.size), rel=WIDTH_RTOL)
    assert mean_ci_json(v, np.random.default_rng(1)) == entry  # seeded: reproducible


def test_bootstrap_of_constant_one_or_no_values() -> None:
    assert mean_ci_json(np.full(5, 2.5), np.random.default_rng(0)) == {"mean": 2.5, "ci95": [2.5, 2.5], "n": 5}
    boot = np.random.default_rng(0)
    assert mean_ci_json([4.0], boot) == {"mean": 4.0, "ci95": [4.0, 4.0], "n": 1}
    assert mean_ci_json([], boot) == {"mean": None, "ci95": [None, None], "n": 0}
    assert boot.integers(0, 2**62) == np.random.default_rng(0).integers(0, 2**62)  # nothing drawn


def _metrics(qukf: np.ndarray, ekf: np.ndarray) -> list[dict[str, dict[str, float]]]:
    return [{"qukf": {m: float(a) for m in Rg.METRICS}, "ekf": {m: float(b) for m in Rg.METRICS}}
            for a, b in zip(qukf, ekf, strict=True)]


def _status(n: int) -> list[dict[str, dict[str, object]]]:
    h = {"rejected": {"attitude": 0}, "resets": {"attitude": 0}}
    return [{k: {"failed_at_step": None, "health": h} for k in Rg.ESTIMATORS} for _ in range(n)]


def test_the_paired_difference_names_only_an_interval_that_excludes_zero(rng: np.random.Generator) -> None:
    """Runs that vary a lot but pair tightly: a consistent 1 % QUKF advantage is named, even
    though the two means' own intervals overlap; a zero-mean difference is not."""
    regime = Rg.REGIMES[0]
    base = rng.uniform(1.0, 3.0, size=30)
    better = Rg.summarise_regime(regime, _metrics(0.99 * base, base), _status(30), np.random.default_rng(0))
    assert better["qukf_better"] == list(Rg.METRICS) and better["ekf_better"] == []
    e = better["metrics"]["att_rmse_deg"]
    assert e["qukf"]["ci95"][1] > e["ekf"]["ci95"][0]  # the unpaired intervals overlap
    assert e["diff"]["mean"] == pytest.approx(-0.01 * np.mean(base), rel=1e-12)
    assert e["relative_diff"] == pytest.approx(-0.01, rel=1e-9)
    noise = 1e-3 * rng.standard_normal(30)
    same = Rg.summarise_regime(regime, _metrics(base + noise - noise.mean(), base), _status(30),
                               np.random.default_rng(0))
    assert same["qukf_better"] == [] and same["ekf_better"] == []
    worse = Rg.summarise_regime(regime, _metrics(1.02 * base, base), _status(30), np.random.default_rng(0))
    assert worse["ekf_better"] == list(Rg.METRICS)


def test_non_finite_runs_are_left_out_of_the_pairs() -> None:
    q = np.array([1.0, np.nan, 1.0, 1.0])
    e = np.array([2.0, 2.0, 2.0, 2.0])
    s = Rg.summarise_regime(Rg.REGIMES[0], _metrics(q, e), _status(4), np.random.default_rng(0))
    assert s["metrics"]["force_rmse_n"]["diff"]["n"] == 3
    assert s["non_finite_runs"] == {"qukf": 1, "ekf": 0}


def test_the_regimes_are_the_ones_asked_for() -> None:
    names = [r.name for r in Rg.REGIMES]
    for a in (10, 45, 90, 135, 170):
        assert f"init-att-{a}" in names
    assert {"baseline", "no-att-sensor", "rate-20hz", "rate-10hz"} <= set(names)
    by = {r.name: r for r in Rg.REGIMES}
    assert by["rate-20hz"].update_every == 5 and by["rate-10hz"].update_every == 10
    assert not by["no-att-sensor"].attitude_sensor
    assert by["fast-5rad/s"].truth == "fast"


def test_an_initial_error_regime_states_its_error_in_p0(rng: np.random.Generator) -> None:
    regime = next(r for r in Rg.REGIMES if r.name == "init-att-135")
    cfg = Rg.regime_config(regime, EstimatorConfig())
    sigma = math.radians(135.0) / math.sqrt(3.0)
    np.testing.assert_allclose(cfg.coupled.sigma0["q_wb"], (sigma, sigma, sigma))
    assert set(cfg.coupled.sigma0) == {"q_wb"} and cfg.coupled.q == EstimatorConfig().coupled.q  # the rest untouched
    x_true = np.concatenate([qt.from_rotvec([0.1, -0.2, 0.3]), rng.normal(size=15)])
    x0 = Rg.initial_estimate(x_true, COUPLED.layout.p0(cfg.coupled.sigma0), 135.0, rng)
    err = math.degrees(np.linalg.norm(qt.boxminus(x0[0:4], x_true[0:4])))
    assert err == pytest.approx(135.0, abs=1e-9)


def test_the_tilt_error_ignores_yaw() -> None:
    q = qt.from_rotvec([0.0, 0.0, 1.0])[None, :]
    assert Rg.tilt_error_deg(q, qt.identity((1,)))[0] == pytest.approx(0.0, abs=1e-6)
    q2 = qt.from_rotvec([0.0, math.radians(20.0), 0.0])[None, :]
    assert Rg.tilt_error_deg(q2, qt.identity((1,)))[0] == pytest.approx(20.0, abs=1e-9)


def test_the_fast_truth_tracks_its_design_and_holds_the_weight() -> None:
    world = SimConfig()
    plant, vehicle = world.plant, world.vehicle
    n = 600
    truth = Rg.fast_truth(np.random.default_rng([0, 0]), 5.0, n, world, default_scenario())
    design = Rg.draw_fast_design(np.random.default_rng([0, 0]), 5.0)
    t = np.arange(n) * plant.sample_time_s
    np.testing.assert_allclose(truth.x[:, 10:13], Rg.fast_rates(t, design), atol=FAST_RATE_TOL)
    q_design = quaternion_from_euler(Rg.fast_angles(t, design))
    assert np.degrees(np.linalg.norm(qt.boxminus(truth.x[:, 0:4], q_design), axis=1)).max() < FAST_ATT_TOL_DEG
    assert np.max(np.abs(truth.x[:, 10:13])) > 5.0  # it is fast
    cos_tilt = qt.to_matrix(truth.x[:, 0:4])[:, 2, 2]
    weight = vehicle.mass_kg * plant.gravity_m_s2
    np.testing.assert_allclose(truth.u[:, 2], weight / np.maximum(cos_tilt, Rg.FAST_MIN_COS), rtol=1e-12)
    assert np.all(truth.u[:, 0:2] == 0.0)  # the rotors' force along body z only
    np.testing.assert_array_equal(truth.x[:, 13:19], default_scenario().wrench(t))


def test_regimes_json_layout(tmp_path: Path) -> None:
    regimes = tuple(r for r in Rg.REGIMES if r.name in ("baseline", "no-att-sensor", "rate-10hz", "fast-2rad/s"))
    study = Rg.run_regimes_study(2, seed=5, duration_s=2.0, regimes=regimes, progress=False)
    path = Rg.write_study_json(tmp_path / "regimes.json", study.summary)
    Rg.plot_regimes(study.summary, tmp_path / "regimes.png")
    data = json.loads(path.read_text())
    assert data["runs"] == 2 and data["seed"] == 5 and data["intervals"] == 4 * len(Rg.METRICS)
    assert list(data["regimes"]) == [r.name for r in regimes]
    for entry in data["regimes"].values():
        for m in Rg.METRICS:
            d = entry["metrics"][m]["diff"]
            assert set(entry["metrics"][m]) == {"qukf", "ekf", "diff", "relative_diff"}
            assert d["n"] == 2 and d["ci95"][0] <= d["mean"] <= d["ci95"][1]
            a, b = entry["metrics"][m]["qukf"]["mean"], entry["metrics"][m]["ekf"]["mean"]
            assert d["mean"] == pytest.approx(a - b, rel=1e-9, abs=1e-15)
    named = {(n["regime"], n["metric"]) for n in data["qukf_better"]}
    assert named == {(name, m) for name, e in data["regimes"].items() for m in e["qukf_better"]}
    assert (tmp_path / "regimes.png").stat().st_size > 0


def test_both_estimators_see_the_same_stream_and_start() -> None:
    """The pairing: a regime's run gives the two filters the same measurements, inputs and
    initial estimate, so their difference is the filters' alone (and not zero: they differ)."""
    cfg = dataclasses.replace(RunConfig(), duration_s=1.0)
    guidance = Rg.guidance_truth(cfg, default_scenario())
    regime = Rg.REGIMES[0]
    m1, _ = Rg.run_once(regime, 0, 11, cfg, default_scenario(), guidance)
    m2, _ = Rg.run_once(regime, 0, 11, cfg, default_scenario(), guidance)
    assert m1 == m2  # reproducible from the seed
    assert m1["qukf"]["force_rmse_n"] != m1["ekf"]["force_rmse_n"]
    assert m1["qukf"]["force_rmse_n"] == pytest.approx(m1["ekf"]["force_rmse_n"], rel=1e-2)


def test_a_regime_s_result_does_not_depend_on_the_others_run() -> None:
    by = {r.name: r for r in Rg.REGIMES}
    alone = Rg.run_regimes_study(3, seed=2, duration_s=0.5, regimes=(by["rate-10hz"],), progress=False)
    both = Rg.run_regimes_study(3, seed=2, duration_s=0.5, regimes=(by["baseline"], by["rate-10hz"]), progress=False)
    assert alone.summary["regimes"]["rate-10hz"] == both.summary["regimes"]["rate-10hz"]
