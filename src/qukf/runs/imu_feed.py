"""How an estimator of a run takes the simulator's IMU samples: the units it fuses, their columns
in the simulator's IMU rows, and one sample time of a run with an IMU (:func:`fuse_interval`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.configio import ConfigError
from qukf.estimators import parse_name, units_for
from qukf.sensors import UNITS, imu_units_of, pose_units_of
from qukf.sim.config import SimConfig, imu_substeps

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ImuFeed:
    """How an estimator takes the simulator's IMU samples (:meth:`InitFromFirstMeasurement.take_imu`).

    names : the IMU units it fuses; columns : their columns in the simulator's IMU rows (None:
    all, in order); dt_s : the IMU's sample interval; pose_y, pose_present : a buffer of the
    estimator's whole measurement and the mask of the sensors sampled every ``T`` (None when
    the estimator has no other sensor than those).
    """

    names: tuple[str, ...]
    columns: NDArray[np.int64] | None
    dt_s: float
    pose_y: Array | None
    pose_present: NDArray[np.bool_] | None


def fuse_interval(target: Any, feed: ImuFeed, u: ArrayLike, imu: Array, y: Array) -> None:
    """One sample time of a run with an IMU: the IMU rows ``imu`` (L, 3 per simulated unit)
    under ``u``, then the pose sample ``y``. ``target``: the estimator, or a smoother following
    it (anything with ``run`` and ``update_all`` as :class:`~qukf.estimators.Estimator`'s)."""
    target.run(feed.names, imu if feed.columns is None else imu[:, feed.columns], feed.dt_s, u)
    if feed.pose_y is None:
        target.update_all(y)
    else:
        feed.pose_y[: y.shape[0]] = y
        target.update_all(feed.pose_y, feed.pose_present)


def imu_feed(name: str, config: SimConfig) -> ImuFeed | None:
    """What the estimator ``name`` takes of the IMU of ``config``'s sensor set (None: nothing)."""
    set_name = config.sensors.set
    sim_imu = [u.name for u in imu_units_of(set_name)]
    if not sim_imu:
        return None
    _, model = parse_name(name)
    own = units_for(model, set_name)
    names = tuple(n for n in sim_imu if n in own)
    if not names:
        return None
    cols = None if list(names) == sim_imu else np.concatenate(
        [np.arange(3 * sim_imu.index(n), 3 * sim_imu.index(n) + 3) for n in names])
    plant = config.plant
    dt = imu_substeps(plant, config.sensors.imu) * plant.sample_time_s / plant.rk4_substeps
    # The estimator's set orders its units quaternion ones first, then as named: the pose
    # sensors (attitude, position, rate) lead it, the IMU follows.
    pose = [u.name for u in pose_units_of(set_name)]
    ordered = [n for n in own if UNITS[n].nqy] + [n for n in own if not UNITS[n].nqy]
    if ordered[: len(pose)] != pose:
        raise ConfigError(f"sensors.set: the sensors sampled every T must lead the set, got {ordered}")
    ny = sum(UNITS[n].ny for n in ordered)
    present = np.array([n in pose for n in ordered], dtype=np.bool_)
    return ImuFeed(names=names, columns=cols, dt_s=dt, pose_y=np.full(ny, np.nan), pose_present=present)
