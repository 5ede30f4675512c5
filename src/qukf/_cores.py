"""The cores this process may run on: what the commands size their worker processes and threads
by (a CPU affinity mask or a container's limit counts, not the machine's whole count)."""

from __future__ import annotations

import os


def local_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
