"""A run killed (SIGKILL) at random moments while it writes its outputs leaves its folder with
either the whole earlier set or the whole new one, never a mixture or a half-written file, and
the next write removes what the killed ones left aside.

Each writer is forked after the run, in a process group of its own (the figures are drawn in
processes of their own, killed with it), and killed after a delay drawn from a seeded
generator over the time a whole write takes.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from qukf._io import MANIFEST
from qukf.logs import read_log
from qukf.replay.outputs import write_outputs as write_replay_outputs
from qukf.replay.run import replay
from qukf.runs.outputs import write_outputs as write_run_outputs
from qukf.runs.run import RunConfig, build_metrics, run_scenario
from qukf.sim.scenario import default_scenario
from qukf.vehicles import preset

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks and kills: Linux only")

KILL_POINTS = 20  # kills per writer
SEED = 20261223  # the kill delays' generator
# Delays are drawn over this multiple of a whole write's time (the slowest of WRITE_TIMINGS), so
# that some kills come after it; one more write is left to finish (whatever the machine's load
# while the test runs), so that a kill after it finds the new set whole.
DELAY_SPAN = 1.2
WRITE_TIMINGS = 3
PNG_END = b"IEND\xaeB`\x82"  # the last chunk of a complete PNG


def _forked(write: Callable[[], object]) -> int:
    pid = os.fork()
    if pid == 0:  # the writer: its own process group, so that a kill reaches its figure workers
        os.setpgid(0, 0)
        try:
            write()
        finally:
            os._exit(0)
    return pid


def _kill_after(write: Callable[[], object], delay_s: float) -> None:
    pid = _forked(write)
    time.sleep(delay_s)
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:  # it finished first
        pass
    os.waitpid(pid, 0)


def _whole_write_s(write: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    pid = _forked(write)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    return time.perf_counter() - t0


def _complete(path: Path) -> None:
    """The file reads whole: a .npz loads, a .json parses, a .png ends with its last chunk."""
    if path.suffix == ".npz":
        with np.load(path) as z:
            for k in z.files:
                z[k]
    elif path.suffix == ".json":
        json.loads(path.read_text())
    elif path.suffix == ".png":
        assert path.read_bytes().endswith(PNG_END), path
    else:
        assert path.stat().st_size > 0, path


def _inodes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_ino for p in out.iterdir()}


def _check_kills(write: Callable[[], object], out: Path) -> None:
    write()  # the earlier set, in place
    old = _inodes(out)
    names = set(old)
    assert MANIFEST in names and len(names) > 2
    rng = np.random.default_rng(SEED)
    span = DELAY_SPAN * max(_whole_write_s(write) for _ in range(WRITE_TIMINGS))
    outcomes = set()
    for delay in [*rng.uniform(0.0, span, KILL_POINTS), None]:
        before = _inodes(out)
        if delay is None:  # the kill comes after the write
            _whole_write_s(write)
        else:
            _kill_after(write, float(delay))
        now = _inodes(out)
        assert set(now) == names, (delay, sorted(now))
        kept = {n for n in names if now[n] == before[n]}
        when = "its end" if delay is None else f"{delay:.3f} s"
        assert kept in (set(), names), f"a mixture of two sets after a kill at {when}: kept {sorted(kept)}"
        for n in names:
            _complete(out / n)
        outcomes.add("old" if kept else "new")
    write()  # a write that finishes removes what the killed ones left aside
    assert not [p.name for p in out.parent.iterdir() if p.name.startswith(".")]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".") and p.name != MANIFEST]
    assert outcomes == {"old", "new"}, outcomes  # the kills fell both before and after a swap


def test_a_killed_simulate_leaves_the_old_set_or_the_new(tmp_path: Path) -> None:
    config = RunConfig(seed=1, duration_s=1.0)
    result, wall_s = run_scenario(config, default_scenario(), "qukf-coupled", progress=False)
    metrics = build_metrics(result, config, wall_s)
    out = tmp_path / "run"
    _check_kills(lambda: write_run_outputs(result, metrics, out), out)


def test_a_killed_replay_leaves_the_old_set_or_the_new(tmp_path: Path) -> None:
    log = read_log(REPO / "examples" / "flight-example.csv")
    result = replay(log, preset("transport"), ["qukf-coupled"], progress=False)
    out = tmp_path / "replay"
    _check_kills(lambda: write_replay_outputs(result, out), out)
