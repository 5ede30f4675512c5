"""Live estimation from a MAVLink connection (``qukf stream``), through ``pymavlink`` (the
``live`` extra: ``pip install qukf[live]``).

* :mod:`.messages`: the MAVLink messages read (and sent) and what they become, in our frames
  (world z up, body FLU) and the autopilot's boot clock in integer microseconds;
* :mod:`.session`: :class:`~qukf.live.session.LiveSession`, the samples grouped by time stamp
  into the replay's events and run through the replay's own per-event step
  (:class:`qukf.replay.run.EventStep`), with the start, the gaps and the outputs;
* :mod:`.link`: opening a connection and the non-blocking receive loop;
* :mod:`.sender`: a PX4 ULog sent as MAVLink messages over UDP (``python -m qukf.live.sender``),
  to try the stream without a vehicle.

``pymavlink`` is imported inside functions only: the package imports without it.
"""

from __future__ import annotations

PYMAVLINK_MISSING = "live MAVLink streams need pymavlink: pip install qukf[live]"


class LiveError(ValueError):
    """Bad input to a live stream (a connection string, a message, a sender's option): the
    one-line message names it."""


def import_mavutil() -> object:
    """``pymavlink.mavutil``, on MAVLink 2 (the messages numbered above 255, such as
    ``ACTUATOR_OUTPUT_STATUS`` and ``ODOMETRY``, need it), or a :class:`LiveError` naming the extra."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink import mavutil
    except ImportError:
        raise LiveError(PYMAVLINK_MISSING) from None
    return mavutil
