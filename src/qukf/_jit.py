"""The one place where numba enters the package.

Every compiled function in qukf is written once, as plain Python that numba's nopython mode
accepts, and decorated with :func:`jit`. Setting ``NUMBA_DISABLE_JIT=1`` runs exactly the same
source uncompiled, so the compiled path and the plain path can never drift apart.
"""

from __future__ import annotations

import functools
import hashlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numba
from numba.core import event as numba_event

F = TypeVar("F", bound=Callable[..., Any])

_PACKAGE = Path(__file__).resolve().parent


def _cache_root() -> Path:
    """Where numba keeps qukf's cache: beside the sources, or under ``NUMBA_CACHE_DIR``."""
    configured: str = getattr(numba.config, "CACHE_DIR", "")
    return Path(configured) if configured else _PACKAGE


_STAMP = _cache_root() / "__pycache__" / "numba-sources.sha1"


@functools.lru_cache(maxsize=1)
def sources_digest() -> str:
    """A digest of every source file of the package (names and contents), as they were when
    this process first asked: the sources its kernels were compiled from."""
    digest = hashlib.sha1()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _write_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` by a rename (:func:`qukf._io.write_atomic`), its folder made first:
    a process reading it concurrently (another worker of ``qukf compile``) sees the old
    content or the new, never a part."""
    from qukf._io import write_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, text)


def purge_stale_cache() -> bool:
    """Delete numba's on-disk cache when any source file of the package has changed.

    numba keys a cache entry on the file of the cached function only, so editing a kernel in
    one file leaves the callers cached in other files running the old code. A digest of all
    of qukf's sources, kept beside the cache, detects any edit; the whole cache is then
    dropped (with the marks of :func:`mark_precompiled`) and rebuilt on first use. Returns
    True when it purged. A read-only installation is left alone (its sources do not change).
    """
    hexdigest = sources_digest()
    try:
        if _STAMP.exists() and _STAMP.read_text() == hexdigest:
            return False
        root = _cache_root()
        for path in list(root.rglob("*.nbi")) + list(root.rglob("*.nbc")):
            path.unlink(missing_ok=True)
        for path in _STAMP.parent.glob("numba-precompiled-*"):
            path.unlink(missing_ok=True)
        _write_atomic(_STAMP, hexdigest)
    except OSError:
        return False
    return True


def _mark(target: str) -> Path:
    return _STAMP.parent / f"numba-precompiled-{target}"


def mark_precompiled(target: str) -> None:
    """Record that ``qukf compile --for target`` filled the cache for today's sources."""
    try:
        _write_atomic(_mark(target), sources_digest())
    except OSError:
        pass


def is_precompiled(target: str) -> bool:
    """True if :func:`mark_precompiled` ran for ``target`` and the sources have not changed since."""
    try:
        return _mark(target).read_text() == sources_digest()
    except OSError:
        return False


purge_stale_cache()


class CompileTally(NamedTuple):
    """What numba compiled in this process so far: ``kernels`` (qukf's functions, one per
    signature), ``seconds`` (wall time spent compiling, any function, nested compilations
    counted once) and ``loaded`` (qukf's compiled functions defined so far, compiled or not)."""

    kernels: int
    seconds: float
    loaded: int


class _CompileListener(numba_event.Listener):
    """Counts and times numba's compilations (cache misses: a cache hit fires no event).

    numba compiles under one process-wide lock and nests a callee's compilation inside its
    caller's, so the events arrive as a well-nested sequence; the outermost pair bounds the
    time spent. The counters are read from other threads (the progress lines), hence the lock.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth = 0
        self._started = 0.0
        self.kernels = 0
        self.seconds = 0.0

    def on_start(self, event: numba_event.Event) -> None:
        with self._lock:
            if self._depth == 0:
                self._started = time.perf_counter()
            self._depth += 1

    def on_end(self, event: numba_event.Event) -> None:
        dispatcher = (event.data or {}).get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        with self._lock:
            self._depth -= 1
            if module.split(".")[0] == "qukf":
                self.kernels += 1
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._started

    def seconds_now(self) -> float:
        """``seconds`` including a compilation still under way."""
        with self._lock:
            running = time.perf_counter() - self._started if self._depth > 0 else 0.0
            return self.seconds + running


_LISTENER = _CompileListener()
numba_event.register("numba:compile", _LISTENER)
_LOADED: list[object] = []  # every dispatcher jit() and its variants made


def compile_tally() -> CompileTally:
    """The process's :class:`CompileTally` now (subtract two to get an interval's)."""
    return CompileTally(_LISTENER.kernels, _LISTENER.seconds_now(), len(_LOADED))


def _loaded(dispatcher: Any) -> Any:
    _LOADED.append(dispatcher)
    return dispatcher


def jit(fn: F) -> F:
    """Compile ``fn`` in nopython mode with an on-disk cache (a no-op under NUMBA_DISABLE_JIT)."""
    return _loaded(numba.njit(cache=True, nogil=True, error_model="numpy")(fn))  # type: ignore[no-any-return]


def jit_inline(fn: F) -> F:
    """:func:`jit`, inlined into its compiled callers at numba's IR level.

    For the small accessors that hand out views of a workspace: a called function must build
    every view it returns (tens of nanoseconds each, used or not), while inlined, the views
    the caller does not use vanish and the rest cost nothing measurable.
    """
    return _loaded(numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn))  # type: ignore[no-any-return]


def is_compiled(fn: object) -> bool:
    """True if ``fn`` is a numba dispatcher that nopython code can call."""
    return isinstance(fn, numba.core.registry.CPUDispatcher)


def python_version(fn: F) -> F:
    """The plain-Python body of a :func:`jit` function (itself when JIT is disabled)."""
    return getattr(fn, "py_func", fn)  # type: ignore[return-value,no-any-return]


def entry_point_after_first_call(fn: Callable[..., Any], install: Callable[[Callable[..., Any]], None]
                                 ) -> Callable[..., Any]:
    """A stand-in for the compiled ``fn`` that, on its first call, calls ``fn`` and hands
    ``install`` the entry point of the overload that call ran; the caller puts it in its place.

    numba's dispatcher types every argument of every call to pick an overload: about 70 ns
    per array and more for a tuple or a structured array, 1.3-1.5 µs for a filter step's 18
    arguments, a sixth of an EKF step. The entry point is the overload's own wrapper, which
    unboxes the arguments and runs, without that search. It does not check types: only a caller
    whose every later call passes arguments of the first call's types (dtype, dimensions,
    layout; the filters pass buffers they own and inputs they have made contiguous float64)
    may use it. ``fn`` itself is returned when it is not compiled (``NUMBA_DISABLE_JIT=1``).
    """
    if not is_compiled(fn):
        return fn
    dispatcher: Any = fn

    def first(*args: Any) -> Any:
        out = dispatcher(*args)
        overload = dispatcher.overloads.get(tuple(numba.typeof(a) for a in args))
        install(dispatcher if overload is None else overload.entry_point)
        return out

    return first


def jit_uncached(fn: F) -> F:
    """:func:`jit` without the on-disk cache, for functions that take compiled functions as
    arguments.

    numba records such arguments in the cache index by identity, so a disk entry is never hit
    by a later process (each process would append a new, useless entry), and reading the
    index imports the modules of the argument functions (a crash when that module is a test
    file). Keep these functions thin: put the arithmetic into array-only :func:`jit` kernels,
    which are cached.
    """
    return _loaded(numba.njit(cache=False, nogil=True, error_model="numpy")(fn))  # type: ignore[no-any-return]


@jit
def _one_more(x: float) -> float:
    return x + 1.0


def load_compiler() -> None:
    """Load numba's code generator now, by a call to a tiny compiled function.

    A process's first compiled call loads numba's lowering registries (it imports the rest of
    numba, and SciPy's BLAS for ``np.dot``): about 0.4 s, whichever function it is, cached or
    not. A command that waits for its input in another process (``qukf replay`` reads its log
    in the figures' helper) spends that wait here instead of after it.
    """
    _one_more(0.0)
