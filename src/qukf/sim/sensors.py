"""Sensors in the simulation: every sensor of the simulated set measures the
truth at every sample with its noise (the IMU's at its own rate, :func:`draw_imu`), and the
estimators' input is rebuilt from the measured rotor speeds.

A sensor is one unit of :mod:`qukf.sensors` (its simulated measurement lives beside its model);
a simulated sensor set is a :class:`~qukf.sensors.SensorSet` whose measurement of the physical
truth (:data:`qukf.layout.PHYSICAL`: ``[q_wb, r_w, v_w, omega_b, F_h, M_h]``) the kernel
:func:`measure_into` takes through :func:`qukf.dispatch.simulate`. The estimator input
``u = [F_b (3, N), M_b (3, N m)]`` (6,, body) comes from the rotor speeds
``varpi = sqrt(f / k_t)`` plus noise, mapped to thrusts ``k_t varpi^2`` and through the
vehicle's effectiveness (for the transport eqs. (16) and (21)): what the rotors really produced, not
the controller's unsaturated command.

All noise comes from one seeded :class:`numpy.random.Generator` passed in. :func:`draw_noise`
draws the whole run's noise at once (so the draws do not depend on anything the estimators
do); each row holds one sample's standard-normal draws already scaled by their deviations:
first the sensors' sampled every ``T`` (in the set's order), then one per rotor speed. A set
with an IMU draws the IMU's biases and noise after that, from the same generator
(:func:`draw_imu`): the draws of the other sensors are those of the set without the IMU.

Faults (``sensors.faults``, :class:`~qukf.sim.config.SensorFaultConfig`) are drawn last, from
the same generator (:func:`draw_faults`), so a run without them draws exactly what it drew
before they existed, and they go into the noise rows (:func:`with_faults`): a dropped sample's
noise is NaN (its measurement is NaN, which an estimator leaves out), an outlier's is its
noise plus a spike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit
from qukf.dispatch import simulate
from qukf.layout import PHYSICAL
from qukf.sensors import SensorSet, imu_units_of, pose_units_of
from qukf.sensors.imu import IMU_TRUTH
from qukf.sim.allocation import rotor_speeds_into, wrench_from_rotors_into

if TYPE_CHECKING:
    from qukf.sim.config import SensorConfig


def measured_set(set_name: str) -> SensorSet:
    """The sensors of the named set (:data:`qukf.sensors.SENSOR_SETS`) sampled every ``T`` (the
    set without its IMU units), measuring the physical truth: a run's ``y_meas`` is this set's
    measurement, each sensor's columns its ``y_slices[name]``."""
    return SensorSet(pose_units_of(set_name), PHYSICAL)


def simulated_set(sensors: SensorConfig) -> SensorSet:
    """The simulated sensors of ``sensors`` sampled every ``T``: :func:`measured_set` of its set."""
    return measured_set(sensors.set)


def simulated_imu_set(sensors: SensorConfig) -> SensorSet | None:
    """The simulated IMU of ``sensors`` (its units measure :data:`qukf.sensors.imu.IMU_TRUTH`),
    or None for a set without one."""
    units = imu_units_of(sensors.set)
    return SensorSet(units, IMU_TRUTH, truth=IMU_TRUTH) if units else None


@dataclass(frozen=True)
class ImuDraws:
    """The random part of a run's IMU samples ``l = 0..M-1`` (at ``(l + 1) dt``).

    bias : (M, 6) the true biases ``[b_a (m/s^2), b_g (rad/s)]`` (body) at each sample;
    noise : (M, noise_dim) each sample's white noise, scaled, in the IMU set's order.
    """

    bias: np.ndarray
    noise: np.ndarray


def draw_imu(rng: np.random.Generator, n_samples: int, sensors: SensorConfig, dt: float) -> ImuDraws:
    """The IMU's biases and white noise for ``n_samples`` samples, one every ``dt`` s.

    The bias of each axis starts at ``b_0 ~ N(0, bias0^2)`` and takes a step
    ``N(0, bias_rw^2 dt)`` before each sample (:class:`~qukf.sim.config.ImuConfig`); the noise
    is ``N(0, variance)`` per sample (each unit's variance, ``sensors.variance`` overriding
    it). Drawn from ``rng`` in this order: ``b_0`` (accelerometer 3, gyro 3), the walk's
    steps (M, 6), the noise (M, noise_dim).
    """
    imu = sensors.imu
    s = simulated_imu_set(sensors)
    if s is None:
        raise ValueError(f"the sensor set {sensors.set!r} has no IMU")
    b0 = rng.standard_normal(6) * np.repeat([imu.accel_bias0_m_s2, imu.gyro_bias0_rad_s], 3)
    steps = rng.standard_normal((n_samples, 6)) * (np.repeat([imu.accel_bias_rw_m_s3, imu.gyro_bias_rw_rad_s2], 3)
                                                   * math.sqrt(dt))
    noise = rng.standard_normal((n_samples, s.noise_dim)) * s.simulation_std(sensors.variance)
    return ImuDraws(bias=b0 + np.cumsum(steps, axis=0), noise=noise)


