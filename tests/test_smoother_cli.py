"""``qukf simulate --smooth-lag S``: every filter's smoothed estimate beside it in metrics.json and
timeseries.npz, scored like the filters, with the lag recorded; the closed loop untouched."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qukf.cli import main
from qukf.estimators import ESTIMATOR_NAMES
from qukf.runs.run import RunConfig, load_run_config

EXIT_BAD_INPUT = 2
SHORT_CONFIG = "duration_s = 4.0\nseed = 4\n"
LAG_S = 0.25


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same short run without and with smoothing: their output folders."""
    tmp = tmp_path_factory.mktemp("smooth")
    config = tmp / "short.toml"
    config.write_text(SHORT_CONFIG)
    plain, smoothed = tmp / "plain", tmp / "smoothed"
    assert main(["simulate", "--config", str(config), "--out", str(plain), "--no-progress"]) == 0
    assert main(["simulate", "--config", str(config), "--smooth-lag", str(LAG_S), "--out", str(smoothed),
                 "--no-progress"]) == 0
    return plain, smoothed


def test_metrics_hold_each_filter_and_its_smoothed_estimate(runs: tuple[Path, Path]) -> None:
    plain, smoothed = runs
    m0 = json.loads((plain / "metrics.json").read_text())
    m = json.loads((smoothed / "metrics.json").read_text())
    assert "smoothing" not in m0 and "smooth_lag_s" not in m0["config"]
    assert m["smoothing"]["lag_s"] == LAG_S and m["config"]["smooth_lag_s"] == LAG_S
    for name in ESTIMATOR_NAMES:
        s = m["filters"][f"{name}-smoothed"]
        assert set(s) >= {"rmse", "t_c", "t_c_ramps", "update_us_median"}
        assert set(s["rmse"]) == set(m["filters"][name]["rmse"])
        # the filters' own estimates and scores are those of the run without smoothing
        assert m["filters"][name]["rmse"] == m0["filters"][name]["rmse"]
        info = m["smoothing"]["smoothers"][f"{name}-smoothed"]
        assert info["health"]["outputs"] == 400 and info["health"]["breaks"] == 0
        assert info["samples_with_less_than_lag"] == round(LAG_S / 0.01)
    assert m["closed_loop"]["tracking_rms_m"] == m0["closed_loop"]["tracking_rms_m"]


def test_the_smoothed_series_are_in_the_timeseries(runs: tuple[Path, Path]) -> None:
    _, smoothed = runs
    with np.load(smoothed / "timeseries.npz") as z:
        names = list(z["estimator_names"])
        for name in ESTIMATOR_NAMES:
            assert f"{name}-smoothed" in names
            k = name.replace("-", "_")
            assert z[f"{k}_smoothed_wrench"].shape == (400, 6)
            # the last sample is smoothed with no data past it: it is the filter's
            np.testing.assert_array_equal(z[f"{k}_smoothed_wrench"][-1], z[f"{k}_wrench"][-1])
            assert not np.array_equal(z[f"{k}_smoothed_wrench"][:-50], z[f"{k}_wrench"][:-50])


def test_the_report_prints_the_smoothing_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "c.toml"
    config.write_text("duration_s = 1.0\nsmooth_lag_s = 0.1\n")
    assert load_run_config(config).smooth_lag_s == 0.1
    assert main(["simulate", "--config", str(config), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "Fixed-lag smoothing, lag 0.1 s: RMSE filtered / smoothed" in out
    assert "| qukf-coupled |" in out


@pytest.mark.parametrize("lag", ["-0.5", "nan", "inf"])
def test_a_bad_lag_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], lag: str) -> None:
    rc = main(["simulate", "--smooth-lag", lag, "--out", str(tmp_path), "--no-progress"])
    assert rc == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: --smooth-lag: smooth_lag_s: must be a finite number of seconds >= 0")
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "metrics.json").exists()


def test_the_config_refuses_a_bad_lag() -> None:
    with pytest.raises(ValueError, match="smooth_lag_s"):
        RunConfig(smooth_lag_s=-1.0)
