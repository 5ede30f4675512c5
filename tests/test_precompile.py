"""``qukf compile``: its units compile exactly what the runs they stand for compile, so that a
run after it reads every cached kernel from disk and compiles none."""

from __future__ import annotations

import importlib.util
import io
import os
import subprocess
import sys
from pathlib import Path

import numba
import pytest

import qukf._jit as jit_module
from conftest import SHARED_DATA, simulate_to_csv
from qukf.cli import main
from qukf.commands.compile import DEMO_UNITS, TARGETS, Unit, precompile

QUKF = Path(sys.executable).parent / "qukf"
PX4_LOG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"
# A short run of `qukf demo`'s configuration (the coupled QUKF in the loop, all four filters
# beside it) that prints how many of qukf's kernels it compiled.
DEMO_PROBE = """
import dataclasses
from qukf._jit import compile_tally
from qukf.runs.run import RunConfig, run_scenario, scenario_or_default
config = RunConfig()
config = dataclasses.replace(config, duration_s=5 * config.plant.sample_time_s)
before = compile_tally()
run_scenario(config, scenario_or_default(None, config), progress=False)
print(compile_tally().kernels - before.kernels)
"""
# A replay of ``LOG`` (argv[1]) with every default estimator, after which it prints how many of
# qukf's kernels it compiled.
REPLAY_PROBE = """
import sys
from qukf._jit import compile_tally
from qukf.logs import read_log
from qukf.replay.run import replay
from qukf.replay.stream import replay_vehicle
log = read_log(sys.argv[1])
before = compile_tally()
replay(log, replay_vehicle(sys.argv[2] if len(sys.argv) > 2 else None, log), progress=False)
print(compile_tally().kernels - before.kernels)
"""
needs_jit = pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT is set: nothing compiles")


@needs_jit
def test_a_demo_run_after_qukf_compile_compiles_no_kernel() -> None:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    done = subprocess.run([str(QUKF), "compile", "--for", "demo"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    probe = subprocess.run([sys.executable, "-c", DEMO_PROBE], capture_output=True, text=True, env=env)
    assert probe.returncode == 0, probe.stderr
    assert int(probe.stdout.strip().splitlines()[-1]) == 0, "the demo compiled kernels the units did not"


def _replay_compiles(env: dict[str, str], *argv: str) -> int:
    probe = subprocess.run([sys.executable, "-c", REPLAY_PROBE, *argv], capture_output=True, text=True, env=env)
    assert probe.returncode == 0, probe.stderr
    return int(probe.stdout.strip().splitlines()[-1])


@needs_jit
def test_a_replay_of_a_log_with_its_imu_after_qukf_compile_compiles_no_kernel(tmp_path: Path) -> None:
    # a log of another length and seed than the unit's, its IMU at its own rate, as a ULog's or a bag's
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    done = subprocess.run([str(QUKF), "compile", "--for", "all"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    csv = simulate_to_csv(tmp_path, 'duration_s = 1.0\nseed = 3\n[sensors]\nset = "paper+imu"\n')
    assert _replay_compiles(env, str(csv)) == 0, "the replay compiled kernels the units did not"
    if PX4_LOG.exists() and importlib.util.find_spec("pyulog") is not None:
        assert _replay_compiles(env, str(PX4_LOG), "jmavsim-quad") == 0, "the PX4 log's replay compiled kernels"


def test_every_target_covers_the_demo_and_names_known_estimators() -> None:
    from qukf.runs.run import ESTIMATOR_NAMES
    from qukf.sensors import SENSOR_SETS

    for units in TARGETS.values():
        assert set(DEMO_UNITS) <= set(units)
        assert all(u.estimator in ESTIMATOR_NAMES and u.sensors in SENSOR_SETS for u in units)
    assert {u.estimator for u in DEMO_UNITS} == set(ESTIMATOR_NAMES)


def test_a_unit_reports_itself_in_one_line() -> None:
    out = io.StringIO()
    wall = precompile([Unit("qukf-paper", "paper")], jobs=1, stream=out)
    lines = out.getvalue().splitlines()
    assert wall > 0.0
    assert len(lines) >= 1 and lines[-1].startswith("qukf compile: [1/1] qukf-paper (paper sensors): ")
    assert lines[-1].endswith(" s") and "kernels compiled in" in lines[-1]


def test_the_warm_mark_follows_the_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit_module, "_STAMP", tmp_path / "__pycache__" / "numba-sources.sha1")
    assert not jit_module.is_precompiled("demo")
    jit_module.mark_precompiled("demo")
    assert jit_module.is_precompiled("demo") and not jit_module.is_precompiled("all")
    monkeypatch.setattr(jit_module, "sources_digest", lambda: "an edited source tree")
    assert not jit_module.is_precompiled("demo")


def test_bad_jobs_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compile", "--jobs", "0", "--force"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "qukf compile: --jobs must be at least 1, got 0"
