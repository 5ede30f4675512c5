"""``qukf campaign --randomise``: what a run draws (deterministic per seed and run, within its
ranges), the divergence and non-finite detectors on synthetic series, a run that raises, the
robustness summary, a small campaign end to end and ``--replay-run``, and one-line errors."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as hs

from qukf import quaternion as qt
from qukf.cli import main
from qukf.configio import ConfigError, jsonable
from qukf.evaluation import campaign as cp
from qukf.evaluation import randomise as rz
from qukf.evaluation import robustness as rb
from qukf.runs.run import InitialError, RunConfig, run_scenario
from qukf.sensors import UNITS
from qukf.sim.scenario import Scenario
from qukf.vehicles import preset
from qukf.vehicles.model import authority_warnings, check_authority, hover_authority

distributed = pytest.importorskip("distributed", reason="the campaign extra (dask[distributed]) is not installed")

EXIT_BAD_INPUT = 2
BASE = RunConfig()
# Long enough for a few pushes of the drawn profile, short enough for a test.
DURATION_S = 6.0
SHORT = RunConfig(duration_s=DURATION_S)
# Relative slack on the drawn amplitudes against their caps (floating point of the products).
CAP_RTOL = 1e-9
T_S = 0.01  # the synthetic series' sample time


def _draw(seed: int, run: int, base: RunConfig = BASE) -> tuple[RunConfig, Scenario, dict[str, Any]]:
    return rz.draw_run(cp.draw_rng(seed, run), base)


# --- what a run draws ------------------------------------------------------------------------------

def test_the_draw_is_the_same_for_a_seed_and_run_and_differs_across_runs() -> None:
    a, b = _draw(5, 3), _draw(5, 3)
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    others = [_draw(5, 4), _draw(6, 3)]
    for config, scenario, description in others:
        assert description != a[2] and config.vehicle.mass_kg != a[0].vehicle.mass_kg
        assert scenario != a[1]
    # the draw's generator is not the run's noise generator
    assert cp.draw_rng(5, 3).random() != cp.run_rng(5, 3).random()


def _in(x: float, r: tuple[float, float]) -> bool:
    return r[0] <= x <= r[1]


@given(seed=hs.integers(0, 2**32 - 1), run=hs.integers(0, 10**6))
def test_drawn_values_lie_in_their_ranges(seed: int, run: int) -> None:
    config, scenario, d = _draw(seed, run)
    v, base = config.vehicle, BASE.vehicle
    drawn = d["vehicle"]
    assert _in(drawn["mass_factor"], rz.MASS_FACTOR)
    assert v.mass_kg == pytest.approx(base.mass_kg * drawn["mass_factor"], rel=1e-12)
    for f, j, j0 in zip(drawn["inertia_diagonal_factors"], np.diag(v.inertia), np.diag(base.inertia), strict=True):
        assert _in(f, rz.INERTIA_FACTOR) and j == pytest.approx(j0 * f, rel=1e-12)
    assert np.all(np.linalg.eigvalsh(v.inertia) > 0.0)
    assert _in(drawn["thrust_max_factor_drawn"], rz.THRUST_MAX_FACTOR)
    assert drawn["thrust_max_factor"] >= drawn["thrust_max_factor_drawn"]
    assert drawn["thrust_max_clamped"] == (drawn["thrust_max_factor"] > drawn["thrust_max_factor_drawn"])
    np.testing.assert_allclose(v.thrust_max_n, base.thrust_max_n * drawn["thrust_max_factor"], rtol=1e-12)
    # clamped or not, the vehicle is never refused, and the upper limits leave the margins qukf
    # vehicles asks for: an axis still marginal is one the lower limits bind (it stays marginal
    # with twice the thrust), as a light vehicle's yaw can be
    g = config.plant.gravity_m_s2
    check_authority(v, g)
    warned = authority_warnings(v, g)
    if warned:
        roomier = dataclasses.replace(v, rotor=tuple(dataclasses.replace(r, thrust_max_n=2 * r.thrust_max_n)
                                                      for r in v.rotor))
        assert authority_warnings(roomier, g) == warned
    for name, f in d["noise_std_factors"].items():
        assert _in(f, rz.NOISE_STD_FACTOR)
        np.testing.assert_allclose(config.sensors.variance[name], np.array(UNITS[name].variance) * f * f, rtol=1e-12)
    faults = config.sensors.faults
    assert faults is not None and dataclasses.asdict(faults) == d["faults"]
    assert _in(faults.dropout_rate_hz, rz.DROPOUT_RATE_HZ) and _in(faults.dropout_mean_s, rz.DROPOUT_MEAN_S)
    assert _in(faults.outlier_probability, rz.OUTLIER_PROBABILITY) and _in(faults.outlier_sigma, rz.OUTLIER_SIGMA)
    e = config.initial_error
    assert e is not None
    assert math.degrees(float(np.linalg.norm(e.attitude_rad))) <= rz.INITIAL_ATTITUDE_MAX_DEG + 1e-9
    assert float(np.linalg.norm(e.position_m)) <= rz.INITIAL_POSITION_MAX_M + 1e-12
    assert float(np.linalg.norm(e.velocity_m_s)) <= rz.INITIAL_VELOCITY_MAX_M_S + 1e-12
    _check_profile(config, scenario, d)


def _check_profile(config: RunConfig, scenario: Scenario, d: dict[str, Any]) -> None:
    caps = rz.margins(config)
    axes, _ = hover_authority(config.vehicle, config.plant.gravity_m_s2)
    assert caps.force_n <= rz.WRENCH_MARGIN_SHARE * min(axes[0].up, axes[0].down) + 1e-12
    for i, ax in enumerate(axes[1:]):
        assert caps.torque_n_m[i] <= rz.WRENCH_MARGIN_SHARE * min(ax.up, ax.down) + 1e-12
        assert caps.torque_n_m[i] <= rz.MAX_ANGULAR_ACCEL_RAD_S2 * config.vehicle.inertia[i, i] + 1e-12
    assert len(d["wrench"]["segments"]) == len(scenario.segment)
    t = rz.QUIET_START_S
    for seg in scenario.segment:
        kind = seg.name.split(": ")[1].split(" of ")[0]
        assert kind in rz.PROFILE_KINDS
        assert seg.start_s - t >= rz.PAUSE_S[0] - 1e-12 and seg.end_s <= config.duration_s + 1e-12
        assert rz.SEGMENT_S[0] - 1e-12 <= seg.end_s - seg.start_s <= rz.SEGMENT_S[1] + 1e-12
        t = seg.end_s
        assert (seg.ramp_s == 0.0) == (kind == "step") and (seg.frequency_hz is not None) == (kind == "sinusoid")
        if seg.frequency_hz is not None:
            assert _in(seg.frequency_hz, rz.SINUSOID_HZ)
        w = np.array(seg.wrench)
        assert float(np.linalg.norm(w[:3])) <= caps.force_at(seg.frequency_hz) * (1 + CAP_RTOL)
        assert float(np.sum(np.abs(w[3:]) / caps.torque_n_m)) <= 1.0 + CAP_RTOL
        # a push of both shares the margin: each part at most half of it
        if seg.name.endswith("of both"):
            assert float(np.linalg.norm(w[:3])) <= 0.5 * caps.force_at(seg.frequency_hz) * (1 + CAP_RTOL)
    # the profile is the scenario's: its true wrench stays within the caps at every sample
    tt = np.arange(0.0, config.duration_s, T_S)
    wrench = scenario.wrench(tt)
    assert np.all(np.linalg.norm(wrench[:, :3], axis=1) <= caps.force_n * (1 + CAP_RTOL))


def test_a_drawn_profile_has_pushes_of_every_kind() -> None:
    """Over a few long runs every kind of push and of wrench appears (the draw is not stuck)."""
    kinds, pushes = set(), set()
    for run in range(6):
        _, scenario, _ = _draw(0, run)
        for seg in scenario.segment:
            kind, push = seg.name.split(": ")[1].split(" of ")
            kinds.add(kind)
            pushes.add(push)
    assert kinds == set(rz.PROFILE_KINDS) and pushes == set(rz.PUSHES)


def test_the_thrust_floor_gives_the_margins_exactly() -> None:
    """At the floor's factor the vehicle is exactly at a marginal level on its binding axis; a
    little below it, it is marginal."""
    base = preset("transport")
    mass, J = 1.3 * base.mass_kg, np.diag(np.diag(base.inertia) * 1.3)
    c = rz.thrust_factor_floor(base, mass, J, 9.81)

    def vehicle(factor: float) -> Any:
        rotors = tuple(dataclasses.replace(r, thrust_max_n=r.thrust_max_n * factor) for r in base.rotor)
        return dataclasses.replace(base, mass_kg=mass, inertia_kg_m2=tuple(map(tuple, J)), rotor=rotors)

    assert authority_warnings(vehicle(c * (1 + 1e-9))) == []
    assert authority_warnings(vehicle(c * (1 - 1e-3)))


def test_the_initial_error_offsets_the_first_estimate() -> None:
    """Every estimator starts from its first measurement's state moved by the initial error:
    the first recorded estimate differs from the one without it by exactly the error."""
    error = InitialError(attitude_rad=(0.02, -0.01, 0.03), position_m=(0.1, -0.2, 0.05), velocity_m_s=(0.3, 0.0, -0.1))
    config = RunConfig(duration_s=0.05)
    plain, _ = run_scenario(config, Scenario(), progress=False, estimators=["qukf-coupled"])
    off, _ = run_scenario(dataclasses.replace(config, initial_error=error), Scenario(), progress=False,
                          estimators=["qukf-coupled"])
    a, b = plain.estimates["qukf-coupled"], off.estimates["qukf-coupled"]
    np.testing.assert_allclose(b.r[0] - a.r[0], error.position_m, atol=1e-12)
    np.testing.assert_allclose(b.v[0] - a.v[0], error.velocity_m_s, atol=1e-12)
    np.testing.assert_allclose(qt.boxminus(b.q[0], a.q[0]), error.attitude_rad, atol=1e-12)
    assert not np.allclose(b.r[1:], a.r[1:])  # and the filter goes on from there
    with pytest.raises(ConfigError, match=r"^position_m: must be 3 finite numbers"):
        InitialError(position_m=(0.0, math.nan, 0.0))


# --- the detectors on synthetic series -------------------------------------------------------------

def _series(seconds: float = 5.0) -> dict[str, np.ndarray]:
    """A run's arrays with the estimator ``est`` exactly on the truth (hovering, level)."""
    n = round(seconds / T_S)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    ts = {"t": np.arange(n) * T_S, "q_true": q, "r_true": np.zeros((n, 3)), "v_true": np.zeros((n, 3)),
          "omega_true": np.zeros((n, 3)), "wrench_true": np.tile([1.0, -2.0, 0.5, 0.0, 0.0, 0.1], (n, 1))}
    ts |= {"est_q": q.copy(), "est_r": np.zeros((n, 3)), "est_v": np.zeros((n, 3)), "est_omega": np.zeros((n, 3)),
           "est_wrench": ts["wrench_true"].copy()}
    return ts


