"""``qukf simulate`` and ``qukf demo``: outputs, the summary, and one-line errors (exit 2)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qukf.cli import main
from qukf.configio import ConfigError
from qukf.runs.run import RUN_ESTIMATORS, RunConfig, make_run_estimator

EXIT_BAD_INPUT = 2
SHORT_CONFIG = "duration_s = 6.0\nseed = 4\n"


def _short_config(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT_CONFIG)
    return path


def test_simulate_writes_the_timeseries_and_prints_the_summary(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rc = main(["simulate", "--config", str(_short_config(tmp_path)), "--in-loop", "truth", "--out", str(out)])
    assert rc == 0
    captured = capsys.readouterr()
    assert "Closed loop: RMS tracking error" in captured.out
    assert "peak rotor thrust" in captured.out and "of 8.75 N" in captured.out
    assert ", 0 saturated steps" in captured.out
    assert "simulation wall time" in captured.out
    assert "| Fx (N) |" in captured.out and "| Mz (N m) |" in captured.out  # the Table III layout
    assert "simulate" in captured.err and "600/600" in captured.err  # the progress bar
    with np.load(out / "timeseries.npz") as z:
        assert z["t"].shape == (600,)
        assert int(z["seed"]) == 4
        assert z["truth_wrench"].shape == (600, 6)


def test_seed_option_overrides_the_config(tmp_path: Path) -> None:
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(_short_config(tmp_path)), "--seed", "9", "--out", str(out),
                 "--no-progress"]) == 0
    with np.load(out / "timeseries.npz") as z:
        assert int(z["seed"]) == 9


def test_a_scenario_file_is_used(tmp_path: Path) -> None:
    sc = tmp_path / "sc.toml"
    sc.write_text("[[segment]]\nname = 'lift'\nstart_s = 1.0\nend_s = 4.0\nFz = 1.0\n")
    out = tmp_path / "o"
    args = ["--config", str(_short_config(tmp_path)), "--scenario", str(sc), "--out", str(out)]
    assert main(["simulate", *args, "--no-progress"]) == 0
    with np.load(out / "timeseries.npz") as z:
        assert z["wrench_true"][250, 2] == pytest.approx(1.0)
        assert np.all(z["wrench_true"][:, :2] == 0.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--config", "missing.toml"], "missing.toml: no such file"),
        (["--scenario", "missing.toml"], "missing.toml: no such file"),
        (["--in-loop", "nope"], "--in-loop: unknown estimator 'nope'"),
        (["--seed", "-1"], "--seed: seed: must be >= 0"),
        (["--vehicle", "nope"], "--vehicle: nope: no such preset or file (presets: acsl-x8, jmavsim-quad, transport"),
        (["--vehicle", "missing.toml"], "--vehicle: missing.toml: no such preset or file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *args, "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("qukf: error: ") and message in err
    assert len(err.splitlines()) == 1


def test_an_out_that_is_a_file_is_refused_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf.runs.run

    def no_run(*args: object, **kwargs: object) -> None:
        raise AssertionError("the run started")

    monkeypatch.setattr(qukf.runs.run, "run_scenario", no_run)
    (tmp_path / "a_file").write_text("")
    assert main(["simulate", "--out", str(tmp_path / "a_file"), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err == f"qukf: error: --out: {tmp_path / 'a_file'} exists and is not a folder"


def test_invalid_config_names_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nrk4_substeps = 0\n")
    assert main(["simulate", "--config", str(bad), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert "plant.rk4_substeps: must be >= 1" in err and len(err.splitlines()) == 1
    bad.write_text("[vehicle]\nname = 'v'\nmass_kg = 1.0\nrotor = []\n"
                   "inertia_kg_m2 = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]\n")
    assert main(["simulate", "--config", str(bad), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert "vehicle.inertia_kg_m2: must be positive definite" in err and len(err.splitlines()) == 1
    bad.write_text("[plant]\nmass_kg = 3.6\n")
    assert main(["simulate", "--config", str(bad), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"qukf: error: {bad}: plant.mass_kg: moved to the vehicle") and len(err.splitlines()) == 1


def test_unknown_subcommand_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly"]) == EXIT_BAD_INPUT


def test_in_loop_choices_live_in_one_registry() -> None:
    assert RUN_ESTIMATORS == ("truth", "qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")
    for name in RUN_ESTIMATORS:
        assert make_run_estimator(name, RunConfig()).name == name


def test_demo_writes_results(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "qukf demo" in out and "qukf-coupled in the loop" in out
    with np.load(tmp_path / "results" / "timeseries.npz") as z:
        assert z["t"].shape == (6500,)
        assert str(z["in_loop"]) == "qukf-coupled"
    for name in ("metrics.json", "table.md", "fig3_trajectory.png", "fig6_wrench.png"):
        assert (tmp_path / "results" / name).stat().st_size > 0


def test_the_installed_command_reports_errors_without_a_traceback(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "qukf.cli", "simulate", "--config", "nope.toml"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_BAD_INPUT
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == "qukf: error: nope.toml: no such file"


def test_run_scenario_takes_a_generator_and_an_estimator_selection() -> None:
    from qukf.runs.run import run_scenario
    from qukf.sim.scenario import default_scenario

    cfg = dataclasses.replace(RunConfig(), duration_s=0.5, seed=7)
    a, _ = run_scenario(cfg, default_scenario(), "qukf-coupled", progress=False, estimators=["qukf-coupled"])
    assert list(a.estimates) == ["qukf-coupled"]
    b, _ = run_scenario(cfg, default_scenario(), "qukf-coupled", progress=False, estimators=["qukf-coupled"],
                        rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.y_meas, b.y_meas)  # default: default_rng(config.seed)
    c, _ = run_scenario(cfg, default_scenario(), "qukf-coupled", progress=False, estimators=["qukf-coupled"],
                        rng=np.random.default_rng([7, 1]))
    assert not np.array_equal(a.y_meas, c.y_meas)
    with pytest.raises(ConfigError, match="estimators: unknown estimator 'ukf'"):
        run_scenario(cfg, default_scenario(), progress=False, estimators=["ukf"])
