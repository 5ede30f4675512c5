"""Start-up and figure cost: what ``import qukf.cli`` and the simulate path load, the
light chi-square quantiles that replace ``scipy.stats``, the lazy subcommand parsers, and the
figures (fixed layout, M4-reduced lines, drawn in forked workers) written the same either way.

No timings here: those belong to ``qukf bench``.
"""

from __future__ import annotations

import gc
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from qukf import _figures as plotting
from qukf.cli import main
from qukf.evaluation import consistency as cs
from qukf.layout import PHYSICAL
from qukf.runs import figures
from qukf.runs import outputs as run_outputs
from qukf.runs.metrics import key
from qukf.sensors import SensorSet, units_of

EXACT_TOL = 1e-12
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SUBCOMMANDS = ("replay", "stream", "simulate", "vehicles", "demo", "compile", "bound", "study", "consistency",
               "campaign", "bench")
ESTIMATORS = ("qukf-coupled", "qukf-paper", "ekf-paper", "ekf-coupled")
SUBPROCESS_TIMEOUT_S = 300


def _modules_after(code: str) -> set[str]:
    """The modules loaded by a fresh interpreter after running ``code``."""
    probe = f"{code}\nimport sys\nprint('\\n'.join(sorted(sys.modules)))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                          timeout=SUBPROCESS_TIMEOUT_S)
    return set(proc.stdout.split())


def _printed(probe: str) -> list[str]:
    """The lines a fresh interpreter prints when it runs ``probe``."""
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                          timeout=SUBPROCESS_TIMEOUT_S)
    return proc.stdout.split("\n")


def _loaded(modules: set[str], *prefixes: str) -> list[str]:
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in prefixes))


# --- chi-square quantiles without scipy.stats ------------------------------------------------
@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 0.9999, 1.0 - 1e-9, 1e-6, 1.0])
def test_gates_equal_scipy_stats_chi2_ppf(p: float) -> None:
    sensors = SensorSet(units_of("paper"), PHYSICAL, gate_probability={"attitude": p, "position": 0.999,
                                                                        "rate": 1.0})
    gates = sensors.gates
    expected = scipy.stats.chi2.ppf([p, 0.999, 1.0], [u.m for u in sensors.units])
    assert gates.dtype == np.float64 and gates.shape == (3,)
    np.testing.assert_allclose(gates, expected, rtol=EXACT_TOL, atol=0.0)
    assert gates[2] == np.inf


def test_default_gate_is_the_documented_threshold() -> None:
    assert SensorSet(units_of("paper"), PHYSICAL).gates == pytest.approx([16.266] * 3, abs=1e-3)


@pytest.mark.parametrize(("runs", "dof", "confidence"), [(1, 3, 0.95), (50, 18, 0.95), (200, 9, 0.99), (7, 1, 0.5)])
def test_consistency_bounds_equal_scipy_stats(runs: int, dof: int, confidence: float) -> None:
    a = 0.5 * (1.0 - confidence)
    expected = scipy.stats.chi2.ppf([a, 1.0 - a], runs * dof) / runs
    np.testing.assert_allclose(cs.chi2_bounds(runs, dof, confidence), expected, rtol=EXACT_TOL, atol=0.0)


# --- what start-up loads ---------------------------------------------------------------------
def test_import_cli_loads_no_subcommand_module() -> None:
    heavy = _loaded(_modules_after("import qukf.cli"), "matplotlib", "scipy", "numba", "qukf.runs",
                    "qukf.evaluation", "qukf.replay", "qukf.studies", "qukf.estimators", "qukf.commands.simulate")
    assert heavy == []


def test_the_simulate_path_avoids_scipy_stats_and_pyplot(tmp_path: Path) -> None:
    # the figures drawn in this process (not in workers), so that its imports show what they need
    code = ("from qukf.cli import main\nfrom qukf.runs import outputs\noutputs.FIGURE_WORKERS = 1\n"
            f"assert main(['simulate', '--config', {str(tmp_path / 'c.toml')!r}, '--out', "
            f"{str(tmp_path / 'out')!r}, '--no-progress']) == 0")
    (tmp_path / "c.toml").write_text("duration_s = 1.0\nseed = 3\n")
    modules = _modules_after(code)
    assert "matplotlib" in modules  # the figures were drawn ...
    assert _loaded(modules, "scipy.stats", "matplotlib.pyplot") == []  # ... without these


