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
