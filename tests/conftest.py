"""Shared test settings. Tolerances used by several test files are named here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Compiled functions are slow on their first call (numba compiles them), so hypothesis's
# deadline is off; the number of examples is kept modest for CI time.
settings.register_profile("qukf", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("qukf")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every random draw in the tests comes from one of these."""
    return np.random.default_rng(12345)


# The step of the central differences that differentiate an analytic trajectory (s): its
# truncation error (h^2 times the third derivative) and round-off (1e-16 / h^2 for the second
# derivative) are both near 1e-8 for motions of about 1 rad/s and 1 m.
ANALYTIC_STEP_S = 1e-4


def analytic_motion(r_fn, q_fn, t: np.ndarray):  # type: ignore[no-untyped-def]
    """The position ``r_fn(t)`` (N, 3) m, its velocity and acceleration by central differences,
    the attitude ``q_fn(t)`` (N, 4) and its rotation matrices (N, 3, 3): ``(r, v, a, q, R)``."""
    from qukf import quaternion as qt

    h = ANALYTIC_STEP_S
    r = r_fn(t)
    v = (r_fn(t + h) - r_fn(t - h)) / (2 * h)
    a = (r_fn(t + h) - 2 * r + r_fn(t - h)) / h**2
    q = q_fn(t)
    return r, v, a, q, qt.to_matrix(q)


def simulate_to_csv(folder: Path, config_toml: str) -> Path:
    """``qukf simulate --config`` (the run configuration ``config_toml``) into ``folder``, exported
    as a flight-log CSV (``--export-csv``): the CSV's path."""
    from qukf.cli import main

    (folder / "run.toml").write_text(config_toml)
    csv = folder / "run.csv"
    assert main(["simulate", "--config", str(folder / "run.toml"), "--out", str(folder / "sim"), "--no-progress",
                 "--export-csv", str(csv)]) == 0
    return csv


def hide_package(monkeypatch: pytest.MonkeyPatch, package: str) -> None:
    """Make every import of ``package`` (and its submodules) fail as if it were not installed."""
    import builtins

    real_import = builtins.__import__

    def hidden(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        if name == package or name.startswith(package + "."):
            raise ImportError(f"No module named {package!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", hidden)