def test_a_replay_with_its_reference_check_avoids_scipy(tmp_path: Path) -> None:
    # the spline, the Savitzky-Golay filter and the chi-square quantiles are qukf's own: a short
    # replay does not pay for these SciPy imports (a calibration's least-squares fit still uses
    # scipy.optimize; numba itself loads scipy.linalg's LAPACK)
    from conftest import simulate_to_csv

    csv = simulate_to_csv(tmp_path, "duration_s = 4.0\nseed = 3\n")
    code = ("from qukf.cli import main\n"
            f"assert main(['replay', {str(csv)!r}, '--out', "
            f"{str(tmp_path / 'out')!r}, '--no-progress', '--no-figures']) == 0")
    modules = _modules_after(code)
    assert "qukf.replay.reference" in modules  # the check that differentiates the log ran ...
    assert _loaded(modules, "scipy.interpolate", "scipy.special", "scipy.optimize", "scipy.signal",
                   "scipy.stats") == []  # ... without these


def test_parsing_a_subcommand_loads_only_its_module() -> None:
    modules = _modules_after("from qukf.cli import _parser\n_parser('consistency').parse_args(['consistency'])")
    assert "qukf.commands.consistency" in modules and "qukf.evaluation.consistency" in modules
    assert _loaded(modules, "qukf.commands.bench", "qukf.evaluation.bench", "qukf.replay", "qukf.studies") == []


# --- the command line --------------------------------------------------------------------------
def test_usage_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "{" + ",".join(SUBCOMMANDS) + "}" in capsys.readouterr().err


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_each_subcommand_has_its_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, "--help"]) == 0
    assert capsys.readouterr().out.startswith(f"usage: qukf {command} [-h]")


def test_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for command in SUBCOMMANDS:
        assert f"    {command}" in out


def test_bad_option_of_a_subcommand_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--no-such-option"]) == 2
    assert "unrecognized arguments: --no-such-option" in capsys.readouterr().err


def test_only_the_program_freezes_its_objects_for_a_quick_exit(monkeypatch: pytest.MonkeyPatch) -> None:
    before = gc.get_freeze_count()
    try:
        assert main(["fly"]) == 2  # called with arguments (tests, scripts): nothing frozen
        assert gc.get_freeze_count() == before
        monkeypatch.setattr(sys, "argv", ["qukf", "fly"])
        assert main() == 2  # as the program: the shutdown will skip collecting what is left
        assert gc.get_freeze_count() > before
    finally:
        gc.unfreeze()


def test_the_program_defers_numpys_unused_submodules_until_they_are_used() -> None:
    # In a fresh interpreter: scipy.linalg (which numba imports when it first loads a kernel)
    # no longer runs numpy.f2py and numpy.testing, and each still works when a program uses it.
    probe = ("import sys\n"
             "from qukf.cli import _defer_unused_numpy_modules\n"
             "print(_defer_unused_numpy_modules())\n"
             "import scipy.linalg\n"
             "print('numpy.f2py.crackfortran' in sys.modules, 'unittest' in sys.modules)\n"
             "import numpy, numpy.testing\n"
             "numpy.testing.assert_allclose(1.0, 1.0)\n"
             "print(callable(numpy.f2py.run_main), 'numpy.f2py.crackfortran' in sys.modules)\n")
    assert _printed(probe)[:3] == ["['f2py', 'testing']", "False False", "True True"]
    # where they are imported already (this process imported numpy.testing), they are left alone
    import numpy.testing  # noqa: F401

    from qukf.cli import _defer_unused_numpy_modules
    assert "testing" not in _defer_unused_numpy_modules()


