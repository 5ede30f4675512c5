"""The one loop that runs an estimator over a fixed-rate stream of inputs and measurements.

For ``k = 1 .. n - 1`` it predicts with the input over step ``k`` (``us[k - 1]``), updates with
``ys[k]`` and hands step ``k`` to the caller's ``record``: the studies record the attitude and
the wrench (and stop at a non-finite estimate), the consistency runs the state, its covariance
and the innovations. (A replay runs on a log's own instants with the asynchronous API, and a
simulation interleaves the estimators with the plant: neither is a fixed-rate stream.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

# What a filter raises when it breaks down (a covariance no longer positive definite, a NaN).
FILTER_FAILURES: tuple[type[BaseException], ...] = (ValueError, ArithmeticError, np.linalg.LinAlgError)


class SteppedEstimator(Protocol):
    """What the loop calls of an estimator (``step`` only when asked to fuse the two)."""

    def predict(self, u: ArrayLike) -> None: ...

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None: ...


@dataclass(frozen=True)
class StreamStop:
    """Where a run over a stream stopped before its end: the step, and why."""

    step: int
    error: str


def run_over_stream(est: Any, us: NDArray[np.float64], ys: NDArray[np.float64],
                    record: Callable[[int], str | None], update_every: int = 1,
                    present: NDArray[np.bool_] | None = None, fused: bool = False,
                    catch: bool = True) -> StreamStop | None:
    """Step ``est`` over the stream ``(us, ys)`` (n rows each): for ``k = 1 .. n - 1``,
    ``predict(us[k - 1])`` (the rotors' body wrench over step k, (6,)), then
    ``update_all(ys[k], present)`` when ``k`` is a multiple of ``update_every`` (else
    ``update_all(None)``, prediction only; ``present`` the groups measured, None: all), or, with
    ``fused``, ``est.step(us[k - 1], ys[k])`` (the two in one compiled call); then
    ``record(k)``, whose message, if it returns one, stops the run there.

    Returns None when the run reached the end, else where and why it stopped: a message of
    ``record``, or, with ``catch``, a breakdown of the filter (:data:`FILTER_FAILURES`, as
    ``"Type: message"``; without ``catch`` it is raised).
    """
    for k in range(1, ys.shape[0]):
        try:
            if fused:
                est.step(us[k - 1], ys[k])
            else:
                est.predict(us[k - 1])
                est.update_all(ys[k] if k % update_every == 0 else None, present)
            why = record(k)
        except FILTER_FAILURES as exc:
            if not catch:
                raise
            return StreamStop(k, f"{type(exc).__name__}: {exc}")
        if why is not None:
            return StreamStop(k, why)
    return None
