"""How much memory a planned piece of work may take: the system's available memory, and one
check that refuses work whose records would not fit (its message names both numbers)."""

from __future__ import annotations

import os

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
