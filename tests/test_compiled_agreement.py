"""The compiled and the uncompiled paths are the same source and give the same numbers.

Each run happens in a fresh interpreter, once as usual (numba-compiled) and once with
``NUMBA_DISABLE_JIT=1`` (every kernel, step and loop as plain Python), and every recorded
number of the two runs must agree to :data:`AGREEMENT_TOL`. The runs cover:

* a short closed-loop run of the default scenario: plant, controllers and all four
  estimators (``qukf-paper``, ``qukf-coupled``, ``ekf-paper``, ``ekf-coupled``);
* the four estimators on a stream with faults: a dropout of a group, a spike that the gate
  rejects, a non-finite group that is skipped, a missing sample;
* the UKF and EKF cores repairing a covariance that is not positive definite.

Timing never enters: the per-update wall times the loop records are left out. Two more checks
keep ``qukf bench`` honest without timing anything: the NumPy model it hands FilterPy is our
compiled model, and its JSON has its documented keys in their order.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# Same source, so the only differences are LLVM's instruction selection (fused multiply-adds,
# vectorised element-wise loops) against NumPy's: round-off, amplified a little by 50 steps of
# a stable filter. Absolute below 1, relative above.
AGREEMENT_TOL = 1e-10
# A plain-Python run of this length takes seconds.
SIM_DURATION_S = 0.3
STREAM_STEPS = 40
SUBPROCESS_TIMEOUT_S = 600


def _sim_arrays() -> dict[str, np.ndarray]:
    from qukf.runs.run import RunConfig, run_scenario
    from qukf.sim.scenario import default_scenario

    result, _ = run_scenario(RunConfig(duration_s=SIM_DURATION_S), default_scenario(), progress=False)
    return {f"sim/{k}": np.asarray(v) for k, v in result.to_arrays().items()
            if not k.endswith("update_us") and np.asarray(v).dtype.kind in "fiub"}


def _stream_arrays() -> dict[str, np.ndarray]:
    from qukf import quaternion as qt
    from qukf.estimators import ESTIMATOR_NAMES, make_estimator
    from qukf.models.params import EstimatorConfig, ModelParams

    params = ModelParams()
    rng = np.random.default_rng(7)
    x0 = np.r_[qt.from_rotvec([0.05, -0.02, 0.3]), 0.1, -0.2, 1.0, np.zeros(3), 0.01, 0.0, -0.02, np.zeros(6)]
    u = np.array([0.0, 0.0, params.mass_kg * params.gravity_m_s2, 0.01, -0.02, 0.0])
    ys = []
    for k in range(STREAM_STEPS):
        y = np.r_[qt.boxplus(x0[:4], 0.01 * rng.normal(size=3)), x0[4:7] + 0.01 * rng.normal(size=3),
                  x0[10:13] + 0.03 * rng.normal(size=3)]
        if k == 15:
            y[4:7] += 1.0  # a position spike: rejected by the gate
        if k == 20:
            y[8] = np.nan  # a non-finite rate: that group is skipped
        ys.append(y)
    out: dict[str, np.ndarray] = {}
    for name in ESTIMATOR_NAMES:
        est = make_estimator(name, params, EstimatorConfig(), x0)
        xs, Ps, nus = [], [], []
        for k, y in enumerate(ys):
            est.predict(u)
            if k == 25:
                est.update_all(None)  # a missing sample
            elif k == 10:
                est.update_all(y, np.array([True, False, True]))  # a dropout of the position
            else:
                est.update_all(y)
            xs.append(est.x)
            Ps.append(est.P)
            nus.append(est.innovation)
        out[f"stream/{name}/x"] = np.array(xs)
        out[f"stream/{name}/P"] = np.array(Ps)
        out[f"stream/{name}/innovation"] = np.array(nus)
        out[f"stream/{name}/wrench"] = est.wrench
        for key, value in est.health.items():
            out[f"stream/{name}/health/{key}"] = np.array(list(value.values()) if isinstance(value, dict) else value)
    return out


def _repair_arrays() -> dict[str, np.ndarray]:
    from qukf import quaternion as qt
    from qukf.evaluation.bench import build_filter

    x = np.r_[qt.from_rotvec([0.1, 0.2, -0.1]), np.linspace(-1.0, 1.0, 15)]
    u = np.array([0.0, 0.0, 34.0, 0.0, 0.1, 0.0])
    y = np.r_[x[:4], x[4:7], x[10:13]]
    out: dict[str, np.ndarray] = {}
    for name in ("qukf-coupled", "ekf-coupled"):
        for step in ("predict", "update"):
            f = build_filter(name)
            f.x = x
            # Not positive definite: the steps repair it and count the repair. The P setter
            # refuses such a matrix, so it goes into the live buffer.
            f.live_state()[1][5, 5] = -1e-3
            if step == "predict":
                f.predict(u)
            else:
                f.update(y, u=u)
            out[f"repair/{name}/{step}/x"] = f.x
            out[f"repair/{name}/{step}/P"] = f.P
            out[f"repair/{name}/{step}/repairs"] = np.array(f.repairs)
    return out


def write_run(path: Path) -> None:
    """Everything compared, into the ``.npz`` at ``path``."""
    np.savez(path, **_sim_arrays(), **_stream_arrays(), **_repair_arrays())


def _run(tmp_path: Path, disable_jit: bool) -> dict[str, np.ndarray]:
    path = tmp_path / f"run-{'python' if disable_jit else 'compiled'}.npz"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0"}
    subprocess.run([sys.executable, __file__, str(path)], env=env, check=True, timeout=SUBPROCESS_TIMEOUT_S)
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    tmp = tmp_path_factory.mktemp("agreement")
    return _run(tmp, disable_jit=False), _run(tmp, disable_jit=True)


def test_both_runs_record_the_same_things(runs: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]) -> None:
    compiled, plain = runs
    assert sorted(compiled) == sorted(plain)
    assert any(k.startswith("sim/") for k in compiled) and any(k.startswith("stream/") for k in compiled)


def test_compiled_and_plain_paths_agree(runs: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]) -> None:
    compiled, plain = runs
    worst = 0.0
    for key in compiled:
        a, b = compiled[key].astype(np.float64), plain[key].astype(np.float64)
        assert a.shape == b.shape, key
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
        ok = ~np.isnan(a)
        err = np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok]))
        if err.size:
            worst = max(worst, float(err.max()))
            assert err.max() <= AGREEMENT_TOL, f"{key}: differs by {err.max():.3g}"
    assert worst <= AGREEMENT_TOL


def test_the_fault_stream_exercised_every_path(runs: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]) -> None:
    compiled, _ = runs
    for name in ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled"):
        health = f"stream/{name}/health"
        assert compiled[f"{health}/rejected"][1] >= 1, name  # the position spike
        assert compiled[f"{health}/skipped"] >= 1, name  # the non-finite rate
        assert compiled[f"{health}/missing"].min() >= 1, name  # the missing sample
    # Both predictions factor (UKF) or check (EKF) the broken P; the UKF's update draws its sigma
    # points from it (the EKF's update only checks its own result, which comes out whole).
    assert compiled["repair/qukf-coupled/predict/repairs"] == 1 and compiled["repair/ekf-coupled/predict/repairs"] == 1
    assert compiled["repair/qukf-coupled/update/repairs"] == 1


if __name__ == "__main__":
    write_run(Path(sys.argv[1]))


def test_the_benchmarks_numpy_model_is_the_compiled_model() -> None:
    """``qukf bench`` times FilterPy on a NumPy rewrite of the model: it must be the same model."""
    from qukf.evaluation import bench

    assert bench.check_numpy_model(np.random.default_rng(3)) <= 1e-12


def test_the_benchmark_json_has_its_documented_layout() -> None:
    from qukf.evaluation import bench

    result = bench.BenchResult(qukf_us=1.0, qukf_coupled_us=1.0, qukf_python_us=100.0, ekf_us=0.5, ekf_coupled_us=0.5,
                               filterpy_us=None, ratio_filterpy_over_qukf=None,
                               scaling=[{"n": 25, "us": 8.0}, {"n": 50, "us": 64.0}, {"n": 100, "us": 512.0}],
                               scaling_exponent=3.0, simulate_s=1.0, peak_rss_mb=100.0, qukf_two_calls_us=1.5,
                               qukf_coupled_two_calls_us=1.5, ekf_two_calls_us=0.8, ekf_coupled_two_calls_us=0.8)
    assert list(result.to_json()) == list(bench.JSON_KEYS)
    # The first timing rows, in their documented order, then the two-call rows, then the IMU's, then the
    # cores the simulation rows ran on, then the QUKF's rows with every sigma point through the model.
    assert list(bench.JSON_KEYS) == ["qukf_us", "qukf_coupled_us", "qukf_python_us", "ekf_us", "ekf_coupled_us",
                                     "filterpy_us", "ratio_filterpy_over_qukf", "scaling", "scaling_exponent",
                                     "simulate_s", "peak_rss_mb", "qukf_two_calls_us", "qukf_coupled_two_calls_us",
                                     "ekf_two_calls_us", "ekf_coupled_two_calls_us", "imu_predict_us",
                                     "imu_sample_us", "simulate_imu_s", "simulate_cores", "qukf_full_us",
                                     "qukf_coupled_full_us", "imu_predict_full_us"]
    # The table gives each QUKF's prediction beside its full form, with their ratio; the EKF has one form.
    result.imu_predict_us = {"qukf-coupled": 6.0, "ekf-coupled": 3.0}
    result.imu_predict_full_us = {"qukf-coupled": 10.0}
    result.imu_sample_us = {"qukf-coupled": 12.0, "ekf-coupled": 6.0}
    lines = bench.table_text(result).splitlines()
    assert any("qukf-coupled" in line and "10.0 µs full, 0.60 x" in line for line in lines)
    assert any("ekf-coupled" in line and "(one form)" in line for line in lines)
    # time = c N^p with N = n + 3 is fitted exactly
    pts = [{"n": n, "us": 2.0 * (n + 3) ** 2.5} for n in (25, 50, 100)]
    assert abs(bench.fit_exponent(pts) - 2.5) < 1e-12


def test_best_of_rounds_takes_each_rows_lowest_value_in_round_robin() -> None:
    from qukf.evaluation import bench

    calls: list[str] = []
    values = {"a": iter([3.0, 1.0, 2.0]), "b": iter([5.0, 6.0, 4.0])}

    def row(name: str) -> float:
        calls.append(name)
        return next(values[name])

    rows = {name: (lambda name=name: row(name)) for name in ("a", "b")}
    assert bench.best_of_rounds(rows, 3) == {"a": 1.0, "b": 4.0}
    assert calls == ["a", "b", "a", "b", "a", "b"]  # rounds, not repeats back to back
