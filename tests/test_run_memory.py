"""A run's memory is planned before it starts: the plan bounds what the records take, and a run
that would not fit in the memory available is refused in one line, unless forced."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest

import qukf.sim.loop as loop
from qukf.cli import main
from qukf.runs.run import RunConfig, run_scenario, with_sensors
from qukf.sim.scenario import default_scenario

EXIT_BAD_INPUT = 2
SHORT_S, LONG_S = 2.0, 4.0
# The plan is an estimate from above, but not a wild one: at most this many times what the
# records of a run's extra steps take.
PLAN_OVER_MEASURED_MAX = 3.0


def _traced_peak_bytes(config: RunConfig) -> int:
    tracemalloc.start()
    try:
        run_scenario(config, default_scenario(), "qukf-coupled", progress=False)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("sensors", ["paper", "paper+imu"])
def test_the_plan_bounds_the_memory_a_run_takes_per_step(sensors: str) -> None:
    short, long = (with_sensors(RunConfig(seed=0, duration_s=d), sensors) for d in (SHORT_S, LONG_S))
    run_scenario(short, default_scenario(), "qukf-coupled", progress=False)  # compiled before it is measured
    measured = _traced_peak_bytes(long) - _traced_peak_bytes(short)
    n = 4  # the four estimators of a run
    planned = loop.planned_bytes(long, n) - loop.planned_bytes(short, n)
    assert measured < planned < PLAN_OVER_MEASURED_MAX * measured, (measured, planned)


def test_a_run_too_large_for_the_memory_is_refused_in_one_line(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "long.toml"
    config.write_text("duration_s = 1e6\n")
    argv = ["simulate", "--config", str(config), "--out", str(tmp_path / "out"), "--no-progress"]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: the run's records (") and err.count("\n") == 1, err
    assert "100000000 steps of 0.01 s, 4 estimators" in err and "GB available" in err and "--force" in err
    assert not (tmp_path / "out").exists()


def test_force_runs_what_the_plan_would_refuse(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(loop, "available_bytes", lambda: 1000)
    config = RunConfig(seed=0, duration_s=0.5)
    with pytest.raises(loop.RunTooLarge, match=r"more than 80 % of the 1e-06 GB available"):
        run_scenario(config, default_scenario(), "qukf-coupled", progress=False)
    result, _ = run_scenario(config, default_scenario(), "qukf-coupled", progress=False, force=True)
    assert result.t.shape == (50,)
