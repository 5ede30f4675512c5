"""Flight-log readers: ACSL flight-stack text logs, PX4 ULog, ROS bags and the qukf CSV, each
turned into one :class:`FlightLog` of named :class:`Stream` s in the project's conventions
(world z up, body FLU, ``q_wb`` scalar first, SI units).

>>> log = read_log("log_20240613_115633.log",
...                mocap="mocap_log_20240613_115633.log")  # doctest: +SKIP
>>> t, q = log["attitude"].valid_samples()                                        # doctest: +SKIP

Modules: :mod:`~qukf.logs.core` (the data), :mod:`~qukf.logs.frames` (NED/FRD -> ours),
:mod:`~qukf.logs.acsl`, :mod:`~qukf.logs.ulog` (needs the ``ulog`` extra: ``pip install
qukf[ulog]``), :mod:`~qukf.logs.bag` (ROS 1 and ROS 2 bags; needs the ``bags`` extra: ``pip
install qukf[bags]``), :mod:`~qukf.logs.csvlog` (the CSV schema, writer and reader),
:mod:`~qukf.logs.geometry` (the rotor geometry of the logs' vehicles).
This package knows nothing of the filters, models, estimators or simulation.
"""

from qukf.logs.acsl import read_acsl
from qukf.logs.bag import BAGS_MISSING, TopicMap, load_topic_map, parse_topic_map, read_bag
from qukf.logs.core import (
    LOG_FORMATS,
    STANDARD_STREAMS,
    FlightLog,
    LogError,
    LogFormat,
    Stream,
    StreamCounts,
    StreamSpec,
)
from qukf.logs.csvlog import CSV_GROUPS, read_csv, rotor_columns, write_csv
from qukf.logs.frames import QUAT_NORM_TOL, ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours
from qukf.logs.geometry import (
    ACSL_X8_MASS_KG,
    RotorGeometry,
    acsl_x8_geometry,
    acsl_x8_inertia_flu,
    acsl_x8_mixer_frd,
    body_wrench_from_thrust_torque,
    px4_rotor_geometry,
)
from qukf.logs.reader import check_log, detect_format, read_log
from qukf.logs.ulog import PYULOG_MISSING, read_ulog

__all__ = [
    "ACSL_X8_MASS_KG",
    "BAGS_MISSING",
    "CSV_GROUPS",
    "LOG_FORMATS",
    "PYULOG_MISSING",
    "QUAT_NORM_TOL",
    "STANDARD_STREAMS",
    "FlightLog",
    "LogError",
    "LogFormat",
    "RotorGeometry",
    "Stream",
    "StreamCounts",
    "StreamSpec",
    "TopicMap",
    "acsl_x8_geometry",
    "acsl_x8_inertia_flu",
    "acsl_x8_mixer_frd",
    "body_wrench_from_thrust_torque",
    "check_log",
    "detect_format",
    "load_topic_map",
    "ned_frd_quaternions_to_ours",
    "ned_frd_vectors_to_ours",
    "parse_topic_map",
    "px4_rotor_geometry",
    "read_acsl",
    "read_bag",
    "read_csv",
    "read_log",
    "read_ulog",
    "rotor_columns",
    "write_csv",
]
