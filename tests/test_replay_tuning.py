"""``qukf replay --tune``: the estimators' noise fitted on the calibration window
(qukf.replay.tuning), by default with ``--calibrate``. On a simulated log whose sensor noise is
known, the fit recovers each sensor's variance from a configuration four times off; ``--tune
full`` fits the wrench's random walk too; a window too short for the default fit is a warning;
every value the replay ran with is in replay.json with its unit and source; bad input is one line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from conftest import simulate_to_csv
from qukf.cli import main
from qukf.models.params import EstimatorConfig, SensorNoise
from qukf.replay.tuning import MATCH_RTOL, SCALE_LIMIT, WRENCH_XTOL, base_values, lowest_scale, scaled_config
from qukf.sensors import UNITS

# What the fit is held to: each sensor's variance within 20 % of the simulation's.
FIT_RECOVERY_RTOL = 0.2
SENSORS = ("attitude", "position", "rate")


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def simulated_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12 s simulated run (seed 5) as a CSV; its sensors' noise is the units' declared
    variance, and the person's first push starts at 5 s (contact-free before)."""
    return simulate_to_csv(tmp_path_factory.mktemp("tune"), "duration_s = 12.0\nseed = 5\n")


def test_the_fit_recovers_the_sensors_noise_from_a_simulated_log(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    wrong = tmp_path / "wrong.toml"
    truth = {s: UNITS[s].variance for s in SENSORS}
    factor = {"attitude": 4.0, "position": 0.25, "rate": 4.0}
    wrong.write_text("".join(f"[estimator.sensors.{s}]\nvariance = {[factor[s] * v for v in truth[s]]}\n"
                             for s in SENSORS))
    out = tmp_path / "rep"
    code, _, err = _run(["replay", str(simulated_csv), "--config", str(wrong), "--calibrate", "0.2:4.8",
                         "--tune", "auto", "--no-progress", "--no-figures", "--out", str(out)], capsys)
    assert code == 0, err
    tuning = json.loads((out / "replay.json").read_text())["estimators"]["qukf-coupled"]["tuning"]
    for s in SENSORS:
        entry = tuning[f"sensors.{s}.variance"]
        assert entry["source"] == "fitted" and entry["unit"] == f"({UNITS[s].unit})^2"
        assert entry["value"] == pytest.approx(truth[s], rel=FIT_RECOVERY_RTOL), s
        # and the configuration's value was off by the factor: the fit moved it
        assert abs(entry["value"][0] / (factor[s] * truth[s][0]) - 1.0) > 0.5
    fit = tuning["fit"]
    assert fit["window_s"] == [0.2, 4.8] and fit["nll_per_update_after"] < fit["nll_per_update_before"]
    assert all(1.0 / SCALE_LIMIT <= v <= SCALE_LIMIT for v in fit["scales"].values())


def test_tune_off_reports_what_the_run_used_and_where_it_came_from(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[estimator.coupled.q]\nF_h = [1.0, 1.0, 1.0]\n[estimator.sensors.rate]\n"
                   "variance = [1e-2, 1e-2, 1e-2]\n")
    out = tmp_path / "rep"
    code, _, err = _run(["replay", str(simulated_csv), "--config", str(cfg), "--estimators", "qukf-coupled,ekf-paper",
                         "--no-progress", "--no-figures", "--out", str(out)], capsys)
    assert code == 0, err
    ests = json.loads((out / "replay.json").read_text())["estimators"]
    t = ests["qukf-coupled"]["tuning"]
    assert t["F_h.q"] == {"value": [1.0, 1.0, 1.0], "unit": "(N)^2/s", "source": "config"}
    assert t["sensors.rate.variance"]["source"] == "config" and t["sensors.rate.variance"]["value"] == [1e-2] * 3
    # what the configuration leaves out comes from the log (the sensor's noise, read off its own
    # samples: the simulation's, within the fit's tolerance) and from the vehicle (the torque)
    pos = t["sensors.position.variance"]
    assert pos["source"] == "log" and pos["unit"] == "(m)^2"
    assert pos["value"] == pytest.approx(UNITS["position"].variance, rel=FIT_RECOVERY_RTOL)
    assert t["M_h.q"]["source"] == "vehicle" and t["F_h.sigma0"]["source"] == "vehicle"
    assert "fit" not in t
    assert set(ests["ekf-paper"]["tuning"]) >= {"upsilon_f.q", "upsilon_m.q"}


def test_scaled_config_multiplies_the_run_s_values() -> None:
    cfg = EstimatorConfig(sensors={"rate": SensorNoise((2e-3, 2e-3, 2e-3), 0.99)})
    base = base_values("qukf-coupled", cfg)
    out = scaled_config("qukf-coupled", cfg, base, [2.0, 3.0, 4.0, 5.0, 6.0])
    assert out.coupled.q["F_h"] == tuple(2.0 * v for v in base["F_h.q"].value)
    assert out.coupled.q["M_h"] == tuple(3.0 * v for v in base["M_h.q"].value)
    assert out.sensors["rate"].variance == pytest.approx((1.2e-2,) * 3)
    assert out.sensors["rate"].gate_probability == 0.99  # kept, unless the fit opens the gates
    fit = scaled_config("qukf-coupled", cfg, base, [1.0] * 5, open_gates=True)
    assert all(fit.sensors[s].gate_probability == 1.0 for s in SENSORS) and fit.faults.reset_after == 0


def test_bad_tuning_input_is_one_line(simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run(["replay", str(simulated_csv), "--tune", "auto", "--out", str(tmp_path / "a")], capsys)
    assert code == 2 and "--tune auto: needs a contact-free window" in err and len(err.strip().splitlines()) == 1
    code, _, err = _run(["replay", str(simulated_csv), "--calibrate", "0.2:1.5", "--tune", "auto", "--no-progress",
                         "--out", str(tmp_path / "b")], capsys)
    assert code == 2 and "fewer than 100" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_calibrated_replay_fits_the_sensors_noise_by_default(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = {}
    for label, extra in (("default", []), ("off", ["--tune", "off"]), ("full", ["--tune", "full"])):
        out = tmp_path / label
        code, _, err = _run(["replay", str(simulated_csv), "--calibrate", "0.2:4.8", "--no-progress", "--no-figures",
                             "--estimators", "qukf-coupled", "--out", str(out), *extra], capsys)
        assert code == 0, err
        runs[label] = json.loads((out / "replay.json").read_text())["estimators"]["qukf-coupled"]["tuning"]
    auto, off, full = runs["default"], runs["off"], runs["full"]
    assert auto["fit"]["mode"] == "auto" and "fit" not in off and full["fit"]["mode"] == "full"
    for s in SENSORS:  # the sensors' R fitted, from the log's values
        name = f"sensors.{s}.variance"
        assert auto[name]["source"] == "fitted" and off[name]["source"] == "log"
        assert auto[name]["value"] == pytest.approx(
            [auto["fit"]["scales"][name] * v for v in off[name]["value"]], rel=1e-12)
        # matched: each sensor's NIS median within the match's tolerance of its law's, on the window
        assert abs(auto["fit"]["nis_median_over_chi2_median"][s] - 1.0) <= MATCH_RTOL
    # ... and the wrench's random walk is the rule's unless --tune full
    assert auto["F_h.q"] == off["F_h.q"] and auto["F_h.q"]["source"] == "vehicle"
    assert full["F_h.q"]["source"] == "fitted" and full["M_h.q"]["source"] == "fitted"
    w = full["fit"]["scales"]["F_h.q"]
    assert w == full["fit"]["scales"]["M_h.q"] and abs(math.log(w)) > math.log(WRENCH_XTOL)  # it moved
    assert full["fit"]["nll_per_update_after"] < full["fit"]["nll_per_update_before"]


def test_a_window_too_short_for_the_default_fit_is_a_warning(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "short"
    code, _, err = _run(["replay", str(simulated_csv), "--calibrate", "0.2:1.5", "--no-progress", "--no-figures",
                         "--estimators", "qukf-coupled", "--out", str(out)], capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    tuning = info["estimators"]["qukf-coupled"]["tuning"]
    assert "fewer than 100" in tuning["fit"]["skipped"]
    assert all(tuning[f"sensors.{s}.variance"]["source"] == "log" for s in SENSORS)
    lines = [w for w in info["warnings"] if "the noise was not fitted" in w]
    assert len(lines) == 1 and lines[0] in err


def test_the_fit_keeps_each_variance_at_or_above_the_floor() -> None:
    assert lowest_scale("position", (4e-6, 1e-6, 1e-5)) == pytest.approx(1.0)  # its smallest at the floor (1 mm)^2
    assert lowest_scale("position", (1e-4,) * 3) == pytest.approx(1e-2)
    assert lowest_scale("attitude", (1e-8,) * 3) == 1.0  # already below: not raised, not lowered
    assert lowest_scale("rate", (1e3,) * 3) == 1.0 / SCALE_LIMIT  # far above: the search's own limit


def test_the_match_keeps_its_best_run_when_the_nis_does_not_fall_with_the_scale(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A sensor whose NIS rises with its variance's scale (no R of a consistent filter does;
    a window the model cannot describe might): after one step the match holds it where it
    started and returns the run from there, the best-matched one."""
    import numpy as np

    from qukf.replay import tuning

    law = tuning.chi2_quantile(0.5, 3)

    def fake_run(fit: object, log_wrench: float, log_r: np.ndarray, likelihood: bool) -> tuning.WindowRun:
        # the median NIS is twice its law's at the start and grows with the scale
        return tuning.WindowRun(0.0, 200, {"rate": np.full(200, 2.0 * law * math.exp(float(log_r[0])))})

    fit = object.__new__(tuning._Fit)
    fit.sensors, fit.dof = ["rate"], {"rate": 3}
    fit.low_r, fit.high_r = np.array([-math.log(SCALE_LIMIT)]), np.array([math.log(SCALE_LIMIT)])
    fit.held = np.zeros(1, dtype=np.bool_)
    monkeypatch.setattr(tuning._Fit, "run", fake_run)
    x, r = fit.match(0.0, np.zeros(1), tuning.MATCH_MAX_ITER)
    assert x.tolist() == [0.0] and fit.held.tolist() == [True]  # held: its R is not what is off
    assert np.median(r.nis["rate"]) == pytest.approx(2.0 * law)


def test_a_sensor_held_at_its_floor_is_named_and_its_warning_says_why(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf.replay.defaults as defaults

    # a floor three times the simulated position noise (0.01 m): the fit would go below it
    floor = 3.0 * math.sqrt(UNITS["position"].variance[0])
    monkeypatch.setitem(defaults.NOISE_FLOORS, "position", floor)
    out = tmp_path / "floored"
    code, _, err = _run(["replay", str(simulated_csv), "--calibrate", "0.2:4.8", "--no-progress", "--no-figures",
                         "--estimators", "qukf-coupled", "--out", str(out)], capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    est = info["estimators"]["qukf-coupled"]
    held = est["tuning"]["fit"]["held_at_floor"]
    assert held == {"position": {"sigma": pytest.approx(floor), "unit": "m"}}, held
    assert est["tuning"]["fit"]["nis_median_over_chi2_median"]["position"] < 1.0 - MATCH_RTOL
    assert est["consistency"]["position"]["verdict"] == "underconfident"
    [line] = [w for w in info["warnings"] if "position: NIS" in w]
    assert line.endswith(f"(its noise is held at the floor, σ >= {floor:g} m: the log's position is smoother "
                         "than that, most often a flight stack's filtered signal, which the filter is not allowed to "
                         "trust further)"), line
    assert line in err


def test_a_log_whose_noise_lies_below_the_floor_is_named_without_a_fit(
        simulated_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf.replay.defaults as defaults

    floor = 3.0 * math.sqrt(UNITS["position"].variance[0])  # three times the simulated noise
    monkeypatch.setitem(defaults.NOISE_FLOORS, "position", floor)
    out = tmp_path / "floored-log"
    code, _, err = _run(["replay", str(simulated_csv), "--no-progress", "--no-figures", "--estimators",
                         "qukf-coupled", "--out", str(out)], capsys)
    assert code == 0, err
    est = json.loads((out / "replay.json").read_text())["estimators"]["qukf-coupled"]
    assert est["tuning"]["sensors.position.variance"]["source"] == "log"
    assert est["tuning"]["sensors.position.variance"]["value"] == pytest.approx([floor**2] * 3)
    assert est["consistency"]["position"]["verdict"] == "underconfident"
    assert f"its noise is held at the floor, σ >= {floor:g} m" in err, err


def test_only_the_floor_s_own_bound_counts_as_held_at_the_floor() -> None:
    from qukf.replay.tuning import _floor_bound

    assert _floor_bound("position", (1e-6, 4e-6, 1e-5))  # its smallest at the floor (1 mm)^2: scale 1
    assert _floor_bound("position", (1e-4,) * 3)  # the floor is a hundredth of it
    assert not _floor_bound("position", (1e-8,) * 3)  # a configured value below the floor: held as it is
    assert not _floor_bound("position", (1e3,) * 3)  # the search's limit comes first
    assert not _floor_bound("accelerometer", (0.0, 1.0, 1.0))