class SensorFaults(NamedTuple):
    """Where a run's sensors sampled every ``T`` fail (rows: the samples, time along axis 0).

    dropped : (N, G) bool, sensor ``g`` (the set's order) measures nothing at sample ``k``;
    spike : (N, noise_dim) the outliers' spikes added to the noise (zero elsewhere), in the
        columns of the noise row.
    """

    dropped: np.ndarray
    spike: np.ndarray


def draw_faults(rng: np.random.Generator, n_steps: int, sensors: SensorConfig, sample_time_s: float) -> SensorFaults:
    """The dropouts and outliers of ``n_steps`` samples, one every ``sample_time_s``, as
    ``sensors.faults`` says (none without it); sample 0 is never faulted.

    Per sensor ``g`` and sample ``k >= 1``: a dropout starts with probability ``rate T`` and
    lasts ``max(1, ceil(L / T))`` samples, ``L`` exponential with mean ``dropout_mean_s``
    (dropouts that overlap merge); an outlier with probability ``outlier_probability`` adds
    ``outlier_sigma`` standard deviations (per component) along a direction uniform on the
    sphere. Drawn from ``rng`` in this order whatever the numbers: the dropouts' starts (N, G),
    their lengths (N, G), the outliers (N, G), their directions (N, noise_dim).
    """
    s = simulated_set(sensors)
    G = len(s.units)
    faults = sensors.faults
    dropped = np.zeros((n_steps, G), dtype=np.bool_)
    spike = np.zeros((n_steps, s.noise_dim))
    if faults is None:
        return SensorFaults(dropped, spike)
    starts = rng.random((n_steps, G)) < faults.dropout_rate_hz * sample_time_s
    lengths = np.maximum(1, np.ceil(rng.exponential(1.0, (n_steps, G)) * faults.dropout_mean_s / sample_time_s))
    outlier = rng.random((n_steps, G)) < faults.outlier_probability
    direction = rng.standard_normal((n_steps, s.noise_dim))
    starts[0] = outlier[0] = False
    for k, g in zip(*np.nonzero(starts), strict=True):
        dropped[k : k + int(lengths[k, g]), g] = True
    std = s.simulation_std(sensors.variance)
    for g, name in enumerate(s.names):
        cols = s.noise_slices[name]
        d = direction[:, cols]
        unit = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), np.finfo(float).tiny)
        spike[:, cols] = np.where(outlier[:, g : g + 1], faults.outlier_sigma * std[cols] * unit, 0.0)
    return SensorFaults(dropped, spike)


def with_faults(noise: np.ndarray, faults: SensorFaults, sensors: SensorConfig) -> np.ndarray:
    """The noise rows (:func:`draw_noise`) with ``faults`` in them: NaN in a dropped sensor's
    columns, the spikes added; the rotor speeds' columns untouched. A new array."""
    s = simulated_set(sensors)
    out = noise.copy()
    out[:, : s.noise_dim] += faults.spike
    for g, name in enumerate(s.names):
        out[faults.dropped[:, g], s.noise_slices[name]] = np.nan
    return out


def noise_std(sensors: SensorConfig, n_rotors: int) -> np.ndarray:
    """Standard deviation (noise_dim + n_rotors,) of each column of a noise row: the sensors'
    (the square roots of their variances), then each rotor speed's."""
    s = simulated_set(sensors)
    return np.concatenate([s.simulation_std(sensors.variance),
                           np.full(n_rotors, math.sqrt(sensors.rotor_speed_var_rad2_s2))])


def draw_noise(rng: np.random.Generator, n_steps: int, sensors: SensorConfig, n_rotors: int) -> np.ndarray:
    """All sensor noise of a run, (n_steps, noise columns), from ``rng`` (the only random source)."""
    std = noise_std(sensors, n_rotors)
    return rng.standard_normal((n_steps, std.shape[0])) * std


@jit
def measure_into(x_true: np.ndarray, noise: np.ndarray, s_arr: np.ndarray, y_out: np.ndarray) -> None:
    """``y_out`` (ny,): the set ``s_arr`` (a sensor-set record) measuring the physical truth
    ``x_true`` (19,) with one noise row."""
    simulate(x_true, noise, s_arr[0], y_out)


@jit
def measured_input_into(f_rotor: np.ndarray, noise: np.ndarray, offset: int, k_t: float, mix: np.ndarray,
                        config: np.ndarray, u_out: np.ndarray) -> None:
    """The estimator input ``u_out = [F_b, M_b]`` (6,) from the measured rotor speeds.

    ``f_rotor`` (n,) are the true (clipped) rotor thrusts (N); each speed ``sqrt(f / k_t)`` gets
    its noise ``noise[offset + j]``, then ``f_meas = k_t varpi_meas^2``, mapped through the
    vehicle's ``mix`` and ``config`` (:class:`qukf.sim.allocation.AllocationArrays`).
    """
    n = f_rotor.shape[0]
    f_meas = np.empty(n)
    rotor_speeds_into(f_rotor, k_t, f_meas)
    for j in range(n):
        speed = f_meas[j] + noise[offset + j]
        f_meas[j] = k_t * speed * speed
    wrench_from_rotors_into(f_meas, mix, config, u_out)