def _window(ts: dict[str, np.ndarray], start_s: float, seconds: float) -> np.ndarray:
    k0 = round(start_s / T_S)
    return np.arange(k0, k0 + round(seconds / T_S))


@pytest.mark.parametrize(("seconds", "flagged"), [(1.05, True), (0.95, False)])
def test_an_attitude_error_above_10_deg_diverges_after_1_s(seconds: float, flagged: bool) -> None:
    ts = _series()
    ts["est_q"][_window(ts, 1.0, seconds)] = qt.from_rotvec([0.0, math.radians(12.0), 0.0])
    v = rb.verdict(ts, "est")
    assert v.diverged is flagged and not v.non_finite
    assert v.max_attitude_error_deg == pytest.approx(12.0)
    if flagged:
        assert v.reason == "attitude error up to 12 deg for 1.05 s from t = 1.00 s" and v.since_s == pytest.approx(1.0)
    else:
        assert v.reason is None and v.since_s is None


@pytest.mark.parametrize(("seconds", "flagged"), [(1.05, True), (0.95, False)])
def test_a_force_error_above_5_n_diverges_after_1_s(seconds: float, flagged: bool) -> None:
    ts = _series()
    ts["est_wrench"][_window(ts, 2.5, seconds), :3] += [3.0, 4.0, 1.0]  # |error| = 5.10 N
    ts["est_wrench"][_window(ts, 0.5, 3.0), 3:] += 100.0  # a torque error does not count
    v = rb.verdict(ts, "est")
    assert v.diverged is flagged
    assert v.max_force_error_n == pytest.approx(math.sqrt(26.0))
    assert (v.reason == "force error up to 5.1 N for 1.05 s from t = 2.50 s") is flagged


