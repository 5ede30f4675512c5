"""Configuration: the documented defaults (plant, sensors, run), the vehicle of a run, the control gains in effect,
validation errors that name the field, TOML round trip."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from qukf.configio import ConfigError, dump_toml
from qukf.control import ControlConfig
from qukf.control.config import DEFAULTS
from qukf.sim.config import PlantConfig, SensorConfig, SimConfig, load_sim_config
from qukf.sim.sensors import noise_std
from qukf.vehicles import preset

# The gains of the transport before vehicles were data (the README's table).
TRANSPORT_GAINS = {
    "admittance_mass_kg": 1.0, "admittance_damping_n_s_m": 1.59, "admittance_stiffness_n_m": 0.0,
    "yaw_inertia_kg_m2": 1.0, "yaw_damping_n_m_s": 1.59, "backstepping_k1": 2.5, "backstepping_k2": 2.5,
    "fntsmc_lambda1": (16.0, 16.0, 2.0), "fntsmc_lambda2": (5.0, 5.0, 1.0), "fntsmc_gamma1": 1.5,
    "fntsmc_k1": (10.0, 10.0, 2.0), "fntsmc_k2": (0.1, 0.1, 0.02), "fntsmc_rho": 0.5,
    "compensate_force": True, "compensate_torque": True, "wrench_warmup_s": 1.0,
}


def test_plant_defaults_are_the_documented_values() -> None:
    p = PlantConfig()
    assert p.gravity_m_s2 == 9.81
    assert p.sample_time_s == 0.01
    assert p.rk4_substeps == 10
    assert p.thrust_constant_n_s2 == 1.0e-5
    assert SimConfig().vehicle == preset("transport")


def test_sensor_and_control_defaults() -> None:
    s = SensorConfig()
    assert s.set == "paper" and s.variance == {}  # each sensor's own default: Table II's R
    np.testing.assert_array_equal(noise_std(s, 2), np.sqrt([1e-4] * 6 + [1e-3] * 3 + [0.0, 0.0]))
    assert s.rotor_speed_var_rad2_s2 == 0.0
    assert all(getattr(ControlConfig(), k) is None for k in DEFAULTS)  # nothing given: the defaults
    sim = SimConfig()
    assert sim.duration_s == 65.0 and sim.r0_m == (0.0, 0.0, 1.0)
    assert sim.n_steps == 6500


def test_the_transport_keeps_exactly_its_gains() -> None:
    gains = SimConfig().control_gains()
    assert {k: getattr(gains, k) for k in TRANSPORT_GAINS} == TRANSPORT_GAINS  # exact, not approximate


def test_default_gains_scale_with_the_vehicle() -> None:
    for name in ("acsl-x8", "jmavsim-quad"):
        v = preset(name)
        gains = SimConfig(vehicle=v).control_gains()
        m, jz = v.mass_kg / 3.49, v.inertia[2, 2] / 3.277
        assert gains.admittance_mass_kg == pytest.approx(1.0 * m, rel=1e-15)
        assert gains.admittance_damping_n_s_m == pytest.approx(1.59 * m, rel=1e-15)
        assert gains.yaw_inertia_kg_m2 == pytest.approx(1.0 * jz, rel=1e-15)
        assert gains.yaw_damping_n_m_s == pytest.approx(1.59 * jz, rel=1e-15)
        for k in ("backstepping_k1", "fntsmc_lambda1", "fntsmc_k1", "fntsmc_k2", "wrench_warmup_s"):
            assert getattr(gains, k) == TRANSPORT_GAINS[k]  # accelerations: the same for every vehicle


def test_control_overrides_run_over_vehicle_over_defaults() -> None:
    v = dataclasses.replace(preset("jmavsim-quad"), control={"backstepping_k1": 3.0, "backstepping_k2": 3.5})
    cfg = SimConfig(vehicle=v, control=ControlConfig(backstepping_k2=4.0, admittance_mass_kg=0.5))
    gains = cfg.control_gains()
    assert gains.backstepping_k1 == 3.0  # the vehicle's
    assert gains.backstepping_k2 == 4.0  # the run's wins over the vehicle's
    assert gains.admittance_mass_kg == 0.5  # the run's: not scaled
    assert gains.admittance_damping_n_s_m == pytest.approx(1.59 * 0.8 / 3.49)  # default, scaled
    with pytest.raises(ConfigError, match=r"^vehicle 'jmavsim-quad': control\.fntsmc_rho: must be in \(0, 1\)"):
        SimConfig(vehicle=dataclasses.replace(v, control={"fntsmc_rho": 2.0}))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gravity_m_s2": 0.0}, "gravity_m_s2"),
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"sample_time_s": -0.01}, "sample_time_s"),
        ({"rk4_substeps": 0}, "rk4_substeps"),
        ({"thrust_constant_n_s2": -1e-5}, "thrust_constant_n_s2"),
    ],
)
def test_invalid_plant_values_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(field) + ":"):
        PlantConfig(**kwargs)  # type: ignore[arg-type]


def test_a_vehicle_that_cannot_hover_in_the_runs_gravity_is_refused() -> None:
    # The transport hovers at 4.28 N of its 8.75 N per rotor at g = 9.81; not at g = 25.
    with pytest.raises(ConfigError, match=r"^vehicle 'transport': rotor\[\d\]\.thrust_max_n: the vehicle cannot "
                       r"hover within its limits: hovering \(m g = 87\.25 N\)"):
        SimConfig(plant=PlantConfig(gravity_m_s2=25.0))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"fntsmc_gamma1": 1.0}, "fntsmc_gamma1"),
        ({"fntsmc_gamma1": 2.0}, "fntsmc_gamma1"),
        ({"fntsmc_rho": 1.0}, "fntsmc_rho"),
        ({"fntsmc_rho": 0.0}, "fntsmc_rho"),
        ({"admittance_damping_n_s_m": 0.0}, "admittance_damping_n_s_m"),
        ({"backstepping_k1": -1.0}, "backstepping_k1"),
        ({"fntsmc_k1": (1.0, -1.0, 1.0)}, r"fntsmc_k1\[1\]"),
    ],
)
def test_invalid_control_values_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{field}:"):
        ControlConfig(**kwargs)  # type: ignore[arg-type]


def test_invalid_sim_values_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"^duration_s:"):
        SimConfig(duration_s=-1.0)
    with pytest.raises(ConfigError, match=r"^seed:"):
        SimConfig(seed=-1)
    with pytest.raises(ConfigError, match=r"^variance\.position\[1\]: must be finite and >= 0"):
        SensorConfig(variance={"position": (1e-4, -1e-4, 1e-4)})
    with pytest.raises(ConfigError, match=r"^variance\.position: must have 3 numbers"):
        SensorConfig(variance={"position": (1e-4,)})
    with pytest.raises(ConfigError, match=r"^variance\.sonar: no such sensor in the 'paper' set"):
        SensorConfig(variance={"sonar": (1e-4,)})
    with pytest.raises(ConfigError, match=r"^set: must be one of \['paper'"):
        SensorConfig(set="lidar")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[plant]\nsample_time_s = -2.0\n", r"plant\.sample_time_s: must be finite and > 0"),
        ("[plant]\nmass_kg = 2.0\n", r"plant\.mass_kg: moved to the vehicle \(the vehicle's mass_kg\); name the "
         r"vehicle with the top-level key vehicle = \"NAME\|FILE\""),
        ("[plant]\nu_max_n = 30.0\n", r"plant\.u_max_n: moved to the vehicle \(each rotor's thrust_max_n\)"),
        ("[plant]\nmas_kg = 2.0\n", r"plant\.mas_kg: unknown key"),
        ("vehicle = 'nope'\n", r"vehicle: nope: no such preset or file \(presets: acsl-x8, jmavsim-quad, transport"),
        ("vehicle = 3\n", r"vehicle: must be a preset name, a file name or a table, got 3"),
        ("[vehicle]\nname = 'x'\n", r"vehicle\.mass_kg: missing"),
        ("[control]\nfntsmc_rho = 1.5\n", r"control\.fntsmc_rho: must be in \(0, 1\)"),
        ("[sensors.variance]\nrate = [1e-3, -1.0, 1e-3]\n", r"sensors\.variance\.rate\[1\]: must be finite and >= 0"),
        ("duraton_s = 3\n", r"duraton_s: unknown key"),
        ("[plant\n", r"not valid TOML"),
    ],
)
def test_file_errors_name_the_nested_field(text: str, message: str, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_sim_config(bad)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_sim_config(tmp_path / "missing.toml")


def test_toml_round_trip(tmp_path: Path) -> None:
    cfg = SimConfig(
        plant=PlantConfig(gravity_m_s2=9.80665, rk4_substeps=4),
        vehicle=dataclasses.replace(preset("acsl-x8"), drag_n_per_m_s=(0.1, 0.2, 0.3),
                                    control={"fntsmc_k1": [9.0, 9.0, 3.0]}),
        sensors=SensorConfig(rotor_speed_var_rad2_s2=4.0),
        control=ControlConfig(fntsmc_k1=(9.0, 8.0, 1.0), compensate_torque=False),
        duration_s=12.5,
        seed=7,
    )
    path = tmp_path / "sim.toml"
    dump_toml(cfg, path)
    back = load_sim_config(path)
    assert back == cfg  # the whole vehicle, written as a [vehicle] table, reads back
    assert "[vehicle]" in path.read_text() and "[[vehicle.rotor]]" in path.read_text()
    dump_toml(SimConfig(), path)
    assert load_sim_config(path) == SimConfig()


def test_a_partial_file_keeps_the_other_defaults(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text("seed = 3\nvehicle = 'jmavsim-quad'\n[plant]\nrk4_substeps = 5\n")
    cfg = load_sim_config(path)
    assert cfg.seed == 3 and cfg.plant.rk4_substeps == 5 and cfg.vehicle == preset("jmavsim-quad")
    assert dataclasses.replace(cfg, seed=0, plant=PlantConfig(), vehicle=preset("transport")) == SimConfig()


def test_a_vehicle_file_is_found_beside_the_run_file(tmp_path: Path) -> None:
    from test_vehicles import HEXA_TOML, hexa_rotor_tables

    (tmp_path / "vehicles").mkdir()
    (tmp_path / "vehicles" / "hexa.toml").write_text(HEXA_TOML + hexa_rotor_tables())
    path = tmp_path / "runs" / "sim.toml"
    path.parent.mkdir()
    path.write_text("vehicle = '../vehicles/hexa.toml'\n")
    assert load_sim_config(path).vehicle.name == "test-hexa"
    (tmp_path / "vehicles" / "hexa.toml").write_text(HEXA_TOML + hexa_rotor_tables(t_max=1.0))
    with pytest.raises(ConfigError, match=re.escape(f"{path}: vehicle: ") + r".*hexa\.toml: rotor\[0\]\."
                       r"thrust_max_n: the vehicle cannot hover"):
        load_sim_config(path)
