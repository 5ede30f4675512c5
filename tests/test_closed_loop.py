"""Compiled stretches of the closed loop (qukf.runs.closed_loop) and the routine steps
they take (qukf.filters.routine): the same records as the Python loop, bit for bit, with the
steps that are not routine (gate rejections, resets) left to the Python path."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

import qukf.sim.loop as loop_mod
from qukf._clock import COMPILED_CLOCK, monotonic_ns
from qukf._jit import jit
from qukf.dispatch import physical_state
from qukf.estimators import make_estimator
from qukf.evaluation.bench import hover_state, measurement_stream
from qukf.filters.routine import NOT_ROUTINE, routine_step
from qukf.models import COUPLED, PAPER
from qukf.models.params import EstimatorConfig, ModelParams, SensorNoise
from qukf.runs.run import RunConfig, make_run_estimator, scenario_or_default
from qukf.sim.loop import SimResult, simulate

needs_clock = pytest.mark.skipif(not COMPILED_CLOCK, reason="compiled stretches need numba and Linux's clock")

SHORT_S = 9.0  # 900 steps, the first push (5-13 s) among them
# Stretches of a few steps, so that a short run crosses many of their ends.
TEST_STRETCH_STEPS = 97
# Timing-only entries: the only ones allowed to differ between the two paths.
TIMING_KEYS = ("update_us", "compiled_steps")


def _run(name: str, config: RunConfig, stretches: bool) -> tuple[SimResult, object]:
    est = make_run_estimator(name, config)
    result = simulate(config, scenario_or_default(None, config), est, (), progress=False, stretches=stretches)
    return result, est


def _assert_same_records(a: SimResult, b: SimResult) -> None:
    A, B = a.to_arrays(), b.to_arrays()
    assert A.keys() == B.keys()
    for key in A:
        if key.endswith(TIMING_KEYS):
            continue
        assert np.array_equal(A[key], B[key]), key


def _assert_same_estimator(ea: object, eb: object) -> None:
    fa, fb = ea.filter, eb.filter  # type: ignore[attr-defined]
    assert fa.t_ns == fb.t_ns
    assert np.array_equal(fa.filter.x, fb.filter.x) and np.array_equal(fa.filter.P, fb.filter.P)
    assert np.array_equal(fa.filter.rejected, fb.filter.rejected)
    assert fa.health == fb.health
    assert fa.filter.repairs == fb.filter.repairs
    assert np.array_equal(fa.filter.innovation, fb.filter.innovation)


@needs_clock
@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_stretches_equal_the_python_loop(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(loop_mod, "STRETCH_STEPS", TEST_STRETCH_STEPS)
    config = dataclasses.replace(RunConfig(), duration_s=SHORT_S)
    a, ea = _run(name, config, stretches=False)
    b, eb = _run(name, config, stretches=True)
    _assert_same_records(a, b)
    _assert_same_estimator(ea, eb)
    assert a.compiled_steps == 0
    # Every step after the two warm-up steps, but for the few the Python path took.
    assert b.compiled_steps > 0.9 * config.n_steps
    assert np.all(b.estimates[name].update_us > 0.0)


@needs_clock
def test_steps_that_are_not_routine_go_to_python(monkeypatch: pytest.MonkeyPatch) -> None:
    """A position gate at p = 0.9 rejects about one sample in ten, and rejection streaks reset
    the position: each of those steps ends a stretch and is taken in Python."""
    monkeypatch.setattr(loop_mod, "STRETCH_STEPS", TEST_STRETCH_STEPS)
    base = RunConfig()
    sensors = dict(base.estimator.sensors)
    sensors["position"] = SensorNoise(gate_probability=0.9)
    config = dataclasses.replace(base, duration_s=SHORT_S,
                                 estimator=dataclasses.replace(base.estimator, sensors=sensors))
    a, ea = _run("qukf-coupled", config, stretches=False)
    b, eb = _run("qukf-coupled", config, stretches=True)
    _assert_same_records(a, b)
    _assert_same_estimator(ea, eb)
    rejected = int(eb.filter.filter.rejected.sum())  # type: ignore[attr-defined]
    assert rejected > 20
    assert 0 < b.compiled_steps < config.n_steps - rejected


def test_a_run_without_stretches_records_none(monkeypatch: pytest.MonkeyPatch) -> None:
    """Beside estimators keep the Python loop: every step is its own."""
    config = dataclasses.replace(RunConfig(), duration_s=1.0)
    est = make_run_estimator("qukf-coupled", config)
    other = make_run_estimator("ekf-coupled", config)
    result = simulate(config, scenario_or_default(None, config), est, (other,), progress=False)
    assert result.compiled_steps == 0


def _routine_filter(name: str) -> object:
    return make_estimator(name, ModelParams(), EstimatorConfig(), hover_state())


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled"])
def test_routine_step_equals_the_filter_step(name: str) -> None:
    u, ys = measurement_stream(3)
    a, b = _routine_filter(name), _routine_filter(name)
    fa, fb = a.filter, b.filter  # type: ignore[attr-defined]
    for y in ys:
        fa.step(u, y)
        x, P, xs, Ps = fb.state_pairs()
        repairs = routine_step(x, P, u, y, fb.routine_buffers(), xs, Ps)
        assert repairs == 0
        fb.took_routine_steps(1, repairs)
        assert np.array_equal(fa.x, fb.x) and np.array_equal(fa.P, fb.P)
        assert np.array_equal(fa.innovation, fb.innovation)


def test_a_rejected_sample_is_not_routine_and_changes_nothing() -> None:
    u, ys = measurement_stream(1)
    est = _routine_filter("qukf-coupled")
    f = est.filter  # type: ignore[attr-defined]
    f.step(u, ys[0])
    outlier = ys[0].copy()
    outlier[4:7] += 5.0  # a 5 m position jump: far outside the gate
    x, P, xs, Ps = f.state_pairs()
    x0, P0, iws0 = x.copy(), P.copy(), f.measurement(0).iws.copy()
    assert routine_step(x, P, u, outlier, f.routine_buffers(), xs, Ps) == NOT_ROUTINE
    assert np.array_equal(x, x0) and np.array_equal(P, P0)
    assert np.array_equal(f.measurement(0).iws, iws0)
    # The Python path then takes the same step from the same state: the rejection counted once.
    f.step(u, outlier)
    assert f.rejected.tolist() == [0, 1, 0]


def test_the_estimator_refuses_routine_steps_during_a_rejection_streak() -> None:
    u, ys = measurement_stream(1)
    est = _routine_filter("qukf-coupled")
    assert est.routine_buffers() is not None  # type: ignore[attr-defined]
    outlier = ys[0].copy()
    outlier[4:7] += 5.0
    est.step(u, outlier)  # type: ignore[attr-defined]
    assert est.routine_buffers() is None  # type: ignore[attr-defined]


@jit
def _now() -> int:
    return monotonic_ns()  # type: ignore[no-any-return]


@needs_clock
def test_the_compiled_clock_is_perf_counter_ns() -> None:
    _now()  # compile
    before = time.perf_counter_ns()
    now = _now()
    after = time.perf_counter_ns()
    assert before <= now <= after


@pytest.mark.parametrize("model", [COUPLED, PAPER])
def test_physical_state_dispatches_to_the_model(model: object, rng: np.random.Generator) -> None:
    rec = model.record(ModelParams(), delta=EstimatorConfig().delta)  # type: ignore[attr-defined]
    x = model.from_physical(hover_state(), rec)  # type: ignore[attr-defined]
    x[model.layout.nx - 6:] += rng.normal(size=6)  # type: ignore[attr-defined]
    out = np.empty(19)
    _physical_into(x, rec, out)
    assert np.array_equal(out, model.physical_state(x, rec))  # type: ignore[attr-defined]


@jit
def _physical_into(x: np.ndarray, p_arr: np.ndarray, out: np.ndarray) -> None:
    physical_state(x, p_arr, out)


# --- two threads (qukf.sim.loop: the estimators beside the loop on a worker thread) ----------


def test_two_threads_give_the_records_of_one() -> None:
    from qukf.estimators import ESTIMATOR_NAMES
    from qukf.runs.run import with_sensors

    config = dataclasses.replace(with_sensors(RunConfig(), "paper+imu"), duration_s=1.5)
    results = []
    for threads in (1, 2):
        ests = [make_run_estimator(n, config) for n in ESTIMATOR_NAMES]
        results.append(simulate(config, scenario_or_default(None, config), ests[0], tuple(ests[1:]),
                                progress=False, threads=threads))
    _assert_same_records(*results)


class _Failing:
    """An estimator beside the loop that fails at its fifth measurement."""

    name = "failing"

    def __init__(self) -> None:
        self.calls = 0
        self.q_wb, self.r_w, self.v_w = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)
        self.omega_b, self.wrench = np.zeros(3), np.zeros(6)

    def predict(self, u: np.ndarray) -> None:
        pass

    def update_all(self, y: np.ndarray) -> None:
        self.calls += 1
        if self.calls == 5:
            raise RuntimeError("the fifth measurement")


def test_an_error_on_the_worker_thread_reaches_the_caller() -> None:
    config = dataclasses.replace(RunConfig(), duration_s=0.5)
    est = make_run_estimator("ekf-coupled", config)
    with pytest.raises(RuntimeError, match="the fifth measurement"):
        simulate(config, scenario_or_default(None, config), est, (_Failing(),), progress=False, threads=2)


def test_threads_must_be_one_or_two() -> None:
    config = dataclasses.replace(RunConfig(), duration_s=0.1)
    est = make_run_estimator("ekf-coupled", config)
    with pytest.raises(ValueError, match="threads: must be 1 or 2"):
        simulate(config, scenario_or_default(None, config), est, (), progress=False, threads=3)


def test_the_default_threads() -> None:
    from qukf.sim.loop import _threads

    assert _threads(None, 4, imu=False) == 1  # each step a few µs of Python: one thread is faster
    assert _threads(None, 1, imu=True) == 1
    assert _threads(None, 4, imu=True) == (2 if loop_mod.local_cores() > 1 else 1)
    assert _threads(1, 4, imu=True) == 1