def test_an_error_just_at_the_threshold_or_in_two_short_stretches_does_not_diverge() -> None:
    ts = _series()
    ts["est_wrench"][_window(ts, 1.0, 2.0), 0] += rb.DIVERGED_FORCE_N  # at, not above
    ts["est_q"][_window(ts, 1.0, 0.6)] = qt.from_rotvec([math.radians(20.0), 0.0, 0.0])
    ts["est_q"][_window(ts, 1.61, 0.6)] = qt.from_rotvec([math.radians(20.0), 0.0, 0.0])  # one sample between
    assert not rb.verdict(ts, "est").diverged


def test_a_nan_is_non_finite_and_counts_as_above() -> None:
    ts = _series()
    ts["est_v"][300, 1] = np.nan
    v = rb.verdict(ts, "est")
    assert v.non_finite and not v.diverged and v.since_s == pytest.approx(3.0)
    assert v.reason == "non-finite estimate from t = 3.00 s"
    ts["est_wrench"][_window(ts, 1.0, 1.2), 2] = np.nan
    v = rb.verdict(ts, "est")
    assert v.non_finite and v.diverged and v.since_s == pytest.approx(1.0)
    assert "force error non-finite for 1.2 s from t = 1.00 s" in str(v.reason)
    assert v.max_force_error_n == pytest.approx(0.0)  # the largest finite one
    assert not rb.truth_non_finite(ts)
    ts["r_true"][4, 0] = np.inf
    assert rb.truth_non_finite(ts)


