"""Sensor sets by name on the command line: ``qukf simulate --sensors paper|paper+imu``,
what ``metrics.json`` records of the sensors, and the errors for an unknown set."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qukf.cli import main
from qukf.sim.loop import load_npz


def _inputs(tmp_path: Path, duration_s: float = 0.5) -> list[str]:
    cfg = tmp_path / "short.toml"
    cfg.write_text(f"duration_s = {duration_s}\n")
    sc = tmp_path / "sc.toml"
    sc.write_text("ramp_s = 0.1\n[[segment]]\nname = 'push'\nstart_s = 0.1\nend_s = 0.4\nFx = 1.0\n")
    return ["--config", str(cfg), "--scenario", str(sc), "--no-progress"]


def test_sensors_paper_is_the_default_bit_for_bit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", *_inputs(tmp_path), "--out", str(tmp_path / "default")]) == 0
    assert main(["simulate", *_inputs(tmp_path), "--sensors", "paper", "--out", str(tmp_path / "paper")]) == 0
    a = np.load(tmp_path / "default" / "timeseries.npz")
    b = np.load(tmp_path / "paper" / "timeseries.npz")
    assert sorted(a.files) == sorted(b.files) and not any(k.startswith("imu_") for k in a.files)
    for k in a.files:
        if not k.endswith("_update_us"):  # wall times differ, every number does not
            assert np.array_equal(a[k], b[k]), k
    m = json.loads((tmp_path / "paper" / "metrics.json").read_text())
    assert m["sensors"]["set"] == "paper" and list(m["sensors"]["units"]) == ["attitude", "position", "rate"]
    assert m["sensors"]["units"]["position"] == {"rate_hz": 100.0, "unit": "m", "variance": [1e-4] * 3,
                                                 "std": pytest.approx([0.01] * 3)}
    assert "sensors paper" not in capsys.readouterr().out


def test_sensors_paper_imu_fuses_the_imu_and_records_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "imu"
    assert main(["simulate", *_inputs(tmp_path), "--sensors", "paper+imu", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sensors paper+imu" in printed and "its IMU samples and the pose" in printed
    m = json.loads((out / "metrics.json").read_text())
    s = m["sensors"]
    assert s["set"] == "paper+imu" and m["config"]["sensors"]["set"] == "paper+imu"
    acc, gyro = s["units"]["accelerometer"], s["units"]["gyro"]
    assert acc["rate_hz"] == 1000.0 and acc["std"] == pytest.approx([0.35] * 3) and acc["unit"] == "m/s^2"
    assert acc["bias_random_walk"] == 0.003 and acc["bias0_std"] == 0.05
    assert gyro["std"] == pytest.approx([0.015] * 3) and gyro["bias_random_walk"] == 0.001
    assert s["units"]["attitude"]["rate_hz"] == 100.0
    assert s["fused_by"]["qukf-coupled"] == ["attitude", "position", "rate", "accelerometer", "gyro"]
    assert s["fused_by"]["ekf-paper"] == ["attitude", "position", "rate", "gyro"]
    res = load_npz(out / "timeseries.npz")
    assert res.sensor_set == "paper+imu" and res.imu is not None and res.imu.y.shape == (500, 6)
    assert res.imu.names == ("accelerometer", "gyro")
    np.testing.assert_allclose(res.imu.t[:3], [1e-3, 2e-3, 3e-3], rtol=0, atol=1e-15)
    for name in ("qukf-coupled", "ekf-paper"):
        assert np.all(np.isfinite(res.estimates[name].wrench))


@pytest.mark.parametrize("args", [["simulate", "--sensors", "imu"], ["bound", "--sensors", "imu"]])
def test_an_unknown_sensor_set_is_one_line_and_exit_2(args: list[str], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main([*args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == "qukf: error: --sensors: unknown sensor set 'imu' (choose from: paper, paper+imu)\n"
    assert not out.exists()


def test_a_bad_imu_rate_in_the_config_names_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("duration_s = 0.5\n[sensors]\nset = 'paper+imu'\n[sensors.imu]\nrate_hz = 300.0\n")
    assert main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"qukf: error: {cfg}: sensors.imu.rate_hz: 300 Hz does not divide the plant's 1000 Hz")
    assert err.count("\n") == 1
