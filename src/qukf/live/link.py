"""A MAVLink connection (pymavlink's ``mavutil``) and the non-blocking receive loop of a live
stream.

Connection strings are pymavlink's: ``udpin:HOST:PORT`` (listen: what an autopilot or a
simulator sends to, such as PX4 SITL's 14550 for a ground station and 14540 for an offboard
API), ``udpout:HOST:PORT`` (send first, then receive the replies), ``udp:HOST:PORT`` (the same
as ``udpin``), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, or a serial device's path (then
``--baud``). ``udpin:HOST:0`` listens on a free port, which :func:`bound_address` tells.
"""

from __future__ import annotations

import contextlib
import select
import signal
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qukf.live import LiveError, import_mavutil

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")
# The receive buffer asked of a UDP socket (bytes; the system may grant less): at ten times real
# time a PX4 log's 3000 messages a second fill the usual 200 kB while the estimator updates.
RECEIVE_BUFFER_BYTES = 4 << 20
# The longest the loop sleeps waiting for a message (s): how soon it sees the end of the run.
POLL_S = 0.05


def check_url(url: str) -> None:
    """:class:`LiveError` unless ``url`` is a connection string :func:`open_link` takes."""
    scheme, sep, rest = url.partition(":")
    if sep and scheme in NETWORK_SCHEMES:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise LiveError(f"--mavlink {url!r}: expected {scheme}:HOST:PORT with a port 0..65535")
        return
    if sep and not Path(url).exists():
        raise LiveError(f"--mavlink {url!r}: unknown connection kind {scheme!r} (udpin:HOST:PORT, udpout:HOST:PORT, "
                        f"udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device)")
    if not Path(url).exists():
        raise LiveError(f"--mavlink {url!r}: no such serial device (or give udpin:HOST:PORT, udpout:HOST:PORT, "
                        f"tcp:HOST:PORT, tcpin:HOST:PORT)")


def open_link(url: str, baud: int = 57600, source_system: int = 255, source_component: int = 190) -> Any:
    """pymavlink's connection for ``url`` (:func:`check_url`); a failure to open it (an address
    in use, a host that does not resolve, a device that does not open) is a one-line
    :class:`LiveError`."""
    check_url(url)
    mavutil: Any = import_mavutil()
    try:
        conn = mavutil.mavlink_connection(url, baud=baud, source_system=source_system,
                                          source_component=source_component, autoreconnect=False)
    except Exception as exc:  # socket and serial errors of every kind
        raise LiveError(f"--mavlink {url!r}: cannot open the connection: {exc}") from None
    sock = getattr(conn, "port", None)
    if isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    return conn


def lost_messages(conn: Any) -> int:
    """Messages lost on the link so far, from the gaps in MAVLink's sequence numbers."""
    return int(getattr(conn, "mav_loss", 0))


def bound_address(conn: Any) -> str | None:
    """``HOST:PORT`` a ``udpin`` / ``tcpin`` connection listens on (the port the system chose
    for port 0), else None."""
    port = getattr(conn, "port", None)
    try:
        host, p = port.getsockname()[:2]  # type: ignore[union-attr]
    except (AttributeError, OSError, ValueError, TypeError):
        return None
    return f"{host}:{p}"


def wait_for_data(conn: Any, timeout_s: float) -> None:
    """Sleep until the connection has data or ``timeout_s`` passes."""
    fd = getattr(conn, "fd", None)
    if fd is None:
        time.sleep(min(timeout_s, 0.001))
        return
    try:
        select.select([fd], [], [], max(timeout_s, 0.0))
    except (OSError, ValueError):
        time.sleep(min(timeout_s, 0.001))


@dataclass
class LoopEnd:
    """Why the loop ended: ``duration``, ``max-samples``, ``interrupted`` (SIGINT or SIGTERM) or
    ``timeout`` (the estimator had not started within the first ``timeout_s``)."""

    reason: str
    messages: int
    wall_s: float


@contextmanager
def interruptible() -> Iterator[list[int]]:
    """Within the block, SIGINT and SIGTERM set a flag (the list holds the signal's number)
    instead of stopping the process, so that the loop ends at its next turn and closes its
    files; the previous handlers come back after it."""
    got: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        got.append(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def receive_loop(conn: Any, on_message: Callable[[Any, int], bool], on_idle: Callable[[int], float],
                 duration_s: float | None, max_messages: int | None, first_timeout_s: float,
                 stop: list[int], ready: Callable[[], bool]) -> LoopEnd:
    """Receive without blocking until the end (:class:`LoopEnd`): each message goes to
    ``on_message(msg, received_ns)`` (True when it was of a kind used: those count towards
    ``max_messages``); the loop ends with ``timeout`` when ``ready()`` (the estimator has
    started) is not true within ``first_timeout_s``; between
    messages ``on_idle(now_ns)``, which says how long (s) to wait for the next at most.
    ``stop`` (a list) ends the loop once it is not empty."""
    t0 = time.perf_counter_ns()
    used = 0
    while True:
        now = time.perf_counter_ns()
        elapsed = (now - t0) / 1e9
        if stop:
            return LoopEnd("interrupted", used, elapsed)
        if duration_s is not None and elapsed >= duration_s:
            return LoopEnd("duration", used, elapsed)
        if elapsed >= first_timeout_s and not ready():
            return LoopEnd("timeout", used, elapsed)
        try:
            msg = conn.recv_msg()
        except (OSError, ConnectionError) as exc:
            raise LiveError(f"the MAVLink connection failed: {exc}") from None
        if msg is None:
            wait_s = on_idle(time.perf_counter_ns())
            wait_for_data(conn, min(POLL_S, wait_s))
            continue
        if msg.get_type() == "BAD_DATA":
            continue
        if on_message(msg, time.perf_counter_ns()):
            used += 1
            if max_messages is not None and used >= max_messages:
                return LoopEnd("max-samples", used, (time.perf_counter_ns() - t0) / 1e9)