def test_lost_control_is_the_first_tilt_past_90_deg() -> None:
    ts = _series()
    assert rb.lost_control_s(ts) is None
    ts["q_true"][250:] = qt.from_rotvec([math.radians(91.0), 0.0, 0.0])
    ts["q_true"][100:200] = qt.from_rotvec([0.0, 0.0, math.radians(170.0)])  # a yaw is no tilt
    assert rb.lost_control_s(ts) == pytest.approx(2.5)


# --- a run that raises, and the summary ----------------------------------------------------------

def _spec(runs: int = 3, **kw: Any) -> cp.CampaignSpec:
    return cp.CampaignSpec(runs=runs, estimators=("qukf-coupled",), config=SHORT, randomise=True, **kw)


def test_an_exception_in_a_run_is_recorded_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: Any, **kw: Any) -> Any:
        raise FloatingPointError("the plant went astray")

    monkeypatch.setattr(cp, "run_scenario", broken)
    record = cp.run_one(_spec(), 1)
    assert record["exception"] == "FloatingPointError: the plant went astray" and record["metrics"] is None
    assert record["robustness"]["estimators"]["qukf-coupled"]["exception"] == record["exception"]
    assert record["randomised"] == json.loads(json.dumps(_draw(0, 1, SHORT)[2]))  # what it was to fly
    assert cp.record_problem(record, 1) is None  # a valid record, stored like any other
    broken_plain = cp.CampaignSpec(runs=1, estimators=("qukf-coupled",), config=SHORT)
    with pytest.raises(FloatingPointError):  # without --randomise a failure still stops the campaign
        cp.run_one(broken_plain, 0)


def _record(run: int, diverged: bool = False, non_finite: bool = False, force: float = 1.0,
            exception: str | None = None, lost: float | None = None) -> dict[str, Any]:
    entry = {"non_finite": non_finite, "diverged": diverged, "reason": "why" if diverged or non_finite else None,
             "since_s": 1.0, "exception": exception, "max_attitude_error_deg": 1.0, "max_force_error_n": force}
    return {"run": run, "exception": exception, "metrics": None if exception else {},
            "robustness": {"truth_non_finite": False, "lost_control_s": lost, "estimators": {"qukf-coupled": entry}}}


