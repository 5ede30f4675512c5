"""Which of a log's sensors a replay fuses (``qukf replay --sensors``), and with what noise.

A replay fuses the log's pose streams, ``attitude``, ``position`` and ``rate`` (the paper's
sensor set, :data:`qukf.names.POSE_SENSORS`), and its IMU, ``accelerometer`` (specific force, m/s^2,
body) and ``gyro`` (rate, rad/s, body) (:data:`qukf.names.IMU_SENSORS`), each at its own rate. The
default is every one of them the log has a valid sample of (:func:`replay_sensors`); an
estimator fuses those its model can use (:func:`estimator_sensors`: the paper model has no
external force in its velocity model, so it leaves the accelerometer out and keeps the gyro).
With the IMU, the model carries the accelerometer's and the gyro's biases as random walks
(:mod:`qukf.sensors.imu`). Their noise, as the other sensors', is the configuration's, else
read off the log's own samples (:mod:`qukf.replay.defaults`).
"""

from __future__ import annotations

from collections.abc import Sequence

from qukf.estimators import parse_name
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, LogError
from qukf.models import MODELS
from qukf.names import POSE_SENSORS, REPLAY_SENSORS
from qukf.replay.options import parse_sensors
from qukf.sensors import UNITS, SensorSet
from qukf.sensors.imu import IMU_TRUTH

# The sensors' names (POSE_SENSORS, the paper's set; IMU_SENSORS; REPLAY_SENSORS, both in the order
# the events name them) are defined in qukf.names, so that the command line offers them without
# the numerics.


def fused_set(names: Sequence[str] = POSE_SENSORS) -> SensorSet:
    """The sensor set of the fused streams ``names``: their measurement's layout (``ny``,
    ``y_slices``) and residual's (``my``). On the physical state, or with an IMU unit on the
    IMU's truth (:data:`qukf.sensors.imu.IMU_TRUTH`: the physical state and the biases)."""
    units = tuple(UNITS[n] for n in names)
    layout = IMU_TRUTH if any(u.imu for u in units) else PHYSICAL
    return SensorSet(units, layout, truth=layout)


def replay_order(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` in the order of :data:`REPLAY_SENSORS`, the order a replay's events (and a
    live stream's) name their sensors in."""
    return tuple(n for n in REPLAY_SENSORS if n in names)


def starting_sensors(names: Sequence[str]) -> tuple[str, ...]:
    """The sensors of ``names`` whose first samples the estimator waits for and starts from:
    those that measure a state (attitude, position, rate); every one of ``names`` when none
    does (the IMU's alone set no state)."""
    return tuple(n for n in names if UNITS[n].measures is not None) or tuple(names)


def _has_samples(log: FlightLog, name: str) -> bool:
    return name in log and log[name].valid_samples()[0].size > 0


def replay_sensors(log: FlightLog, requested: Sequence[str] | None = None) -> tuple[str, ...]:
    """The sensors a replay of ``log`` fuses, in the order of :data:`REPLAY_SENSORS`: those
    ``requested`` (checked as :func:`parse_sensors` does), or by default every one the log has
    a valid sample of. :class:`LogError` for a requested sensor the log has no stream of, naming
    it and the log's streams, and for a log with none of them."""
    if requested is None:
        names = tuple(n for n in REPLAY_SENSORS if _has_samples(log, n))
        if not names:
            raise LogError(f"{log.path}: the log has none of the sensor streams a replay fuses "
                           f"({', '.join(REPLAY_SENSORS)}); its streams: {', '.join(log.streams) or 'none'}")
        return names
    parsed = parse_sensors(",".join(requested))
    for n in parsed:
        if n not in log:
            have = [s for s in REPLAY_SENSORS if s in log]
            raise LogError(f"{log.path}: --sensors: the log has no {n} stream (its sensor streams: "
                           f"{', '.join(have) or 'none'}; all its streams: {', '.join(log.streams)})")
    return replay_order(parsed)


def estimator_sensors(estimator: str, sensors: Sequence[str]) -> tuple[str, ...]:
    """The sensors of ``sensors`` the estimator ``estimator`` fuses: those its model's state can
    use (:meth:`~qukf.sensors.SensorUnit.usable_on`), in the given order; :class:`LogError`
    when it can use none of them."""
    _, model = parse_name(estimator)
    layout = MODELS[model].layout
    own = tuple(n for n in sensors if UNITS[n].usable_on(layout))
    if not own:
        raise LogError(f"--sensors: the {estimator} estimator can fuse none of {', '.join(sensors)} (the {model} "
                       f"model's state has no {', '.join(sorted({b for n in sensors for b in UNITS[n].requires}))})")
    return own
