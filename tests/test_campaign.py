"""``qukf campaign`` on a two-worker Dask cluster: stored runs, statistics, resume after an
interruption, the claims and their verdict rules, and one-line errors for bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest

from conftest import REPO
from qukf.cli import main
from qukf.configio import jsonable
from qukf.evaluation import campaign as cp
from qukf.evaluation import stats as st
from qukf.runs.run import RunConfig
from qukf.sim.scenario import Scenario, Segment

distributed = pytest.importorskip("distributed", reason="the campaign extra (dask[distributed]) is not installed")

EXIT_BAD_INPUT = 2
DURATION_S = 2.0
# A push that ramps up over 0.2-0.5 s and down over 1.1-1.4 s: two ramps inside a 2 s run.
SCENARIO_TOML = "ramp_s = 0.3\n[[segment]]\nname = 'push'\nstart_s = 0.2\nend_s = 1.4\nFx = 1.0\n"
SCENARIO = Scenario(ramp_s=0.3, segment=(Segment(name="push", start_s=0.2, end_s=1.4, Fx=1.0),))
# Fields of a record that are wall times, which differ from one execution to the next.
TIMING_KEYS = {"update_us_median", "simulate_wall_s", "compile_s", "task_wall_s", "task_cpu_s"}
# Seconds to wait for a campaign subprocess to store its first runs.
STARTUP_TIMEOUT_S = 180.0
# A figure is "not blank" if its pixels vary by at least this much (RGB in [0, 1]).
MIN_PIXEL_STD = 0.05


def spec(runs: int, **kw: Any) -> cp.CampaignSpec:
    return cp.CampaignSpec(runs=runs, config=RunConfig(duration_s=DURATION_S), scenario=SCENARIO, **kw)


def without_timing(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: without_timing(x) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [without_timing(x) for x in v]
    return v


def stored(out: Path) -> dict[int, dict[str, Any]]:
    return {int(p.stem.removeprefix("run-")): json.loads(p.read_text()) for p in (out / "runs").glob("run-*.json")}


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """Two worker processes of one thread each, started after one run in this process (which
    refreshes numba's on-disk cache, so that the workers load the kernels instead of compiling
    them both at once)."""
    cp.run_one(spec(1, estimators=("qukf-coupled",)), 0)
    import logging

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def four_runs(cluster: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("campaign") / "c"
    summary, _ = cp.run_campaign(spec(4), out, scheduler=cluster.scheduler_address, progress=False)
    return out, summary


def test_every_run_is_stored_once_with_its_generator(four_runs: tuple[Path, dict[str, Any]]) -> None:
    out, summary = four_runs
    runs = stored(out)
    assert sorted(runs) == [0, 1, 2, 3]
    for i, rec in runs.items():
        assert rec["run"] == i and rec["rng"] == [0, i]
        assert set(rec["metrics"]["filters"]) == set(cp.ESTIMATORS)
    assert not list((out / "runs").glob(".*"))  # no temporary file left
    assert summary["runs"] == summary["completed"] == 4 and summary["runs_this_session"] == 4
    assert summary["workers"] == 2


def test_a_worker_computes_what_this_process_computes(four_runs: tuple[Path, dict[str, Any]]) -> None:
    out, _ = four_runs
    assert without_timing(stored(out)[2]) == without_timing(cp.run_one(spec(4), 2))


def test_summary_statistics_come_from_the_stored_runs(four_runs: tuple[Path, dict[str, Any]]) -> None:
    out, summary = four_runs
    runs = stored(out)
    fx = [runs[i]["metrics"]["filters"]["qukf-coupled"]["rmse"]["Fx"] for i in range(4)]
    entry = summary["estimators"]["qukf-coupled"]["rmse"]["Fx"]
    assert entry["mean"] == pytest.approx(np.mean(fx)) and entry["median"] == pytest.approx(np.median(fx))
    assert entry["ci95"] == pytest.approx(st.bootstrap_ci(fx, st.bootstrap_rng(0)))
    ekf = [runs[i]["metrics"]["filters"]["ekf-coupled"]["rmse"]["Mz"] for i in range(4)]
    qukf = [runs[i]["metrics"]["filters"]["qukf-coupled"]["rmse"]["Mz"] for i in range(4)]
    imp = summary["improvement_qukf_over_ekf"]["coupled"]["Mz"]
    assert imp["mean_pct"] == pytest.approx(np.mean(100 * (np.array(ekf) - qukf) / ekf))
    assert imp["ci95_pct"] == pytest.approx(st.improvement_summary(ekf, qukf, st.bootstrap_rng(0))["ci95_pct"])
    tc = summary["estimators"]["qukf-coupled"]["t_c"]
    assert [r["component"] for r in tc["ramps"]] == ["Fx", "Fx"]
    assert [r["t_end"] for r in tc["ramps"]] == pytest.approx([0.5, 1.4])
    assert tc["ramps"][0]["window_end_s"] == pytest.approx(1.1)
    assert 0.0 <= tc["ramps_converged_fraction"] <= 1.0
    assert summary["estimators"]["qukf-coupled"]["update_us"]["median"] > 0.0


def test_the_outputs_have_the_documented_layout(four_runs: tuple[Path, dict[str, Any]]) -> None:
    out, summary = four_runs
    on_disk = json.loads((out / "campaign.json").read_text())
    assert on_disk == json.loads(json.dumps(jsonable(summary)))  # the file holds what was returned
    assert on_disk["runs"] == 4 and on_disk["seed"] == 0 and on_disk["wall_s"] > 0 and on_disk["per_run_s"] > 0
    for name in cp.ESTIMATORS:
        e = on_disk["estimators"][name]
        assert set(e["rmse"]["Mz"]) == {"mean", "median", "ci95", "n"}
        assert {"mean", "ramps_converged_fraction", "ramps"} <= set(e["t_c"]) and "ramps" in e["t_c_raw"]
        assert "median" in e["update_us"]
    assert set(on_disk["improvement_qukf_over_ekf"]) == {"coupled", "paper"}
    assert [c["id"] for c in on_disk["claims"]] == ["C1", "C2", "C3", "C4", "C5"]
    for c in on_disk["claims"]:
        assert c["verdict"] in {cp.CONFIRMED, cp.NOT_REPRODUCED, cp.CONTRADICTED, cp.NOT_TESTED}
        assert c["paper"] and c["ours"] and c["reason"]
    assert on_disk["claims"][3]["verdict"] == cp.NOT_TESTED  # C4 without --attitude
    md = (out / "claims.md").read_text()
    assert md.count("\n| C") == 5 and "did not test it" in md
    img = matplotlib.image.imread(out / "campaign.png")
    assert img[..., :3].std() > MIN_PIXEL_STD
    settings = json.loads((out / "settings.json").read_text())
    assert settings["seed"] == 0 and settings["config"]["duration_s"] == DURATION_S
    assert settings["sensors"] == "paper" and settings["vehicle"] == "transport"


def test_a_subset_then_resume_equals_the_whole(cluster: Any, four_runs: tuple[Path, dict[str, Any]],
                                               tmp_path: Path) -> None:
    """Two runs, then --resume with four: only the missing two run, and every stored run equals
    the uninterrupted campaign's."""
    whole_dir, _ = four_runs
    out = tmp_path / "c"
    cp.run_campaign(spec(2), out, scheduler=cluster.scheduler_address, progress=False)
    assert sorted(stored(out)) == [0, 1]
    summary, _ = cp.run_campaign(spec(4), out, scheduler=cluster.scheduler_address, resume=True, progress=False)
    assert summary["runs_this_session"] == 2 and summary["completed"] == 4
    resumed, whole = stored(out), stored(whole_dir)
    assert sorted(resumed) == [0, 1, 2, 3]
    for i in range(4):
        assert without_timing(resumed[i]) == without_timing(whole[i])
    # Resuming a complete campaign runs nothing.
    again, _ = cp.run_campaign(spec(4), out, scheduler=cluster.scheduler_address, resume=True, progress=False)
    assert again["runs_this_session"] == 0 and again["completed"] == 4
    # The campaign's wall time adds up its two sessions that computed runs.
    assert [x["runs_done"] for x in again["sessions"]] == [2, 2]
    assert again["wall_s"] == pytest.approx(sum(x["wall_s"] for x in again["sessions"]))
    assert again["per_run_s"] == pytest.approx(again["wall_s"] / 4)