def test_the_program_loads_scipys_blas_for_numba_without_the_rest_of_scipy_linalg() -> None:
    # In a fresh interpreter: the BLAS module numba calls is loaded alone; numba's np.dot works
    # on it; a later `import scipy.linalg` runs the real package and finds the same module.
    probe = ("import sys\n"
             "from qukf.cli import _load_blas_alone\n"
             "print(_load_blas_alone(), 'scipy.linalg' in sys.modules, 'scipy.linalg.cython_blas' in sys.modules,\n"
             "      'scipy._lib._array_api' in sys.modules)\n"
             "import numba, numpy as np\n"
             "a = np.arange(9.0).reshape(3, 3)\n"
             "print(bool((numba.njit(lambda x, y: np.dot(x, y))(a, a.T) == a @ a.T).all()))\n"
             "import scipy.linalg, scipy.linalg.cython_blas as blas\n"
             "print(callable(scipy.linalg.solve), blas is sys.modules['scipy.linalg.cython_blas'],\n"
             "      _load_blas_alone())\n")
    assert _printed(probe)[:3] == ["True False True False", "True", "True True False"]


def test_the_program_loads_blas_alone_but_for_the_benchmark(monkeypatch: pytest.MonkeyPatch) -> None:
    from qukf import cli

    loaded: list[str] = []
    monkeypatch.setattr(cli, "_load_blas_alone", lambda: loaded.append(sys.argv[1]) or True)
    monkeypatch.setattr(cli, "_run", lambda argv: 0)
    for verb in ("replay", "bench", "simulate"):
        monkeypatch.setattr(sys, "argv", ["qukf", verb])
        try:
            assert cli.main() == 0
        finally:
            gc.unfreeze()
    assert loaded == ["replay", "simulate"]  # the bench pins itself to a core before BLAS starts


def test_blas_that_does_not_load_alone_is_left_to_the_usual_import() -> None:
    probe = ("import importlib, sys\n"
             "from qukf import cli\n"
             "usual = importlib.import_module\n"
             "def refuse(name):\n"
             "    usual('scipy.linalg._decomp')  # something added under the stand-in, then a failure\n"
             "    raise ImportError(name)\n"
             "importlib.import_module = refuse\n"
             "print(cli._load_blas_alone(), sorted(m for m in sys.modules if m.startswith('scipy.linalg')))\n"
             "importlib.import_module = usual\n"
             "import scipy.linalg.cython_blas\n"
             "print(callable(scipy.linalg.solve))\n")
    assert _printed(probe)[:2] == ["False []", "True"]


def test_parsing_the_replay_command_imports_none_of_the_numerics() -> None:
    modules = _modules_after("from qukf.cli import _parser\n_parser('replay').parse_args(['replay', 'flight.csv'])")
    assert "qukf.commands.replay" in modules
    assert _loaded(modules, "numba", "matplotlib", "scipy", "qukf.estimators", "qukf.filters.base",
                   "qukf.replay.run", "qukf.replay.outputs") == []


def test_a_replay_forks_its_figures_helper_before_it_imports_numba(tmp_path: Path) -> None:
    from conftest import simulate_to_csv

    csv = simulate_to_csv(tmp_path, "duration_s = 2.0\nseed = 4\n")
    code = ("import sys\n"
            "from qukf import _figure_workers\n"
            "forked = []\n"
            "init = _figure_workers.DrawingPool.__init__\n"
            "def spy(self, *args, **kwargs):\n"
            "    forked.append('numba' in sys.modules)\n"
            "    init(self, *args, **kwargs)\n"
            "_figure_workers.DrawingPool.__init__ = spy\n"
            "from qukf.cli import main\n"
            f"assert main(['replay', {str(csv)!r}, '--out', {str(tmp_path / 'out')!r}, '--no-progress']) == 0\n"
            "assert forked == [False], forked\n")
    modules = _modules_after(code)
    assert "numba" in modules  # the replay ran, after the fork
    assert {"replay.json", "timeseries.npz", "replay_innovations.png", "replay_wrench.png", "replay_path.png"} <= {
        p.name for p in (tmp_path / "out").iterdir()}


