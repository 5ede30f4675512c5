"""What a run writes and prints: ``timeseries.npz``, ``metrics.json``, ``table.md`` and Figures 3-6
(:mod:`qukf.runs.figures`, drawn only here), and the report (Table III, the convergence times, the
closed loop, the vehicle, the smoothing table).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from qukf._io import atomic_directory, write_atomic, write_json_atomic
from qukf.estimators import ESTIMATOR_NAMES
from qukf.runs import metrics as mx
from qukf.runs.report import convergence_markdown, table_iii_markdown
from qukf.sim.loop import SimResult
from qukf.vehicles import DEFAULT_VEHICLE

# The report names the run's compilation on a line of its own when it took at least this long
# (s); a warm cache's run compiles only the few uncached wrappers, in well under it.
REPORTED_COMPILE_S = 0.5


def write_outputs(result: SimResult, metrics: dict[str, Any], out_dir: Path) -> list[Path]:
    """``timeseries.npz``, ``metrics.json``, ``table.md`` and the four figures into ``out_dir``,
    as one set (:func:`qukf._io.atomic_directory`): a run killed half-way leaves no half-written
    file, and no file of an earlier run beside those of this one. Returns the paths written."""
    with atomic_directory(out_dir) as (tmp, names):
        result.save_npz(tmp / "timeseries.npz")
        write_json_atomic(tmp / "metrics.json", metrics)
        write_atomic(tmp / "table.md", report_markdown(metrics))
        names += ["timeseries.npz", "metrics.json", "table.md"]
        estimators = [result.in_loop] if result.in_loop in ESTIMATOR_NAMES else []
        estimators += [n for n in ESTIMATOR_NAMES if n in result.estimates and n not in estimators]
        from qukf.runs.figures import write_figures  # matplotlib only when figures are drawn

        names += [p.name for p in write_figures(result.to_arrays(), estimators, tmp)]
    return [Path(out_dir) / n for n in names]


def report_markdown(metrics: Mapping[str, Any]) -> str:
    """Table III and the convergence table, as written to ``table.md`` and printed."""
    cl = metrics["closed_loop"]
    sensors = metrics.get("sensors", {}).get("set", "paper")
    on = "" if sensors == "paper" else f", sensors {sensors}"
    # The paper's numbers belong to its vehicle: another vehicle's table has none of them.
    published = metrics.get("vehicle", {}).get("name", DEFAULT_VEHICLE) == DEFAULT_VEHICLE
    return (
        f"RMSE on the scenario, seed {metrics['seed']}, {metrics['in_loop']} in the loop{on}"
        + (" (the published columns are the paper's own numbers, for reference; the others are this run)"
           if published else "") + "\n\n"
        + table_iii_markdown(metrics["filters"], published)
        + "\nConvergence after each wrench ramp (t_c: from then on the error stays within "
        f"{100 * mx.CONVERGENCE_FRACTION:g} % of the ramp's height) and time per update\n\n"
        + convergence_markdown(metrics["filters"])
        + ("" if sensors == "paper" else
           "(with the IMU, the time per update is that of one sample time T: its IMU samples and the pose)\n")
        + f"\nClosed loop: RMS tracking error {cl['tracking_rms_m']:.4f} m, peak rotor thrust "
        f"{cl['peak_rotor_thrust_n']:.2f} N of {cl['rotor_limit_n']:.2f} N, "
        f"{cl['saturation_steps']} saturated steps, simulation wall time {cl['simulate_wall_s']:.2f} s\n"
        + (f"Compilation (first run only, not in the times above): {cl['compile_s']:.1f} s\n"
           if cl.get("compile_s", 0.0) >= REPORTED_COMPILE_S else "")
        + vehicle_summary(metrics)
        + _smoothing_table(metrics)
    )


def _smoothing_table(metrics: Mapping[str, Any]) -> str:
    if "smoothing" not in metrics:
        return ""
    from qukf.runs.smoothed_estimates import smoothing_markdown

    return "\n" + smoothing_markdown(metrics)


def vehicle_summary(metrics: Mapping[str, Any]) -> str:
    """One line: the vehicle flown and when its rotors last saturated ("" for metrics without it)."""
    v = metrics.get("vehicle")
    if not v:
        return ""
    d, cl = v["description"], metrics["closed_loop"]
    lo = min(r["thrust_min_n"] for r in d["rotor"])
    hi = max(r["thrust_max_n"] for r in d["rotor"])
    last = cl.get("last_saturation_s")
    sat = ("no rotor saturated" if last is None else
           f"rotors last saturated at {last:.2f} s, {cl['saturation_steps_after_1s']} saturated steps after 1 s")
    return f"Vehicle {v['name']}: {d['mass_kg']:g} kg, {d['n_rotors']} rotors of {lo:g}-{hi:g} N; {sat}\n"
