"""``qukf replay`` on logs whose answer is known: a simulation exported with ``qukf simulate
--export-csv`` (the round trip), the example CSV with stale, NaN and slower samples put in, and
a noiseless flight at irregular intervals under a constant external force.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from qukf._io import MANIFEST
from qukf.cli import main
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, read_log
from qukf.logs.core import make_stream
from qukf.replay.fused import POSE_SENSORS
from qukf.replay.outputs import summary, timeseries
from qukf.replay.run import replay
from qukf.vehicles import preset
from test_calibration import flight_log

EXAMPLE = REPO / "examples" / "flight-example.csv"
TRANSPORT = preset("transport")
X8 = preset("acsl-x8")
G = 9.81
# The round trip's criterion: the replay's force RMSE within 2 % of the in-loop run's.
ROUND_TRIP_RTOL = 0.02
WRENCH = PHYSICAL.slice("F_h").start

# The layout of replay.json, key for key.
TOP_KEYS = {"log", "format", "vehicle", "duration_s", "samples", "stale_samples", "dropped_samples", "calibration",
            "estimators", "coverage", "contact", "warnings", "updates", "record_every"}
CALIBRATION_KEYS = {"window_s", "thrust_scale", "drag_n_per_m_s", "force_offset_n", "torque_offset_nm"}
ESTIMATOR_KEYS = {"sensors", "wall_s", "nis_inside_fraction", "rejected_groups", "consistency", "windows", "tuning"}
WINDOW_KEYS = {"t0", "t1", "force_mean_n", "force_rms_n", "torque_mean_nm", "torque_rms_nm", "reference",
               "contact_s"}
TRUTH_KEYS = {"Fx", "Fy", "Fz", "Mx", "My", "Mz"}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_a_simulation_replayed_from_its_csv_gives_the_in_loop_estimates_again(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text("duration_s = 8.0\nseed = 3\n")
    csv = tmp_path / "run.csv"
    code, _, err = _run(["simulate", "--config", str(cfg), "--out", str(tmp_path / "sim"), "--no-progress",
                         "--export-csv", str(csv)], capsys)
    assert code == 0, err
    code, _, err = _run(["replay", str(csv), "--out", str(tmp_path / "rep"), "--no-progress",
                         "--estimators", "qukf-coupled,ekf-paper", "--defaults", "simulation"], capsys)
    assert code == 0, err
    metrics = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    info = json.loads((tmp_path / "rep" / "replay.json").read_text())
    assert info["format"] == "csv" and info["vehicle"] == "transport" and info["calibration"] is None
    for name in ("qukf-coupled", "ekf-paper"):
        sim_rmse = metrics["filters"][name]["rmse"]
        rep_rmse = info["estimators"][name]["truth_rmse"]
        for c in ("Fx", "Fy", "Fz"):
            assert rep_rmse[c] == pytest.approx(sim_rmse[c], rel=ROUND_TRIP_RTOL), (name, c)
    # Stronger than the criterion: equal intervals on the nanosecond clock give the fixed-rate
    # step's numbers, so the estimates are the in-loop ones bit for bit.
    sim = np.load(tmp_path / "sim" / "timeseries.npz")
    rep = np.load(tmp_path / "rep" / "timeseries.npz")
    np.testing.assert_array_equal(np.round(rep["t"] * 1e9), np.round(sim["t"] * 1e9))  # the same instants
    np.testing.assert_array_equal(rep["qukf_coupled_wrench"], sim["qukf_coupled_wrench"])
    np.testing.assert_array_equal(rep["ekf_paper_state"][:, 4:7], sim["ekf_paper_r"])


def test_replay_json_has_its_documented_layout_and_the_outputs_are_all_there(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code, text, err = _run(["replay", str(EXAMPLE), "--out", str(out), "--no-progress", "--calibrate", "0.2:3.4",
                            "--window", "1:2", "--window", "2:3.4"], capsys)
    assert code == 0, err
    info = json.loads((out / "replay.json").read_text())
    assert set(info) == TOP_KEYS
    assert set(info["calibration"]) == CALIBRATION_KEYS and info["calibration"]["window_s"] == [0.2, 3.4]
    e = info["estimators"]["qukf-coupled"]
    assert set(e) == ESTIMATOR_KEYS | {"truth_rmse"} and set(e["truth_rmse"]) == TRUTH_KEYS
    assert [(w["t0"], w["t1"]) for w in e["windows"]] == [(1.0, 2.0), (2.0, 3.4)]
    assert all(set(w) == WINDOW_KEYS for w in e["windows"])
    assert info["samples"] == 3 * 350 and info["stale_samples"] == 0 and info["dropped_samples"] == 0
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted([MANIFEST, "timeseries.npz", "replay.json", "calibration.json", "replay_wrench.png",
                              "replay_innovations.png", "replay_path.png"])
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # the folder written aside is gone
    ts = np.load(out / "timeseries.npz")
    K = ts["t"].shape[0]
    assert ts["qukf_coupled_state"].shape == (K, PHYSICAL.nx) and ts["qukf_coupled_wrench_cov"].shape == (K, 6, 6)
    np.testing.assert_array_equal(ts["calibration_window"], [0.2, 3.4])
    assert "thrust scale" in text and "wrote" in text


def _example() -> FlightLog:
    return read_log(EXAMPLE)


def _with_stream(log: FlightLog, name: str, t: np.ndarray, values: np.ndarray, fresh: np.ndarray) -> FlightLog:
    streams = dict(log.streams)
    streams[name] = make_stream(name, t, values, fresh, "modified")
    return dataclasses.replace(log, streams=streams)


def _same_history(a: FlightLog, b: FlightLog) -> tuple[dict, dict]:  # type: ignore[type-arg]
    ra = replay(a, TRANSPORT, ["qukf-coupled"], progress=False)
    rb = replay(b, TRANSPORT, ["qukf-coupled"], progress=False)
    ha, hb = ra.histories["qukf-coupled"], rb.histories["qukf-coupled"]
    np.testing.assert_array_equal(ha.t, hb.t)
    np.testing.assert_array_equal(ha.physical, hb.physical)
    np.testing.assert_array_equal(ha.wrench_cov, hb.wrench_cov)
    np.testing.assert_array_equal(ha.nis, hb.nis)
    return summary(ra), summary(rb)


def test_a_stale_sample_is_prediction_only_and_counted() -> None:
    log = _example()
    pos = log["position"]
    stale_rows = np.arange(10, pos.n, 4)
    values = pos.values.copy()
    values[stale_rows] = values[stale_rows - 1]  # the row repeats the previous sample, as a log does
    fresh = np.ones(pos.n, dtype=bool)
    fresh[stale_rows] = False
    with_stale = _with_stream(log, "position", pos.t, values, fresh)
    keep = np.setdiff1d(np.arange(pos.n), stale_rows)
    without = _with_stream(log, "position", pos.t[keep], pos.values[keep], np.ones(keep.size, dtype=bool))
    a, b = _same_history(with_stale, without)
    assert a["stale_samples"] == stale_rows.size and b["stale_samples"] == 0
    assert a["samples"] == b["samples"] + stale_rows.size


def test_a_nan_field_drops_that_sensors_sample_only_and_is_counted() -> None:
    log = _example()
    pos = log["position"]
    bad = np.array([20, 21, 150])
    values = pos.values.copy()
    values[bad, 1] = np.nan
    with_nan = _with_stream(log, "position", pos.t, values, np.ones(pos.n, dtype=bool))
    keep = np.setdiff1d(np.arange(pos.n), bad)
    without = _with_stream(log, "position", pos.t[keep], pos.values[keep], np.ones(keep.size, dtype=bool))
    a, _ = _same_history(with_nan, without)
    assert a["dropped_samples"] == bad.size
    r = replay(with_nan, TRANSPORT, ["qukf-coupled"], progress=False)
    h = r.histories["qukf-coupled"]
    at = np.isin(np.round(h.t, 9), np.round(pos.t[bad], 9))
    g = h.sensor_names
    assert np.all(np.isnan(h.nis[at, g.index("position")]))
    assert np.all(np.isfinite(h.nis[at, g.index("attitude")])) and np.all(np.isfinite(h.nis[at, g.index("rate")]))


def test_sensors_at_different_rates_are_fused_as_their_samples_arrive() -> None:
    log = _example()
    pos = log["position"]
    every = 5
    slow = _with_stream(log, "position", pos.t[::every], pos.values[::every], np.ones(pos.t[::every].size, bool))
    # the rate 2.5 ms after the attitude: its own instants
    rate = log["rate"]
    late = _with_stream(slow, "rate", rate.t + 0.0025, rate.values, np.ones(rate.n, dtype=bool))
    r = replay(late, TRANSPORT, ["qukf-coupled"], progress=False)
    h = r.histories["qukf-coupled"]
    g = h.sensor_names
    n_pos = int(np.count_nonzero(np.isfinite(h.nis[:, g.index("position")])))
    assert n_pos == pos.t[::every].size - 1  # every position sample after the first (the start)
    att = np.isfinite(h.nis[:, g.index("attitude")])
    rat = np.isfinite(h.nis[:, g.index("rate")])
    assert not np.any(att & rat)  # never in one update: 2.5 ms apart
    assert h.t.size == 1 + r.stream.n_updates == 1 + int(att.sum() + rat.sum())
    assert np.all(np.diff(h.t) > 0)


def test_each_prediction_spans_its_own_interval() -> None:
    """A noiseless flight under a constant external force, sampled at random intervals of
    5..25 ms (seeded) with the input logged at its own random instants: the estimate finds
    the force, which it could not with a wrong interval (the position would be predicted
    with the wrong time)."""
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.005, 0.025, 600))
    t -= t[0]
    f_h = np.array([1.0, -0.5, 0.3])
    m = X8.mass_kg
    r = 0.5 * (f_h / m) * t[:, None] ** 2 + [0.0, 0.0, 1.0]
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    log = flight_log(t, q, r, np.zeros((t.size, 3)))
    tu = np.concatenate([[0.0], np.sort(rng.uniform(0.0, t[-1], 300))])
    tt = make_stream("thrust_torque", tu, np.tile([m * G, 0.0, 0.0, 0.0], (tu.size, 1)), np.ones(tu.size, bool), "")
    log = dataclasses.replace(log, streams={**log.streams, "thrust_torque": tt})
    res = replay(log, X8, ["qukf-coupled", "ekf-coupled"], windows=[(t[-1] - 3.0, t[-1])], progress=False)
    info = summary(res)
    for name in ("qukf-coupled", "ekf-coupled"):
        np.testing.assert_allclose(info["estimators"][name]["windows"][0]["force_mean_n"], f_h, atol=0.03)
    # the estimate rides on the log's instants: one update per distinct sample time after the start
    assert res.stream.n_updates == t.size - 1


def test_the_start_is_the_first_instant_every_sensor_has_a_sample() -> None:
    log = _example()
    pos = log["position"]
    k0 = 7  # the position starts later than the others
    late = _with_stream(log, "position", pos.t[k0:], pos.values[k0:], np.ones(pos.n - k0, dtype=bool))
    r = replay(late, TRANSPORT, ["qukf-coupled"], progress=False)
    h = r.histories["qukf-coupled"]
    assert h.t[0] == pytest.approx(pos.t[k0])
    x0 = h.physical[0]
    np.testing.assert_allclose(x0[4:7], pos.values[k0], atol=1e-12)
    np.testing.assert_allclose(x0[0:4], log["attitude"].values[k0], atol=1e-6)  # normalised
    np.testing.assert_allclose(x0[10:13], log["rate"].values[k0], atol=1e-12)
    np.testing.assert_array_equal(x0[WRENCH:], 0.0)
    ts = timeseries(r)
    assert set(ts["sensor_names"].tolist()) == set(POSE_SENSORS)


def test_a_vehicle_from_the_logs_px4_parameters() -> None:
    from qukf.logs import LogError, px4_rotor_geometry
    from qukf.replay.stream import disc_inertia, vehicle_from_log
    from test_logs_ulog import _jmavsim_like_parameters

    params = _jmavsim_like_parameters()
    log = dataclasses.replace(_example(), parameters=params)
    v = vehicle_from_log(log, 0.8)
    g = px4_rotor_geometry(params)
    np.testing.assert_allclose(v.effectiveness(), g.effectiveness(), atol=1e-12)
    np.testing.assert_array_equal(v.thrust_max_n, 4.0)
    radius = float(np.hypot(0.1167, 0.1167))
    np.testing.assert_allclose(v.inertia, disc_inertia(0.8, radius))
    assert v.inertia[0, 0] == pytest.approx(0.8 * radius**2 / 4) and v.mass_kg == 0.8
    v2 = vehicle_from_log(log, 0.8, (0.005, 0.005, 0.009))
    np.testing.assert_allclose(np.diag(v2.inertia), [0.005, 0.005, 0.009])
    with pytest.raises(LogError, match="cannot hover"):
        vehicle_from_log(log, 2.0)  # 4 x 4.0 N cannot lift 2 kg


def test_the_export_refuses_what_the_csv_schema_cannot_hold(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from qukf.logs import LogError
    from qukf.replay.export import export_csv

    n = 3
    run = SimpleNamespace(t=np.arange(n) * 0.01, y_meas=np.tile([1.0, 0, 0, 0, 0, 0, 1, 0, 0, 0], (n, 1)),
                          u_measured=np.tile([0.0, 0.0, 30.0, 0.0, 0.0, 0.0], (n, 1)), wrench_true=np.zeros((n, 6)),
                          sensor_set="paper")
    export_csv(run, tmp_path / "ok.csv")  # type: ignore[arg-type]
    back = read_log(tmp_path / "ok.csv")
    np.testing.assert_array_equal(back["thrust_torque"].values[:, 0], 30.0)
    run.u_measured[1, 0] = 0.5  # a tilted rotor's body force along x
    with pytest.raises(LogError, match="tilted rotors"):
        export_csv(run, tmp_path / "tilted.csv")  # type: ignore[arg-type]
    assert not (tmp_path / "tilted.csv").exists()


# The smoothed round trip: the replay's smoothed force RMSE within this of the simulation's own
# smoothed series (the same chain of nodes: one per 10 ms sample).
SMOOTHED_ROUND_TRIP_RTOL = 0.02


def test_smooth_lag_adds_the_smoothed_estimates_to_the_replay_and_agrees_with_the_simulation(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--smooth-lag`` on a replayed simulation: ``<estimator>-smoothed`` in replay.json and
    timeseries.npz, at the rows of the filter, closer to the true wrench than the filter, and as
    close as the simulation's own ``--smooth-lag`` run."""
    cfg = tmp_path / "run.toml"
    cfg.write_text("duration_s = 8.0\nseed = 3\n")
    csv = tmp_path / "run.csv"
    code, _, err = _run(["simulate", "--config", str(cfg), "--out", str(tmp_path / "sim"), "--no-progress",
                         "--export-csv", str(csv), "--smooth-lag", "0.25"], capsys)
    assert code == 0, err
    code, text, err = _run(["replay", str(csv), "--out", str(tmp_path / "rep"), "--no-progress",
                            "--estimators", "qukf-coupled", "--smooth-lag", "0.25", "--defaults", "simulation"],
                           capsys)
    assert code == 0, err
    assert "qukf-coupled-smoothed: smoothed with a lag of 0.25 s" in text
    info = json.loads((tmp_path / "rep" / "replay.json").read_text())
    filt, smooth = info["estimators"]["qukf-coupled"], info["estimators"]["qukf-coupled-smoothed"]
    assert smooth["lag_s"] == 0.25 and smooth["rows_in_last_lag"] > 0
    assert set(smooth["windows"][0]) == WINDOW_KEYS - {"reference"}  # no covariance: no band
    metrics = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    sim_smoothed = metrics["filters"]["qukf-coupled-smoothed"]["rmse"]
    for c in ("Fx", "Fy", "Fz"):
        assert smooth["truth_rmse"][c] < filt["truth_rmse"][c], c
        assert smooth["truth_rmse"][c] == pytest.approx(sim_smoothed[c], rel=SMOOTHED_ROUND_TRIP_RTOL), c
    ts = np.load(tmp_path / "rep" / "timeseries.npz")
    assert ts["qukf_coupled_smoothed_wrench"].shape == ts["qukf_coupled_wrench"].shape
    assert np.all(ts["qukf_coupled_smoothed_future_s"] <= 0.25 + 1e-9)


def test_a_negative_smoothing_lag_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run(["replay", str(EXAMPLE), "--out", str(tmp_path / "o"), "--smooth-lag", "-1"], capsys)
    assert code == 2 and err.startswith("qukf: error: --smooth-lag: must be a finite number") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
