"""Fixed-lag smoothing of a run that fuses the IMU (``qukf simulate --sensors paper+imu
--smooth-lag S``): the smoother files a node per IMU sample, the filters' own numbers are those
of the run without smoothing, and the smoothed wrench is closer to the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qukf.cli import main
from qukf.estimators import ESTIMATOR_NAMES

LAG_S = 0.2
DURATION_S = 3.0
T_S = 0.01  # the pose's sample time (the default config)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("smooth_imu")
    config = tmp / "short.toml"
    config.write_text(f"duration_s = {DURATION_S}\nseed = 3\n")
    plain, smoothed = tmp / "plain", tmp / "smoothed"
    common = ["simulate", "--config", str(config), "--sensors", "paper+imu", "--no-progress"]
    assert main([*common, "--out", str(plain)]) == 0
    assert main([*common, "--smooth-lag", str(LAG_S), "--out", str(smoothed)]) == 0
    return plain, smoothed


def test_smoothing_leaves_the_filters_and_the_loop_alone(runs: tuple[Path, Path]) -> None:
    plain, smoothed = runs
    m0 = json.loads((plain / "metrics.json").read_text())
    m = json.loads((smoothed / "metrics.json").read_text())
    for name in ESTIMATOR_NAMES:
        assert m["filters"][name]["rmse"] == m0["filters"][name]["rmse"], name
    assert m["closed_loop"]["tracking_rms_m"] == m0["closed_loop"]["tracking_rms_m"]
    with np.load(plain / "timeseries.npz") as a, np.load(smoothed / "timeseries.npz") as b:
        for name in ESTIMATOR_NAMES:
            k = name.replace("-", "_")
            np.testing.assert_array_equal(a[f"{k}_wrench"], b[f"{k}_wrench"])


def test_each_pose_sample_is_output_smoothed_over_the_lag(runs: tuple[Path, Path]) -> None:
    _, smoothed = runs
    m = json.loads((smoothed / "metrics.json").read_text())
    n = round(DURATION_S / T_S)
    for name in ESTIMATOR_NAMES:
        info = m["smoothing"]["smoothers"][f"{name}-smoothed"]
        assert info["health"]["outputs"] == n and info["health"]["breaks"] == 0, name
        assert info["health"]["gain_singular"] == 0, name
        assert info["samples_with_less_than_lag"] == round(LAG_S / T_S), name
    with np.load(smoothed / "timeseries.npz") as z:
        for name in ESTIMATOR_NAMES:
            k = name.replace("-", "_")
            assert z[f"{k}_smoothed_wrench"].shape == (n, 6)


def test_the_smoothed_coupled_wrench_is_closer_to_the_truth(runs: tuple[Path, Path]) -> None:
    _, smoothed = runs
    m = json.loads((smoothed / "metrics.json").read_text())
    for name in ("qukf-coupled", "ekf-coupled"):
        f, s = m["filters"][name]["rmse"], m["filters"][f"{name}-smoothed"]["rmse"]
        for c in ("Fx", "Fy", "Fz"):
            assert s[c] < f[c], (name, c, s[c], f[c])
