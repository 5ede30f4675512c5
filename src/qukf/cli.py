"""The ``qukf`` command line: it parses the arguments and dispatches to the verb's module,
``qukf.commands.<verb>`` (its ``add_parser`` and ``command``).

* ``qukf simulate [--config FILE] [--vehicle NAME|FILE] [--scenario FILE] [--seed N] [--in-loop
  NAME] [--sensors paper|paper+imu] [--out DIR]`` runs the human-guidance scenario with one
  estimator in the loop and all four QUKF/EKF estimators beside it, prints Table III and the
  convergence times, and writes ``timeseries.npz``, ``metrics.json``, ``table.md`` and
  Figures 3-6 into ``DIR`` (:mod:`qukf.commands.simulate`); ``qukf demo`` runs the default one;
* ``qukf consistency`` measures NEES and NIS over Monte Carlo runs
  (:mod:`qukf.evaluation.consistency`);
* ``qukf campaign`` runs N seeded runs on Dask and tests the paper's claims
  (:mod:`qukf.evaluation.campaign`); ``qukf study attitude|regimes`` the all-attitude study and
  the regimes where the QUKF and the EKF differ (:mod:`qukf.studies`);
* ``qukf bound`` the linear accuracy reference (:mod:`qukf.evaluation.bound`);
* ``qukf vehicles [NAME|FILE]`` lists the vehicle presets, or shows one vehicle (a preset or a
  vehicle file, which it validates) in full;
* ``qukf bench`` times the filters (:mod:`qukf.evaluation.bench`);
* ``qukf replay LOG`` runs the estimators on a flight log, with calibration
  (:mod:`qukf.replay`); ``qukf simulate --export-csv FILE`` writes a run as such a log;
* ``qukf stream --mavlink URL --vehicle NAME|FILE`` estimates live from a MAVLink link
  (:mod:`qukf.live`);
* ``qukf compile`` fills numba's cache with the common runs' kernels, on every core.

Bad input (a missing file, an invalid configuration) prints one line to stderr and exits with
status 2.

A verb's module is imported only when that verb runs (or when the full help is asked for), so
that the command starts without loading the estimators, matplotlib or scipy it does not need.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import importlib.util
import os
import sys
import types
from collections.abc import Callable, Sequence
from typing import Any

from qukf.commands import DEFAULT_OUT, EXIT_BAD_INPUT, BadInput, run_verb
from qukf.configio import ConfigError

__all__ = ["COMMANDS", "DEFAULT_OUT", "DESCRIPTION", "EXIT_BAD_INPUT", "PARSERS", "VERBS", "BadInput", "main"]

DESCRIPTION = ("Estimate the state of a multirotor and the force and torque a person applies to it, "
               "without a force-torque sensor (a quaternion unscented Kalman filter). Start with "
               "`qukf replay LOG --vehicle NAME|FILE` to run the estimators on your own flight log, "
               "`qukf vehicles FILE` to check a vehicle file, or `qukf simulate` (and `qukf demo`) to fly "
               "the two-quadrotor payload transport, or any multirotor, in simulation.")

# The verbs in the order of the help: what a user does first comes first. Each is the module
# qukf.commands.<verb>, imported only when that verb runs (or the full help is asked for).
VERBS = ("replay", "stream", "simulate", "vehicles", "demo", "compile", "bound", "study", "consistency", "campaign",
         "bench")


def _verb(name: str) -> Any:
    """The module ``qukf.commands.<name>``, imported now. Each import is written out (not built
    from the name), so that the import graph that tests/test_architecture.py reads shows it."""
    if name == "replay":
        from qukf.commands import replay

        return replay
    if name == "stream":
        from qukf.commands import stream

        return stream
    if name == "simulate":
        from qukf.commands import simulate

        return simulate
    if name == "vehicles":
        from qukf.commands import vehicles

        return vehicles
    if name == "demo":
        from qukf.commands import demo

        return demo
    if name == "compile":
        from qukf.commands import compile

        return compile
    if name == "bound":
        from qukf.commands import bound

        return bound
    if name == "study":
        from qukf.commands import study

        return study
    if name == "consistency":
        from qukf.commands import consistency

        return consistency
    if name == "campaign":
        from qukf.commands import campaign

        return campaign
    if name == "bench":
        from qukf.commands import bench

        return bench
    raise KeyError(name)


def _adder(name: str) -> Callable[[Any], None]:
    def add(sub: Any) -> None:
        _verb(name).add_parser(sub)

    return add


def _runner(name: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        return int(_verb(name).command(args))

    return run


# The verbs that fly or read a vehicle, and so take --allow-implausible.
VEHICLE_VERBS = ("vehicles", "simulate", "replay", "stream", "campaign", "consistency", "bound")
# Each subcommand's parser and command; each imports its module when called.
PARSERS: dict[str, Callable[[Any], None]] = {name: _adder(name) for name in VERBS}
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {name: _runner(name) for name in VERBS}


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of the ``qukf`` command: with ``command``, only that subcommand's options are
    built (the others are bare placeholders, so that nothing else is imported); without, all of
    them (for the help and usage errors)."""
    parser = argparse.ArgumentParser(prog="qukf", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, add in PARSERS.items():
        if command is None or name == command:
            add(sub)
            if name in VEHICLE_VERBS:
                sub.choices[name].add_argument(
                    "--allow-implausible", action="store_true",
                    help="accept a vehicle whose mass is outside 1 g to 1000 kg (refused otherwise)")
        else:
            sub.add_parser(name)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` starts with, if it is one (``qukf -h simulate`` is not: its help
    lists every subcommand)."""
    return argv[0] if argv and argv[0] in PARSERS else None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qukf`` command; returns the exit status.

    Called as the program (``argv`` None: the ``qukf`` script, ``python -m qukf.cli``), it
    defers numpy's unused submodules (:func:`_defer_unused_numpy_modules`), loads SciPy's BLAS
    for numba without the rest of ``scipy.linalg`` (:func:`_load_blas_alone`; not for the verbs
    of :data:`BLAS_LOADED_LATER`) and freezes the objects left (:func:`gc.freeze`) before
    returning: the interpreter's shutdown then does not garbage-collect them (the process's
    memory is released as a whole anyway), which took ~0.3 s after a simulation.
    """
    if argv is None:
        _defer_unused_numpy_modules()
        if _command_of(sys.argv[1:]) not in BLAS_LOADED_LATER:
            _load_blas_alone()
    try:
        return _run(sys.argv[1:] if argv is None else list(argv))
    finally:
        if argv is None:
            gc.freeze()


# numpy's submodules that SciPy's array-API layer reads (it copies every public attribute of
# numpy when scipy.linalg is imported, which numba does when it first loads a kernel) and that
# a command never uses: importing them took ~0.1 s of every command's start (f2py 60 ms,
# testing 40 ms, on a quiet machine).
DEFERRED_NUMPY_MODULES = ("f2py", "testing")


def _defer_unused_numpy_modules() -> list[str]:
    """Make each of :data:`DEFERRED_NUMPY_MODULES` that is not imported yet a lazy module
    (:class:`importlib.util.LazyLoader`): it is bound as numpy's attribute and in
    :data:`sys.modules`, and runs its code at its first attribute access, so a program that
    uses it gets the same module, only later. Returns the names deferred. A submodule that
    numpy cannot find is left alone."""
    import numpy

    deferred = []
    for name in DEFERRED_NUMPY_MODULES:
        full = f"numpy.{name}"
        if full in sys.modules or name in vars(numpy):
            continue
        spec = importlib.util.find_spec(full)
        if spec is None or spec.loader is None:
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)  # binds the lazy loader; the module's code runs later
        setattr(numpy, name, module)
        deferred.append(name)
    return deferred


# The verbs for which the program leaves SciPy's BLAS to load when numba first needs it: the
# benchmark pins itself to one core first, and OpenBLAS sizes its pool of threads when it
# loads, so a BLAS loaded before the pin runs its larger products in threads that share that
# one core (35 times slower at the scaling rows' 78 x 78).
BLAS_LOADED_LATER = ("bench",)


def _load_blas_alone() -> bool:
    """Import ``scipy.linalg.cython_blas`` without running ``scipy/linalg/__init__.py``; whether
    it did.

    numba's first kernel load checks for BLAS by importing ``scipy.linalg.cython_blas``, and its
    compiled ``np.dot`` calls the BLAS that module exports. Importing it the usual way first
    runs ``scipy.linalg``'s ``__init__``, which builds that package's whole public API (and
    SciPy's array-API layer): about 0.1 s of every command's start, for a module that itself
    loads in about 0.01 s. So the submodule is imported under a bare stand-in for its package
    (a module with the package's ``__path__`` and nothing else), which is then removed: a
    later ``import scipy.linalg`` runs the real ``__init__`` as it would have, and finds the
    same ``cython_blas`` in :data:`sys.modules`. Should the submodule not import so (another
    SciPy), everything it added is removed and numba imports it the usual way.
    """
    package, name = "scipy.linalg", "scipy.linalg.cython_blas"
    if package in sys.modules or name in sys.modules:
        return False
    try:
        import scipy
    except ImportError:
        return False
    before = set(sys.modules)
    stand_in = types.ModuleType(package)
    stand_in.__path__ = [os.path.join(path, "linalg") for path in scipy.__path__]
    sys.modules[package] = stand_in
    try:
        importlib.import_module(name)
    except Exception:  # any failure: leave it to the usual import
        for added in set(sys.modules) - before:
            if added == package or added.startswith(package + "."):
                del sys.modules[added]
        return False
    finally:
        if sys.modules.get(package) is stand_in:
            del sys.modules[package]
    return True


def _run(argv: list[str]) -> int:
    parser = _parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has printed its message
        code: Any = exc.code
        return code if isinstance(code, int) else EXIT_BAD_INPUT
    try:
        return run_verb(COMMANDS[args.command], args)
    except (BadInput, ConfigError, OSError) as exc:
        print(f"qukf: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
