"""The one place where numba enters the package.

Every compiled function in qukf is written once, as plain Python that numba's nopython mode
accepts, and decorated with :func:`jit`. Setting ``NUMBA_DISABLE_JIT=1`` runs exactly the same
source uncompiled, so the compiled path and the plain path can never drift apart.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def jit(fn: F) -> F:
    """Compile ``fn`` in nopython mode with an on-disk cache (a no-op under NUMBA_DISABLE_JIT)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[return-value,no-any-return]


def is_compiled(fn: object) -> bool:
    """True if ``fn`` is a numba dispatcher that nopython code can call."""
    return isinstance(fn, numba.core.registry.CPUDispatcher)


def python_version(fn: F) -> F:
    """The plain-Python body of a :func:`jit` function (itself when JIT is disabled)."""
    return getattr(fn, "py_func", fn)  # type: ignore[return-value,no-any-return]


def jit_uncached(fn: F) -> F:
    """:func:`jit` without the on-disk cache, for functions that take compiled functions as
    arguments.

    numba records such arguments in the cache index by identity, so a disk entry is never hit
    by a later process (each process would append a new, useless entry), and reading the
    index imports the modules of the argument functions (a crash when that module is a test
    file). Keep these functions thin: put the arithmetic into array-only :func:`jit` kernels,
    which are cached.
    """
    return numba.njit(cache=False, nogil=True, error_model="numpy")(fn)  # type: ignore[return-value,no-any-return]
