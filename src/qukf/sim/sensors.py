"""Sensors (SPEC §5): noisy pose and rate at every sample, and the estimator's input rebuilt
from the measured rotor speeds.

Measurement ``y`` (10,) = ``[q_meas (4), r_meas (3, m, world), omega_meas (3, rad/s, body)]``
with ``q_meas = exp(n) ⊗ q`` (a left, world-frame perturbation, ``n ~ N(0, var I_3)`` rad).
The estimator input ``u = [F_b (3, N), M_b (3, N m)]`` (6,, body) comes from the rotor speeds
``varpi = sqrt(f / k_t)`` plus noise, mapped to thrusts ``k_t varpi^2`` and through the
vehicle's effectiveness (for the transport (16) and (21)): what the rotors really produced, not
the controller's unsaturated command.

All noise comes from one seeded :class:`numpy.random.Generator` passed in. :func:`draw_noise`
draws the whole run's noise at once (so the draws do not depend on anything the estimators
do); each row holds one sample's standard-normal draws already scaled by their deviations.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from qukf._jit import jit
from qukf.quaternion._kernels import boxplus_into
from qukf.sim.allocation import rotor_speeds_into, wrench_from_rotors_into

if TYPE_CHECKING:
    from qukf.sim.config import SensorConfig

# Columns of a noise row.
N_ATT = 0  # 3: attitude rotation vector (rad)
N_POS = 3  # 3: position (m)
N_RATE = 6  # 3: body rate (rad/s)
N_ROTOR_SPEED = 9  # n_rotors: rotor speeds (rad/s)
N_MEAS = 10


def noise_std(sensors: SensorConfig, n_rotors: int) -> np.ndarray:
    """Standard deviation (N_ROTOR_SPEED + n_rotors,) of each column of a noise row."""
    std = np.empty(N_ROTOR_SPEED + n_rotors)
    std[N_ATT : N_ATT + 3] = math.sqrt(sensors.attitude_var_rad2)
    std[N_POS : N_POS + 3] = math.sqrt(sensors.position_var_m2)
    std[N_RATE : N_RATE + 3] = math.sqrt(sensors.rate_var_rad2_s2)
    std[N_ROTOR_SPEED:] = math.sqrt(sensors.rotor_speed_var_rad2_s2)
    return std


def draw_noise(rng: np.random.Generator, n_steps: int, sensors: SensorConfig, n_rotors: int) -> np.ndarray:
    """All sensor noise of a run, (n_steps, N_ROTOR_SPEED + n_rotors), from ``rng`` (the only
    random source)."""
    std = noise_std(sensors, n_rotors)
    return rng.standard_normal((n_steps, std.shape[0])) * std


@jit
def measure_into(x: np.ndarray, noise: np.ndarray, y_out: np.ndarray) -> None:
    """``y_out`` (10,) from the true state ``x`` (13,) and one noise row."""
    boxplus_into(x[0:4], noise[N_ATT : N_ATT + 3], y_out[0:4])  # exp(n) ⊗ q
    for i in range(3):
        y_out[4 + i] = x[4 + i] + noise[N_POS + i]
        y_out[7 + i] = x[10 + i] + noise[N_RATE + i]


@jit
def measured_input_into(f_rotor: np.ndarray, noise: np.ndarray, k_t: float, mix: np.ndarray,
                        config: np.ndarray, u_out: np.ndarray) -> None:
    """The estimator input ``u_out = [F_b, M_b]`` (6,) from the measured rotor speeds.

    ``f_rotor`` (n,) are the true (clipped) rotor thrusts (N); each speed
    ``sqrt(f / k_t)`` gets its noise, then ``f_meas = k_t varpi_meas^2``, mapped through the
    vehicle's ``mix`` and ``config`` (:class:`qukf.sim.allocation.AllocationArrays`).
    """
    n = f_rotor.shape[0]
    f_meas = np.empty(n)
    rotor_speeds_into(f_rotor, k_t, f_meas)
    for j in range(n):
        speed = f_meas[j] + noise[N_ROTOR_SPEED + j]
        f_meas[j] = k_t * speed * speed
    wrench_from_rotors_into(f_meas, mix, config, u_out)
