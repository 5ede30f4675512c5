"""The estimators' tuning for a flight log, where no configuration file gives it: a rule from
the vehicle for the wrench, and each sensor's noise from the log itself.

qukf's declared defaults belong to its simulated scenario (a 3.5 kg transport system, pushed by
slow ramps, with simulated sensors). On another vehicle they are the wrong size: a 32 g
quadrotor would get a force band wider than its weight, and a log's real sensors are not the
simulated ones. So a replay (``--defaults flight``, the default) takes, for every value the
configuration leaves out:

**The wrench, from the vehicle** (the coupled model's ``F_h`` and ``M_h``). With the weight
``W = m g`` (N) and the radius of gyration ``l = sqrt(mean(diag J) / m)`` (m), the length at
which the vehicle's mass would give its inertia:

* the force's random walk ``q_F = (FORCE_WALK W)^2`` per axis (N^2/s): its spread grows by a
  tenth of the weight in a second, as a take-off or a landing changes the ground's reaction by
  the whole weight within about a second;
* the torque's ``q_M = q_F l^2`` ((N m)^2/s): the same push at the radius of gyration;
* the initial spread ``sigma0_F = W`` per axis (N): a log may start on the ground, which carries
  the weight, while the estimate starts at zero; ``sigma0_M = W l`` (N m).

**Each fused sensor's variance, from the log**: the white-noise standard deviation of its own
samples, from the median absolute deviation of their second differences (robust to the motion,
whose second difference over one sample interval is small, and to outliers):
``sigma = 1.4826 MAD(x_{k+1} - 2 x_k + x_{k-1}) / sqrt(6)`` per component (the second difference
of white noise has 6 times its variance). For the attitude, the second differences are those of
the rotation vectors from each sample to the next (body frame). The estimate is floored
(:data:`NOISE_FLOORS`): a logged signal is often a flight stack's filtered one, smoother than
the body's true motion is known, and a variance below the floor would make the filter trust it
beyond what the model can predict.

The paper model's observer states keep their declared values (their scale is the observer
gain's, not the vehicle's). ``--defaults vehicle`` takes the wrench's values only (the sensors
keep their declared variances): what ``qukf stream`` runs with, having no log to read the noise
from. ``--defaults simulation`` keeps every declared value: the simulated scenario's tuning.
Whichever it is, ``replay.json`` ``tuning`` gives every value with its source: ``vehicle``,
``log``, ``config``, ``default`` or ``fitted`` (``--tune auto``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from qukf.logs import FlightLog, LogError
from qukf.models.params import EstimatorConfig, ModelNoise, SensorNoise
from qukf.vehicles import Vehicle

Array = NDArray[np.float64]

DEFAULTS_MODES = ("flight", "vehicle", "simulation")
# The force's random walk: this share of the vehicle's weight per sqrt(second) (1/sqrt(s)).
FORCE_WALK = 0.1
# The median absolute deviation of a Gaussian is 1/1.4826 of its standard deviation; the second
# difference of white noise has 6 times its variance.
MAD_TO_SIGMA = 1.4826
SECOND_DIFFERENCE_VARIANCE = 6.0
# Fewer samples than this: the sensor keeps its declared variance.
NOISE_MIN_SAMPLES = 20
# The smallest noise (standard deviation, in the sensor's unit) a log's sensor is believed to
# have: a motion-capture or flight-stack attitude within 1 mrad of the body's, a position within
# 1 mm (markers against the centre of mass, the frame's flex), a logged body rate within
# 0.01 rad/s (vibration aliased into a filtered gyro), an accelerometer within 0.01 m/s^2 and a
# gyro within 1 mrad/s (their resolution after the flight stack's averaging).
NOISE_FLOORS = {"attitude": 1e-3, "position": 1e-3, "rate": 1e-2, "accelerometer": 1e-2, "gyro": 1e-3}
# The coupled model's wrench blocks.
FORCE_BLOCK, TORQUE_BLOCK = "F_h", "M_h"


def _sigma_of_second_difference(d2: Array) -> float:
    """The white-noise standard deviation of samples whose second differences are ``d2`` (M,),
    from their median absolute deviation (see the module docstring). ``d2`` is overwritten
    and no copy of it is made (a log's column is long): each median partitions it in place,
    which leaves its values, and so the next median, as they were."""
    d2 -= np.median(d2, overwrite_input=True)
    np.abs(d2, out=d2)
    return float(MAD_TO_SIGMA * np.median(d2, overwrite_input=True) / math.sqrt(SECOND_DIFFERENCE_VARIANCE))


def white_noise_sigma(x: Array) -> Array:
    """(k,): the white-noise standard deviation of each column of the samples ``x`` (M, k),
    taken ``M >= 3`` at about even intervals, from the median absolute deviation of their
    second differences (see the module docstring); a column at a time."""
    if x.shape[0] < 3:
        return np.full(x.shape[1], np.nan)
    out = np.empty(x.shape[1])
    d2 = np.empty(x.shape[0] - 2)  # one array a column long, for every column in turn
    for c in range(x.shape[1]):
        xc = x[:, c]
        np.multiply(xc[1:-1], -2.0, out=d2)
        d2 += xc[2:]
        d2 += xc[:-2]
        out[c] = _sigma_of_second_difference(d2)
    return out


def attitude_steps(q_wb: Array) -> Array:
    """(M-1, 3) rad: the rotation vector from each unit quaternion ``q_wb`` (M, 4) to the next,
    in the body frame (``2 vec(q_k^-1 q_{k+1})``, the sign taken with a non-negative scalar
    part; exact to first order, the steps being small)."""
    w0, x0, y0, z0 = q_wb[:-1].T
    w1, x1, y1, z1 = q_wb[1:].T
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    v = np.stack([w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1,
                  w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1,
                  w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1], axis=1)
    out: Array = 2.0 * v * np.where(w < 0.0, -1.0, 1.0)[:, None]
    return out


def sensor_noise_sigma(log: FlightLog, sensor: str) -> Array | None:
    """(k,) in the sensor's unit: the white-noise standard deviation of the log's stream
    ``sensor`` (module docstring, not floored), or None when it has fewer than
    :data:`NOISE_MIN_SAMPLES` valid samples."""
    if sensor not in log.streams:
        return None
    _, v = log[sensor].valid_samples()
    if v.shape[0] < NOISE_MIN_SAMPLES:
        return None
    if sensor == "attitude":
        # the steps' first differences are the attitudes' second differences
        steps = attitude_steps(v)
        return np.array([_sigma_of_second_difference(np.diff(steps[:, c])) for c in range(3)])
    return white_noise_sigma(v)


def vehicle_wrench_noise(vehicle: Vehicle, gravity_m_s2: float) -> dict[str, dict[str, tuple[float, ...]]]:
    """The coupled model's wrench noise by the module docstring's rule: ``{"q": {"F_h": (3,)
    N^2/s, "M_h": (3,) (N m)^2/s}, "sigma0": {"F_h": (3,) N, "M_h": (3,) N m}}``."""
    weight_n = vehicle.mass_kg * gravity_m_s2
    inertia = np.asarray(vehicle.inertia_kg_m2, dtype=np.float64)
    gyration_m = math.sqrt(float(np.mean(np.diag(inertia))) / vehicle.mass_kg)
    q_f = (FORCE_WALK * weight_n) ** 2
    return {"q": {FORCE_BLOCK: (q_f,) * 3, TORQUE_BLOCK: (q_f * gyration_m**2,) * 3},
            "sigma0": {FORCE_BLOCK: (weight_n,) * 3, TORQUE_BLOCK: (weight_n * gyration_m,) * 3}}


def flight_config(config: EstimatorConfig, vehicle: Vehicle, gravity_m_s2: float, log: FlightLog | None,
                  sensors: Sequence[str], mode: str = "flight") -> tuple[EstimatorConfig, dict[str, str]]:
    """``config`` with every value it leaves out set by the module docstring's rule (``mode``
    ``"flight"``), and the source of each value so set: ``{"F_h.q": "vehicle", ...,
    "sensors.<name>.variance": "log"}`` (``"<block>.q"``, ``"<block>.sigma0"`` and each fused
    sensor's ``"sensors.<name>.variance"``; a value the configuration gives is not listed).
    ``mode`` ``"vehicle"`` (or ``log`` None): the sensors keep their declared variances;
    ``"simulation"``: ``config`` as it is, no sources."""
    if mode not in DEFAULTS_MODES:
        raise LogError(f"--defaults: expected one of {', '.join(DEFAULTS_MODES)}, got {mode!r}")
    if mode == "simulation":
        return config, {}
    sources: dict[str, str] = {}
    wrench = vehicle_wrench_noise(vehicle, gravity_m_s2)
    noise = config.coupled
    given: Mapping[str, Mapping[str, tuple[float, ...]]] = {"q": noise.q, "sigma0": noise.sigma0}
    merged: dict[str, dict[str, tuple[float, ...]]] = {"q": dict(noise.q), "sigma0": dict(noise.sigma0)}
    for kind, values in wrench.items():
        for block, value in values.items():
            if block not in given[kind]:
                merged[kind][block] = value
                sources[f"{block}.{kind}"] = "vehicle"
    table = dict(config.sensors)
    for name in sensors if log is not None and mode == "flight" else ():
        old = table.get(name, SensorNoise())
        if old.variance is not None:
            continue
        assert log is not None
        sigma = sensor_noise_sigma(log, name)
        if sigma is None or not np.all(np.isfinite(sigma)):
            continue
        floor = NOISE_FLOORS.get(name, 0.0)
        table[name] = SensorNoise(tuple(float(max(s, floor)) ** 2 for s in sigma), old.gate_probability)
        sources[f"sensors.{name}.variance"] = "log"
    cfg = dataclasses.replace(config, coupled=ModelNoise(merged["q"], merged["sigma0"]), sensors=table)
    return cfg, sources