def test_a_killed_campaign_resumes_without_losing_a_run(cluster: Any, tmp_path: Path) -> None:
    """The command is killed (SIGKILL: no clean-up at all) once a few runs are stored; the same
    command with --resume runs only the missing ones, and every run equals the one this process
    computes for its seed."""
    runs = 300
    (tmp_path / "short.toml").write_text(f"duration_s = {DURATION_S}\n")
    (tmp_path / "sc.toml").write_text(SCENARIO_TOML)
    out = tmp_path / "c"
    args = [sys.executable, "-m", "qukf.cli", "campaign", "--runs", str(runs), "--config", str(tmp_path / "short.toml"),
            "--scenario", str(tmp_path / "sc.toml"), "--estimators", "qukf-coupled", "--seed", "3",
            "--scheduler", cluster.scheduler_address, "--out", str(out), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while len(list((out / "runs").glob("run-*.json"))) < 3:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline, "the campaign stored no run in time"
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = stored(out)
    assert 3 <= len(before) < runs, "the campaign finished before it was killed: nothing was interrupted"
    done = subprocess.run([*args, "--resume"], env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["runs_this_session"] == runs - len(before) and summary["completed"] == runs
    after = stored(out)
    assert sorted(after) == list(range(runs))
    assert not list((out / "runs").glob(".*"))
    for i, rec in before.items():  # the stored runs were kept as they were
        assert after[i] == rec
    check = spec(runs, seed=3, estimators=("qukf-coupled",))
    for i in (0, runs // 2, runs - 1):
        assert without_timing(after[i]) == without_timing(cp.run_one(check, i))
    assert "| C1:" in done.stdout and "wrote" in done.stdout


def test_the_default_local_cluster(tmp_path: Path) -> None:
    """No --scheduler: a LocalCluster of this machine's cores, through the same Client(address)."""
    out = tmp_path / "c"
    summary, paths = cp.run_campaign(spec(2, estimators=("qukf-coupled",)), out, progress=False)
    assert summary["completed"] == 2 and 1 <= summary["workers"] <= min(2, cp.local_cores())
    assert summary["estimators_run"] == ["qukf-coupled"] and summary["improvement_qukf_over_ekf"] == {}
    assert all(p.exists() for p in paths)


# --- bad input: one line, exit status 2, nothing run -------------------------------------------

def _short_config(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(f"duration_s = {DURATION_S}\n")
    return path


def _scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "sc.toml"
    path.write_text(SCENARIO_TOML)
    return path


def _cli_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["campaign", *args]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize(("args", "message"), [
    (["--runs", "-3"], "--runs: must be a whole number from 1"),
    (["--runs", "0"], "--runs: must be a whole number from 1"),
    (["--estimators", "qukf-coupled,qukf-x"], "--estimators: unknown estimator 'qukf-x'"),
    (["--estimators", ","], "--estimators: name at least one estimator"),
    (["--in-loop", "kf"], "--in-loop: unknown estimator 'kf'"),
    (["--sensors", "imu"], "--sensors: unknown sensor set 'imu'"),
    (["--vehicle", "x500.toml"], "--vehicle: "),
    (["--seed", "-1"], "--seed: must be a whole number >= 0"),
    (["--duration", "0"], "--duration: must be a positive number"),
])
def test_bad_options_are_refused(args: list[str], message: str, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    err = _cli_error([*args, "--out", str(tmp_path / "c")], capsys)
    assert message in err
    assert not (tmp_path / "c").exists()


def test_missing_dask_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed raises ImportError
    err = _cli_error(["--runs", "2", "--out", str(tmp_path / "c")], capsys)
    assert "qukf campaign needs dask: pip install qukf[campaign]" in err
    assert not (tmp_path / "c").exists()


def test_resume_refuses_other_settings_and_names_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c"
    cp.prepare_directory(spec(2), out, resume=False)
    (tmp_path / "long.toml").write_text("duration_s = 3.0\n")
    (tmp_path / "sc.toml").write_text(SCENARIO_TOML)
    err = _cli_error(["--resume", "--runs", "2", "--config", str(tmp_path / "long.toml"), "--scenario",
                      str(tmp_path / "sc.toml"), "--in-loop", "ekf-coupled", "--out", str(out)], capsys)
    assert "different settings" in err
    assert "config.duration_s: 2.0 in the directory, 3.0 now" in err
    assert "in_loop: 'qukf-coupled' in the directory, 'ekf-coupled' now" in err


def test_a_used_directory_needs_resume_and_resume_needs_a_campaign(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c"
    cp.prepare_directory(spec(2), out, resume=False)
    assert "holds a campaign already; pass --resume" in _cli_error(["--runs", "2", "--out", str(out)], capsys)
    empty = tmp_path / "empty"
    assert "holds no campaign" in _cli_error(["--resume", "--out", str(empty)], capsys)


def test_a_bad_attitude_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "attitude.json"
    bad.write_text(json.dumps({"runs": 5, "estimators": {"qukf": {"diverged_runs": 0}}}))
    err = _cli_error(["--attitude", str(bad), "--out", str(tmp_path / "c")], capsys)
    assert "--attitude" in err and "malformed" in err
    assert not (tmp_path / "c").exists()


def test_settings_differences_name_the_path() -> None:
    a = {"seed": 0, "config": {"plant": {"mass_kg": 3.49}, "k": [1, 2]}, "x": 1}
    b = {"seed": 0, "config": {"plant": {"mass_kg": 3.6}, "k": [1, 3]}, "y": 2}
    assert cp.settings_differences(a, b) == [
        "config.k[1]: 2 in the directory, 3 now", "config.plant.mass_kg: 3.49 in the directory, 3.6 now",
        "x: 1 in the directory, absent now", "y: absent in the directory, 2 now"]
    assert cp.settings_differences(a, a) == []


# --- the verdict rules ---------------------------------------------------------------------------

def test_interval_verdicts() -> None:
    assert cp.interval_verdict([0.1, 0.3], 0.45, claim_below=True) == cp.CONFIRMED
    assert cp.interval_verdict([0.5, 0.9], 0.45, claim_below=True) == cp.CONTRADICTED
    assert cp.interval_verdict([0.3, 0.5], 0.45, claim_below=True) == cp.NOT_REPRODUCED
    assert cp.interval_verdict([20.0, 30.0], 18.0, claim_below=False) == cp.CONFIRMED
    assert cp.interval_verdict([-1.0, 1.0], 18.0, claim_below=False) == cp.CONTRADICTED
    assert cp.interval_verdict(None, 18.0, claim_below=False) == cp.NOT_TESTED
    assert cp.all_of([cp.CONFIRMED, cp.CONFIRMED]) == cp.CONFIRMED
    assert cp.all_of([cp.CONFIRMED, cp.CONTRADICTED]) == cp.NOT_REPRODUCED
    assert cp.all_of([cp.CONTRADICTED, cp.CONTRADICTED, cp.NOT_TESTED]) == cp.CONTRADICTED
    assert cp.best_of([cp.CONTRADICTED, cp.CONFIRMED]) == cp.CONFIRMED
    assert cp.best_of([cp.CONTRADICTED, cp.NOT_REPRODUCED]) == cp.NOT_REPRODUCED
    assert cp.best_of([cp.NOT_TESTED]) == cp.NOT_TESTED


def test_c1_is_judged_on_the_components_the_paper_claims_18_to_80_percent_on() -> None:
    """The paper's Table III prints +79.50, +78.71, +79.50 (x y z), +18.38, +19.63, +20.32
    (vx vy vz), +43.65, +66.41, +59.25 (p q r), +4.762 (Fx), -48.35 (Fy), +26.85 (Fz), +79.41 % (Mz)."""
    assert set(cp.C1_COMPONENTS) == {"x", "y", "z", "vx", "vy", "vz", "p", "q", "r", "Fz", "Mz"}


def _imp(pct: float, half: float) -> dict[str, Any]:
    return {"mean_pct": pct, "median_pct": pct, "ci95_pct": [pct - half, pct + half], "ratio_of_means_pct": pct}


def test_c1_verdicts() -> None:
    good = {c: _imp(40.0, 5.0) for c in cp.C1_COMPONENTS}
    none = {c: _imp(0.0, 0.5) for c in cp.C1_COMPONENTS}
    assert cp.claim_c1({"coupled": good})["verdict"] == cp.CONFIRMED
    assert cp.claim_c1({"coupled": none, "paper": none})["verdict"] == cp.CONTRADICTED
    assert cp.claim_c1({"coupled": none, "paper": good})["verdict"] == cp.CONFIRMED  # benefit of the doubt
    assert cp.claim_c1({"coupled": {**good, "Mz": _imp(18.0, 3.0)}})["verdict"] == cp.NOT_REPRODUCED
    assert cp.claim_c1({})["verdict"] == cp.NOT_TESTED


def _tc(frac_runs: float, ci: list[float] | None) -> dict[str, Any]:
    mean = None if ci is None else {"mean": sum(ci) / 2, "median": sum(ci) / 2, "ci95": ci, "n": 10}
    return {"mean": mean, "runs_converged_fraction": {"mean": frac_runs}, "ramps_converged_fraction": frac_runs,
            "ramps_within_paper_fraction": frac_runs, "ramps": [{"component": "Fx"}]}


def _est(frac_runs: float, ci: list[float] | None, force_ci: list[float], update_ci: list[float]) -> dict[str, Any]:
    f = {"mean": sum(force_ci) / 2, "median": 0.0, "ci95": force_ci, "n": 10}
    return {"t_c": _tc(frac_runs, ci), "t_c_raw": _tc(frac_runs, ci),
            "rmse": {"Fx": f, "Fy": f, "Fz": f},
            "update_us": {"mean": sum(update_ci) / 2, "median": 0.0, "ci95": update_ci, "n": 10}}


def test_c2_c3_c5_verdicts() -> None:
    fast = {"qukf-coupled": _est(1.0, [0.2, 0.3], [0.008, 0.012], [18.0, 22.0])}
    assert cp.claim_c2(fast)["verdict"] == cp.CONFIRMED
    assert cp.claim_c3(fast)["verdict"] == cp.CONFIRMED
    assert cp.claim_c5(fast)["verdict"] == cp.CONFIRMED
    slow = {"qukf-coupled": _est(1.0, [0.5, 0.7], [0.1, 0.2], [900.0, 1000.0])}
    assert cp.claim_c2(slow)["verdict"] == cp.CONTRADICTED
    assert cp.claim_c3(slow)["verdict"] == cp.CONTRADICTED
    assert cp.claim_c5(slow)["verdict"] == cp.CONTRADICTED
    # Few runs settle every ramp: contradicted whatever the settled ones' mean.
    assert cp.claim_c2({"qukf-coupled": _est(0.3, [0.2, 0.3], [0.01, 0.01], [1.0, 1.0])})["verdict"] == \
        cp.CONTRADICTED
    # Most but not 95 % settle, and those are fast: not reproduced.
    assert cp.claim_c2({"qukf-coupled": _est(0.8, [0.2, 0.3], [0.01, 0.01], [1.0, 1.0])})["verdict"] == \
        cp.NOT_REPRODUCED
    assert cp.claim_c2({"ekf-coupled": fast["qukf-coupled"]})["verdict"] == cp.NOT_TESTED


def _estimator(diverged: int, ci: list[float], near_deg: float, rejected: int, resets: int) -> dict[str, Any]:
    return {"diverged_runs": diverged, "att_rmse_deg": {"mean": 0, "ci95": ci},
            "att_rmse_near_singularity_deg": {"mean": near_deg}, "gate_rejections": {"attitude": rejected},
            "resets": {"attitude": resets}}


def _attitude(q_div: int, e_div: int, q_ci: list[float], e_ci: list[float]) -> dict[str, Any]:
    return {"runs": 10, "estimators": {"qukf": _estimator(q_div, q_ci, 0.23, 15, 0), "ekf": {},
                                       "euler-ukf": _estimator(e_div, e_ci, 0.63, 1853, 13)}}


def test_c4_verdicts_from_attitude_json(tmp_path: Path) -> None:
    assert cp.claim_c4(_attitude(0, 8, [0.1, 0.2], [30.0, 60.0]))["verdict"] == cp.CONFIRMED
    assert cp.claim_c4(_attitude(0, 0, [0.1, 0.2], [1.0, 2.0]))["verdict"] == cp.CONFIRMED  # 5x the error
    survives = cp.claim_c4(_attitude(0, 0, [0.1, 0.2], [0.1, 0.3]))
    assert survives["verdict"] == cp.NOT_REPRODUCED
    assert "(1853 attitude updates rejected, 13 resets over the runs); near ±90° its error is 0.63 deg, " \
        "the QUKF's 0.23 deg" in survives["reason"] and "loses track" not in survives["reason"]
    bare = _attitude(0, 0, [0.1, 0.2], [0.1, 0.3])
    bare["without_gates"] = {"estimators": {"euler-ukf": {"lost_track_runs": 9}}}
    assert cp.claim_c4(bare)["reason"].endswith("without gates or resets it loses track in 9 of 10 runs "
                                                "(qukf study attitude)")
    assert cp.claim_c4(_attitude(1, 8, [0.1, 0.2], [30.0, 60.0]))["verdict"] == cp.NOT_REPRODUCED
    assert cp.claim_c4(_attitude(6, 8, [5.0, 9.0], [30.0, 60.0]))["verdict"] == cp.CONTRADICTED
    c4 = cp.claim_c4(None)
    assert c4["verdict"] == cp.NOT_TESTED and "did not test it" in c4["reason"]
    path = tmp_path / "attitude.json"
    path.write_text(json.dumps(_attitude(0, 8, [0.1, 0.2], [30.0, 60.0])))
    assert cp.load_attitude(path) is not None
    broken = _attitude(0, 8, [0.1, 0.2], [30.0, 60.0])
    del broken["estimators"]["euler-ukf"]["resets"]
    path.write_text(json.dumps(broken))
    with pytest.raises(cp.CampaignError, match="missing or malformed 'resets'"):
        cp.load_attitude(path)


def test_vehicle_and_sensors_options_reach_every_run(cluster: Any, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """``--vehicle acsl-x8`` flies the X8 in every run (the default scenario scaled to it) and is
    recorded in the settings and the summary, as is the sensor set."""
    out = tmp_path / "x8"
    code = main(["campaign", "--runs", "2", "--estimators", "qukf-coupled", "--vehicle", "acsl-x8",
                 "--sensors", "paper", "--duration", str(DURATION_S), "--scheduler", cluster.scheduler_address,
                 "--out", str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    settings = json.loads((out / "settings.json").read_text())
    assert settings["vehicle"] == "acsl-x8" and settings["sensors"] == "paper"
    assert settings["config"]["vehicle"]["name"] == "acsl-x8"
    x8_mass = settings["config"]["vehicle"]["mass_kg"]
    transport = cp.CampaignSpec(runs=1).settings()
    # The default scenario scaled by the mass ratio (forces) to the X8.
    ratio = x8_mass / transport["config"]["vehicle"]["mass_kg"]
    for seg_x8, seg_t in zip(settings["scenario"]["segment"], transport["scenario"]["segment"], strict=True):
        assert seg_x8["Fx"] == pytest.approx(seg_t["Fx"] * ratio)
    for run in stored(out).values():
        assert run["metrics"]["vehicle"]["name"] == "acsl-x8"
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["vehicle"] == "acsl-x8" and summary["sensors"] == "paper"


def test_a_directory_another_campaign_works_in_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c"
    cp.prepare_directory(spec(2), out, resume=False)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / cp.LOCK_FILE).write_text(f"{other.pid}\n")
        err = _cli_error(["--resume", "--runs", "2", "--out", str(out)], capsys)
        assert f"another campaign (process {other.pid}) is working in this directory" in err
    finally:
        other.kill()
        other.wait()
    with cp.campaign_lock(out):  # the lock of a process that has ended is taken over
        assert (out / cp.LOCK_FILE).read_text() == f"{os.getpid()}\n"
        with pytest.raises(cp.CampaignError, match=rf"another campaign \(process {os.getpid()}\)"):
            with cp.campaign_lock(out):
                pass
    assert not (out / cp.LOCK_FILE).exists()


@pytest.mark.parametrize(("content", "problem"), [
    ('{"run": 1}', "is incomplete (no rng, task_wall_s, task_cpu_s, metrics)"),
    ('{"run": 0, "rng": [0, 1]}', "holds run 0, not 1"),
    ("[1, 2]", "holds a list, not a run's record"),
    ('{"run": 1', "is not valid JSON"),
])
def test_a_damaged_run_file_is_named_and_repair_computes_it_again(content: str, problem: str, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c"
    cp.prepare_directory(spec(2), out, resume=False)
    damaged = cp.run_path(out, 1)
    damaged.write_text(content)
    err = _cli_error(["--resume", "--runs", "2", "--config", str(_short_config(tmp_path)), "--scenario",
                      str(_scenario_file(tmp_path)), "--out", str(out)], capsys)
    assert f"{damaged}: {problem}" in err and "pass --resume --repair to compute it again" in err
    assert cp.prepare_directory(spec(2), out, resume=True, repair=True) == [0, 1]
    assert not damaged.exists()


def test_a_damaged_sessions_file_is_named_and_repair_starts_it_over(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c"
    cp.prepare_directory(spec(2), out, resume=False)
    (out / cp.SESSIONS_FILE).write_text('[{"runs_done": 2}]')
    err = _cli_error(["--resume", "--runs", "2", "--out", str(out)], capsys)
    assert f"{out / cp.SESSIONS_FILE}: is not a list of sessions; pass --resume --repair to start it over" in err
    assert cp.load_sessions(out, repair=True) == []
    assert "--repair: goes with --resume" in _cli_error(["--repair", "--out", str(tmp_path / "d")], capsys)


def test_ctrl_c_to_the_process_group_ends_in_one_line(tmp_path: Path) -> None:
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it, once runs are stored:
    one line on stderr, exit status 130, and the stored runs kept."""
    cp.run_one(spec(1, estimators=("qukf-coupled",)), 0)  # numba's cache filled, for the workers to load
    out = tmp_path / "c"
    args = [sys.executable, "-m", "qukf.cli", "campaign", "--runs", "400", "--config", str(_short_config(tmp_path)),
            "--scenario", str(_scenario_file(tmp_path)), "--estimators", "qukf-coupled", "--out", str(out),
            "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    # As from a terminal: SIGINT at its default (a test runner's worker may ignore it, and a
    # process started with a signal ignored keeps it ignored).
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while len(list((out / "runs").glob("run-*.json"))) < 2:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the campaign stored no run in time"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=STARTUP_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert err.count("\n") == 1 and err.startswith("qukf: interrupted: "), err
    assert "--resume completes the campaign" in err
    assert len(stored(out)) >= 2 and not (out / cp.LOCK_FILE).exists()
