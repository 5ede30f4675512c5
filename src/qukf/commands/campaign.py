"""``qukf campaign``: many seeded runs on Dask, their statistics and the paper's claims tested."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from qukf.configio import ConfigError
from qukf.evaluation.campaign import (
    DEFAULT_OUT,
    DEFAULT_RUNS,
    DEFAULT_SEED,
    ESTIMATORS,
    IN_LOOP_CHOICES,
    CampaignError,
    CampaignSpec,
    replay_run,
    run_campaign,
    stored_runs,
    summary_markdown,
    with_campaign_vehicle,
)
from qukf.runs.run import (
    DEFAULT_IN_LOOP,
    RunConfig,
    load_run_config,
    scenario_or_default,
    with_sensors,
)
from qukf.sensors import SENSOR_SETS

# --------------------------------------------------------------------------------------------
# The command line.
# --------------------------------------------------------------------------------------------


def add_parser(sub: Any) -> None:
    """Add the ``campaign`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("campaign", help="many seeded runs on Dask: statistics and the paper's claims tested")
    p.add_argument("--runs", type=int, help=f"number of runs (default {DEFAULT_RUNS})")
    p.add_argument("--estimators",
                   help=f"comma-separated estimators beside the one in the loop (default: {','.join(ESTIMATORS)})")
    p.add_argument("--in-loop", help=f"estimator feeding the controllers (default {DEFAULT_IN_LOOP}), one of: "
                   f"{', '.join(IN_LOOP_CHOICES)}")
    p.add_argument("--sensors", help=f"sensor set, one of {', '.join(SENSOR_SETS)} (default: the configuration's, "
                   "paper)")
    p.add_argument("--vehicle", help="vehicle: a preset name (see qukf vehicles) or a vehicle file (default: the "
                   "configuration's, transport); without --scenario the default scenario is scaled to it")
    p.add_argument("--config", type=Path, help="run configuration (TOML), as for qukf simulate; default: built-in")
    p.add_argument("--duration", type=float, help="seconds of the scenario per run (default: the configuration's)")
    p.add_argument("--scenario", type=Path, help="human-guidance scenario (TOML); default: built-in")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: a local cluster of this "
                   "machine's cores)")
    p.add_argument("--seed", type=int, help=f"run i draws from default_rng([seed, i]) (default {DEFAULT_SEED})")
    p.add_argument("--randomise", action="store_true",
                   help="a robustness campaign: each run draws, from its seed, its vehicle (mass and inertia "
                   "x0.7-1.3, rotor limits), sensor noise (x0.5-2), faults (dropouts, outliers), initial errors and "
                   "a wrench profile of steps, ramps and sinusoids within the vehicle's margin, and records "
                   "non-finite states, divergence (attitude error above 10 deg, or force error above 5 N, for 1 s) "
                   "and exceptions (not with --scenario)")
    p.add_argument("--replay-run", type=int, metavar="RUN",
                   help="fly run RUN (0 .. runs-1) of the randomised campaign in --out again, with its settings: "
                   "print what it drew and its robustness, compare it with its stored record, and write its "
                   "qukf simulate outputs into OUT/replay-run-RUN/ (no other run option)")
    p.add_argument("--attitude", type=Path, help="attitude.json of qukf study attitude, for claim C4")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument("--resume", action="store_true", help="complete the campaign in --out: run only the missing runs")
    p.add_argument("--repair", action="store_true", help="with --resume: compute damaged run files again and start a "
                   "damaged sessions.json over")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def spec_from_args(args: argparse.Namespace) -> CampaignSpec:
    """The :class:`CampaignSpec` of the command line's options."""
    if args.randomise and args.scenario is not None:
        raise CampaignError("--scenario: a randomised campaign (--randomise) draws each run's wrench profile; "
                            "leave --scenario out")
    config = load_run_config(args.config) if args.config is not None else RunConfig()
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0.0):
            raise CampaignError(f"--duration: must be a positive number of seconds, got {args.duration}")
        config = dataclasses.replace(config, duration_s=args.duration)
    try:
        config = with_sensors(with_campaign_vehicle(config, args.vehicle), args.sensors)
    except ConfigError as exc:
        raise CampaignError(f"--sensors: {exc}") from None
    names = ",".join(ESTIMATORS) if args.estimators is None else args.estimators
    estimators = tuple(n.strip() for n in names.split(",") if n.strip())
    return CampaignSpec(runs=DEFAULT_RUNS if args.runs is None else args.runs,
                        seed=DEFAULT_SEED if args.seed is None else args.seed, estimators=estimators,
                        in_loop=DEFAULT_IN_LOOP if args.in_loop is None else args.in_loop, config=config,
                        scenario=scenario_or_default(args.scenario, config), randomise=args.randomise)


# The options that say what a campaign's runs are, or how to run them: a replayed run takes the
# campaign's own settings, so none of them goes with --replay-run.
RUN_OPTIONS = ("runs", "estimators", "in_loop", "sensors", "vehicle", "config", "duration", "scenario", "scheduler",
               "seed", "attitude", "resume", "repair")


def replay_command(args: argparse.Namespace) -> int:
    """``qukf campaign --replay-run RUN``: fly the run again, print what it drew, its robustness
    and whether it reproduces its stored record, and the files written."""
    import sys

    given = [f"--{o.replace('_', '-')}" for o in RUN_OPTIONS if getattr(args, o) not in (None, False)]
    if given:
        raise CampaignError(f"--replay-run: flies the run with the settings of the campaign in --out; leave out "
                            f"{', '.join(given)}")
    replay = replay_run(args.out, args.replay_run, progress=not args.no_progress)
    for line in replay.settings_differences:
        print(f"qukf: note: this qukf differs from the one that made the campaign: {line}", file=sys.stderr)
    print(run_report(replay.record))
    if replay.differences is None:
        print(f"run {args.replay_run} is not stored in {args.out} yet: nothing to compare with")
    elif replay.differences:
        print(f"the rerun differs from the stored record of run {args.replay_run} (timings aside): "
              + "; ".join(replay.differences[:5]) + (f" (and {len(replay.differences) - 5} more)"
                                                     if len(replay.differences) > 5 else ""))
    else:
        print(f"the rerun reproduces the stored record of run {args.replay_run} (timings aside)")
    if replay.paths:
        print("wrote " + ", ".join(str(p) for p in replay.paths))
    return 0


def run_report(record: dict[str, Any]) -> str:
    """A randomised run's record as text: what it drew, then each estimator's robustness."""
    lines = [f"run {record['run']} (seed {record['rng'][0]}): what it drew"]
    d = record["randomised"]
    if d is not None:
        v, f, e, w = d["vehicle"], d["faults"], d["initial_error"], d["wrench"]
        clamped = f" (drawn x{v['thrust_max_factor_drawn']:.3g}, clamped)" if v["thrust_max_clamped"] else ""
        lines += [
            f"  vehicle: mass {v['mass_kg']:.4g} kg (x{v['mass_factor']:.3g}), inertia diagonal "
            f"[{', '.join(f'{j:.4g}' for j in v['inertia_diagonal_kg_m2'])}] kg m^2 "
            f"(x{', x'.join(f'{j:.3g}' for j in v['inertia_diagonal_factors'])}), rotors' thrust_max "
            f"x{v['thrust_max_factor']:.3g}{clamped}",
            "  sensor noise std: " + ", ".join(f"{n} x{x:.3g}" for n, x in d["noise_std_factors"].items()),
            f"  faults: dropouts starting {f['dropout_rate_hz']:.3g} /s per sensor, {f['dropout_mean_s']:.3g} s "
            f"long on average; outliers {f['outlier_probability']:.3g} per sample of {f['outlier_sigma']:.3g} sigma",
            f"  initial error: attitude {e['attitude_deg']:.3g} deg, position {e['position_norm_m']:.3g} m, "
            f"velocity {e['velocity_norm_m_s']:.3g} m/s",
            f"  wrench profile: {len(w['segments'])} segments, |F| at most {w['force_cap_n']:.3g} N, M at most "
            f"[{', '.join(f'{c:.3g}' for c in w['torque_caps_n_m'])}] N m"]
        for seg in w["segments"]:
            freq = f", {seg['frequency_hz']:.3g} Hz" if seg["frequency_hz"] else ""
            lines.append(f"    {seg['name']}: {seg['start_s']:.2f}-{seg['end_s']:.2f} s{freq}, wrench "
                         f"[{', '.join(f'{c:.3g}' for c in seg['wrench'])}] (N, N m)")
    if record["exception"] is not None:
        lines.append(f"robustness: the run raised {record['exception']}")
        return "\n".join(lines)
    rob = record["robustness"]
    lost = rob["lost_control_s"]
    lines.append("robustness:" + ("" if lost is None else f" the vehicle lost control at t = {lost:.2f} s") +
                 (" the simulated truth went non-finite" if rob["truth_non_finite"] else ""))
    for name, entry in rob["estimators"].items():
        verdict = "non-finite" if entry["non_finite"] else "diverged" if entry["diverged"] else "ok"
        errors = (f"max attitude error {_number(entry['max_attitude_error_deg'])} deg, max force error "
                  f"{_number(entry['max_force_error_n'])} N")
        lines.append(f"  {name}: {verdict} ({errors})" + (f": {entry['reason']}" if entry["reason"] else ""))
    return "\n".join(lines)


def _number(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def command(args: argparse.Namespace) -> int:
    """``qukf campaign``: run, summarize, print the claims and the files written."""
    import sys

    if args.replay_run is not None:
        return replay_command(args)
    spec = spec_from_args(args)
    try:
        summary, paths = run_campaign(spec, args.out, args.scheduler, args.resume, args.attitude,
                                      progress=not args.no_progress, repair=args.repair)
    except KeyboardInterrupt:
        n = len(stored_runs(args.out, spec.runs))
        print(f"qukf: interrupted: {n} of {spec.runs} runs stored in {args.out}; the same command with --resume "
              "completes the campaign", file=sys.stderr)
        return 130
    print(summary_markdown(summary))
    per_run = summary["per_run_s"]
    last = summary["sessions"][-1] if summary["runs_this_session"] else None
    print(f"{summary['runs_this_session']} runs this time" + (
        f" in {last['wall_s']:.1f} s on {last['workers']} workers" if last else "") + f"; the campaign's "
        f"{summary['completed']} runs took {summary['wall_s']:.1f} s" +
        (f" ({per_run:.3f} s per run)" if per_run is not None else ""))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
