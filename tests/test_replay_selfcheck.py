"""The replay's self-check: a verdict per sensor from its NIS on the judged windows, a warning
line for a sensor that is not consistent, and one for an implausible fitted thrust scale."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from qukf.cli import main
from qukf.replay.defaults import NOISE_FLOORS
from qukf.replay.selfcheck import (
    MIN_SAMPLES,
    UNCALIBRATED_FORCE_OF_WEIGHT,
    calibration_warnings,
    consistency_warnings,
    floored_sensors,
    sensor_consistency,
    uncalibrated_warnings,
)

EXAMPLE = REPO / "examples" / "flight-example.csv"
DOF = 3
N = 2000


def test_the_verdicts_of_simulated_nis(rng: np.random.Generator) -> None:
    t = np.arange(N) * 0.01
    nis = rng.chisquare(DOF, N)
    whole = [(0.0, t[-1])]
    ok = sensor_consistency(nis, t, DOF, whole)
    assert ok["verdict"] == "consistent" and ok["samples"] == N and ok["nis_mean"] == pytest.approx(DOF, rel=0.1)
    assert sensor_consistency(4.0 * nis, t, DOF, whole)["verdict"] == "overconfident"  # S four times too small
    assert sensor_consistency(0.2 * nis, t, DOF, whole)["verdict"] == "underconfident"  # S five times too large
    few = sensor_consistency(nis, t, DOF, [(0.0, (MIN_SAMPLES - 2) * 0.01)])
    assert few["verdict"] is None and few["samples"] == MIN_SAMPLES - 1
    with_gaps = nis.copy()
    with_gaps[::2] = np.nan  # absent samples are not counted
    assert sensor_consistency(with_gaps, t, DOF, whole)["samples"] == N // 2


def test_an_implausible_thrust_scale_is_warned_about() -> None:
    [w] = calibration_warnings(0.36, fitted=True)
    assert "the fitted thrust scale 0.36 is implausible (outside 0.5 to 2)" in w and "--calibration FILE" in w
    assert calibration_warnings(1.1, fitted=True) == []
    assert calibration_warnings(0.36, fitted=False) == []  # applied from another flight: judged there


@pytest.mark.parametrize(("variance", "verdict"), [("1e-12", "overconfident"), ("1.0", "underconfident")])
def test_a_replay_names_a_sensor_whose_noise_is_mistaken(variance: str, verdict: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "noise.toml"
    config.write_text(f"[estimator.sensors.position]\nvariance = [{variance}, {variance}, {variance}]\n")
    out = tmp_path / "out"
    code = main(["replay", str(EXAMPLE), "--vehicle", "transport", "--estimators", "qukf-coupled", "--config",
                 str(config), "--out", str(out), "--no-figures", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    c = info["estimators"]["qukf-coupled"]["consistency"]
    assert set(c) == {"attitude", "position", "rate"} and c["position"]["verdict"] == verdict
    assert c["position"]["dof"] == 3 and c["attitude"]["dof"] == 3
    assert "qukf-coupled: position: NIS inside its 95 % band on" in err and f": {verdict}; " in err, err
    assert any("position: NIS" in w and verdict in w for w in info["warnings"])


def test_an_uncalibrated_steady_vertical_force_is_warned_about() -> None:
    weight = 20.0
    edge = UNCALIBRATED_FORCE_OF_WEIGHT * weight

    def win(fz: float) -> dict[str, object]:
        return {"t0": 1.0, "t1": 9.0, "force_mean_n": [3.0, -3.0, fz]}  # a push along x, y is no sign

    assert uncalibrated_warnings("qukf-coupled", [win(0.99 * edge), win(-0.99 * edge)], weight) == []
    (line,) = uncalibrated_warnings("qukf-coupled", [win(0.0), win(-1.01 * edge)], weight)
    assert line.startswith(f"qukf-coupled: 1.00..9.00 s: a mean vertical force of {-1.01 * edge:+.2f} N, 10 % of")
    assert "--calibrate auto" in line


def test_a_sensor_at_its_floor_is_found_from_its_tuning_and_named_when_underconfident() -> None:
    floor = NOISE_FLOORS["position"]

    def entry(value: float, source: str) -> dict[str, object]:
        return {"value": [value, 4.0 * value, 9.0 * value], "unit": "(m)^2", "source": source}

    tuning = {"sensors.position.variance": entry(floor**2, "log"),
              "sensors.attitude.variance": entry(NOISE_FLOORS["attitude"] ** 2 * (1 + 1e-13), "fitted"),
              "sensors.rate.variance": entry(NOISE_FLOORS["rate"] ** 2, "config"),  # a file's: its own choice
              "F_h.q": {"value": [1.0] * 3, "unit": "(N)^2/s", "source": "vehicle"}}
    assert floored_sensors(tuning) == {"position": {"sigma": floor, "unit": "m"},
                                       "attitude": {"sigma": NOISE_FLOORS["attitude"], "unit": "rad"}}
    assert floored_sensors({"sensors.position.variance": entry(2.0 * floor**2, "log")}) == {}
    c = {"dof": 3, "samples": 500, "nis_inside_fraction": 0.1, "nis_mean": 0.2, "verdict": "underconfident"}
    [line] = consistency_warnings("qukf-coupled", {"position": c}, floored_sensors(tuning))
    assert line.endswith(f"(its noise is held at the floor, σ >= {floor:g} m: the log's position is smoother than "
                         "that, most often a flight stack's filtered signal, which the filter is not allowed to "
                         "trust further)"), line
    # an overconfident sensor at its floor: the floor is not what makes its band too narrow
    [line] = consistency_warnings("qukf-coupled", {"position": {**c, "nis_mean": 9.0, "verdict": "overconfident"}},
                                  floored_sensors(tuning))
    assert "floor" not in line
