"""What the two IMU units (:mod:`qukf.sensors.accelerometer`, :mod:`qukf.sensors.gyro`) share:
the default noise of the simulated IMU, the bias blocks they add to an estimation model, and
the truth they measure.

The simulated IMU is at the centre of mass, its axes the body's. Each
sample of each axis is

    reading = truth + b + n,      n ~ N(0, sigma_white^2)          (white, per sample)
    b(t)    = b_0 + random walk,  b_0 ~ N(0, sigma_0^2),  Var(b(t + dt) - b(t)) = sigma_rw^2 dt

with the defaults below (for ``sigma_0``, the turn-on bias of a calibrated MEMS IMU). The bias
blocks an estimator carries with the IMU are declared once here, as
random walks with the simulated IMU's statistics: ``sigma0`` = ``sigma_0`` (the filter starts
knowing nothing about the drawn constant) and process-noise density ``q = sigma_rw^2``.

The truth of an IMU sample (:data:`IMU_TRUTH`) is the physical state
(:data:`qukf.layout.PHYSICAL`) with the true specific force, the accelerometer's bias and the
gyro's bias after it: what the simulator hands the units' ``simulate`` functions.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit_inline
from qukf.layout import PHYSICAL, Block, StateLayout, vector

# The accelerometer: white noise per sample (m/s^2), bias random walk (m/s^2/sqrt(s) = m/s^3 per
# sqrt(Hz)), and the standard deviation of the constant turn-on bias drawn per run (m/s^2,
# about 5 mg: a calibrated MEMS accelerometer).
ACCEL_NOISE_M_S2 = 0.35
ACCEL_BIAS_RW_M_S3 = 0.003
ACCEL_BIAS0_M_S2 = 0.05
# The gyro: white noise per sample (rad/s), bias random walk (rad/s/sqrt(s) = rad/s^2 per
# sqrt(Hz)), and the turn-on bias (rad/s, about 0.3 deg/s: a calibrated MEMS gyro).
GYRO_NOISE_RAD_S = 0.015
GYRO_BIAS_RW_RAD_S2 = 0.001
GYRO_BIAS0_RAD_S = 0.005
# The default IMU rate (Hz): the plant's RK4 substep rate (T / 10 at T = 10 ms).
IMU_RATE_HZ = 1000.0

# The bias blocks of an estimation model that fuses the IMU (random walks, after the model's
# own blocks): sigma0 the turn-on bias, q the bias random walk's density.
ACCEL_BIAS = vector("accel_bias_b", "m/s^2", "body", sigma0=ACCEL_BIAS0_M_S2, q=ACCEL_BIAS_RW_M_S3**2,
                    description="accelerometer bias, a random walk")
GYRO_BIAS = vector("gyro_bias_b", "rad/s", "body", sigma0=GYRO_BIAS0_RAD_S, q=GYRO_BIAS_RW_RAD_S2**2,
                   description="gyro bias, a random walk")

# The truth of an IMU sample: the physical state, then the specific force and the two biases.
SPECIFIC_FORCE = Block("f_b", "vector", 3, "m/s^2", "body",
                       description="specific force (F_b + R^T (F_h + F_drag)) / m, what an ideal accelerometer reads")
IMU_TRUTH = StateLayout("imu truth", (*PHYSICAL.blocks, SPECIFIC_FORCE,
                                      Block(ACCEL_BIAS.name, "vector", 3, "m/s^2", "body", description="true bias"),
                                      Block(GYRO_BIAS.name, "vector", 3, "rad/s", "body", description="true bias")))


@jit_inline
def reading_into(x_true: np.ndarray, signal: int, bias: int, noise: np.ndarray, k: int, out: np.ndarray,
                 o: int) -> None:
    """An IMU unit's simulated reading: ``out[o : o + 3] = truth + b + n``, the truth at
    ``x_true[signal : signal + 3]``, its bias at ``x_true[bias : bias + 3]`` (a row of
    :data:`IMU_TRUTH`) and the white noise ``noise[k : k + 3]``."""
    for j in range(3):
        out[o + j] = x_true[signal + j] + x_true[bias + j] + noise[k + j]