# --- figures -----------------------------------------------------------------------------------
def _series(n: int = 3000, seed: int = 5) -> dict[str, np.ndarray]:
    """A synthetic time series with every key the figures read (noisy, like the paper mode)."""
    rng = np.random.default_rng(seed)
    t = 0.01 * np.arange(n)

    def noisy(cols: int, scale: float) -> np.ndarray:
        return np.cumsum(rng.normal(0.0, 0.01, (n, cols)), axis=0) + rng.normal(0.0, scale, (n, cols))

    def quats() -> np.ndarray:
        q = np.concatenate([np.ones((n, 1)), 0.02 * noisy(3, 0.01)], axis=1)
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    q_true = quats()
    ts = {"t": t, "r_true": noisy(3, 0.0), "v_true": noisy(3, 0.0), "q_true": q_true, "omega_true": noisy(3, 0.0),
          "wrench_true": noisy(6, 0.0)}
    ts["y_meas"] = np.concatenate([quats(), ts["r_true"] + noisy(3, 0.01), ts["omega_true"] + noisy(3, 0.01)], axis=1)
    for name in ESTIMATORS:
        k = key(name)
        ts[f"{k}_q"] = quats()
        for part, cols in (("r", 3), ("v", 3), ("omega", 3), ("wrench", 6)):
            base = ts["wrench_true"] if part == "wrench" else ts[f"{part}_true"]
            ts[f"{k}_{part}"] = base + noisy(cols, 0.05)
    return ts


def test_draw_figures_writes_four_pngs_the_same_serial_and_forked(tmp_path: Path) -> None:
    ts = _series()
    serial = run_outputs.draw_figures(ts, ESTIMATORS, _mkdir(tmp_path / "serial"), workers=1)
    forked = run_outputs.draw_figures(ts, ESTIMATORS, _mkdir(tmp_path / "forked"), workers=2)
    assert [p.name for p in serial] == [p.name for p in forked] == list(figures.FIGURES)
    for a, b in zip(serial, forked, strict=True):
        data = a.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000
        assert b.read_bytes() == data, f"{a.name} differs between serial and forked drawing"


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path


