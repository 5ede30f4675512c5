"""The one loop over a fixed-rate stream: what it calls at each step, and how it stops."""

from __future__ import annotations

import numpy as np
import pytest

from qukf.estimators.over_stream import StreamStop, run_over_stream

N = 7


class Calls:
    """An estimator that writes down what it is asked, and breaks down at step ``fail_at``."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.calls: list[tuple[str, float | None]] = []
        self.fail_at = fail_at

    def predict(self, u: np.ndarray) -> None:
        self.calls.append(("predict", float(u[0])))
        if self.fail_at is not None and len([c for c in self.calls if c[0] == "predict"]) == self.fail_at:
            raise np.linalg.LinAlgError("P is not positive definite")

    def update_all(self, y: np.ndarray | None, present: np.ndarray | None = None) -> None:
        self.calls.append(("update", None if y is None else float(y[0])))

    def step(self, u: np.ndarray, y: np.ndarray) -> None:
        self.calls.append(("step", float(u[0]) + float(y[0])))


US = np.arange(N, dtype=float)[:, None] * np.ones((1, 6))
YS = 10.0 * np.arange(N, dtype=float)[:, None] * np.ones((1, 10))


def test_each_step_predicts_with_the_input_over_it_then_updates() -> None:
    est, seen = Calls(), []
    assert run_over_stream(est, US, YS, lambda k: seen.append(k), update_every=2) is None
    assert seen == list(range(1, N))
    assert est.calls[:6] == [("predict", 0.0), ("update", None), ("predict", 1.0), ("update", 20.0),
                             ("predict", 2.0), ("update", None)]
    fused = Calls()
    run_over_stream(fused, US, YS, lambda k: None, fused=True)
    assert fused.calls == [("step", (k - 1) + 10.0 * k) for k in range(1, N)]


def test_a_record_message_or_a_breakdown_stops_the_run() -> None:
    assert run_over_stream(Calls(), US, YS, lambda k: "non-finite" if k == 3 else None) == StreamStop(3, "non-finite")
    stop = run_over_stream(Calls(fail_at=4), US, YS, lambda k: None)
    assert stop == StreamStop(4, "LinAlgError: P is not positive definite")
    with pytest.raises(np.linalg.LinAlgError):
        run_over_stream(Calls(fail_at=4), US, YS, lambda k: None, catch=False)
