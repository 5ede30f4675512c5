"""``qukf campaign``: many seeded runs of the human-guidance scenario on Dask, their statistics,
and the paper's claims put to the test.

Run ``i`` of a campaign with seed ``S`` draws every random number from
``numpy.random.default_rng([S, i])``, so each run is reproducible alone and independent of the
others, and of the order in which a cluster finishes them. The runs go to a Dask cluster: by
default a :class:`distributed.LocalCluster` of this machine's cores (worker processes of one
thread each), or an existing one given by its scheduler address; both are reached through
``Client(address)``. The workers are long-lived processes, so each imports qukf and loads the
compiled kernels once, and each run's metrics are computed in the worker; only the metrics
(a few kB) come back. At most :data:`IN_FLIGHT_PER_WORKER` runs per worker are queued at a
time.

Output directory ``DIR``:

* ``settings.json``: everything a run depends on (seed, estimators, the estimator in the loop,
  sensors, vehicle, the full run configuration, the scenario, qukf's version);
* ``sessions.json``: each invocation that computed runs: how many, its wall time (s, a local
  cluster's start and stop included), the workers;
* ``runs/run-000012.json``: run 12's metrics (the ``metrics.json`` layout of ``qukf
  simulate`` without the configuration, which ``settings.json`` holds once) and the wall and
  CPU time (s) of its task in the worker (simulation and scoring), written to a
  temporary name and moved into place as the run finishes, so an interrupted campaign loses no
  finished run and never leaves half a file;
* ``campaign.json``: mean, median and 95 % bootstrap CI (:mod:`qukf.evaluation.stats`) of
  every RMSE entry, of ``t_c`` per component and per ramp, and of the update time, per
  estimator; the paired improvement of each QUKF over the EKF of the same mode; the claims;
* ``claims.md``: the claims table; ``campaign.png``: the wrench RMSE's distribution over the
  runs per estimator, and the paired improvement with its CI.

``--resume`` runs only the runs missing from ``DIR/runs`` and refuses a directory made with
different settings, naming the difference. ``--runs`` itself may differ on resume (run ``i``
depends only on the seed and ``i``): a campaign of 200 runs can be extended to 1000. A damaged
run file (not a run's record) or ``sessions.json`` is refused with one line naming it;
``--resume --repair`` computes such runs again and starts a damaged ``sessions.json`` over.

While a campaign works in ``DIR`` it holds ``DIR/campaign.lock`` (its process id): a second
campaign, or a second ``--resume``, on the same directory is refused with that id. A lock left
by a process that has ended is taken over.

The claims and the rules that decide their verdicts are in the section "Claims" below; every
threshold is a named constant.

**Randomised** (``--randomise``, :attr:`CampaignSpec.randomise`): run ``i`` draws what it flies
(the vehicle, the sensor noise, the faults, the initial errors, the wrench profile;
:mod:`qukf.evaluation.randomise`) from :func:`draw_rng` ``(S, i)``, the first child of its seed
sequence, and flies it with the noise of ``default_rng([S, i])`` as any run. Its record adds
``randomised`` (what was drawn), ``robustness`` (per estimator scored: non-finite, diverged and
why, from :mod:`qukf.evaluation.robustness`; and the flight's: a non-finite truth, when the
vehicle lost control) and ``exception``: an exception inside such a run is caught and recorded
(``metrics`` is then null), so that it does not end the campaign. ``campaign.json`` adds
``robustness`` (the counts over the runs and the worst runs, :func:`robustness_summary`); the
statistics are those of the RMSE and the update time (each run has its own wrench profile, so
the convergence times and the paper's claims are not judged: ``claims`` is empty and
``claims_skipped`` says why), and ``robustness.md`` replaces ``claims.md``. ``settings.json``
records ``randomise``; ``--resume`` refuses to mix the two kinds. :func:`replay_run` flies one
run of such a campaign again from its directory.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import qukf
from qukf._cores import local_cores
from qukf._io import process_alive, write_atomic, write_atomic_with, write_json_atomic
from qukf.configio import ConfigError, jsonable, to_mapping
from qukf.estimators import ESTIMATOR_NAMES
from qukf.evaluation import robustness as rb
from qukf.evaluation import stats as st
from qukf.evaluation.randomise import draw_run, segment_at
from qukf.runs import metrics as mx
from qukf.runs.report import PAPER_TABLE_III, PAPER_UPDATE_MS
from qukf.runs.run import (
    DEFAULT_IN_LOOP,
    RUN_ESTIMATORS,
    RunConfig,
    build_metrics,
    run_scenario,
    scenario_or_default,
    with_seed,
)
from qukf.sim.config import config_from_mapping, with_vehicle
from qukf.sim.loop import SimResult
from qukf.sim.scenario import Scenario

DASK_MISSING = "qukf campaign needs dask: pip install qukf[campaign]"
# Runs per worker queued on the cluster at a time: enough that a worker never waits for the
# next task while the client stores a result, few enough that the scheduler holds little.
IN_FLIGHT_PER_WORKER = 2
# Dask settings of a local cluster (its workers inherit them), to keep Dask's own periodic work
# off the two cores the runs need: no statistical profiler sampling the running task's stack
# every 10 ms, event-loop ticks, system and memory monitors at 1-5 s instead of 20-500 ms, and no
# work stealing (the tasks are alike and few are queued). Idle, a 2-worker cluster then takes
# ~0.7 % of a core instead of ~3 % in the client process and ~2 % in each worker.
LOCAL_DASK_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing": False,
}
DEFAULT_RUNS = 200
DEFAULT_SEED = 0
DEFAULT_OUT = Path("results") / "campaign"
# Largest campaign: run indices stay below the bootstrap's stream key (stats.BOOTSTRAP_STREAM).
MAX_RUNS = 10**9
RUN_DIGITS = 6
SETTINGS_FILE = "settings.json"
SESSIONS_FILE = "sessions.json"
LOCK_FILE = "campaign.lock"
RUNS_DIR = "runs"
# What a stored run record holds (run_one), and what a session's entry in sessions.json holds;
# a randomised run's record holds RANDOMISED_KEYS too.
RECORD_KEYS = ("run", "rng", "task_wall_s", "task_cpu_s", "metrics")
RANDOMISED_KEYS = ("randomised", "robustness", "exception")
# The fields of a record that are wall times, which differ from one execution to the next.
TIMING_KEYS = frozenset({"update_us_median", "simulate_wall_s", "compile_s", "task_wall_s", "task_cpu_s"})
# The folder (inside the campaign's) of a replayed run's outputs: REPLAY_DIR.format(run=i).
REPLAY_DIR = "replay-run-{run}"
METRICS_KEYS = ("filters", "closed_loop")
SESSION_KEYS = ("runs_done", "wall_s", "runs_wall_s", "workers", "runs_total")


class CampaignError(ConfigError):
    """Bad input to a campaign (reported in one line, exit status 2)."""


# --------------------------------------------------------------------------------------------
# Glue to the model/estimator core, all in this section: what a run is.
# --------------------------------------------------------------------------------------------

ESTIMATORS = ESTIMATOR_NAMES  # qukf-paper, qukf-coupled, ekf-paper, ekf-coupled
IN_LOOP_CHOICES = RUN_ESTIMATORS  # truth and the four


def with_campaign_vehicle(config: RunConfig, vehicle: str | None) -> RunConfig:
    """``config`` flying the vehicle ``vehicle`` (a preset name or a vehicle file), if given."""
    try:
        return with_vehicle(config, vehicle)
    except ConfigError as exc:
        raise CampaignError(f"--vehicle: {exc}") from None


def run_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of run ``run``: ``default_rng([seed, run])``."""
    return np.random.default_rng([seed, run])


