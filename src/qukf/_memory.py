"""How much memory a planned piece of work may take: the system's available memory, and one
check that refuses work whose records would not fit (its message names both numbers); and
:func:`release_free_memory`, which hands the C heap's free pages back to the system between
the phases of a long replay."""

from __future__ import annotations

import ctypes
import functools
import os
from collections.abc import Callable

from qukf.configio import ConfigError

# The share of the available memory a run's records may take: the rest is for the interpreter,
# the libraries and the page cache.
MEMORY_SHARE = 0.8


class RunTooLarge(ConfigError):
    """Work whose records would not fit in the memory available (its message says by how much)."""


def available_bytes() -> int | None:
    """The memory the system has available for a new allocation (bytes; Linux's
    ``MemAvailable``, else the free physical pages), or None when it cannot say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(need_bytes: int, what: str, remedy: str, have_bytes: int | None = None) -> None:
    """:class:`RunTooLarge` when ``need_bytes`` is more than :data:`MEMORY_SHARE` of the memory
    available (``have_bytes``, default :func:`available_bytes`; nothing when it is unknown):
    "the ``what`` would need about X GB, more than 80 % of the Y GB available; ``remedy``"."""
    have = available_bytes() if have_bytes is None else have_bytes
    if have is not None and need_bytes > MEMORY_SHARE * have:
        raise RunTooLarge(f"{what} would need about {need_bytes / 1e9:.3g} GB, more than {100 * MEMORY_SHARE:g} % of "
                          f"the {have / 1e9:.3g} GB available; {remedy}")


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none (macOS, musl)."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (AttributeError, OSError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim  # type: ignore[no-any-return]


def release_free_memory() -> bool:
    """Return the C heap's free pages to the operating system (glibc's ``malloc_trim(0)``), so
    that the resident memory is what is in use. numpy's arrays of a few MiB to 32 MiB come
    from the heap once glibc has raised its mmap threshold, and the holes that their freeing
    leaves below a live array otherwise stay resident: after the events of a 910 000-row CSV
    were built, 75 MiB of them. It changes no number, and takes milliseconds (3.3 ms for 240 MiB
    of holes).
    Returns whether it could be asked (False where the C library has no ``malloc_trim``)."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
