"""Any vehicle flies: the presets and a hexacopter written as a vehicle file fly the default
scenario scaled to them, with qukf-coupled in the loop and the default gains, and the outputs
record the vehicle."""

from __future__ import annotations

import dataclasses
import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from qukf.cli import main
from qukf.runs.run import RunConfig, build_metrics, run_scenario, scenario_or_default
from qukf.sim.loop import SimResult
from qukf.vehicles import load_vehicle, preset
from test_vehicles import HEXA_TOML, hexa_rotor_tables

# Every vehicle flies the scenario: position tracking under 5 cm RMS, no saturation after the
# first second (the filters settle from their initial covariance during the first second, the
# controllers' warm-up).
TRACKING_RMS_LIMIT_M = 0.05
SETTLE_S = 1.0
# The scaled scenario moves every vehicle's reference the same way: more than a metre.
MOVED_M = 1.0
# A hexacopter with linear drag, which the estimators do not model yet (they see it as part of
# the human force).
HEXA_DRAG = "drag_n_per_m_s = [0.2, 0.2, 0.4]\n"


@cache
def _hexa_path(tmp: str) -> Path:
    p = Path(tmp) / "hexa.toml"
    p.write_text(HEXA_TOML + HEXA_DRAG + hexa_rotor_tables())
    return p


@cache
def _fly(name: str, tmp: str) -> tuple[SimResult, RunConfig]:
    vehicle = load_vehicle(_hexa_path(tmp)) if name == "hexa" else preset(name)
    config = dataclasses.replace(RunConfig(), vehicle=vehicle)
    result, _ = run_scenario(config, scenario_or_default(None, config), "qukf-coupled", progress=False)
    return result, config


@pytest.fixture(scope="module")
def tmp_dir(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("vehicles"))


@pytest.mark.parametrize("name", ["acsl-x8", "jmavsim-quad", "hexa"])
def test_the_vehicle_flies_the_scaled_scenario(name: str, tmp_dir: str) -> None:
    res, config = _fly(name, tmp_dir)
    assert res.vehicle == config.vehicle.name and res.rotor_thrust.shape == (6500, config.vehicle.n_rotors)
    assert res.tracking_error_rms_m() < TRACKING_RMS_LIMIT_M
    assert res.saturation_steps_after(SETTLE_S) == 0
    assert np.all(res.rotor_thrust <= config.vehicle.thrust_max_n)
    assert np.all(res.rotor_thrust >= config.vehicle.thrust_min_n)
    assert np.linalg.norm(res.r_ref[-1] - res.r_ref[0]) > MOVED_M
    metrics = build_metrics(res, config, 0.0)
    assert set(metrics["filters"]) == {"qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled"}
    for f in metrics["filters"].values():
        for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz"):
            assert math.isfinite(f["rmse"][c])


def test_the_scaled_reference_is_the_same_path_for_every_vehicle(tmp_dir: str) -> None:
    # Forces scaled by m, the admittance by m: with truth-like estimates the reference would be
    # identical; with qukf-coupled in the loop it differs only by the estimation error.
    a, _ = _fly("acsl-x8", tmp_dir)
    b, _ = _fly("jmavsim-quad", tmp_dir)
    assert np.max(np.abs(a.r_ref - b.r_ref)) < 0.1 * np.max(np.abs(a.r_ref - a.r_ref[0]))


def test_simulate_records_the_vehicle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "short.toml"
    cfg.write_text("duration_s = 3.0\n")
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(cfg), "--vehicle", "jmavsim-quad", "--in-loop", "truth", "--out",
                 str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "of 4.00 N" in printed and "Vehicle jmavsim-quad: 0.8 kg, 4 rotors of 0-4 N" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["vehicle"]["name"] == "jmavsim-quad"
    d = m["vehicle"]["description"]
    assert d["mass_kg"] == 0.8 and d["n_rotors"] == 4 and len(d["rotor"]) == 4
    assert set(d["rotor"][0]) >= {"position_m", "axis", "spin", "torque_per_thrust_m", "thrust_min_n",
                                  "thrust_max_n", "uav"}
    assert m["config"]["vehicle"]["name"] == "jmavsim-quad"  # the run configuration has it too
    assert m["control_gains"]["admittance_mass_kg"] == pytest.approx(0.8 / 3.49)
    assert m["closed_loop"]["saturation_steps_after_1s"] == 0
    with np.load(out / "timeseries.npz") as z:
        assert z["rotor_thrust"].shape == (300, 4) and z["u_applied"].shape == (300, 6)
        assert str(z["vehicle"]) == "jmavsim-quad"


def test_the_run_files_vehicle_and_the_flag(tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text("duration_s = 6.0\nvehicle = 'acsl-x8'\n")
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(cfg), "--in-loop", "truth", "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["vehicle"]["name"] == "acsl-x8"
    with np.load(out / "timeseries.npz") as z:
        # the push forward of the default scenario scaled to the X8, half-way up its ramp at 5.5 s
        assert z["wrench_true"][550, 0] == pytest.approx(2.0 * 1.92 / 3.49 * 0.5, rel=1e-9)
    assert main(["simulate", "--config", str(cfg), "--vehicle", "transport", "--in-loop", "truth", "--out",
                 str(out), "--no-progress"]) == 0
    assert json.loads((out / "metrics.json").read_text())["vehicle"]["name"] == "transport"
