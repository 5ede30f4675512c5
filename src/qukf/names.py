"""The names a command line offers: the estimators, the replay's sensors, its tuning modes.

They are defined here, in a module that imports nothing, and re-exported where they belong
(:mod:`qukf.estimators`, :mod:`qukf.replay.fused`, :mod:`qukf.replay.stream`,
:mod:`qukf.replay.tuning`), so that a command builds its options, and ``qukf replay`` forks its
figures' helper, before numba and the numerics are imported (about a third of a second).
"""

from __future__ import annotations

__all__ = ["DEFAULT_ESTIMATORS", "ESTIMATOR_NAMES", "FROM_LOG", "IMU_SENSORS", "POSE_SENSORS", "REPLAY_SENSORS",
           "TUNE_MODES"]

# The four named estimators of the paper's study: (QUKF | EKF) x (paper | coupled model).
ESTIMATOR_NAMES: tuple[str, ...] = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")
# What ``qukf replay`` runs when ``--estimators`` is not given.
DEFAULT_ESTIMATORS: tuple[str, ...] = ("qukf-coupled",)
# ``--vehicle from-log``: the vehicle from a ULog's own rotor parameters.
FROM_LOG = "from-log"
# The pose sensors (the paper's set): what a live stream fuses, and a replay by default with the IMU.
POSE_SENSORS: tuple[str, ...] = ("attitude", "position", "rate")
# The IMU's sensors, fused at their own rate with their biases.
IMU_SENSORS: tuple[str, ...] = ("accelerometer", "gyro")
# Every sensor a replay can fuse, in the order its events name them.
REPLAY_SENSORS: tuple[str, ...] = POSE_SENSORS + IMU_SENSORS
# ``qukf replay --tune``: off, auto (a scale on each sensor's R), full (the wrench's random walk too).
TUNE_MODES: tuple[str, ...] = ("off", "auto", "full")
