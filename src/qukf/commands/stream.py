"""``qukf stream --mavlink URL --vehicle NAME|FILE``: live estimation from a MAVLink link
(:mod:`qukf.live`): the options, and the command that listens, estimates and writes."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any, TextIO

from qukf.configio import ConfigError
from qukf.estimators import ESTIMATOR_NAMES
from qukf.filters.base import FilterInputError
from qukf.live import LiveError
from qukf.live.session import GROUP_WAIT_S, REINIT_GAP_S
from qukf.logs import LogError
from qukf.names import DEFAULT_ESTIMATORS

# The default wait (s) for the estimator's start: every stream it needs has sent a sample.
DEFAULT_TIMEOUT_S = 10.0
# The names of the NAMED_VALUE_FLOAT messages --publish sends, one per wrench component.
PUBLISH_NAMES = ("fx", "fy", "fz", "mx", "my", "mz")
PUBLISH_CONTACT = "contact"  # and, with either kind, the estimate's contact flag (1 or 0)
PUBLISH_KINDS = ("named", "debug")
# The exit status of a stream interrupted before it listened (the shell's for SIGINT); once
# listening, SIGINT ends it cleanly with status 0.
EXIT_INTERRUPTED = 130


def add_parser(sub: Any) -> None:
    """Add the ``stream`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("stream", help="estimate live from a MAVLink connection (PX4, ArduPilot), through pymavlink",
                       description="Estimate the wrench a person applies, live, from an autopilot's MAVLink messages "
                       "(ATTITUDE_QUATERNION, LOCAL_POSITION_NED or ODOMETRY, SERVO_OUTPUT_RAW or "
                       "ACTUATOR_OUTPUT_STATUS; HIGHRES_IMU or SCALED_IMU, fused with their biases). One JSON "
                       "line per estimate on stdout; the summary (latency percentiles, samples dropped, gaps) "
                       "on stderr at the end. Ctrl-C ends it cleanly. Needs pymavlink: pip install qukf[live].")
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="pymavlink's connection: udpin:HOST:PORT (listen; e.g. udpin:0.0.0.0:14550), "
                        "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device")
    p.add_argument("--vehicle", required=True, metavar="NAME|FILE",
                   help="a preset (see `qukf vehicles`) or a vehicle file; its pwm_min_us and pwm_max_us map the "
                        "motor outputs to thrust")
    p.add_argument("--estimator", default=DEFAULT_ESTIMATORS[0],
                   help=f"one of: {', '.join(ESTIMATOR_NAMES)} (default {DEFAULT_ESTIMATORS[0]})")
    p.add_argument("--sensors", metavar="LIST",
                   help="comma-separated sensors to fuse, from: attitude, position, rate, accelerometer, gyro "
                        "(default: every one the link sends by the estimator's start; the IMU's two when an "
                        "HIGHRES_IMU or SCALED_IMU has come)")
    p.add_argument("--config", type=Path, help="run configuration (TOML) whose [estimator] table tunes the "
                   "estimator and [plant] gives gravity")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="apply a calibration.json of a replay of the same vehicle to the input")
    p.add_argument("--tuning", type=Path, metavar="FILE",
                   help="run with the noise a replay of the same vehicle used (its replay.json: the estimator's "
                        "wrench noise and each sensor's variance, read off or fitted to that log); a --config "
                        "value overrides it")
    p.add_argument("--csv", type=Path, metavar="FILE", help="also write the samples taken as a qukf CSV, which "
                   "`qukf replay FILE --vehicle V` replays to the same estimates")
    p.add_argument("--export-mcap", type=Path, metavar="FILE",
                   help="also write the estimates as an MCAP file of ROS 2 messages when the stream ends (the samples "
                        "taken, replayed: the stream's estimates while it did not re-initialise); needs the bags extra")
    p.add_argument("--publish", nargs="?", const="named", choices=PUBLISH_KINDS,
                   help="send each estimate back over the link: named (default: NAMED_VALUE_FLOAT fx fy fz mx my mz) "
                        "or debug (DEBUG_VECT force, torque)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--max-samples", type=int, metavar="N", help="stop after N messages of the kinds read")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                   help=f"fail (exit 2) when the estimator has not started within S seconds: a stream it needs is "
                        f"not arriving (default {DEFAULT_TIMEOUT_S:g})")
    p.add_argument("--reinit-gap", type=float, default=REINIT_GAP_S, metavar="S",
                   help=f"a gap in the samples longer than S seconds re-initialises the estimator from the next "
                        f"samples; shorter ones are predicted through (default {REINIT_GAP_S:g})")
    p.add_argument("--group-wait", type=float, default=GROUP_WAIT_S, metavar="S",
                   help=f"make an update once no message has come for S seconds (wall clock), when no later stamp "
                        f"has come first; longer waits drop fewer samples as late on a loaded computer, at that much "
                        f"more latency (default {GROUP_WAIT_S:g})")
    p.add_argument("--baud", type=int, default=57600, help="a serial device's baud rate (default 57600)")


def _positive(value: float | None, option: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise LiveError(f"{option}: must be a number of seconds > 0, got {value!r}")


def command(args: argparse.Namespace) -> int:
    """``qukf stream``: check, warm up, listen, estimate, write. Bad input is one line (exit 2)."""
    try:
        return _stream(args)
    except (LiveError, LogError, FilterInputError) as exc:
        raise ConfigError(str(exc)) from None
    except KeyboardInterrupt:  # before the link was open (during the warm-up): nothing to close
        print("qukf stream: interrupted before listening", file=sys.stderr)
        return EXIT_INTERRUPTED


def _stream(args: argparse.Namespace) -> int:
    from qukf.live.link import check_url
    from qukf.live.session import LiveSession
    from qukf.models.params import ModelParams
    from qukf.replay.calibration import load_calibration
    from qukf.replay.fused import parse_sensors
    from qukf.runs.config import RunConfig, load_run_config
    from qukf.vehicles import resolve_vehicle

    if args.estimator not in ESTIMATOR_NAMES:
        raise LiveError(f"--estimator: unknown estimator {args.estimator!r} (choose from: "
                        f"{', '.join(ESTIMATOR_NAMES)})")
    for value, option in ((args.duration, "--duration"), (args.timeout, "--timeout"),
                          (args.reinit_gap, "--reinit-gap"), (args.group_wait, "--group-wait")):
        _positive(value, option)
    if args.max_samples is not None and args.max_samples < 1:
        raise LiveError(f"--max-samples: must be a whole number >= 1, got {args.max_samples}")
    sensors = parse_sensors(args.sensors) if args.sensors is not None else None
    check_url(args.mavlink)
    vehicle = resolve_vehicle(args.vehicle)
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    calibration = load_calibration(args.calibration) if args.calibration is not None else None
    if calibration is not None and calibration.vehicle and calibration.vehicle != vehicle.name:
        raise LiveError(f"--calibration: the calibration is of the vehicle {calibration.vehicle!r}, this stream's "
                        f"vehicle is {vehicle.name!r}")
    if args.tuning is not None:
        from qukf.replay.tuning import load_replay_tuning, with_tuning

        values = load_replay_tuning(args.tuning, args.estimator, vehicle.name)
        config = dataclasses.replace(config, estimator=with_tuning(config.estimator, args.estimator, values))
    params = ModelParams.from_vehicle(vehicle, config.plant.gravity_m_s2, config.plant.sample_time_s,
                                      calibration.drag_n_per_m_s if calibration is not None else None)
    if args.csv is not None and (args.csv.is_dir() or not args.csv.absolute().parent.is_dir()):
        raise LiveError(f"--csv {args.csv}: not a file in an existing folder")
    if args.export_mcap is not None:  # before listening: the extra, then the file
        from qukf._io import check_output_file
        from qukf.replay.mcap_export import check_bags

        check_bags()
        try:
            check_output_file(args.export_mcap, "--export-mcap")
        except OSError as exc:
            raise LiveError(str(exc)) from None
    out: TextIO = sys.stdout
    conn_box: list[Any] = []
    published = [0, 0]  # sent, failed

    def emit(line: dict[str, Any]) -> None:
        out.write(json.dumps(line) + "\n")
        out.flush()
        if args.publish is not None and conn_box:
            _publish(conn_box[0], args.publish, line, published)

    _warm_up(args.estimator, vehicle, params, config, sensors)
    with contextlib.ExitStack() as cleanup:
        csv_path = args.csv
        if csv_path is None and args.export_mcap is not None:  # the MCAP is made from a CSV: a spooled one
            spool = cleanup.enter_context(tempfile.TemporaryDirectory(prefix=".qukf-stream-",
                                                                      dir=args.export_mcap.absolute().parent))
            csv_path = Path(spool) / "samples.csv"
        session = LiveSession(args.estimator, vehicle, params, config.estimator, emit, calibration,
                              reinit_gap_s=args.reinit_gap, record=csv_path, group_wait_s=args.group_wait,
                              sensors=sensors)
        cleanup.callback(session.abort_csv)  # a no-op once the CSV is in place
        return _run(args, session, csv_path, conn_box, published, vehicle, config, calibration)


def _run(args: argparse.Namespace, session: Any, csv_path: Path | None, conn_box: list[Any], published: list[int],
         vehicle: Any, config: Any, calibration: Any) -> int:
    """Listen, estimate, write: the stream once its session is made (the CSV written row by row
    into ``csv_path``, when given)."""
    from qukf.live.link import bound_address, interruptible, lost_messages, open_link, receive_loop
    from qukf.live.messages import USED_MESSAGES, Decoder

    decoder = Decoder(vehicle)
    conn = open_link(args.mavlink, baud=args.baud)
    conn_box.append(conn)
    reported_gaps = 0

    def on_message(msg: Any, received_ns: int) -> bool:
        nonlocal reported_gaps
        samples = decoder.decode(msg)
        session.add(samples, received_ns)
        session.idle(received_ns)
        if len(session.gaps) > reported_gaps:
            for g in session.gaps[reported_gaps:]:
                print(f"qukf stream: a gap of {g.length_s:.3f} s in the samples before t = {g.t_s:.3f} s: {g.action}",
                      file=sys.stderr, flush=True)
            reported_gaps = len(session.gaps)
        return bool(samples) or msg.get_type() in USED_MESSAGES

    where = bound_address(conn)
    print(f"qukf stream: listening on {args.mavlink}" + (f" (bound to {where})" if where else ""),
          file=sys.stderr, flush=True)
    try:
        with interruptible() as stop:
            end = receive_loop(conn, on_message, session.idle, args.duration, args.max_samples, args.timeout,
                               stop, ready=lambda: session.est is not None or session.counts.reinits > 0)
            session.flush()
        lost = lost_messages(conn)
    finally:
        conn.close()
    if end.reason == "timeout":
        raise LiveError(f"--mavlink {args.mavlink}: the estimator did not start within {args.timeout:g} s: "
                        f"{_missing(decoder, session)} (see docs/live.md for the streams to enable)")
    rows = session.close_csv() if csv_path is not None else None
    if args.export_mcap is not None and csv_path is not None:
        _export_mcap(args.export_mcap, csv_path, rows or 0, args.estimator, vehicle, config, calibration)
    info = session.summary()
    info.update({"end": end.reason, "wall_s": end.wall_s, "messages": dict(decoder.received), "lost": lost,
                 "unused": dict(decoder.unused), "invalid": dict(decoder.invalid),
                 "position_source": decoder.position_source, "output_source": decoder.output_source,
                 "csv": str(args.csv) if args.csv is not None else None,
                 "csv_rows": rows if args.csv is not None else None,
                 "mcap": str(args.export_mcap) if args.export_mcap is not None else None,
                 "published": published[0] if args.publish else None})
    lat = info["latency_us"]
    lat_text = ("latency (receipt to estimate) p50 {p50:.0f} µs, p90 {p90:.0f} µs, p99 {p99:.0f} µs, max {max:.0f} µs"
                .format(**lat) if lat["p50"] is not None else "no estimate")
    print(f"qukf stream: {info['updates']} estimates from {sum(decoder.received.values())} messages in "
          f"{end.wall_s:.1f} s ({end.reason}), {lost} lost on the link; dropped {info['dropped']['late']} late and "
          f"{info['dropped']['duplicate']} duplicate samples; {len(session.gaps)} gap(s), {info['reinits']} "
          f"re-initialisation(s); {info['contact_s']:.1f} s in contact (rotors idle or at the ground height: the "
          f"lines say \"contact\": true); {lat_text}", file=sys.stderr)
    for w in info["warnings"]:
        print(f"qukf stream: warning: {w}", file=sys.stderr)
    print("qukf stream: summary " + json.dumps(info), file=sys.stderr, flush=True)
    return 0


def _export_mcap(path: Path, csv: Path, rows: int, estimator: str, vehicle: Any, config: Any,
                 calibration: Any) -> None:
    """The estimates as MCAP (:func:`qukf.replay.mcap_export.export_mcap`): the CSV of the samples
    taken, ``csv``, replayed with the stream's estimator, vehicle, tuning and calibration. It gives
    the stream's own estimates (to round-off) unless the stream re-initialised."""
    from qukf.logs import read_log
    from qukf.replay.mcap_export import export_mcap
    from qukf.replay.run import Fitting, replay

    if rows == 0:
        raise LiveError("--export-mcap: no sample was taken: nothing to write")
    result = replay(read_log(csv), vehicle, [estimator], calibration=calibration, config=config.estimator,
                    gravity_m_s2=config.plant.gravity_m_s2, sample_time_s=config.plant.sample_time_s,
                    progress=False, fitting=Fitting(defaults="vehicle"))  # the stream's own values
    export_mcap(result, path)
    print(f"qukf stream: wrote {path}", file=sys.stderr, flush=True)


def _missing(decoder: Any, session: Any) -> str:
    from qukf.live.messages import ATTITUDE, OUTPUT_SOURCES, POSITION_SOURCES

    got = set(decoder.received)
    if not got:
        return "no MAVLink message of the kinds read arrived"
    lacking = [" or ".join(kinds) for kinds in ((ATTITUDE,), POSITION_SOURCES, OUTPUT_SOURCES)
               if not got & set(kinds)]
    return f"no {', no '.join(lacking)} arrived" if lacking else "no sample became valid"


def _warm_up(name: str, vehicle: Any, params: Any, config: Any, sensors: tuple[str, ...] | None) -> None:
    """Take updates and a prediction of a throwaway estimator for each sensor set the stream may
    fuse (``sensors``; None: the pose sensors, with and without the IMU), so that the filter's
    compiled steps are loaded (or compiled, on a cold cache) before the first sample arrives."""
    import numpy as np

    from qukf._progress import compiling_notice
    from qukf.estimators import initial_state, make_estimator
    from qukf.layout import PHYSICAL
    from qukf.names import IMU_SENSORS, POSE_SENSORS
    from qukf.replay.fused import estimator_sensors, fused_set, replay_order
    from qukf.replay.stream import Event, EventStep
    from qukf.vehicles.model import hover_thrusts_n

    u = hover_thrusts_n(vehicle, config.plant.gravity_m_s2) @ vehicle.effectiveness().T
    sets = [POSE_SENSORS, POSE_SENSORS + IMU_SENSORS] if sensors is None else [sensors]
    with compiling_notice(f"the {name} stream", enabled=True):
        for fused in sets:
            names = replay_order(fused)
            s = fused_set(names)
            y = np.zeros(s.ny)
            if "attitude" in names:
                y[s.y_slices["attitude"]] = (1.0, 0.0, 0.0, 0.0)
            own = estimator_sensors(name, names)
            est = make_estimator(name, params, config.estimator, initial_state(s, y), sensors=own, t0=0.0)
            step = EventStep(est, u, sensors=own)
            step.start(0.0)
            step.take(Event(0.01, names, y, u))
            step.take(Event(0.02, names[:1], y[s.y_slices[names[0]]], None))
            est.estimate_into(np.empty(PHYSICAL.nx))


def _publish(conn: Any, kind: str, line: dict[str, Any], counter: list[int]) -> None:
    """Send one estimate back over the link (``--publish``); a failure is counted, not raised."""
    w = line["wrench"]
    boot_ms = round(line["t_boot_s"] * 1000) & 0xFFFFFFFF
    try:
        if kind == "named":
            for name, value in zip(PUBLISH_NAMES, w, strict=True):
                conn.mav.named_value_float_send(boot_ms, name.encode(), float(value))
        else:
            usec = round(line["t_boot_s"] * 1e6)
            conn.mav.debug_vect_send(b"force", usec, *map(float, w[:3]))
            conn.mav.debug_vect_send(b"torque", usec, *map(float, w[3:]))
        # 1 where the wrench is a contact's (on the ground or held), not a push: a controller ignores it there
        conn.mav.named_value_float_send(boot_ms, PUBLISH_CONTACT.encode(), 1.0 if line["contact"] else 0.0)
        counter[0] += 1
    except Exception:  # a link that cannot send (no peer yet on udpin): counted
        counter[1] += 1
        if counter[1] == 1:
            print("qukf stream: warning: --publish: the estimate could not be sent (no peer yet?)",
                  file=sys.stderr, flush=True)
