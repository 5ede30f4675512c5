"""Sensors in the simulation (SPEC §5): every sensor of the simulated set measures the truth at
every sample with its noise, and the estimators' input is rebuilt from the measured rotor speeds.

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
first the sensors' (in the set's order), then one per rotor speed.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from qukf._jit import jit
from qukf.dispatch import simulate
from qukf.layout import PHYSICAL
from qukf.sensors import SensorSet, units_of
from qukf.sim.allocation import rotor_speeds_into, wrench_from_rotors_into

if TYPE_CHECKING:
    from qukf.sim.config import SensorConfig


def simulated_set(sensors: SensorConfig) -> SensorSet:
    """The simulated sensor set of ``sensors`` (its units measure the physical truth)."""
    return SensorSet(units_of(sensors.set), PHYSICAL)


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