def test_an_error_in_a_worker_surfaces_unchanged_with_the_figure_named(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(ts: object, names: object, path: Path) -> None:
        raise ValueError("cannot draw this")

    monkeypatch.setitem(figures.FIGURES, "fig4_position_velocity.png", broken)
    with pytest.raises(ValueError, match="cannot draw this") as info:
        run_outputs.draw_figures(_series(600), ESTIMATORS, tmp_path, workers=2)
    assert any("fig4_position_velocity.png" in note for note in getattr(info.value, "__notes__", []))


def test_an_unwritable_output_is_an_os_error(tmp_path: Path) -> None:
    # The command line reports OSError in one line: a worker's must arrive as one too.
    with pytest.raises(OSError, match="missing"):
        run_outputs.draw_figures(_series(600), ESTIMATORS, tmp_path / "missing", workers=2)


def test_m4_keeps_the_ends_and_every_bins_extremes(rng: np.random.Generator) -> None:
    n, bins = 6500, 400
    t = 0.01 * np.arange(n)
    y = np.cumsum(rng.normal(size=n)) + rng.normal(0.0, 3.0, n)
    tr, yr = plotting.m4(t, y, bins)
    assert len(yr) <= 4 * bins and len(yr) < n // 3
    assert np.all(np.diff(tr) > 0)  # time order, no repeats
    idx = np.searchsorted(t, tr)
    np.testing.assert_array_equal(y[idx], yr)  # only original samples
    assert idx[0] == 0 and idx[-1] == n - 1
    per = -(-n // bins)
    for start in range(0, n, per):
        run = y[start:start + per]
        kept = yr[(idx >= start) & (idx < start + per)]
        assert kept.min() == run.min() and kept.max() == run.max()


def test_m4_leaves_short_or_gappy_series_alone() -> None:
    t = np.arange(100.0)
    y = np.sin(t)
    assert plotting.m4(t, y, 80)[1] is y  # fewer than 3 samples a bin
    y_gap = np.sin(10 * np.arange(5000.0))
    y_gap[1234] = np.nan
    assert plotting.m4(np.arange(5000.0), y_gap, 100)[1] is y_gap


def test_visible_ticks_are_the_default_ticks_inside_the_view() -> None:
    from matplotlib.ticker import AutoLocator

    _fig, axes = figures._grid_figure(2, 2, 8.0, 6.0)
    ax = axes[0, 0]
    ax.plot([0.0, 65.0], [-0.0137, 0.0151])
    lo, hi = ax.get_ylim()
    default = AutoLocator()
    default.set_axis(ax.yaxis)
    expected = [v for v in default() if lo <= v <= hi]
    np.testing.assert_array_equal(ax.yaxis.get_majorticklocs(), expected)
    assert list(ax.xaxis.get_majorticklocs()) == [0.0, 20.0, 40.0, 60.0]


# How long a killed run's figure workers may take to die (s); their state is read from /proc.
WORKER_DEATH_S = 2.0


def _job_that_hangs(folder: Path, name: str) -> None:
    import os
    import time

    (folder / f"{name}.pid").write_text(str(os.getpid()))
    time.sleep(60.0)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc (Linux)")
@pytest.mark.parametrize("started", ["at the drawing", "ahead (a drawing pool)"])
def test_a_killed_run_leaves_no_figure_worker_drawing(tmp_path: Path, started: str) -> None:
    import functools
    import os
    import signal
    import time

    jobs = {n: functools.partial(_job_that_hangs, tmp_path, n) for n in ("a", "b")}
    pid = os.fork()
    if pid == 0:  # the run: its two workers start their jobs, and it waits for them
        try:
            if started == "at the drawing":
                plotting.draw_all(jobs, 2)
            else:
                with plotting.DrawingPool(2) as pool:
                    plotting.draw_all(jobs, 2, pool)
        finally:
            os._exit(0)
    deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
    while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = [int(p.read_text()) for p in tmp_path.glob("*.pid")]
    assert len(workers) == 2
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)

    def alive(w: int) -> bool:
        try:
            state = Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return False
        return state != "Z"  # a zombie is dead, waiting for its new parent to reap it

    deadline = time.monotonic() + WORKER_DEATH_S
    while any(alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    still = [w for w in workers if alive(w)]
    for w in still:  # do not leave them behind if the check fails
        os.kill(w, signal.SIGKILL)
    assert still == []


# --- figures drawn by a pool forked at the command's start -------------------------------------
def _write_marker(path: Path, text: str) -> None:
    path.write_text(text)


def _raise_value_error() -> None:
    raise ValueError("cannot draw this")


def test_a_drawing_pool_runs_pickled_jobs_in_its_workers_and_surfaces_their_errors(tmp_path: Path) -> None:
    import functools
    import os

    with plotting.DrawingPool(2) as pool:
        assert pool.started
        jobs = {n: functools.partial(_write_marker, tmp_path / n, n) for n in ("a", "b", "c")}
        assert pool.draw(jobs) == {"a", "b", "c"}
        assert [(tmp_path / n).read_text() for n in "abc"] == ["a", "b", "c"]
        pid_job = {"pid": functools.partial(_job_pid, tmp_path / "pid")}
        pool.draw(pid_job)
        assert int((tmp_path / "pid").read_text()) != os.getpid()  # drawn in a worker
        with pytest.raises(ValueError, match="cannot draw this") as info:
            pool.draw({"broken.png": _raise_value_error})
        assert any("broken.png" in note for note in getattr(info.value, "__notes__", []))
    assert not pool.started


def _job_pid(path: Path) -> None:
    import os

    path.write_text(str(os.getpid()))


def test_one_core_or_one_worker_makes_an_empty_pool_and_the_jobs_are_drawn_here(tmp_path: Path) -> None:
    import functools
    import os

    with plotting.DrawingPool(1) as pool:
        assert not pool.started
        plotting.draw_all({"pid": functools.partial(_job_pid, tmp_path / "pid")}, 1, pool)
    assert int((tmp_path / "pid").read_text()) == os.getpid()


def test_a_replay_draws_its_figures_without_importing_matplotlib_the_same_as_drawn_here(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from conftest import simulate_to_csv
    from qukf.replay import drawing, outputs

    csv = simulate_to_csv(tmp_path, "duration_s = 3.0\nseed = 3\n")
    code = ("from qukf.cli import main\n"
            f"assert main(['replay', {str(csv)!r}, '--out', {str(tmp_path / 'pool')!r}, '--no-progress']) == 0")
    modules = _modules_after(code)
    assert "qukf.replay.outputs" in modules and _loaded(modules, "matplotlib") == []
    monkeypatch.setattr(drawing, "FIGURE_WORKERS", 1)  # an empty pool: the log read, every figure drawn here
    assert main(["replay", str(csv), "--out", str(tmp_path / "here"), "--no-progress"]) == 0
    with np.load(tmp_path / "pool" / "timeseries.npz") as a, np.load(tmp_path / "here" / "timeseries.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for field in a.files:  # the log read in the helper replays to the same numbers
            np.testing.assert_array_equal(a[field], b[field], err_msg=field)
    for name in outputs.FIGURES:
        data = (tmp_path / "here" / name).read_bytes()
        assert data[:8] == PNG_MAGIC
        assert (tmp_path / "pool" / name).read_bytes() == data, f"{name} differs between the pool and this process"


def test_the_replay_figures_are_the_ones_its_outputs_name() -> None:
    from qukf.replay import figures as replay_figures
    from qukf.replay import outputs

    assert sorted(outputs.FIGURES) == sorted(replay_figures.DRAWS)


def test_a_simulation_draws_its_figures_without_importing_matplotlib_the_same_as_drawn_here(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from qukf.runs import outputs

    (tmp_path / "c.toml").write_text("duration_s = 2.0\nseed = 3\n")
    code = ("from qukf.cli import main\n"
            f"assert main(['simulate', '--config', {str(tmp_path / 'c.toml')!r}, '--out', {str(tmp_path / 'pool')!r}, "
            "'--no-progress']) == 0")
    modules = _modules_after(code)
    assert "qukf.runs.outputs" in modules and _loaded(modules, "matplotlib") == []
    monkeypatch.setattr(outputs, "FIGURE_WORKERS", 1)
    assert main(["simulate", "--config", str(tmp_path / "c.toml"), "--out", str(tmp_path / "here"),
                 "--no-progress"]) == 0
    assert sorted(outputs.FIGURES_BY_COST) == sorted(figures.FIGURES)
    for name in figures.FIGURES:
        data = (tmp_path / "here" / name).read_bytes()
        assert data[:8] == PNG_MAGIC
        assert (tmp_path / "pool" / name).read_bytes() == data, f"{name} differs between the pool and this process"


def test_a_pool_leaves_jobs_that_carry_too_much_data_to_workers_forked_at_the_drawing() -> None:
    from qukf import _figure_workers as fw

    with plotting.DrawingPool(2) as pool:
        assert pool.takes(fw.POOL_MAX_BYTES)
        assert not pool.takes(fw.POOL_MAX_BYTES + 1)
    assert not pool.takes(0)  # shut down
    assert fw.nbytes({"a": np.zeros(10), "b": np.zeros((2, 3), dtype=np.float32), "c": "text"}) == 80 + 24


def _warm_for_a_minute() -> None:
    import time

    time.sleep(60.0)


def test_an_error_terminates_the_pools_helper_still_warming_up() -> None:
    import multiprocessing
    import time

    before = set(multiprocessing.active_children())
    with pytest.raises(ValueError, match="a bad log"), plotting.DrawingPool(2, warm=_warm_for_a_minute):
        deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
        while len(set(multiprocessing.active_children()) - before) < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = set(multiprocessing.active_children()) - before
        assert len(workers) == 1  # one helper: it forks the drawing processes at the drawing
        raise ValueError("a bad log")
    deadline = time.monotonic() + WORKER_DEATH_S
    while any(w.is_alive() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(w.is_alive() for w in workers)


def _pid_and(value: int) -> tuple[int, int]:
    import os

    return os.getpid(), value


def _job_pid_meeting(folder: Path, name: str, names: tuple[str, ...]) -> None:
    """Write this process's pid to ``folder/name.pid``, then wait (at most
    :data:`SUBPROCESS_TIMEOUT_S`) until every job of ``names`` has written its own."""
    import os
    import time

    (folder / f"{name}.pid").write_text(str(os.getpid()))
    deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
    while not all((folder / f"{n}.pid").exists() for n in names):
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {name}: the others never started")
        time.sleep(0.01)


def _warm_marker(path: Path) -> None:
    import os

    path.write_text(str(os.getpid()))


def _raise_log_error() -> None:
    from qukf.logs import LogError

    raise LogError("flight.csv: line 3: not a number in column 'x_m'")


def test_a_pools_first_task_runs_in_its_helper_before_its_warm_up(tmp_path: Path) -> None:
    import functools
    import os

    warm = functools.partial(_warm_marker, tmp_path / "warm")
    with plotting.DrawingPool(2, warm=warm, first=functools.partial(_pid_and, 7)) as pool:
        assert pool.started
        helper, value = pool.first_result()
        assert value == 7 and helper != os.getpid()
        # each job waits for the other to start: they are drawn at the same time, in two processes
        # that the warmed-up helper forked
        jobs = {n: functools.partial(_job_pid_meeting, tmp_path, n, ("a", "b")) for n in ("a", "b")}
        assert pool.draw(jobs) == {"a", "b"}
        assert int((tmp_path / "warm").read_text()) == helper
        drawers = {int((tmp_path / f"{n}.pid").read_text()) for n in ("a", "b")}
        assert len(drawers) == 2 and not drawers & {helper, os.getpid()}
        with pytest.raises(RuntimeError, match="no first task"):
            pool.first_result()  # taken


def test_a_pools_first_task_raises_its_error_here_and_runs_here_without_a_helper() -> None:
    import functools
    import os

    from qukf.logs import LogError

    with plotting.DrawingPool(2, first=_raise_log_error) as pool, pytest.raises(LogError, match="line 3"):
        pool.first_result()
    with plotting.DrawingPool(1, first=functools.partial(_pid_and, 3)) as pool:
        assert not pool.started
        assert pool.first_result() == (os.getpid(), 3)


def test_a_log_read_in_the_helper_has_its_header_checked_here_first(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from qukf import _jit
    from qukf.cli import main
    from qukf.commands import replay as replay_command

    log = tmp_path / "flight.csv"
    log.write_text("t_s,x\n1,2\n")
    assert replay_command._read_ahead(log)

    def too_late(*args: object, **kwargs: object) -> None:
        raise AssertionError("the header's error waited for the helper or the compiler")

    monkeypatch.setattr(_jit, "load_compiler", too_late)
    monkeypatch.setattr(replay_command, "drawing_pool", too_late)
    assert main(["replay", str(log), "--out", str(tmp_path / "out")]) == 2
    assert "unknown column 'x'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_log_is_read_ahead_in_the_helper_only_when_it_is_a_small_file_or_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from qukf.commands import replay as replay_command

    log = tmp_path / "flight.csv"
    log.write_bytes(b"x" * 100)
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(b"y" * 50)
    assert replay_command._read_ahead(log, None) and replay_command._read_ahead(bag)
    assert not replay_command._read_ahead(tmp_path / "missing.csv")  # read here: its error at once
    assert not replay_command._read_ahead(log, tmp_path / "missing_mocap.csv")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "fifo")
        assert not replay_command._read_ahead(tmp_path / "fifo")
    monkeypatch.setattr(replay_command, "READ_AHEAD_MAX_BYTES", 149)
    assert replay_command._read_ahead(bag, log) is False  # 150 bytes together
    assert replay_command._read_ahead(log)
