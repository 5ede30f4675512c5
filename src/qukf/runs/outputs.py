"""What a run writes and prints: ``timeseries.npz``, ``metrics.json``, ``table.md`` and Figures 3-6
(:mod:`qukf.runs.figures`, drawn only here), and the report (Table III, the convergence times, the
closed loop, the vehicle, the smoothing table).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from qukf._figure_workers import Drawing, DrawingPool, figure_workers, nbytes, start_drawing
from qukf._io import atomic_directory, write_atomic, write_json_atomic
from qukf.estimators import ESTIMATOR_NAMES
from qukf.runs import metrics as mx
from qukf.runs.report import convergence_markdown, table_iii_markdown
from qukf.sim.loop import SimResult
from qukf.vehicles import DEFAULT_VEHICLE

# The report names the run's compilation on a line of its own when it took at least this long
# (s); a warm cache's run compiles only the few uncached wrappers, in well under it.
REPORTED_COMPILE_S = 0.5


# Worker processes that draw the four figures (at most the number of cores; 1 draws here).
FIGURE_WORKERS = 2
# The figures (those of qukf.runs.figures), the costliest first, so that two workers finish at
# about the same time; sorted, they are in the order of the paper (fig3 .. fig6).
FIGURES_BY_COST = ("fig5_attitude_rates.png", "fig4_position_velocity.png", "fig6_wrench.png", "fig3_trajectory.png")


def _warm_figures() -> None:
    """What a :func:`drawing_pool`'s helper does while the run computes: import the figures'
    module (and so matplotlib) and draw a throw-away figure."""
    from qukf.runs.figures import warm_up

    warm_up()


def drawing_pool() -> DrawingPool:
    """The helper process that will draw a run's figures (in :func:`figure_workers` processes),
    forked now, so that it imports matplotlib while the run computes; give it to
    :func:`write_outputs`, and leave it (a context manager) when done."""
    return DrawingPool(figure_workers(FIGURE_WORKERS), warm=_warm_figures)


def _draw_figure(ts: Mapping[str, Any], names: Sequence[str], out_dir: Path, fname: str) -> None:
    """Draw the figure ``fname`` into ``out_dir`` (a job of :func:`start_figures`: pickled by name
    to the helper, which imports the figures' module, so that this process need not)."""
    from qukf.runs.figures import draw_figure

    draw_figure(ts, names, out_dir, fname)


def write_outputs(result: SimResult, metrics: dict[str, Any], out_dir: Path,
                  pool: DrawingPool | None = None) -> list[Path]:
    """``timeseries.npz``, ``metrics.json``, ``table.md`` and the four figures (drawn by ``pool``'s
    helper when it has started, see :func:`drawing_pool`, while the files are written) into
    ``out_dir``, as one set (:func:`qukf._io.atomic_directory`): a run killed half-way leaves
    no half-written file, and no file of an earlier run beside those of this one. Returns the
    paths written."""
    with atomic_directory(out_dir) as (tmp, names):
        estimators = [result.in_loop] if result.in_loop in ESTIMATOR_NAMES else []
        estimators += [n for n in ESTIMATOR_NAMES if n in result.estimates and n not in estimators]
        drawing, figures = start_figures(result.to_arrays(), estimators, tmp, pool=pool)
        result.save_npz(tmp / "timeseries.npz")
        write_json_atomic(tmp / "metrics.json", metrics)
        write_atomic(tmp / "table.md", report_markdown(metrics))
        names += ["timeseries.npz", "metrics.json", "table.md"]
        drawing.finish()
        names += [p.name for p in figures]
    return [Path(out_dir) / n for n in names]


def start_figures(ts: Mapping[str, Any], names: Sequence[str], out_dir: Path, *, workers: int | None = None,
                  pool: DrawingPool | None = None) -> tuple[Drawing, list[Path]]:
    """Start drawing the four figures of the time series ``ts`` (:meth:`SimResult.to_arrays`)
    into ``out_dir``; ``names`` are the estimators, in-loop first. They are drawn by ``pool``'s
    helper when it has started (and the data fits it), else by ``workers`` processes forked at
    :meth:`~qukf._figure_workers.Drawing.finish` (default :data:`FIGURE_WORKERS`; at most the
    cores; 1: in this process); the files are the same either way. Returns the drawing (finish
    it) and the paths, in the paper's order."""
    if pool is None or not pool.takes(nbytes(ts)):
        pool = None
        import qukf.runs.figures  # noqa: F401  (once here, not in each worker forked at the drawing)
    drawing = start_drawing({f: partial(_draw_figure, ts, names, out_dir, f) for f in FIGURES_BY_COST},
                            figure_workers(FIGURE_WORKERS if workers is None else workers), pool)
    return drawing, [Path(out_dir) / f for f in sorted(FIGURES_BY_COST)]


def draw_figures(ts: Mapping[str, Any], names: Sequence[str], out_dir: Path, *, workers: int | None = None,
                 pool: DrawingPool | None = None) -> list[Path]:
    """The four figures of :func:`start_figures`, drawn; their paths, in the paper's order."""
    drawing, paths = start_figures(ts, names, out_dir, workers=workers, pool=pool)
    drawing.finish()
    return paths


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
