"""Configuration: SPEC §2-§3 defaults, validation errors that name the field, TOML round trip."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from qukf.configio import ConfigError, dump_toml
from qukf.control import ControlConfig
from qukf.sim.config import PlantConfig, SensorConfig, SimConfig, load_sim_config


def test_plant_defaults_are_the_spec_values() -> None:
    p = PlantConfig()
    assert p.mass_kg == 3.49
    np.testing.assert_array_equal(p.inertia, np.diag([3.227, 0.061, 3.277]))
    assert p.gravity_m_s2 == 9.81
    assert p.beam_length_m == 2.0
    assert p.sample_time_s == 0.01
    assert p.rk4_substeps == 10
    assert p.u_max_n == 35.0
    assert p.rotor_limit_n == 35.0 / 4
    assert p.l1 == (0.0, 1.0, 0.0)
    assert p.l2 == (0.0, -1.0, 0.0)
    assert p.rotor_arm_m == 0.2
    assert p.thrust_constant_n_s2 == 1.0e-5
    assert p.drag_constant_n_m_s2 == 1.6e-7
    assert p.allocation_weights == (1.0,) * 8


def test_sensor_and_control_defaults() -> None:
    s = SensorConfig()
    assert (s.position_var_m2, s.attitude_var_rad2, s.rate_var_rad2_s2) == (1e-4, 1e-4, 1e-3)
    assert s.rotor_speed_var_rad2_s2 == 0.0
    c = ControlConfig()
    assert c.admittance_mass_kg == 1.0
    assert c.admittance_damping_n_s_m == 1.59
    assert c.admittance_stiffness_n_m == 0.0
    assert c.yaw_inertia_kg_m2 == 1.0
    assert c.yaw_damping_n_m_s == 1.59
    assert 1.0 < c.fntsmc_gamma1 < 2.0 and 0.0 < c.fntsmc_rho < 1.0
    assert c.compensate_force and c.compensate_torque
    sim = SimConfig()
    assert sim.duration_s == 65.0 and sim.r0_m == (0.0, 0.0, 1.0)
    assert sim.n_steps == 6500


def test_beam_length_moves_the_default_uav_positions() -> None:
    p = PlantConfig(beam_length_m=3.0)
    assert p.l1 == (0.0, 1.5, 0.0) and p.l2 == (0.0, -1.5, 0.0)
    q = PlantConfig(l1_m=(0.1, 0.9, 0.0))
    assert q.l1 == (0.1, 0.9, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mass_kg": -1.0}, "mass_kg"),
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"inertia_kg_m2": ((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))}, "inertia_kg_m2"),
        ({"inertia_kg_m2": ((1.0, 0.0, 0.0), (0.0, -0.1, 0.0), (0.0, 0.0, 1.0))}, "inertia_kg_m2"),
        ({"inertia_kg_m2": ((1.0, 2.0, 0.0), (2.0, 1.0, 0.0), (0.0, 0.0, 1.0))}, "inertia_kg_m2"),
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"sample_time_s": -0.01}, "sample_time_s"),
        ({"rk4_substeps": 0}, "rk4_substeps"),
        ({"u_max_n": 17.0}, "u_max_n"),
        ({"allocation_weights": (1.0,) * 7}, "allocation_weights"),
        ({"allocation_weights": (1.0,) * 7 + (0.0,)}, "allocation_weights[7]"),
        ({"rotor_arm_m": 0.0}, "rotor_arm_m"),
    ],
)
def test_invalid_plant_values_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(field) + ":"):
        PlantConfig(**kwargs)  # type: ignore[arg-type]


def test_rotor_limit_below_the_hover_thrust_of_one_rotor() -> None:
    # With UAV 1 nearer the centre of mass than UAV 2, the minimum-norm allocation loads some
    # rotors more than m g / 8: the total thrust would suffice, but one rotor cannot hover.
    l1, l2 = (0.0, 0.9, 0.0), (0.0, -1.1, 0.0)
    ok = PlantConfig(l1_m=l1, l2_m=l2)
    need = float(np.max(ok.hover_rotor_thrusts_n()))
    assert need > ok.mass_kg * ok.gravity_m_s2 / 8
    u_max = 4 * need * 0.99
    assert 8 * u_max / 4 > ok.mass_kg * ok.gravity_m_s2
    with pytest.raises(ConfigError, match=r"^u_max_n: rotor limit below hover thrust"):
        PlantConfig(l1_m=l1, l2_m=l2, u_max_n=u_max)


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
    with pytest.raises(ConfigError, match=r"^position_var_m2:"):
        SensorConfig(position_var_m2=-1e-4)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[plant]\nmass_kg = -2.0\n", r"plant\.mass_kg: must be finite and > 0"),
        ("[plant]\nmas_kg = 2.0\n", r"plant\.mas_kg: unknown key"),
        ("[control]\nfntsmc_rho = 1.5\n", r"control\.fntsmc_rho: must be in \(0, 1\)"),
        ("[sensors]\nrate_var_rad2_s2 = -1.0\n", r"sensors\.rate_var_rad2_s2: must be finite and >= 0"),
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
        plant=PlantConfig(mass_kg=3.6, l1_m=(0.0, 0.9, 0.0), allocation_weights=(1, 2, 1, 1, 1, 1, 3, 1)),
        sensors=SensorConfig(rotor_speed_var_rad2_s2=4.0),
        control=ControlConfig(fntsmc_k1=(9.0, 8.0, 1.0), compensate_torque=False),
        duration_s=12.5,
        seed=7,
    )
    path = tmp_path / "sim.toml"
    dump_toml(cfg, path)
    back = load_sim_config(path)
    assert back == cfg
    dump_toml(SimConfig(), path)
    assert load_sim_config(path) == SimConfig()


def test_a_partial_file_keeps_the_other_defaults(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text("seed = 3\n[plant]\nmass_kg = 3.0\n")
    cfg = load_sim_config(path)
    assert cfg.seed == 3 and cfg.plant.mass_kg == 3.0
    assert dataclasses.replace(cfg, seed=0, plant=PlantConfig()) == SimConfig()
