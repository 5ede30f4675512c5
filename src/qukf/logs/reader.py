"""Which format a log is, from its content, and one entry point that reads any of them."""

from __future__ import annotations

from pathlib import Path

from qukf.logs.acsl import ACSL_PREFIX, read_acsl
from qukf.logs.bag import STAMPS, TopicMap, bag_kind, load_topic_map, read_bag
from qukf.logs.core import LOG_FORMATS, FlightLog, LogError, LogFormat
from qukf.logs.csvlog import T_COLUMN, check_csv_header, read_csv
from qukf.logs.text import BYTE_ORDER_MARK, read_bytes
from qukf.logs.ulog import ULOG_MAGIC, read_ulog

# Enough of the file to hold a header line of either text format (ACSL's has about 215 columns).
HEAD_BYTES = 65536


def detect_format(path: str | Path) -> LogFormat:
    """``"bag"`` (a folder holding ``metadata.yaml``: a rosbag2; a file starting with ROS 1's
    ``#ROSBAG V2.0``, MCAP's ``\\x89MCAP0\\r\\n`` or SQLite's header: a ROS 1 bag, a ``.mcap``,
    a ``.db3``), ``"ulog"`` (the file starts with ``ULog`` and ``\\x01\\x12\\x35``), ``"acsl"``
    (the first line opens with five bracketed fields) or ``"csv"`` (the first line is a header
    whose first cell is ``t_s``). :class:`LogError` for an unreadable, empty or unknown file."""
    if bag_kind(path) is not None:
        return "bag"
    if Path(path).is_dir():
        raise LogError(f"{path}: cannot read the file: it is a folder (and not a rosbag2 folder: no metadata.yaml "
                       "in it)")
    head = read_bytes(path, HEAD_BYTES)
    if not head:
        raise LogError(f"{path}: empty file")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    first = head.split(b"\n", 1)[0].decode("utf-8", errors="replace").removeprefix(BYTE_ORDER_MARK)
    if ACSL_PREFIX.match(first):
        return "acsl"
    if first.split(",", 1)[0].strip() == T_COLUMN:
        return "csv"
    raise LogError(f"{path}: unknown log format (not a ROS bag, a ULog, an ACSL flight-stack log or a qukf CSV "
                   f"whose header starts with {T_COLUMN!r})")


def read_log(path: str | Path, format: str | None = None, mocap: str | Path | None = None,
             topics: TopicMap | str | Path | None = None, stamps: str = "header") -> FlightLog:
    """Read the flight log ``path`` into our conventions.

    ``format``: ``"acsl"``, ``"csv"``, ``"ulog"`` or ``"bag"``; ``None`` detects it from the
    content (:func:`detect_format`). ``mocap``: an ACSL motion-capture log to merge into an
    ACSL controller log (see :mod:`qukf.logs.acsl`). ``topics`` (a topic map or its TOML file)
    and ``stamps`` (``"header"`` or ``"receive"``): how to read a ROS bag (see
    :mod:`qukf.logs.bag`). Errors are :class:`LogError` with one line naming what is wrong.
    """
    fmt = _format_with_options(path, format, mocap, topics, stamps)
    if fmt == "bag":
        return read_bag(path, topics=topics, stamps=stamps)
    if fmt == "acsl":
        return read_acsl(path, mocap=mocap)
    if fmt == "ulog":
        return read_ulog(path)
    return read_csv(path)


def check_log(path: str | Path, format: str | None = None, mocap: str | Path | None = None,
              topics: TopicMap | str | Path | None = None, stamps: str = "header") -> LogFormat:
    """The checks :func:`read_log` makes before it reads any sample, made cheaply (on the
    file's first 64 KiB or so): its format, the options that go with it, a bag's topic map and a CSV's
    header. A command that reads its log in another process calls this first, so that these
    errors are told at once. Returns the format; :class:`LogError` as read_log's."""
    fmt = _format_with_options(path, format, mocap, topics, stamps)
    if fmt == "csv":
        check_csv_header(path)
    elif fmt == "bag" and isinstance(topics, (str, Path)):
        load_topic_map(topics)
    return fmt


def _format_with_options(path: str | Path, format: str | None, mocap: str | Path | None,
                         topics: TopicMap | str | Path | None, stamps: str) -> LogFormat:
    """The log's format (``format``, or detected), checked against the options given with it."""
    if format is None:
        fmt = detect_format(path)
    elif format in LOG_FORMATS:
        fmt = format  # type: ignore[assignment]
    else:
        raise LogError(f"unknown log format {format!r} (choose from: {', '.join(LOG_FORMATS)})")
    if mocap is not None and fmt != "acsl":
        raise LogError(f"{path}: --mocap merges an ACSL mocap log into an ACSL controller log, not a {fmt} log")
    if fmt != "bag" and topics is not None:
        raise LogError(f"{path}: --topics names the topics of a ROS bag, not of a {fmt} log")
    if stamps not in STAMPS:
        raise LogError(f"--stamps: choose header or receive, got {stamps!r}")
    if fmt != "bag" and stamps != "header":
        raise LogError(f"{path}: --stamps receive goes with a ROS bag, not a {fmt} log")
    return fmt
