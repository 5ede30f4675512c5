"""What a replay writes and prints: ``replay.json`` (:func:`summary`), ``timeseries.npz``,
``calibration.json`` and the figures, all moved into the output folder together, and the report.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from qukf._figure_workers import DrawingPool, figure_workers, nbytes, start_drawing
from qukf._io import atomic_directory, write_json_atomic
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog
from qukf.replay import drawing
from qukf.replay.contact import contact_seconds, contact_warnings
from qukf.replay.drawing import FIGURES, draw_figure
from qukf.replay.reference import band_warnings, try_band_coverages
from qukf.replay.run import ReplayResult, nis_inside_fraction, truth_rmse, window_stats
from qukf.replay.selfcheck import (
    calibration_warnings,
    consistency_warnings,
    floored_sensors,
    sensor_consistency,
    uncalibrated_warnings,
)
from qukf.runs.smoothed_estimates import smoothed_name
from qukf.vehicles import STANDARD_GRAVITY_M_S2


def log_name(log: FlightLog) -> str:
    """The file name of the log (the controller log's, for a merged ACSL log)."""
    return Path(log.path.split(" + mocap ")[0]).name


def summary(result: ReplayResult) -> dict[str, Any]:
    """``replay.json``: the keys below, SI units, forces world, torques body.

    ``updates``: the estimators' updates; ``record_every``: every how many of them
    ``timeseries.npz`` holds (the statistics here are taken on all of them).
    ``samples``, ``stale_samples``, ``dropped_samples``: rows of the fused sensor streams
    (summed; a row without any number of a sensor, in a log of several rates, is none of its
    rows), the repeats among them, and the fresh ones with a NaN field plus the lines the
    reader skipped (a truncated last line). Per estimator: ``sensors``, the sensors it fused
    (the replay's, ``--sensors``, that its model can use); ``nis_inside_fraction``:
    :func:`nis_inside_fraction`; ``rejected_groups``: sensor samples rejected by their gate;
    ``windows``: :func:`window_stats`, each with ``reference``: the independent check of the
    force estimate and its band (:func:`qukf.replay.reference.band_coverage`; ``reference_error``
    says why when the log cannot give one); ``truth_rmse`` only when the log has a true wrench;
    ``coverage``: what the log covers (:mod:`qukf.replay.coverage`); ``contact``: the spans
    ``[t0, t1]`` (s) where the vehicle is on the ground or held (:mod:`qukf.replay.contact`), which
    the default windows leave out, and each window's ``contact_s`` how long of it; ``tuning`` per estimator:
    the noise it ran with, each value's unit and source, and the fit (:mod:`qukf.replay.tuning`);
    ``consistency`` per
    estimator and sensor: the self-check (:mod:`qukf.replay.selfcheck`); ``warnings``: one line
    for each stream that ends early or has a gap, an implausible calibration, each sensor
    that is not consistent and each window whose force band misses the reference.
    """
    log, cal = result.log, result.calibration
    rows, stale, dropped = result.stream.counts.totals
    t0, t1 = log.span_s
    calib = None
    if cal is not None:
        here = result.calibration_fitted and cal.window_s is not None
        calib = {"window_s": list(cal.window_s) if here and cal.window_s is not None else None,
                 "thrust_scale": cal.thrust_scale, "drag_n_per_m_s": list(cal.drag_n_per_m_s),
                 "force_offset_n": list(cal.force_offset_n), "torque_offset_nm": list(cal.torque_offset_nm)}
    ests: dict[str, Any] = {}
    warnings = list(result.coverage.warnings) if result.coverage is not None else []
    warnings += calibration_warnings(cal.thrust_scale if cal is not None else None, result.calibration_fitted)
    warnings += contact_warnings(result.contact, result.windows)
    weight_n = result.vehicle.mass_kg * (result.params.gravity_m_s2 if result.params is not None
                                         else STANDARD_GRAVITY_M_S2)
    coverages, ref_error = try_band_coverages(log, result.input, cal, result.params,
                                              [(h, a, b) for h in result.histories.values() for a, b in result.windows])
    coverage_of = iter(coverages) if coverages is not None else None
    for name, h in result.histories.items():
        consistency = {s: sensor_consistency(h.nis[:, g], h.t, h.residual_slices[s].stop - h.residual_slices[s].start,
                                             result.windows) for g, s in enumerate(h.sensor_names)}
        tuning = result.tunings[name].to_json() if name in result.tunings else None
        warnings += consistency_warnings(name, consistency, floored_sensors(tuning) if tuning is not None else None)
        entry: dict[str, Any] = {"sensors": list(h.sensor_names), "wall_s": h.wall_s,
                                 "nis_inside_fraction": nis_inside_fraction(h),
                                 "rejected_groups": int(sum(h.health["rejected"].values())),
                                 "consistency": consistency,
                                 "windows": [window_stats(h, a, b) for a, b in result.windows]}
        for w, (a, b) in zip(entry["windows"], result.windows, strict=True):
            w["contact_s"] = contact_seconds(result.contact, a, b)
            if coverage_of is not None:
                w["reference"] = next(coverage_of)
            else:
                w["reference_error"] = ref_error
        warnings += band_warnings(name, entry["windows"])
        if cal is None:
            warnings += uncalibrated_warnings(name, entry["windows"], weight_n)
        if tuning is not None:
            entry["tuning"] = tuning
            fit = tuning.get("fit")
            if fit is not None and "skipped" in fit:
                warnings.append(f"{name}: the noise was not fitted (--tune {fit['mode']}): {fit['skipped']}; it runs "
                                "with the defaults' values (a longer --calibrate window fits them)")
        tr = truth_rmse(h, log)
        if tr is not None:
            entry["truth_rmse"] = tr
        ests[name] = entry
        sm = h.smoothed
        if sm is not None:
            sentry: dict[str, Any] = {
                "wall_s": sm.wall_s, "lag_s": sm.lag_s,
                # The rows whose estimate could not see every sample up to t + lag: the last lag_s
                # seconds (the data ends) and the rows before a chain break (a reset; "breaks").
                "rows_in_last_lag": int(np.count_nonzero(h.t > h.t[-1] - sm.lag_s)),
                "smoother": sm.health,
                "windows": [{**window_stats(h, a, b, sm.wrench), "contact_s": contact_seconds(result.contact, a, b)}
                            for a, b in result.windows]}
            tr = truth_rmse(h, log, sm.wrench)
            if tr is not None:
                sentry["truth_rmse"] = tr
            ests[smoothed_name(name)] = sentry
    cov = result.coverage
    return {"log": log_name(log), "format": log.format, "vehicle": result.vehicle.name,
            "duration_s": t1 - t0, "samples": rows, "stale_samples": stale,
            "dropped_samples": dropped + log.truncated_lines,
            "coverage": cov.to_json() if cov is not None else {},
            "contact": [[a, b] for a, b in result.contact],
            "updates": result.stream.n_updates, "record_every": result.record_every,
            "warnings": warnings,
            "calibration": calib, "estimators": ests}


def key(name: str) -> str:
    """An estimator's name as an npz key prefix (``qukf-coupled`` -> ``qukf_coupled``)."""
    return name.replace("-", "_")


def timeseries(result: ReplayResult) -> dict[str, np.ndarray]:
    """The arrays of ``timeseries.npz``.

    ``t`` (K,) s, the times of the recorded updates (row 0: the start; every
    ``record_every``-th update and the last, ``record_every`` (1,)), shared by every estimator;
    per estimator ``<name>_state`` (K, 19) ``[q_wb, r_w, v_w, omega_b, F_h, M_h]``,
    ``<name>_wrench`` (K, 6) ``[F_h (N, world), M_h (N m, body)]``, ``<name>_wrench_cov``
    (K, 6, 6), ``<name>_nis`` (K, G), ``<name>_innovation`` and ``<name>_innovation_var``
    (K, my), ``<name>_gates`` (G,), ``<name>_sensor_names`` (G,), the sensors it fused, and
    ``<name>_sensor_residual_start``/``_stop`` (G,) their columns of its innovation (names with
    ``_`` for ``-``); ``sensor_names``, ``sensor_residual_start``/``_stop``: the first
    estimator's; ``u_t`` (N,) s and ``u`` (N, 6) the input fed
    (calibrated), ``u_logged`` (N, 6) before calibration; ``position_t``, ``position`` (M, 3)
    the measured position; ``true_wrench_t``, ``true_wrench`` when the log has one;
    ``calibration_window`` (2,) s (empty without one fitted on this log); ``windows`` (W, 2) s;
    ``contact`` (C, 2) s, the spans where the vehicle is on the ground or held.
    """
    hs = list(result.histories.values())
    out: dict[str, np.ndarray] = {"t": hs[0].t_recorded, "record_every": np.array([result.record_every]),
                                  "estimator_names": np.array(list(result.histories), dtype=str)}
    w = PHYSICAL.slice("F_h").start
    for name, h in result.histories.items():
        if h.t.shape != hs[0].t.shape or np.any(h.t != hs[0].t) or np.any(h.rows != hs[0].rows):
            raise RuntimeError(f"{name}: its updates are not at the times of the others")
        k = key(name)
        out[f"{k}_state"] = h.physical
        out[f"{k}_wrench"] = h.physical[:, w:]
        out[f"{k}_wrench_cov"] = h.wrench_cov
        out[f"{k}_nis"] = h.nis[h.rows]
        out[f"{k}_innovation"] = h.innovation
        out[f"{k}_innovation_var"] = h.innovation_var
        out[f"{k}_gates"] = h.gates
        out[f"{k}_sensor_names"] = np.array(h.sensor_names, dtype=str)
        out[f"{k}_sensor_residual_start"] = np.array([h.residual_slices[n].start for n in h.sensor_names])
        out[f"{k}_sensor_residual_stop"] = np.array([h.residual_slices[n].stop for n in h.sensor_names])
        if h.smoothed is not None:
            ks = key(smoothed_name(name))
            out[f"{ks}_state"] = h.smoothed.physical
            out[f"{ks}_wrench"] = h.smoothed.physical[:, w:]
            out[f"{ks}_future_s"] = h.smoothed.future_s
    h0 = hs[0]
    out["sensor_names"] = np.array(h0.sensor_names, dtype=str)
    out["sensor_residual_start"] = np.array([h0.residual_slices[n].start for n in h0.sensor_names])
    out["sensor_residual_stop"] = np.array([h0.residual_slices[n].stop for n in h0.sensor_names])
    cal = result.calibration
    out["u_t"] = result.input.t
    out["u"] = cal.apply(result.input.u) if cal is not None else result.input.u
    out["u_logged"] = result.input.u
    out["position_t"], out["position"] = result.log["position"].valid_samples()
    if "true_wrench" in result.log:
        out["true_wrench_t"], out["true_wrench"] = result.log["true_wrench"].valid_samples()
    here = result.calibration_fitted and cal is not None and cal.window_s is not None
    out["calibration_window"] = np.array(cal.window_s if here and cal is not None else [], dtype=np.float64)
    out["windows"] = np.array(result.windows, dtype=np.float64).reshape(-1, 2)
    out["contact"] = np.array(result.contact, dtype=np.float64).reshape(-1, 2)
    return out


# The deflate level of timeseries.npz: 1, the fastest (numpy's savez_compressed takes zlib's
# default, 6, for a file 5 to 10 % smaller in a few times the time).
NPZ_COMPRESSLEVEL = 1


# Each array goes into timeseries.npz in blocks of whole rows of about this many bytes: numpy's
# own writer passes 16 MiB blocks through two copies, which was the largest passing use of
# memory of a long log's replay (61 MiB for a 910 000-row CSV).
NPZ_BLOCK_BYTES = 1 << 20


def save_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """``arrays`` as a compressed ``.npz`` at ``path`` (what :func:`numpy.savez_compressed`
    writes, at deflate level :data:`NPZ_COMPRESSLEVEL`; :func:`numpy.load` reads it), each
    array through :func:`write_npy`."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=NPZ_COMPRESSLEVEL) as z:
        for name, a in arrays.items():
            with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                write_npy(f, np.asanyarray(a))


def write_npy(f: Any, a: np.ndarray, block_bytes: int = NPZ_BLOCK_BYTES) -> None:
    """``a`` in the ``.npy`` format into the binary stream ``f``: the bytes
    :func:`numpy.lib.format.write_array` writes for a C-ordered array, from blocks of whole
    rows of about ``block_bytes`` (each made contiguous on its own: a view of a contiguous
    array is not copied). A 0-d or Fortran-ordered array, or one of objects or records, goes
    to numpy's writer."""
    fmt = np.lib.format
    fortran = a.flags.f_contiguous and not a.flags.c_contiguous
    if a.dtype.hasobject or a.dtype.fields is not None or a.ndim == 0 or fortran:
        fmt.write_array(f, a, allow_pickle=False)
        return
    header = fmt.header_data_from_array_1_0(a)
    fmt.write_array_header_1_0(f, header)
    row_bytes = a[0].nbytes if a.shape[0] else 0
    rows = max(1, block_bytes // row_bytes) if row_bytes else max(1, a.shape[0])
    for i in range(0, a.shape[0], rows):
        f.write(np.ascontiguousarray(a[i : i + rows]).data)


def write_outputs(result: ReplayResult, out_dir: Path, figures: bool = True,
                  info: Mapping[str, Any] | None = None, pool: DrawingPool | None = None) -> list[Path]:
    """``timeseries.npz``, ``replay.json`` (``info``, default :func:`summary` of ``result``),
    ``calibration.json`` (with a calibration) and the figures (drawn by ``pool``'s helper when
    it has started, see :func:`qukf.replay.drawing.drawing_pool`, while the files are written),
    all written into a folder beside ``out_dir`` and then moved into it: on an error nothing of
    this replay is left in ``out_dir``. Returns the paths written."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir) as (tmp, names):
        ts = timeseries(result)
        info = summary(result) if info is None else info
        pending = None
        if figures:
            if pool is None or not pool.takes(nbytes(ts)):
                pool = None
                import qukf.replay.figures  # noqa: F401  (once here, not in each worker forked at the drawing)
            pending = start_drawing({f: partial(draw_figure, f, ts, info, tmp / f) for f in FIGURES},
                                    figure_workers(drawing.FIGURE_WORKERS), pool)
        save_npz(tmp / "timeseries.npz", ts)
        names.append("timeseries.npz")
        write_json_atomic(tmp / "replay.json", info)
        names.append("replay.json")
        if result.calibration is not None:
            cal_json = result.calibration.to_json()
            if not result.calibration_fitted:
                cal_json["applied_to"] = log_name(result.log)
            write_json_atomic(tmp / "calibration.json", cal_json)
            names.append("calibration.json")
        if pending is not None:
            pending.finish()
            names += FIGURES
    return [out_dir / n for n in names]


def report_text(result: ReplayResult, info: Mapping[str, Any]) -> str:
    """What ``qukf replay`` prints: the log, the counts, the calibration, each estimator's
    windows (mean and RMS of force and torque), its wall time."""
    c = result.stream.counts
    lines = [f"{info['log']} ({info['format']}): {info['duration_s']:.3f} s, vehicle {info['vehicle']} "
             f"({result.vehicle.mass_kg:g} kg, {result.vehicle.n_rotors} rotors); input from {result.input.source}"
             + (f"; {result.input.clipped_rows} rows with a rotor thrust clipped at its limit"
                if result.input.clipped_rows else ""),
             f"parse {result.parse_s:.3f} s; estimation from t = {result.stream.t0:.3f} s, "
             f"{result.stream.n_updates} updates, {len(result.stream.events)} events"
             + (f"; timeseries.npz holds one update in {result.record_every} (--record-every 1: all)"
                if result.record_every > 1 else "")]
    for n in result.stream.sensors:
        lines.append(f"  {n:<13} {c.rows[n]:6d} rows, {c.stale[n]:6d} stale (prediction only), "
                     f"{c.dropped[n]:5d} with NaN (dropped)")
    if result.log.truncated_lines:
        lines.append(f"  truncated last line(s) skipped: {result.log.truncated_lines}")
    if result.calibration is not None:
        lines.append(result.calibration.summary())
    for name, e in info["estimators"].items():
        if "lag_s" in e:
            lines.append(f"{name}: smoothed with a lag of {e['lag_s']:g} s, {e['wall_s']:.3f} s wall (the smoother's "
                         f"share); {e['rows_in_last_lag']} rows in the last {e['lag_s']:g} s and "
                         f"{e['smoother']['breaks']} chain breaks (resets) see less than the lag of data")
        else:
            lines.append(f"{name} ({'+'.join(e['sensors'])}): {e['wall_s']:.3f} s wall, NIS inside its 95 % band "
                         f"{e['nis_inside_fraction']:.3f}, {e['rejected_groups']} sensor samples rejected by their "
                         "gate")
        if "tuning" in e:
            lines.append("  " + tuning_line(e["tuning"]))
        for w in e["windows"]:
            lines.append(f"  {w['t0']:.2f}..{w['t1']:.2f} s: force mean {_vec(w['force_mean_n'])} N, "
                         f"RMS {_vec(w['force_rms_n'])} N (world); torque mean {_vec(w['torque_mean_nm'], 4)} N m, "
                         f"RMS {_vec(w['torque_rms_nm'], 4)} N m (body)")
            ref = w.get("reference")
            if ref is not None and ref["points"]:
                cover = "/".join(f"{v:.2f}" for v in ref["band_coverage"].values())
                lines.append(f"    check against m a - R F from the log's own motion: inside the ±{ref['sigmas']:g}σ "
                             f"band {cover} (x/y/z), estimate minus it RMS {_vec(ref['difference_rms_n'])} N")
        if "truth_rmse" in e:
            lines.append("  RMSE against the true wrench: " + ", ".join(
                f"{k} {v:.4g} {'N' if k[0] == 'F' else 'N m'}" for k, v in e["truth_rmse"].items()))
    return "\n".join(lines)


def tuning_line(tuning: Mapping[str, Any]) -> str:
    """One line of an estimator's ``tuning`` (replay.json): each value's standard deviation (the
    square root of a variance or density, the largest component) and its source."""
    parts = []
    for key, v in tuning.items():
        if key == "fit" or not isinstance(v, Mapping):
            continue
        root = key.endswith((".variance", ".q"))
        unit = v["unit"]
        if key.endswith(".q"):
            unit = unit.removeprefix("(").removesuffix(")^2/s") + "/√s"
        elif root:
            unit = unit.removeprefix("(").removesuffix(")^2")
        value = max(v["value"]) ** 0.5 if root else max(v["value"])
        label = key.removeprefix("sensors.").replace(".variance", " σ").replace(".q", " walk").replace(".sigma0", " σ0")
        parts.append(f"{label} {value:.3g} {unit} ({v['source']})")
    return "tuning: " + ", ".join(parts)


def _vec(v: Sequence[float], digits: int = 3) -> str:
    return "[" + ", ".join(f"{x:+.{digits}f}" for x in v) + "]"
