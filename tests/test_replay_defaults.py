"""The replay's tuning for real flights (qukf.replay.defaults): the wrench's noise from the
vehicle by its documented rule, each sensor's noise read off the log's own samples (against
simulated logs whose noise is known, through the motion and outliers), the floors, what a
configuration file keeps, and ``--defaults simulation``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import simulate_to_csv
from qukf import quaternion as qt
from qukf.cli import main
from qukf.logs import read_log
from qukf.models.params import EstimatorConfig, ModelNoise, SensorNoise
from qukf.replay.defaults import (
    FORCE_WALK,
    NOISE_FLOORS,
    attitude_steps,
    flight_config,
    sensor_noise_sigma,
    vehicle_wrench_noise,
    white_noise_sigma,
)
from qukf.sensors import UNITS
from qukf.vehicles import preset

G = 9.80665
# The robust noise estimate from 2000 samples: the MAD's relative standard error is about
# 1.65 / sqrt(N), 4 % here; three of them.
NOISE_RTOL = 0.12
# From a simulated log's 1000 samples per sensor: the fit's tolerance.
LOG_NOISE_RTOL = 0.2
EXACT = 1e-12
SENSORS = ("attitude", "position", "rate")


def test_the_white_noise_is_read_through_the_motion_and_outliers(rng: np.random.Generator) -> None:
    t = np.arange(0.0, 20.0, 0.01)
    motion = np.stack([1.5 * np.sin(0.8 * t), 0.9 * np.sin(1.1 * t), 1.0 + 0.5 * np.sin(1.3 * t)], axis=1)
    sigma = np.array([0.01, 0.003, 0.02])
    noisy = motion + rng.normal(0.0, 1.0, motion.shape) * sigma
    np.testing.assert_allclose(white_noise_sigma(noisy), sigma, rtol=NOISE_RTOL)
    # the motion alone leaks in only as its own second difference, |a| h^2 (m)
    leak = np.max(np.abs(motion[2:] - 2 * motion[1:-1] + motion[:-2]), axis=0)
    assert np.all(white_noise_sigma(motion) <= leak)
    # a few outliers (lost tracking) barely move it
    noisy[::200] += 5.0
    np.testing.assert_allclose(white_noise_sigma(noisy), sigma, rtol=2 * NOISE_RTOL)


# What white_noise_sigma may hold beyond its input, in columns of it: the one second-difference
# column it reuses for each column in turn, and the partition's bookkeeping.
NOISE_PEAK_COLUMNS = 1.3


def test_the_noise_of_a_long_log_takes_one_column_of_memory(rng: np.random.Generator) -> None:
    import tracemalloc

    x = rng.normal(0.0, 1.0, (200_000, 3)) * [0.01, 0.003, 0.02]
    x[:, 1] += np.linspace(0.0, 5.0, x.shape[0]) ** 2  # a motion, whose second difference is small
    before = x.copy()
    tracemalloc.start()
    try:
        got = white_noise_sigma(x)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(x, before)  # the log's samples are left as they were
    assert peak <= NOISE_PEAK_COLUMNS * x[:, 0].nbytes, peak / x[:, 0].nbytes
    # the numbers of the rule written out plainly, bit for bit
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    np.testing.assert_array_equal(got, 1.4826 * mad / np.sqrt(6.0))


def test_the_attitude_steps_are_the_rotation_vectors_between_samples(rng: np.random.Generator) -> None:
    q0 = qt.normalize(rng.normal(size=(50, 4)))
    steps = rng.normal(0.0, 1e-3, (50, 3))
    q1 = qt.multiply(q0, qt.from_rotvec(steps))
    q = np.empty((100, 4))
    q[0::2], q[1::2] = q0, -q1  # the sign of a quaternion is no rotation
    got = attitude_steps(q)[0::2]
    np.testing.assert_allclose(got, steps, rtol=0.0, atol=1e-8)  # second order in the step


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10 s simulated run (seed 11) as a CSV: its sensors' noise is their declared variance."""
    return simulate_to_csv(tmp_path_factory.mktemp("defaults"), "duration_s = 10.0\nseed = 11\n")


def test_each_sensors_noise_is_read_off_a_simulated_log(simulated: Path) -> None:
    log = read_log(simulated)
    for s in SENSORS:
        sigma = sensor_noise_sigma(log, s)
        assert sigma is not None
        np.testing.assert_allclose(sigma**2, UNITS[s].variance, rtol=LOG_NOISE_RTOL, err_msg=s)
    assert sensor_noise_sigma(log, "accelerometer") is None  # no such stream