def test_the_robustness_summary_counts_runs_and_lists_the_worst() -> None:
    records = [_record(0, force=0.5), _record(1, diverged=True, force=6.0, lost=3.0), _record(2, force=2.0),
               _record(3, exception="ValueError: x"), _record(4, non_finite=True, diverged=True, force=9.0),
               *[_record(i, force=0.1 * i) for i in range(5, 20)]]
    s = cp.robustness_summary(records, ["qukf-coupled"])
    assert (s["runs"], s["exceptions"], s["non_finite"], s["diverged"], s["lost_control"]) == (20, 1, 1, 2, 1)
    assert s["by_estimator"]["qukf-coupled"] == {"non_finite": 1, "exceptions": 1, "diverged": 2}
    worst = s["worst_seeds"]
    assert [(w["run"], w["verdict"]) for w in worst[:3]] == [(3, "exception"), (4, "non-finite"), (1, "diverged")]
    assert worst[0]["reason"] == "ValueError: x" and worst[2]["lost_control_s"] == 3.0
    # filled up to WORST_RUNS with the largest force errors of the rest
    assert len(worst) == cp.WORST_RUNS and [w["run"] for w in worst[3:]] == [2, 19, 18, 17, 16, 15, 14]


# --- a small campaign end to end ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """Three randomised runs of 6 s on a local cluster, after one run in this process (which
    fills numba's cache for the workers)."""
    cp.run_one(_spec(), 0)
    out = tmp_path_factory.mktemp("randomised") / "c"
    summary, _ = cp.run_campaign(_spec(), out, progress=False)
    return out, summary


def _stored(out: Path) -> dict[int, dict[str, Any]]:
    return {int(p.stem.removeprefix("run-")): json.loads(p.read_text()) for p in (out / "runs").glob("run-*.json")}


def test_campaign_json_counts_what_the_run_files_hold(campaign: tuple[Path, dict[str, Any]]) -> None:
    out, summary = campaign
    runs = _stored(out)
    assert sorted(runs) == [0, 1, 2]
    on_disk = json.loads((out / "campaign.json").read_text())
    assert on_disk == json.loads(json.dumps(jsonable(summary)))  # the file holds what was returned
    rob = on_disk["robustness"]
    ests = [r["robustness"]["estimators"]["qukf-coupled"] for r in runs.values()]
    assert rob["runs"] == 3
    assert rob["exceptions"] == sum(r["exception"] is not None for r in runs.values())
    assert rob["non_finite"] == sum(bool(e["non_finite"]) or bool(r["robustness"]["truth_non_finite"])
                                    for e, r in zip(ests, runs.values(), strict=True))
    assert rob["diverged"] == sum(bool(e["diverged"]) for e in ests)
    assert rob["lost_control"] == sum(r["robustness"]["lost_control_s"] is not None for r in runs.values())
    worst = max(runs.values(), key=lambda r: r["robustness"]["estimators"]["qukf-coupled"]["max_force_error_n"])
    assert rob["worst_seeds"][0]["run"] == worst["run"] or rob["worst_seeds"][0]["verdict"] != "largest force error"
    assert on_disk["randomise"] is True and on_disk["claims"] == [] and "randomised" in on_disk["claims_skipped"]
    assert "t_c" not in on_disk["estimators"]["qukf-coupled"]
    fx = [r["metrics"]["filters"]["qukf-coupled"]["rmse"]["Fx"] for r in runs.values()]
    assert on_disk["estimators"]["qukf-coupled"]["rmse"]["Fx"]["mean"] == pytest.approx(np.mean(fx))
    settings = json.loads((out / "settings.json").read_text())
    assert settings["randomise"] is True and settings["scenario"] is None
    for i, rec in runs.items():  # each run flew what its seed draws
        assert rec["randomised"] == json.loads(json.dumps(_draw(0, i, SHORT)[2]))
    assert (out / "robustness.md").is_file() and not (out / "claims.md").exists()
    assert "| qukf-coupled |" in (out / "robustness.md").read_text()


def test_a_worker_flies_what_this_process_flies(campaign: tuple[Path, dict[str, Any]]) -> None:
    out, _ = campaign
    assert cp.without_timing(_stored(out)[2]) == cp.without_timing(cp.run_one(_spec(), 2))