def draw_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of what randomised run ``run`` flies (:func:`~qukf.evaluation.randomise.draw_run`):
    the first child of the run's seed sequence, ``SeedSequence([seed, run]).spawn(1)[0]``,
    independent of :func:`run_rng` (the run's noise)."""
    return np.random.default_rng(np.random.SeedSequence([seed, run]).spawn(1)[0])


def fly(spec: CampaignSpec, run: int, config: RunConfig, scenario: Scenario,
        progress: bool = False) -> tuple[SimResult, dict[str, Any]]:
    """Run ``run`` of ``spec`` flying ``config`` and ``scenario``: its result and its metrics
    (the ``metrics.json`` layout of ``qukf simulate``)."""
    health: dict[str, dict[str, Any]] = {}
    # One thread per run: the campaign's parallelism is over the runs, one worker per core.
    result, wall_s = run_scenario(config, scenario, spec.in_loop, progress=progress, health_out=health,
                                  estimators=list(spec.estimators), rng=run_rng(spec.seed, run), threads=1)
    return result, build_metrics(result, config, wall_s, health)


def run_one(spec: CampaignSpec, run: int) -> dict[str, Any]:
    """Run ``run`` of ``spec`` and score it (in a worker): the record stored as its file."""
    if spec.randomise:
        return fly_randomised(spec, run)[0]
    wall0, cpu0 = time.perf_counter(), time.process_time()
    _, metrics = fly(spec, run, spec.config, spec.scenario)
    return {"run": run, "rng": [spec.seed, run], "task_wall_s": time.perf_counter() - wall0,
            "task_cpu_s": time.process_time() - cpu0, "metrics": stored_metrics(metrics)}


def stored_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A run's metrics as its record holds them: without the configuration (``settings.json``
    holds the campaign's once), JSON-ready."""
    return jsonable({k: v for k, v in metrics.items() if k != "config"})  # type: ignore[no-any-return]


@dataclass(frozen=True)
class Flown:
    """What a randomised run flew (:func:`fly_randomised`): its configuration and wrench
    profile as drawn, its result and its metrics (with the configuration)."""

    config: RunConfig
    scenario: Scenario
    result: SimResult
    metrics: dict[str, Any]


def robustness_of(result: SimResult, names: Sequence[str], description: Mapping[str, Any]) -> dict[str, Any]:
    """A randomised run's ``robustness``: the flight's (a non-finite truth, when it lost
    control) and each estimator's verdict in ``names`` (:func:`qukf.evaluation.robustness.verdict`),
    its reason followed by what the drawn profile was doing then and whether the vehicle had
    lost control by then."""
    ts = result.to_arrays()
    lost = rb.lost_control_s(ts)
    out: dict[str, Any] = {}
    for name in names:
        entry = rb.verdict(ts, name).record()
        since = entry["since_s"]
        if entry["reason"] is not None and since is not None:
            flight = "" if lost is None or lost > since else f", the vehicle having lost control at t = {lost:.2f} s"
            entry["reason"] += f" ({segment_at(description, since)}{flight})"
        out[name] = entry
    return {"truth_non_finite": rb.truth_non_finite(ts), "lost_control_s": lost, "estimators": out}


def fly_randomised(spec: CampaignSpec, run: int, progress: bool = False) -> tuple[dict[str, Any], Flown | None]:
    """Randomised run ``run`` of ``spec``: draw what it flies from :func:`draw_rng`, fly it, judge
    its robustness. Returns its record and what it flew; an exception on the way is recorded
    (``exception``: its type and message; ``metrics`` null) and what it flew is None."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    names = scored_estimators(spec)
    description: dict[str, Any] | None = None
    try:
        config, scenario, description = draw_run(draw_rng(spec.seed, run), spec.config)
        result, metrics = fly(spec, run, config, scenario, progress)
        robustness = robustness_of(result, names, description)
        flown: Flown | None = Flown(config, scenario, result, metrics)
        exception = None
    except Exception as exc:  # recorded, not raised: the campaign goes on
        exception = f"{type(exc).__name__}: {exc}"
        flown, metrics = None, None
        robustness = {"truth_non_finite": None, "lost_control_s": None, "estimators": {
            n: {"non_finite": None, "diverged": None, "reason": None, "since_s": None, "exception": exception,
                "max_attitude_error_deg": None, "max_force_error_n": None} for n in names}}
    record = {"run": run, "rng": [spec.seed, run], "task_wall_s": time.perf_counter() - wall0,
              "task_cpu_s": time.process_time() - cpu0,
              "metrics": None if metrics is None else stored_metrics(metrics),
              "randomised": jsonable(description), "robustness": jsonable(robustness), "exception": exception}
    return record, flown


def scored_estimators(spec: CampaignSpec) -> list[str]:
    """The estimators a run scores: ``--estimators`` and the one in the loop (unless truth)."""
    names = set(spec.estimators) | ({spec.in_loop} - {"truth"})
    return [n for n in ESTIMATORS if n in names]


# --------------------------------------------------------------------------------------------
# The campaign's settings, its directory, and the runs on the cluster.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a campaign's runs depend on, and how many there are."""

    runs: int = DEFAULT_RUNS
    seed: int = DEFAULT_SEED
    estimators: tuple[str, ...] = ESTIMATORS
    in_loop: str = DEFAULT_IN_LOOP
    config: RunConfig = field(default_factory=RunConfig)
    scenario: Scenario = field(default_factory=lambda: scenario_or_default(None))
    # Each run draws its vehicle, sensor noise, faults, initial errors and wrench profile
    # (qukf.evaluation.randomise); the scenario is then unused.
    randomise: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or not 1 <= self.runs <= MAX_RUNS:
            raise CampaignError(f"--runs: must be a whole number from 1 to {MAX_RUNS}, got {self.runs!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise CampaignError(f"--seed: must be a whole number >= 0, got {self.seed!r}")
        if not self.estimators:
            raise CampaignError("--estimators: name at least one estimator")
        for name in self.estimators:
            if name not in ESTIMATORS:
                raise CampaignError(f"--estimators: unknown estimator {name!r} (choose from: {', '.join(ESTIMATORS)})")
        if len(set(self.estimators)) != len(self.estimators):
            raise CampaignError(f"--estimators: {', '.join(self.estimators)} names one twice")
        if self.in_loop not in IN_LOOP_CHOICES:
            raise CampaignError(f"--in-loop: unknown estimator {self.in_loop!r} "
                                f"(choose from: {', '.join(IN_LOOP_CHOICES)})")
        if self.config.seed != self.seed:  # the record's seed is the campaign's
            object.__setattr__(self, "config", with_seed(self.config, self.seed))

    @property
    def sensors(self) -> str:
        """The name of the runs' sensor set (the configuration's)."""
        return self.config.sensors.set

    @property
    def vehicle(self) -> str:
        """The name of the runs' vehicle (the configuration's)."""
        return self.config.vehicle.name

    def settings(self) -> dict[str, Any]:
        """What ``settings.json`` holds: every input of a run (not the number of runs); a
        randomised campaign's scenario is null (each run draws its own)."""
        return jsonable({"seed": self.seed, "randomise": self.randomise, "estimators": list(self.estimators),
                          "in_loop": self.in_loop, "sensors": self.sensors, "vehicle": self.vehicle,
                          "version": qukf.__version__, "config": to_mapping(self.config),
                          "scenario": None if self.randomise else to_mapping(self.scenario)})


def settings_differences(stored: Any, current: Any, path: str = "") -> list[str]:
    """Where two settings mappings differ, as ``"path: A in the directory, B now"`` lines."""
    if isinstance(stored, dict) and isinstance(current, dict):
        out: list[str] = []
        for k in sorted(set(stored) | set(current), key=str):
            where = f"{path}.{k}" if path else str(k)
            if k not in stored:
                out.append(f"{where}: absent in the directory, {current[k]!r} now")
            elif k not in current:
                out.append(f"{where}: {stored[k]!r} in the directory, absent now")
            else:
                out += settings_differences(stored[k], current[k], where)
        return out
    if isinstance(stored, list) and isinstance(current, list) and len(stored) == len(current):
        return [d for i, (a, b) in enumerate(zip(stored, current, strict=True))
                for d in settings_differences(a, b, f"{path}[{i}]")]
    return [] if stored == current else [f"{path}: {stored!r} in the directory, {current!r} now"]


def run_path(out_dir: Path, run: int) -> Path:
    return out_dir / RUNS_DIR / f"run-{run:0{RUN_DIGITS}d}.json"


def write_json(path: Path, data: Any) -> Path:
    """``data`` as the campaign's JSON (one space of indent), written atomically (:mod:`qukf._io`)."""
    return write_json_atomic(path, data, indent=1)


@contextmanager
def campaign_lock(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir``'s :data:`LOCK_FILE` (this process's id) while the block runs; a
    :class:`CampaignError` naming the other process when a live one holds it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_FILE
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            text = path.read_text(errors="replace").strip() if path.is_file() else ""
            pid = int(text) if text.isdigit() else None
            if pid is not None and process_alive(pid):
                raise CampaignError(f"{out_dir}: another campaign (process {pid}) is working in this directory; "
                                    f"wait for it to end, or stop it") from None
            path.unlink(missing_ok=True)  # left by a process that has ended
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        break
    else:
        raise CampaignError(f"{path}: cannot take the campaign's lock")
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


def record_problem(rec: Any, run: int) -> str | None:
    """What is wrong with ``rec`` as the stored record of run ``run``, or None."""
    if not isinstance(rec, dict):
        return f"holds a {type(rec).__name__}, not a run's record"
    if rec.get("run") != run:
        return f"holds run {rec.get('run')!r}, not {run}"
    randomised = any(k in rec for k in RANDOMISED_KEYS)
    missing = [k for k in RECORD_KEYS + (RANDOMISED_KEYS if randomised else ()) if k not in rec]
    if not missing and isinstance(rec["metrics"], dict):
        missing = [f"metrics.{k}" for k in METRICS_KEYS if k not in rec["metrics"]]
    elif not missing and not (randomised and rec["metrics"] is None and isinstance(rec["exception"], str)):
        missing = ["metrics"]  # only a randomised run that raised has none
    return f"is incomplete (no {', '.join(missing)})" if missing else None


def _read_record(path: Path, run: int) -> tuple[dict[str, Any] | None, str | None]:
    """The record stored at ``path`` for run ``run``, or what is wrong with it."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"is not valid JSON ({exc})"
    problem = record_problem(rec, run)
    return (rec, None) if problem is None else (None, problem)


def damaged_runs(out_dir: Path, runs: int) -> dict[Path, str]:
    """The stored run files of runs ``0 .. runs-1`` that are not a run's record, with why."""
    out = {}
    for i, p in sorted(stored_runs(out_dir, runs).items()):
        _, problem = _read_record(p, i)
        if problem is not None:
            out[p] = problem
    return out


def _damaged_error(path: Path, problem: str, what: str) -> CampaignError:
    return CampaignError(f"{path}: {problem}; pass --resume --repair to {what}")


def stored_runs(out_dir: Path, runs: int) -> dict[int, Path]:
    """The runs ``0 .. runs-1`` already stored in ``out_dir``."""
    found = {}
    for p in (out_dir / RUNS_DIR).glob("run-*.json"):
        stem = p.stem.removeprefix("run-")
        if stem.isdigit() and int(stem) < runs:
            found[int(stem)] = p
    return found


def prepare_directory(spec: CampaignSpec, out_dir: Path, resume: bool, repair: bool = False) -> list[int]:
    """Create or check ``out_dir``; return the runs still to do, in order. On resume, a
    damaged run file is refused, or with ``repair`` removed (its run is done again)."""
    settings_path = out_dir / SETTINGS_FILE
    has_runs = (out_dir / RUNS_DIR).is_dir() and any((out_dir / RUNS_DIR).glob("run-*.json"))
    if resume:
        if not settings_path.is_file():
            raise CampaignError(f"--resume: {out_dir} holds no campaign (no {SETTINGS_FILE})")
        try:
            stored = json.loads(settings_path.read_text())
        except json.JSONDecodeError as exc:
            raise CampaignError(f"--resume: {settings_path} is not valid JSON ({exc})") from None
        if isinstance(stored, dict):
            stored.setdefault("randomise", False)  # written before randomised campaigns existed
            if stored["randomise"] != spec.randomise:
                what = ("a randomised campaign; pass --randomise to resume it" if stored["randomise"] else
                        "a campaign made without --randomise; leave --randomise out to resume it")
                raise CampaignError(f"--resume: {out_dir} holds {what}, or choose another directory")
        diffs = settings_differences(stored, spec.settings())
        if diffs:
            more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
            raise CampaignError(f"--resume: {out_dir} was made with different settings: {'; '.join(diffs[:3])}{more}")
        for stale in (out_dir / RUNS_DIR).glob(".run-*.tmp*"):  # a write cut short by an interruption
            stale.unlink(missing_ok=True)
        for path, problem in damaged_runs(out_dir, spec.runs).items():
            if not repair:
                raise _damaged_error(path, problem, "compute it again")
            path.unlink()
    else:
        if settings_path.exists() or has_runs:
            raise CampaignError(f"--out: {out_dir} holds a campaign already; pass --resume to complete it, "
                                "or choose another directory")
        (out_dir / RUNS_DIR).mkdir(parents=True, exist_ok=True)
        write_json(settings_path, spec.settings())
    done = stored_runs(out_dir, spec.runs)
    return [i for i in range(spec.runs) if i not in done]


def _distributed() -> Any:
    """The ``distributed`` module, or a one-line error naming the extra to install."""
    try:
        import distributed
    except ImportError:
        raise CampaignError(DASK_MISSING) from None
    return distributed


@dataclass(frozen=True)
class Session:
    """What one invocation did: runs computed, the wall time (s) of the whole session (a local
    cluster's start and stop included), the workers used, and the wall time (s) from the first
    run submitted to the last stored."""

    runs_done: int
    wall_s: float
    workers: int
    runs_wall_s: float = 0.0


def execute(spec: CampaignSpec, todo: Sequence[int], out_dir: Path, address: str,
            progress: bool = True) -> Session:
    """Compute the runs ``todo`` on the cluster at ``address``, storing each as it finishes.

    A run that fails stops the campaign: no further run is started, the ones already running
    are stored when they finish, and a :class:`CampaignError` names the failure.
    """
    distributed = _distributed()
    from tqdm import tqdm

    t_session = time.perf_counter()
    done = 0
    failure: str | None = None
    with distributed.Client(address) as client:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        [spec_f] = client.scatter([spec], broadcast=True)
        t_runs = time.perf_counter()
        pending = list(todo)[::-1]  # pop() from the end: lowest run first
        window = IN_FLIGHT_PER_WORKER * workers

        def submit() -> Any:
            return client.submit(run_one, spec_f, pending.pop(), pure=False)

        queue = distributed.as_completed([submit() for _ in range(min(window, len(pending)))])
        bar = tqdm(total=spec.runs, initial=spec.runs - len(todo), desc="campaign", unit="run", disable=not progress,
                   smoothing=0.1)
        try:
            for fut in queue:
                try:
                    record = fut.result()
                except Exception as exc:  # a run failed in its worker
                    failure = failure or f"{type(exc).__name__}: {exc}"
                    pending.clear()
                    continue
                finally:
                    fut.release()
                write_json(run_path(out_dir, int(record["run"])), record)
                done += 1
                bar.update(1)
                if pending and failure is None:
                    queue.add(submit())
        finally:
            bar.close()
        runs_wall_s = time.perf_counter() - t_runs
    if failure is not None:
        raise CampaignError(f"a run failed ({failure}); {done} runs stored this time, "
                            "fix the cause and pass --resume to complete the campaign")
    return Session(done, time.perf_counter() - t_session, workers, runs_wall_s)


@contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """Start the local cluster's processes with SIGINT ignored (a process started with a signal
    ignored keeps it ignored): a Ctrl-C to the terminal's process group then reaches this
    process alone, which stops the cluster and says so in one line, instead of every worker
    printing its traceback. This process's own handler is put back once they have started."""
    if os.name != "posix" or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def run_on_cluster(spec: CampaignSpec, todo: Sequence[int], out_dir: Path, scheduler: str | None,
                   progress: bool = True) -> Session:
    """:func:`execute` on the scheduler ``scheduler``, or on a fresh local cluster of this
    machine's cores (processes of one thread each) when it is None."""
    if not todo:
        return Session(0, 0.0, 0)
    distributed = _distributed()
    if scheduler is not None:
        return execute(spec, todo, out_dir, scheduler, progress)
    import logging

    import dask

    t0 = time.perf_counter()
    workers = min(local_cores(), len(todo))
    with dask.config.set(LOCAL_DASK_CONFIG):
        with _workers_ignore_ctrl_c():
            # Its processes' own logs stay quiet (CRITICAL only): a run that fails reaches this
            # process through its future, and a Ctrl-C would otherwise make every worker log the
            # scheduler it lost.
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               dashboard_address=":0", silence_logs=logging.CRITICAL)
        with cluster:
            session = execute(spec, todo, out_dir, cluster.scheduler_address, progress)
    return dataclasses.replace(session, wall_s=time.perf_counter() - t0)


def load_records(out_dir: Path, runs: int) -> list[dict[str, Any]]:
    """The stored records of runs ``0 .. runs-1``, in run order."""
    records = []
    for i, p in sorted(stored_runs(out_dir, runs).items()):
        rec, problem = _read_record(p, i)
        if rec is None:
            raise _damaged_error(p, str(problem), "compute it again")
        records.append(rec)
    return records


def load_sessions(out_dir: Path, repair: bool = False) -> list[dict[str, Any]]:
    """The sessions of ``sessions.json`` (none before the first); a damaged file is refused, or
    with ``repair`` started over."""
    path = out_dir / SESSIONS_FILE
    if not path.is_file():
        return []
    try:
        sessions = json.loads(path.read_text())
        problem = None
        if not isinstance(sessions, list) or not all(isinstance(x, dict) and all(k in x for k in SESSION_KEYS)
                                                       for x in sessions):
            problem = "is not a list of sessions"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"is not valid JSON ({exc})"
    if problem is None:
        return sessions  # type: ignore[no-any-return]
    if repair:
        return []
    raise _damaged_error(path, problem, "start it over (the earlier sessions' wall times are then not counted)")


# --------------------------------------------------------------------------------------------
# Statistics over the runs.
# --------------------------------------------------------------------------------------------


def _value(v: Any) -> float:
    """A stored number: JSON's null (a non-converged t_c, a non-finite RMSE) becomes inf."""
    return float("inf") if v is None else float(v)


def column_stats(matrix: np.ndarray, labels: Sequence[str], seed: int) -> dict[str, Any]:
    """:func:`stats.summarize_columns` of each column over its finite rows (``n`` of them;
    ``None`` when there are none); every column's bootstrap starts from the campaign's
    generator, so columns with the same rows share the resamples."""
    finite = np.isfinite(matrix)
    groups: dict[bytes, list[int]] = {}  # columns finite in the same rows share one bootstrap
    for j in range(len(labels)):
        groups.setdefault(finite[:, j].tobytes(), []).append(j)
    out: dict[str, Any] = dict.fromkeys(labels)
    for cols in groups.values():
        rows = finite[:, cols[0]]
        if rows.any():
            stats = st.summarize_columns(matrix[np.ix_(rows, cols)], st.bootstrap_rng(seed))
            out.update({labels[j]: x for j, x in zip(cols, stats, strict=True)})
    return out


def convergence_stats(records: Sequence[Mapping[str, Any]], name: str, field_: str, seed: int) -> dict[str, Any]:
    """``t_c`` (``field_`` "t_c" or "t_c_raw") of estimator ``name`` over the runs: per
    component and their mean, and per ramp, the statistics over the runs in which it
    converged with the fraction of runs that did; over all runs and ramps, the fraction of
    ramps that converged and that converged within the paper's 0.45 s."""
    filters = [r["metrics"]["filters"][name] for r in records]
    if not filters[0]["t_c_ramps"]:  # nothing to judge: the runs hold no ramp of the true wrench
        return {"runs_converged_fraction": {}, "ramps_converged_fraction": None,
                "ramps_within_paper_fraction": None, "ramps": []}
    summary_key = "t_c" if field_ == "t_c" else "t_c_raw"
    comps = list(filters[0][summary_key])
    per_comp = np.array([[_value(f[summary_key][c]) for c in comps] for f in filters])
    ramps0 = filters[0]["t_c_ramps"]
    for i, f in enumerate(filters):
        if [(r["component"], r["t_end"]) for r in f["t_c_ramps"]] != [(r["component"], r["t_end"]) for r in ramps0]:
            raise CampaignError(f"run {records[i]['run']}: its ramps differ from run {records[0]['run']}'s")
    per_ramp = np.array([[_value(r[field_]) for r in f["t_c_ramps"]] for f in filters]).reshape(len(filters), -1)
    out: dict[str, Any] = column_stats(per_comp, comps, seed)
    out["runs_converged_fraction"] = {c: float(np.mean(np.isfinite(per_comp[:, j]))) for j, c in enumerate(comps)}
    out["ramps_converged_fraction"] = float(np.mean(np.isfinite(per_ramp)))
    out["ramps_within_paper_fraction"] = float(np.mean(per_ramp < C2_PAPER_T_C_S))
    ramp_stats = column_stats(per_ramp, [str(j) for j in range(per_ramp.shape[1])], seed)
    out["ramps"] = [{"component": r["component"], "t_end": r["t_end"], "window_end_s": r.get("window_end_s"),
                     "converged_fraction": float(np.mean(np.isfinite(per_ramp[:, j]))),
                     "t_c": ramp_stats[str(j)]} for j, r in enumerate(ramps0)]
    return out


def rmse_matrix(records: Sequence[Mapping[str, Any]], name: str) -> np.ndarray:
    """(runs, 16) RMSE of estimator ``name``, columns in the order of ``metrics.RMSE_UNITS``."""
    return np.array([[_value(r["metrics"]["filters"][name]["rmse"][c]) for c in mx.RMSE_UNITS] for r in records])


def estimator_stats(records: Sequence[Mapping[str, Any]], name: str, seed: int,
                    convergence: bool = True) -> dict[str, Any]:
    """The ``estimators.NAME`` entry of ``campaign.json``; without ``convergence`` (the runs of
    a randomised campaign, each with its own ramps) no ``t_c`` entries."""
    update = np.array([_value(r["metrics"]["filters"][name]["update_us_median"]) for r in records])
    out = {"rmse": column_stats(rmse_matrix(records, name), list(mx.RMSE_UNITS), seed),
           "update_us": column_stats(update[:, None], ["median_per_run"], seed)["median_per_run"]}
    if convergence:
        out |= {"t_c": convergence_stats(records, name, "t_c", seed),
                "t_c_raw": convergence_stats(records, name, "t_c_raw", seed)}
    return out


def improvements(records: Sequence[Mapping[str, Any]], names: Sequence[str], seed: int) -> dict[str, Any]:
    """Per mode with both filters: the paired improvement of the QUKF over the EKF of that mode
    per RMSE entry (seeds where both RMSEs are finite and the EKF's is positive)."""
    out: dict[str, Any] = {}
    for mode in ("coupled", "paper"):
        q_name, e_name = f"qukf-{mode}", f"ekf-{mode}"
        if q_name not in names or e_name not in names:
            continue
        q, e = rmse_matrix(records, q_name), rmse_matrix(records, e_name)
        ok = np.isfinite(q) & np.isfinite(e) & (e > 0.0)
        if ok.all():
            cols = st.improvement_columns(e, q, st.bootstrap_rng(seed))
            out[mode] = dict(zip(mx.RMSE_UNITS, cols, strict=True))
            continue
        out[mode] = {c: (st.improvement_summary(e[ok[:, j], j], q[ok[:, j], j], st.bootstrap_rng(seed))
                         if ok[:, j].any() else None) for j, c in enumerate(mx.RMSE_UNITS)}
    return out


# --------------------------------------------------------------------------------------------
# Claims: the paper's numbers, ours, and the rules that decide each verdict.
#
# A 95 % CI is compared with the claim's threshold: the claim is "confirmed" when the whole
# interval lies on the claim's side, "contradicted" when the whole interval lies on the other
# side, and "not reproduced" when it straddles the threshold (or the evidence is mixed). A claim
# over several components holds in a mode when it holds for every component (contradicted when
# contradicted for every one). It is judged in each QUKF mode the campaign ran, giving the paper
# the benefit of the doubt: confirmed if confirmed in some mode, contradicted only if
# contradicted in all. "not tested" when the campaign has nothing to judge it by.
# --------------------------------------------------------------------------------------------

CONFIRMED, NOT_REPRODUCED, CONTRADICTED, NOT_TESTED = "confirmed", "not reproduced", "contradicted", "not tested"
# C1: the paper's abstract claims RMSE reductions of 18-80 %; Table III gives >= 18 % on the
# components below (from PAPER_TABLE_III) and 4.8 % (Fx) and -48 % (Fy) on the other two.
C1_MIN_IMPROVEMENT_PCT = 18.0
C1_PAPER_TORQUE_PCT = 79.41
# C2: "the average convergence time t_c < 0.45 s". A run's t_c is the mean over the components
# of the mean over their ramps (inf when a ramp never settles). Confirmed needs this fraction of
# runs with every ramp settled and the CI of their mean t_c below 0.45 s; fewer than
# C2_MIN_RUNS_CONVERGED of the runs settling every ramp contradicts the claim.
C2_PAPER_T_C_S = 0.45
C2_CONFIRM_RUNS_CONVERGED = 0.95
C2_MIN_RUNS_CONVERGED = 0.50
# C3: 0.7656 ms per update (MATLAB, i7-1355U): our median per run against it.
C3_PAPER_UPDATE_US = PAPER_UPDATE_MS * 1000.0
# C4: all-attitude estimation without Euler angles' singularity (qukf study attitude): the QUKF
# must diverge in at most this fraction of the runs, and the Euler-angle UKF fail in at least
# C4_EULER_FAIL_FRACTION of them or have C4_RMSE_RATIO times the QUKF's attitude RMSE (CIs
# apart); the QUKF diverging in C4_EULER_FAIL_FRACTION of the runs contradicts it.
C4_MAX_QUKF_DIVERGED_FRACTION = 0.0
C4_EULER_FAIL_FRACTION = 0.5
C4_RMSE_RATIO = 2.0
# C5: "a force RMSE of about 0.01 N": "about" read as within a factor C5_FACTOR.
C5_PAPER_FORCE_RMSE_N = 0.01
C5_FACTOR = 2.0
FORCE_NAMES = ("Fx", "Fy", "Fz")
QUKF_MODES = ("paper", "coupled")

C1_COMPONENTS = tuple(c for c, (e, q) in PAPER_TABLE_III.items()
                      if mx.improvement_percent(e, q) >= C1_MIN_IMPROVEMENT_PCT)


def interval_verdict(ci: Sequence[float] | None, threshold: float, claim_below: bool) -> str:
    """The verdict on "the value is below (``claim_below``) or above ``threshold``" from a 95 %
    CI ``(low, high)``: entirely on the claim's side, entirely on the other, or straddling."""
    if ci is None or ci[0] is None or ci[1] is None:
        return NOT_TESTED
    low, high = float(ci[0]), float(ci[1])
    holds, fails = (high < threshold, low > threshold) if claim_below else (low > threshold, high < threshold)
    return CONFIRMED if holds else CONTRADICTED if fails else NOT_REPRODUCED


def all_of(verdicts: Iterable[str]) -> str:
    """A claim over several components: confirmed (or contradicted) only if every one is."""
    vs = [v for v in verdicts if v != NOT_TESTED]
    if not vs:
        return NOT_TESTED
    if all(v == CONFIRMED for v in vs):
        return CONFIRMED
    if all(v == CONTRADICTED for v in vs):
        return CONTRADICTED
    return NOT_REPRODUCED


def best_of(verdicts: Iterable[str]) -> str:
    """A claim judged in several modes: confirmed if in one, contradicted only if in all."""
    vs = [v for v in verdicts if v != NOT_TESTED]
    if not vs:
        return NOT_TESTED
    if CONFIRMED in vs:
        return CONFIRMED
    if all(v == CONTRADICTED for v in vs):
        return CONTRADICTED
    return NOT_REPRODUCED


def _ci(ci: Sequence[float | None], fmt: str = "{:.4g}") -> str:
    return "[" + ", ".join("—" if c is None else fmt.format(c) for c in ci) + "]"


def _modes(estimators: Mapping[str, Any]) -> list[str]:
    return [m for m in QUKF_MODES if f"qukf-{m}" in estimators]


def claim_c1(improvement: Mapping[str, Any]) -> dict[str, Any]:
    paper = f"{C1_MIN_IMPROVEMENT_PCT:g}-80 % lower RMSE than an EKF ({C1_PAPER_TORQUE_PCT} % on M_hz)"
    base = {"id": "C1", "claim": "the QUKF lowers the RMSE against an EKF by 18-80 %", "paper": paper}
    if not improvement:
        return {**base, "ours": "—", "verdict": NOT_TESTED,
                "reason": "the campaign ran no QUKF with the EKF of the same mode"}
    parts, reasons, verdicts = [], [], []
    for mode, imp in improvement.items():
        per = {c: interval_verdict(imp[c]["ci95_pct"] if imp.get(c) else None, C1_MIN_IMPROVEMENT_PCT, False)
               for c in C1_COMPONENTS}
        verdicts.append(all_of(per.values()))
        means = [imp[c]["mean_pct"] for c in C1_COMPONENTS if imp.get(c)]
        mz = imp.get("Mz")
        mz_text = f"M_hz {mz['mean_pct']:+.3g} % {_ci(mz['ci95_pct'], '{:+.3g}')}" if mz else "M_hz —"
        spread = f"{min(means):+.3g} to {max(means):+.3g} %" if means else "—"
        parts.append(f"{mode}: {mz_text}; mean improvement on the {len(means)} components {spread}")
        n_above = sum(v == CONFIRMED for v in per.values())
        n_below = sum(v == CONTRADICTED for v in per.values())
        reasons.append(f"{mode}: CI above {C1_MIN_IMPROVEMENT_PCT:g} % on {n_above}, below on {n_below} "
                       f"of {len(per)} components")
    return {**base, "ours": "; ".join(parts), "verdict": best_of(verdicts),
            "reason": "; ".join(reasons) + " (paired per seed, same measurement stream)"}


def claim_c2(estimators: Mapping[str, Any]) -> dict[str, Any]:
    base = {"id": "C2", "claim": "the wrench converges within t_c < 0.45 s", "paper": f"t_c < {C2_PAPER_T_C_S:g} s"}
    modes = _modes(estimators)
    if not modes:
        return {**base, "ours": "—", "verdict": NOT_TESTED, "reason": "the campaign ran no QUKF"}
    parts, reasons, verdicts = [], [], []
    for mode in modes:
        tc = estimators[f"qukf-{mode}"]["t_c"]
        raw = estimators[f"qukf-{mode}"]["t_c_raw"]
        if not tc["ramps"]:
            verdicts.append(NOT_TESTED)
            reasons.append(f"{mode}: the runs hold no ramp of the true wrench (too short for the scenario?)")
            continue
        frac = tc["runs_converged_fraction"]["mean"]
        mean = tc.get("mean")
        if frac < C2_MIN_RUNS_CONVERGED:
            v = CONTRADICTED
            why = f"every ramp settled in only {100 * frac:.0f} % of the runs"
        elif mean is None:
            v = NOT_REPRODUCED
            why = "no run settled every ramp"
        else:
            v = interval_verdict(mean["ci95"], C2_PAPER_T_C_S, True)
            if v == CONFIRMED and frac < C2_CONFIRM_RUNS_CONVERGED:
                v = NOT_REPRODUCED
            why = f"every ramp settled in {100 * frac:.0f} % of the runs, mean t_c {_ci(mean['ci95'])} s among them"
        verdicts.append(v)
        mean_text = (f"mean t_c {mean['mean']:.3g} s {_ci(mean['ci95'], '{:.3g}')} over the {mean['n']} runs "
                     f"({100 * frac:.0f} %) that settled every ramp" if mean else "no run settled every ramp")
        parts.append(f"{mode}: {mean_text}; of all ramps, {100 * tc['ramps_converged_fraction']:.0f} % settled, "
                     f"{100 * tc['ramps_within_paper_fraction']:.0f} % within {C2_PAPER_T_C_S:g} s "
                     f"(raw error: {100 * raw['ramps_converged_fraction']:.0f} %, "
                     f"{100 * raw['ramps_within_paper_fraction']:.0f} %)")
        reasons.append(f"{mode}: {why}")
    return {**base, "ours": "; ".join(parts) or "—", "verdict": best_of(verdicts),
            "reason": "; ".join(reasons) + f" ({100 * mx.CONVERGENCE_FRACTION:g} % band, "
            f"{mx.CONVERGENCE_SMOOTHING_S:g} s trailing mean, {mx.CONVERGENCE_DWELL_S:g} s dwell)"}


def claim_c3(estimators: Mapping[str, Any]) -> dict[str, Any]:
    base = {"id": "C3", "claim": "0.7656 ms per update", "paper": f"{PAPER_UPDATE_MS} ms (MATLAB, i7-1355U)"}
    modes = _modes(estimators)
    if not modes:
        return {**base, "ours": "—", "verdict": NOT_TESTED, "reason": "the campaign ran no QUKF"}
    verdicts, parts = [], []
    for mode in modes:
        u = estimators[f"qukf-{mode}"]["update_us"]
        verdicts.append(interval_verdict(u["ci95"], C3_PAPER_UPDATE_US, True))
        parts.append(f"{mode}: {u['mean'] / 1000:.4f} ms {_ci([c / 1000 for c in u['ci95']])}")
    return {**base, "ours": "; ".join(parts) + " (median per run, in the closed loop)", "verdict": best_of(verdicts),
            "reason": "our compiled QUKF on this machine against the paper's MATLAB on its laptop: "
                      "at least as fast, not a like-for-like comparison"}


def claim_c4(attitude: Mapping[str, Any] | None) -> dict[str, Any]:
    base = {"id": "C4", "claim": "singularity-free, all-attitude estimation, which Euler angles cannot give",
            "paper": "qualitative (no number)"}
    if attitude is None:
        return {**base, "ours": "—", "verdict": NOT_TESTED,
                "reason": "this campaign did not test it (run qukf study attitude and pass --attitude FILE)"}
    runs = int(attitude["runs"])
    est = attitude["estimators"]
    q, eu = est["qukf"], est["euler-ukf"]
    q_div, eu_div = q["diverged_runs"] / runs, eu["diverged_runs"] / runs
    q_ci, eu_ci = q["att_rmse_deg"]["ci95"], eu["att_rmse_deg"]["ci95"]
    euler_fails = eu_div >= C4_EULER_FAIL_FRACTION or (
        None not in (eu_ci[0], q_ci[1]) and eu_ci[0] > C4_RMSE_RATIO * q_ci[1])
    if q_div >= C4_EULER_FAIL_FRACTION:
        v = CONTRADICTED
    elif q_div <= C4_MAX_QUKF_DIVERGED_FRACTION and euler_fails:
        v = CONFIRMED
    else:
        v = NOT_REPRODUCED
    ours = (f"QUKF diverged in {q['diverged_runs']} of {runs} runs, attitude RMSE {_ci(q_ci)} deg; Euler-angle "
            f"UKF diverged in {eu['diverged_runs']}, attitude RMSE {_ci(eu_ci)} deg")
    if v == NOT_REPRODUCED and not euler_fails:
        reason = _c4_euler_survives(attitude)
    else:
        reason = {CONFIRMED: "the QUKF tracks every run, the Euler-angle UKF fails",
                  CONTRADICTED: "the QUKF itself diverges in most runs",
                  NOT_REPRODUCED: f"the QUKF diverges in {q['diverged_runs']} of {runs} runs"}[v]
    return {**base, "ours": ours, "verdict": v, "reason": reason + " (qukf study attitude)"}


def _c4_euler_survives(attitude: Mapping[str, Any]) -> str:
    """Why C4 is not reproduced when the Euler-angle UKF does not fail: what carried it through
    the singularity, its error near it, and what happens without the gates and resets."""
    runs = int(attitude["runs"])
    q, eu = attitude["estimators"]["qukf"], attitude["estimators"]["euler-ukf"]
    text = (f"the Euler-angle UKF does not diverge: its gates and resets carry it through pitch ±90° "
            f"({eu['gate_rejections']['attitude']} attitude updates rejected, {eu['resets']['attitude']} resets "
            f"over the runs); near ±90° its error is {eu['att_rmse_near_singularity_deg']['mean']:.3g} deg, "
            f"the QUKF's {q['att_rmse_near_singularity_deg']['mean']:.3g} deg")
    bare = attitude.get("without_gates", {}).get("estimators", {}).get("euler-ukf")
    if bare is not None:
        text += f"; without gates or resets it loses track in {bare['lost_track_runs']} of {runs} runs"
    return text


def claim_c5(estimators: Mapping[str, Any]) -> dict[str, Any]:
    limit = C5_FACTOR * C5_PAPER_FORCE_RMSE_N
    base = {"id": "C5", "claim": "a force RMSE of about 0.01 N",
            "paper": "0.0100 / 0.0135 / 0.0109 N (F_hx / F_hy / F_hz)"}
    modes = _modes(estimators)
    if not modes:
        return {**base, "ours": "—", "verdict": NOT_TESTED, "reason": "the campaign ran no QUKF"}
    verdicts, parts = [], []
    for mode in modes:
        r = estimators[f"qukf-{mode}"]["rmse"]
        verdicts.append(all_of(interval_verdict(r[c]["ci95"] if r.get(c) else None, limit, True)
                               for c in FORCE_NAMES))
        parts.append(f"{mode}: " + " / ".join(f"{r[c]['mean']:.3g} {_ci(r[c]['ci95'], '{:.3g}')}" if r.get(c)
                                              else "—" for c in FORCE_NAMES) + " N")
    return {**base, "ours": "; ".join(parts), "verdict": best_of(verdicts),
            "reason": f"'about 0.01 N' read as at most {limit:g} N ({C5_FACTOR:g}x) on each force axis"}


def load_attitude(path: Path | None) -> dict[str, Any] | None:
    """``attitude.json`` of ``qukf study attitude``, checked for what claim C4 reads."""
    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CampaignError(f"--attitude: {path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise CampaignError(f"--attitude: {path}: not valid JSON ({exc})") from None
    try:
        runs = int(data["runs"])
        for name in ("qukf", "euler-ukf"):
            e = data["estimators"][name]
            int(e["diverged_runs"])
            if len(e["att_rmse_deg"]["ci95"]) != 2:
                raise ValueError("att_rmse_deg.ci95")
            float(e["att_rmse_near_singularity_deg"]["mean"])
            int(e["gate_rejections"]["attitude"]), int(e["resets"]["attitude"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CampaignError(f"--attitude: {path}: missing or malformed {exc} (expected the attitude.json of "
                            "qukf study attitude)") from None
    if runs < 1:
        raise CampaignError(f"--attitude: {path}: runs must be >= 1, got {runs}")
    return data


def claims(estimators: Mapping[str, Any], improvement: Mapping[str, Any],
           attitude: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The five claims with the paper's number, ours, the verdict and its reason."""
    return [claim_c1(improvement), claim_c2(estimators), claim_c3(estimators), claim_c4(attitude),
            claim_c5(estimators)]


# --------------------------------------------------------------------------------------------
# The summary, the claims table and the figure.
# --------------------------------------------------------------------------------------------


def summarize_campaign(spec: CampaignSpec, records: Sequence[Mapping[str, Any]], session: Session,
                       attitude: Mapping[str, Any] | None = None,
                       sessions: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """``campaign.json`` from the stored records of runs ``0 .. runs-1``; ``session`` is this
    invocation, ``sessions`` every one that computed runs (``sessions.json``), whose wall times
    add up to the campaign's."""
    if not records:
        raise CampaignError("no run is stored: nothing to summarize")
    names = scored_estimators(spec)
    # The runs with metrics: all of them, but for the randomised runs that raised.
    scored = [r for r in records if r["metrics"] is not None]
    estimators = {n: estimator_stats(scored, n, spec.seed, convergence=not spec.randomise) for n in names} \
        if scored else {}
    improvement = improvements(scored, names, spec.seed) if scored else {}
    wall_s = float(sum(x["wall_s"] for x in sessions))
    computed = int(sum(x["runs_done"] for x in sessions))
    sim_s = np.array([float(r["metrics"]["closed_loop"]["simulate_wall_s"]) for r in scored])
    task_s = np.array([float(r.get("task_wall_s", np.nan)) for r in records])
    cpu_s = np.array([float(r.get("task_cpu_s", np.nan)) for r in records])
    summary = {
        "runs": spec.runs, "completed": len(records), "seed": spec.seed, "randomise": spec.randomise,
        "wall_s": wall_s, "per_run_s": wall_s / computed if computed else None,
        "runs_this_session": session.runs_done, "workers": session.workers, "sessions": list(sessions),
        "simulate_s_median": float(np.median(sim_s)) if scored else None,
        "task_s_median": float(np.median(task_s)), "task_cpu_s_median": float(np.median(cpu_s)),
        "in_loop": spec.in_loop, "estimators_run": names, "sensors": spec.sensors, "vehicle": spec.vehicle,
        "duration_s": spec.config.duration_s, "version": qukf.__version__,
        "bootstrap": {"resamples": st.N_RESAMPLES, "level": st.CI_LEVEL, "generator": f"default_rng([{spec.seed}, "
                      f"{st.BOOTSTRAP_STREAM}])", "interval": "percentile, of the mean over runs"},
        "estimators": estimators,
        "improvement_qukf_over_ekf": improvement,
        "claims": [] if spec.randomise else claims(estimators, improvement, attitude),
        "units": {"rmse": mx.RMSE_UNITS, "t_c": "s", "update_us": "µs", "wall_s": "s", "improvement": "%"},
    }
    if spec.randomise:
        summary["claims_skipped"] = CLAIMS_SKIPPED
        summary["robustness"] = robustness_summary(records, names)
    return summary


# Why a randomised campaign does not judge the paper's claims (campaign.json's claims_skipped).
CLAIMS_SKIPPED = ("the runs are randomised: each flies its own vehicle, sensor noise, faults, initial errors and "
                  "wrench profile, so the paper's claims (about its scenario, its vehicle and its sensors) are not "
                  "judged, nor the convergence times; see robustness")
# campaign.json's robustness.worst_seeds: every run that raised, went non-finite or diverged,
# and at least this many (run, estimator) pairs in all, the largest force errors filling up.
WORST_RUNS = 10
# The order of the verdicts among the worst runs.
VERDICTS = ("exception", "non-finite", "diverged", "largest force error")


def _worst_entry(run: int, name: str | None, verdict: str, entry: Mapping[str, Any],
                 lost: float | None) -> dict[str, Any]:
    return {"run": run, "estimator": name, "verdict": verdict, "reason": entry.get("reason") or entry.get("exception"),
            "max_force_error_n": entry.get("max_force_error_n"),
            "max_attitude_error_deg": entry.get("max_attitude_error_deg"), "lost_control_s": lost}


def robustness_summary(records: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """``campaign.json``'s ``robustness`` from a randomised campaign's records: how many runs
    raised (``exceptions``), had a non-finite estimate or truth (``non_finite``), had an
    estimator diverge (``diverged``) or lost control of the vehicle (``lost_control``), the same
    per estimator, and ``worst_seeds``: the runs (their index under the campaign's seed) that
    raised, went non-finite or diverged, with the reason, then the largest force errors up to
    :data:`WORST_RUNS` entries."""
    per = {n: {"non_finite": 0, "exceptions": 0, "diverged": 0} for n in names}
    counts = {"non_finite": 0, "exceptions": 0, "diverged": 0, "lost_control": 0}
    flagged: list[dict[str, Any]] = []
    rest: list[dict[str, Any]] = []
    for r in records:
        rob, run = r["robustness"], int(r["run"])
        lost = rob["lost_control_s"]
        ests = rob["estimators"]
        if r["exception"] is not None:
            counts["exceptions"] += 1
            for n in names:
                per[n]["exceptions"] += 1
            flagged.append(_worst_entry(run, None, "exception", {"exception": r["exception"]}, lost))
            continue
        non_finite = bool(rob["truth_non_finite"])
        diverged = False
        for n in names:
            e = ests[n]
            verdict = "non-finite" if e["non_finite"] else "diverged" if e["diverged"] else None
            per[n]["non_finite"] += bool(e["non_finite"])
            per[n]["diverged"] += bool(e["diverged"])
            non_finite |= bool(e["non_finite"])
            diverged |= bool(e["diverged"])
            (flagged if verdict else rest).append(_worst_entry(run, n, verdict or VERDICTS[-1], e, lost))
        counts["non_finite"] += non_finite
        counts["diverged"] += diverged
        counts["lost_control"] += lost is not None

    def force(e: Mapping[str, Any]) -> float:
        return -math.inf if e["max_force_error_n"] is None else float(e["max_force_error_n"])

    flagged.sort(key=lambda e: (VERDICTS.index(e["verdict"]), -force(e), e["run"]))
    rest.sort(key=lambda e: (-force(e), e["run"]))
    return {"runs": len(records), **counts, "by_estimator": per,
            "worst_seeds": flagged + rest[: max(0, WORST_RUNS - len(flagged))],
            "rule": rb.RULE, "lost_control_rule": f"tilt above {rb.LOST_CONTROL_TILT_DEG:g} deg",
            "seeds": "A seed here is the run index i under the campaign's seed: run i draws what it flies from "
                     "SeedSequence([seed, i]).spawn(1)[0] and its noise from default_rng([seed, i]); "
                     "qukf campaign --replay-run i --out DIR flies it again"}


def robustness_markdown(summary: Mapping[str, Any]) -> str:
    """``robustness.md`` of a randomised campaign: the counts per estimator, the rules, the
    worst runs."""
    rob = summary["robustness"]
    head = (f"Randomised robustness campaign: {rob['runs']} runs of {summary['duration_s']:g} s, seed "
            f"{summary['seed']}, {summary['in_loop']} in the loop, {', '.join(summary['estimators_run'])} scored. "
            f"{rob['seeds']}.\n\n"
            f"Runs with an exception: {rob['exceptions']}; with a non-finite state: {rob['non_finite']}; with an "
            f"estimator diverged: {rob['diverged']}; in which the vehicle lost control: {rob['lost_control']}.\n\n")
    lines = ["| estimator | non-finite | exceptions | diverged |", "|---|---|---|---|"]
    for n, c in rob["by_estimator"].items():
        lines.append(f"| {n} | {c['non_finite']} | {c['exceptions']} | {c['diverged']} |")
    worst = ["", "| run | estimator | verdict | max force error (N) | max attitude error (deg) | reason |",
             "|---|---|---|---|---|---|"]

    def num(v: float | None) -> str:
        return "—" if v is None else f"{v:.3g}"

    for e in rob["worst_seeds"]:
        worst.append(f"| {e['run']} | {e['estimator'] or '—'} | {e['verdict']} | {num(e['max_force_error_n'])} | "
                     f"{num(e['max_attitude_error_deg'])} | {e['reason'] or '—'} |")
    rules = (f"\nDiverged: {rob['rule']}. Lost control: {rob['lost_control_rule']}. "
             f"{summary['claims_skipped'][0].upper()}{summary['claims_skipped'][1:]}.\n")
    return head + "\n".join(lines + worst) + "\n" + rules


def claims_markdown(summary: Mapping[str, Any]) -> str:
    """``claims.md``: one row per claim, then the rules the verdicts follow."""
    head = (f"The paper's claims, tested: {summary['completed']} runs of {summary['duration_s']:g} s, seed "
            f"{summary['seed']} (run i: default_rng([{summary['seed']}, i])), {summary['in_loop']} in the loop, "
            f"{', '.join(summary['estimators_run'])} scored; 95 % percentile-bootstrap CIs of the mean over the runs "
            f"({summary['bootstrap']['resamples']} resamples).\n\n")
    lines = ["| claim | the paper | ours (mean, 95 % CI) | verdict | reason |", "|---|---|---|---|---|"]
    for c in summary["claims"]:
        lines.append(f"| {c['id']}: {c['claim']} | {c['paper']} | {c['ours']} | **{c['verdict']}** | {c['reason']} |")
    rules = (
        "\nVerdicts: a claim is *confirmed* when the whole 95 % CI lies on its side of the threshold, "
        "*contradicted* when the whole CI lies on the other side, *not reproduced* when it straddles the threshold "
        "or the components disagree; judged in each QUKF mode run, confirmed if confirmed in one mode, contradicted "
        f"only if contradicted in all. C1: improvement CI above {C1_MIN_IMPROVEMENT_PCT:g} % on each of "
        f"{', '.join(C1_COMPONENTS)} (the components where the paper's Table III reports at least that). "
        f"C2: mean t_c CI below {C2_PAPER_T_C_S:g} s with every ramp settled in at least "
        f"{100 * C2_CONFIRM_RUNS_CONVERGED:g} % of the runs; contradicted if fewer than "
        f"{100 * C2_MIN_RUNS_CONVERGED:g} % of the runs settle every ramp. C3: median update CI below "
        f"{C3_PAPER_UPDATE_US:g} µs. C4: from attitude.json: the QUKF diverges in at most "
        f"{100 * C4_MAX_QUKF_DIVERGED_FRACTION:g} % of the runs and the Euler-angle UKF diverges in at least "
        f"{100 * C4_EULER_FAIL_FRACTION:g} % (or its attitude RMSE CI lies above {C4_RMSE_RATIO:g}x the QUKF's); "
        f"contradicted if the QUKF diverges in {100 * C4_EULER_FAIL_FRACTION:g} %. C5: each force axis's RMSE CI "
        f"below {C5_FACTOR * C5_PAPER_FORCE_RMSE_N:g} N.\n")
    return head + "\n".join(lines) + "\n" + rules


def plot_campaign(records: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], path: Path) -> Path:
    """The wrench RMSE over the runs per estimator (box plots), and the paired improvement of
    each QUKF over its EKF per RMSE entry (mean and 95 % CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = summary["estimators_run"]
    fig = plt.figure(figsize=(15, 8.5), layout="constrained")
    grid = fig.add_gridspec(2, len(mx.WRENCH_NAMES))
    for j, comp in enumerate(mx.WRENCH_NAMES):
        ax = fig.add_subplot(grid[0, j])
        data = [rmse_matrix(records, n)[:, list(mx.RMSE_UNITS).index(comp)] for n in names]
        ax.boxplot([d[np.isfinite(d)] for d in data], showfliers=True, flierprops={"markersize": 2})
        ax.set_xticks(np.arange(1, len(names) + 1), names)
        ax.set_title(f"{comp} RMSE ({mx.RMSE_UNITS[comp]})")
        ax.tick_params(axis="x", labelrotation=60, labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    ax = fig.add_subplot(grid[1, :])
    comps = list(mx.RMSE_UNITS)
    x = np.arange(len(comps))
    improvement = summary["improvement_qukf_over_ekf"]
    for k, (mode, imp) in enumerate(improvement.items()):
        mean = np.array([imp[c]["mean_pct"] if imp.get(c) else np.nan for c in comps])
        lo = np.array([imp[c]["ci95_pct"][0] if imp.get(c) else np.nan for c in comps])
        hi = np.array([imp[c]["ci95_pct"][1] if imp.get(c) else np.nan for c in comps])
        off = (k - (len(improvement) - 1) / 2) * 0.25
        ax.errorbar(x + off, mean, yerr=[mean - lo, hi - mean], fmt="o", capsize=3,
                    label=f"qukf-{mode} over ekf-{mode}")
    paper = [mx.improvement_percent(*PAPER_TABLE_III[c]) if c in PAPER_TABLE_III else np.nan for c in comps]
    ax.plot(x, paper, "k_", markersize=14, mew=2, label="the paper's Table III")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xticks(x, [f"{c} ({mx.RMSE_UNITS[c]})" for c in comps], rotation=30, fontsize=8)
    ax.set_ylabel("improvement 100 (EKF - QUKF) / EKF (%)")
    ax.set_title(f"paired improvement per seed, mean and 95 % bootstrap CI over {summary['completed']} runs")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"qukf campaign: {summary['completed']} runs, seed {summary['seed']}, {summary['in_loop']} "
                 "in the loop")
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def write_summary(spec: CampaignSpec, out_dir: Path, session: Session,
                  attitude: Mapping[str, Any] | None = None, repair: bool = False) -> tuple[dict[str, Any], list[Path]]:
    """Summarize the stored runs into ``campaign.json``, ``claims.md`` and ``campaign.png``."""
    sessions_path = out_dir / SESSIONS_FILE
    sessions = load_sessions(out_dir, repair)
    if session.runs_done:
        sessions.append({"runs_done": session.runs_done, "wall_s": session.wall_s, "runs_wall_s": session.runs_wall_s,
                         "workers": session.workers, "runs_total": spec.runs})
        write_json(sessions_path, sessions)
    records = load_records(out_dir, spec.runs)
    summary = summarize_campaign(spec, records, session, attitude, sessions)
    paths = [write_json(out_dir / "campaign.json", summary),
             write_atomic(out_dir / ("robustness.md" if spec.randomise else "claims.md"), summary_markdown(summary))]
    scored = [r for r in records if r["metrics"] is not None]
    if scored:
        paths.append(plot_campaign(scored, summary, out_dir / "campaign.png"))
    return summary, paths


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """What a campaign prints and writes beside ``campaign.json``: the claims, or for a
    randomised campaign its robustness."""
    return robustness_markdown(summary) if summary.get("randomise") else claims_markdown(summary)


# --------------------------------------------------------------------------------------------
# A randomised run flown again.
# --------------------------------------------------------------------------------------------


def without_timing(v: Any) -> Any:
    """A record (or any part of one) without its :data:`TIMING_KEYS`, which differ from one
    execution to the next."""
    if isinstance(v, dict):
        return {k: without_timing(x) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [without_timing(x) for x in v]
    return v


def _read_json(path: Path, option: str) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CampaignError(f"{option}: {path} is not valid JSON ({exc})") from None


def campaign_runs(out_dir: Path) -> int:
    """How many runs the campaign in ``out_dir`` has: its ``campaign.json``'s, else the most
    that a session of ``sessions.json`` was asked for."""
    summary = out_dir / "campaign.json"
    if summary.is_file():
        data = _read_json(summary, "--replay-run")
        if isinstance(data, dict) and isinstance(data.get("runs"), int):
            return int(data["runs"])
    totals = [int(x["runs_total"]) for x in load_sessions(out_dir, repair=True)]
    if not totals:
        raise CampaignError(f"--replay-run: {out_dir}: the campaign has computed no run yet (no campaign.json, "
                            f"no {SESSIONS_FILE})")
    return max(totals)


def stored_spec(out_dir: Path) -> CampaignSpec:
    """The :class:`CampaignSpec` of the randomised campaign in ``out_dir``, from its
    ``settings.json`` (and its number of runs, :func:`campaign_runs`); a one-line
    :class:`CampaignError` when ``out_dir`` holds no randomised campaign."""
    path = out_dir / SETTINGS_FILE
    if not path.is_file():
        raise CampaignError(f"--replay-run: {out_dir} holds no campaign (no {SETTINGS_FILE})")
    stored = _read_json(path, "--replay-run")
    if not isinstance(stored, dict) or not stored.get("randomise"):
        raise CampaignError(f"--replay-run: {out_dir} holds no randomised campaign (it was made without --randomise)")
    try:
        config = config_from_mapping(RunConfig, stored["config"])
        seed, estimators, in_loop = int(stored["seed"]), tuple(stored["estimators"]), str(stored["in_loop"])
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise CampaignError(f"--replay-run: {path}: malformed settings ({exc})") from None
    return CampaignSpec(runs=campaign_runs(out_dir), seed=seed, estimators=estimators, in_loop=in_loop, config=config,
                        randomise=True)


@dataclass(frozen=True)
class Replay:
    """A randomised run flown again (:func:`replay_run`): its record, how it differs from the
    one stored (timings aside; None when none is stored), the outputs written, and how the
    campaign's settings differ from what this version of qukf makes of them."""

    record: dict[str, Any]
    differences: list[str] | None
    paths: list[Path]
    settings_differences: list[str]


def replay_run(out_dir: Path, run: int, progress: bool = True) -> Replay:
    """Fly run ``run`` of the randomised campaign in ``out_dir`` again, from its settings: the
    same draw, the same noise, so the same record (timings aside) as the one stored; its
    ``qukf simulate`` outputs (``metrics.json``, ``timeseries.npz``, the figures) go into
    ``out_dir / REPLAY_DIR.format(run=run)``."""
    spec = stored_spec(out_dir)
    if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run < spec.runs:
        raise CampaignError(f"--replay-run: must be one of the campaign's runs 0 .. {spec.runs - 1}, got {run!r}")
    record, flown = fly_randomised(spec, run, progress)
    paths: list[Path] = []
    if flown is not None:
        from qukf.runs.outputs import write_outputs

        paths = write_outputs(flown.result, flown.metrics, out_dir / REPLAY_DIR.format(run=run))
    path = run_path(out_dir, run)
    stored, _ = _read_record(path, run) if path.is_file() else (None, None)
    diffs = None if stored is None else settings_differences(without_timing(stored), without_timing(record))
    settings = _read_json(out_dir / SETTINGS_FILE, "--replay-run")
    return Replay(record, diffs, paths, settings_differences(settings, spec.settings()))


def run_campaign(spec: CampaignSpec, out_dir: Path, scheduler: str | None = None, resume: bool = False,
                 attitude: Path | None = None, progress: bool = True,
                 repair: bool = False) -> tuple[dict[str, Any], list[Path]]:
    """The whole campaign: check the inputs, run what is missing, summarize, holding the
    directory's lock. ``repair`` (with ``resume``): compute damaged runs again and start a
    damaged ``sessions.json`` over."""
    if repair and not resume:
        raise CampaignError("--repair: goes with --resume")
    _distributed()  # before anything is written
    att = load_attitude(attitude)
    with campaign_lock(out_dir):
        if resume:
            load_sessions(out_dir, repair)  # a damaged sessions.json is found before the work
        todo = prepare_directory(spec, out_dir, resume, repair)
        session = run_on_cluster(spec, todo, out_dir, scheduler, progress)
        return write_summary(spec, out_dir, session, att, repair)