def test_the_vehicle_rule_scales_with_weight_and_inertia() -> None:
    x8 = preset("acsl-x8")
    rule = vehicle_wrench_noise(x8, G)
    w = x8.mass_kg * G
    gyration = math.sqrt(float(np.mean(np.diag(np.asarray(x8.inertia_kg_m2)))) / x8.mass_kg)
    assert rule["q"]["F_h"] == pytest.approx(((FORCE_WALK * w) ** 2,) * 3, rel=EXACT)
    assert rule["q"]["M_h"] == pytest.approx(((FORCE_WALK * w * gyration) ** 2,) * 3, rel=EXACT)
    assert rule["sigma0"]["F_h"] == pytest.approx((w,) * 3, rel=EXACT)
    assert rule["sigma0"]["M_h"] == pytest.approx((w * gyration,) * 3, rel=EXACT)
    # a vehicle of twice the mass, the same shape (inertia twice too): the force's values scale
    # with the weight, its radius of gyration is the same
    heavy = dataclasses.replace(x8, mass_kg=2 * x8.mass_kg,
                                inertia_kg_m2=tuple(tuple(2 * v for v in row) for row in x8.inertia_kg_m2))
    big = vehicle_wrench_noise(heavy, G)
    assert big["q"]["F_h"][0] == pytest.approx(4 * rule["q"]["F_h"][0], rel=EXACT)
    assert big["sigma0"]["M_h"][0] == pytest.approx(2 * rule["sigma0"]["M_h"][0], rel=EXACT)


def test_the_configuration_keeps_what_it_gives_and_the_rest_follows_the_rule(simulated: Path) -> None:
    log = read_log(simulated)
    vehicle = preset("transport")
    given = EstimatorConfig(coupled=ModelNoise(q={"F_h": (2.0, 2.0, 2.0)}),
                            sensors={"rate": SensorNoise((1e-2, 1e-2, 1e-2), 0.99)})
    cfg, sources = flight_config(given, vehicle, G, log, SENSORS)
    rule = vehicle_wrench_noise(vehicle, G)
    assert cfg.coupled.q["F_h"] == (2.0, 2.0, 2.0) and "F_h.q" not in sources
    assert cfg.coupled.q["M_h"] == rule["q"]["M_h"] and sources["M_h.q"] == "vehicle"
    assert cfg.coupled.sigma0["F_h"] == rule["sigma0"]["F_h"] and sources["F_h.sigma0"] == "vehicle"
    assert cfg.sensors["rate"] == given.sensors["rate"] and "sensors.rate.variance" not in sources
    assert sources["sensors.position.variance"] == "log"
    assert cfg.sensors["position"].variance == pytest.approx(UNITS["position"].variance, rel=LOG_NOISE_RTOL)
    assert flight_config(given, vehicle, G, log, SENSORS, "simulation") == (given, {})
    # the vehicle's values alone: the sensors keep the configuration's or their declared ones
    cfg_v, sources_v = flight_config(given, vehicle, G, log, SENSORS, "vehicle")
    assert cfg_v.coupled == cfg.coupled and cfg_v.sensors == given.sensors
    assert sources_v == {k: v for k, v in sources.items() if not k.startswith("sensors.")}
    # without a log (a live stream) the sensors keep their declared variances
    cfg_live, sources_live = flight_config(EstimatorConfig(), vehicle, G, None, SENSORS)
    assert cfg_live.sensors == {} and not any(k.startswith("sensors.") for k in sources_live)


def test_a_log_smoother_than_its_floor_gets_the_floor(simulated: Path) -> None:
    log = read_log(simulated)
    pos = log["position"]
    smooth = dataclasses.replace(log, streams={**log.streams, "position": dataclasses.replace(
        pos, values=np.round(pos.values, 1) * 0.0 + np.linspace(0.0, 1.0, pos.t.size)[:, None])})
    cfg, _ = flight_config(EstimatorConfig(), preset("transport"), G, smooth, ("position",))
    assert cfg.sensors["position"].variance == (NOISE_FLOORS["position"] ** 2,) * 3


def test_defaults_simulation_replays_with_the_declared_values(simulated: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    for mode, sources in (("flight", {"vehicle", "log"}), ("simulation", {"default"})):
        out = tmp_path / mode
        assert main(["replay", str(simulated), "--defaults", mode, "--no-progress", "--no-figures",
                     "--out", str(out)]) == 0
        text = capsys.readouterr().out
        tuning = json.loads((out / "replay.json").read_text())["estimators"]["qukf-coupled"]["tuning"]
        assert {v["source"] for k, v in tuning.items() if k != "fit"} == sources, mode
        assert "  tuning: F_h walk" in text
    assert main(["replay", str(simulated), "--defaults", "lab", "--out", str(tmp_path / "x")]) == 2
    assert "--defaults" in capsys.readouterr().err