def test_replay_run_reproduces_the_stored_run(campaign: tuple[Path, dict[str, Any]],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out, _ = campaign
    assert main(["campaign", "--replay-run", "1", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("run 1 (seed 0): what it drew\n  vehicle: mass ")
    assert "the rerun reproduces the stored record of run 1 (timings aside)" in text
    assert "robustness:\n  qukf-coupled: " in text
    metrics = json.loads((out / "replay-run-1" / "metrics.json").read_text())
    stored = _stored(out)[1]["metrics"]
    assert cp.without_timing({k: v for k, v in metrics.items() if k != "config"}) == cp.without_timing(stored)
    assert (out / "replay-run-1" / "fig6_wrench.png").is_file()
    # what it flew, spelled out in its metrics.json, is the draw
    config, _, _ = _draw(0, 1, SHORT)
    assert metrics["config"]["vehicle"]["mass_kg"] == config.vehicle.mass_kg
    replay = cp.replay_run(out, 1, progress=False)
    assert replay.differences == [] and replay.settings_differences == []


def test_a_changed_run_file_is_told_apart(campaign: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """The replay's comparison can fail: a stored record that is not the run's is named."""
    out, _ = campaign
    import shutil

    copy = tmp_path / "c"
    shutil.copytree(out, copy)
    rec = json.loads(cp.run_path(copy, 0).read_text())
    rec["metrics"]["filters"]["qukf-coupled"]["rmse"]["Fx"] += 1.0
    cp.run_path(copy, 0).write_text(json.dumps(rec))
    replay = cp.replay_run(copy, 0, progress=False)
    assert replay.differences and replay.differences[0].startswith("metrics.filters.qukf-coupled.rmse.Fx: ")


# --- bad input: one line, exit status 2 --------------------------------------------------------------

def _cli_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["campaign", *args]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: ") and err.count("\n") == 1, err
    return err


def test_replay_run_outside_the_runs_or_without_a_randomised_campaign_is_refused(
        campaign: tuple[Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, _ = campaign
    for bad in ("3", "-1"):
        assert "--replay-run: must be one of the campaign's runs 0 .. 2, got" in _cli_error(
            ["--replay-run", bad, "--out", str(out)], capsys)
    assert "leave out --duration, --seed" in _cli_error(
        ["--replay-run", "0", "--seed", "1", "--duration", "3", "--out", str(out)], capsys)
    assert "holds no campaign (no settings.json)" in _cli_error(
        ["--replay-run", "0", "--out", str(tmp_path / "none")], capsys)
    plain = tmp_path / "plain"
    cp.prepare_directory(cp.CampaignSpec(runs=2, config=SHORT), plain, resume=False)
    assert "holds no randomised campaign (it was made without --randomise)" in _cli_error(
        ["--replay-run", "0", "--out", str(plain)], capsys)


def test_resume_does_not_mix_randomised_and_plain_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    randomised, plain = tmp_path / "r", tmp_path / "p"
    cp.prepare_directory(_spec(2), randomised, resume=False)
    cp.prepare_directory(cp.CampaignSpec(runs=2, estimators=("qukf-coupled",), config=SHORT), plain, resume=False)
    assert json.loads((randomised / "settings.json").read_text())["randomise"] is True
    assert json.loads((plain / "settings.json").read_text())["randomise"] is False
    with pytest.raises(cp.CampaignError, match="holds a randomised campaign; pass --randomise to resume it"):
        cp.prepare_directory(cp.CampaignSpec(runs=2, estimators=("qukf-coupled",), config=SHORT), randomised,
                             resume=True)
    err = _cli_error(["--randomise", "--resume", "--runs", "2", "--estimators", "qukf-coupled", "--duration",
                      str(DURATION_S), "--out", str(plain)], capsys)
    assert "holds a campaign made without --randomise; leave --randomise out to resume it" in err
    # a campaign made before randomised ones existed has no "randomise": it is a plain one
    settings = json.loads((plain / "settings.json").read_text())
    del settings["randomise"]
    (plain / "settings.json").write_text(json.dumps(settings))
    assert cp.prepare_directory(cp.CampaignSpec(runs=2, estimators=("qukf-coupled",), config=SHORT), plain,
                                resume=True) == [0, 1]


def test_randomise_takes_no_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "sc.toml"
    sc.write_text("[[segment]]\nstart_s = 0.0\nend_s = 1.0\n")
    assert "--scenario: a randomised campaign (--randomise) draws each run's wrench profile" in _cli_error(
        ["--randomise", "--scenario", str(sc), "--out", str(tmp_path / "c")], capsys)
    assert not (tmp_path / "c").exists()
