"""A monotonic clock that compiled code can read, for timing inside a compiled loop.

:func:`monotonic_ns` is ``time.perf_counter_ns()`` for compiled callers: on Linux both read
``clock_gettime(CLOCK_MONOTONIC)``, so a time taken in a compiled loop and one taken in
Python are on the same clock and can be subtracted. The call is emitted as a call of the C
library's ``clock_gettime`` by name (resolved when the code is loaded, as numba resolves
``sin``), so the callers stay cacheable on disk; a ``ctypes`` function pointer would bake an
address into them and could not be cached. About 20 ns a call (the vDSO).

:data:`COMPILED_CLOCK` says whether the compiled clock is available: on Linux, with numba
compiling. Elsewhere (or under ``NUMBA_DISABLE_JIT=1``) :func:`monotonic_ns` is
``time.perf_counter_ns`` itself, for plain-Python callers; code that must time itself in a
compiled loop checks :data:`COMPILED_CLOCK` first.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

# Linux's clock id for CLOCK_MONOTONIC (<linux/time.h>), the clock of time.perf_counter_ns.
_CLOCK_MONOTONIC_LINUX = 1
_NS_PER_S = 1_000_000_000

COMPILED_CLOCK = sys.platform.startswith("linux") and not numba.config.DISABLE_JIT  # type: ignore[attr-defined]


@intrinsic
def _clock_gettime_monotonic_ns(typingctx: Any) -> Any:
    """``clock_gettime(CLOCK_MONOTONIC, &ts)``, returned as ``ts.tv_sec * 1e9 + ts.tv_nsec`` (int64).

    ``struct timespec`` is two 64-bit integers on 64-bit Linux (``time_t`` and ``long``)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i32, i64 = ir.IntType(32), ir.IntType(64)
        timespec = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(fn, [ir.Constant(i32, _CLOCK_MONOTONIC_LINUX), ts])
        sec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 0))
        nsec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 1))
        return builder.add(builder.mul(sec, ir.Constant(i64, _NS_PER_S)), nsec)

    return types.int64(), codegen


if COMPILED_CLOCK:
    @numba.njit(cache=True, nogil=True, inline="always")
    def monotonic_ns() -> int:
        """Nanoseconds on the monotonic clock of ``time.perf_counter_ns`` (compiled callers)."""
        return _clock_gettime_monotonic_ns()  # type: ignore[call-arg,no-any-return]
else:
    monotonic_ns = time.perf_counter_ns  # type: ignore[assignment]
