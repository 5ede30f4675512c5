"""What a log covers: for each stream a replay needs (the fused sensors and the input), where its
valid samples start and end, and its gaps.

A *gap* is a stretch between two valid samples longer than :data:`GAP_INTERVALS` times the
stream's median interval: the replay predicts through it on the model alone (a sensor) or holds
the last input (the input). A stream that *ends early* stops more than :data:`GAP_INTERVALS`
of its intervals before the last sample of the others. Each is a warning line (and, for a ULog
that pyulog found damaged, so is that), and ``replay.json`` gets ``coverage``:
``{"<stream>": {"t0", "t1", "gaps": [[t0, t1], ...], "gaps_total"}}`` (s): the first
:data:`GAPS_LISTED_MAX` gaps and how many there are (a bursty log can have one every other
sample: hundreds of thousands, whose list would outweigh the rest of the file).

The *covered span* is where every needed stream has samples, each stream reaching
:data:`GAP_INTERVALS` of its intervals past its first and last sample (less than that is no
gap): from the latest start to the earliest end. A statistics window or a calibration window
outside it is refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qukf.logs import FlightLog, LogError
from qukf.logs.core import Array

# A stretch without samples longer than this many of the stream's median intervals is a gap.
GAP_INTERVALS = 10.0
# A window's bound may lie this far (s) outside the covered span (a bound typed rounded).
WINDOW_EDGE_S = 1e-6
# A stream's gaps told one line each, at most (the rest in one line: a log can have thousands).
GAP_LINES_MAX = 3
# A stream's gaps kept and listed in replay.json, at most (the count and the longest are of all).
GAPS_LISTED_MAX = 1000


@dataclass(frozen=True)
class StreamCoverage:
    """One stream's valid samples: the first and the last (s), its median interval (s), and its
    gaps ``(t0, t1)`` (s), each between two valid samples: the first :data:`GAPS_LISTED_MAX` of
    them, ``gaps_total`` in all and the ``longest`` (None without one)."""

    name: str
    t0: float
    t1: float
    median_interval_s: float
    gaps: tuple[tuple[float, float], ...]
    gaps_total: int = 0
    longest: tuple[float, float] | None = None

    @property
    def reach_s(self) -> tuple[float, float]:
        """Where the stream counts as covering (s): its first and last sample, widened by
        :data:`GAP_INTERVALS` of its intervals."""
        pad = GAP_INTERVALS * self.median_interval_s
        return self.t0 - pad, self.t1 + pad

    def to_json(self) -> dict[str, object]:
        return {"t0": self.t0, "t1": self.t1, "gaps": [list(g) for g in self.gaps], "gaps_total": self.gaps_total}


def stream_coverage(name: str, t: Array) -> StreamCoverage:
    """The coverage of the valid sample times ``t`` (N,) s of the stream ``name`` (N >= 1)."""
    dt = np.diff(t)
    median = float(np.median(dt)) if dt.size else 0.0
    at = np.flatnonzero(dt > GAP_INTERVALS * median) if median > 0 else np.zeros(0, dtype=np.int64)
    if at.size == 0:
        return StreamCoverage(name, float(t[0]), float(t[-1]), median, ())
    gaps = tuple((float(t[i]), float(t[i + 1])) for i in at[:GAPS_LISTED_MAX])
    k = int(at[np.argmax(dt[at])])  # the first of the longest
    return StreamCoverage(name, float(t[0]), float(t[-1]), median, gaps, int(at.size), (float(t[k]), float(t[k + 1])))


@dataclass(frozen=True)
class Coverage:
    """The needed streams' coverage, and the warnings it gives (one line each)."""

    streams: tuple[StreamCoverage, ...]
    warnings: tuple[str, ...]

    @property
    def span_s(self) -> tuple[float, float]:
        """The covered span: where every needed stream covers (s, :attr:`StreamCoverage.reach_s`),
        from no earlier than the first sample of any."""
        lo = max(max(s.reach_s[0] for s in self.streams), min(s.t0 for s in self.streams))
        return lo, min(s.reach_s[1] for s in self.streams)

    def to_json(self) -> dict[str, object]:
        return {s.name: s.to_json() for s in self.streams}

    def check_window(self, a: float, b: float, option: str) -> None:
        """:class:`LogError` naming ``option`` when ``[a, b]`` reaches outside the covered span."""
        lo, hi = self.span_s
        if a < lo - WINDOW_EDGE_S or b > hi + WINDOW_EDGE_S:
            raise LogError(f"{option} {a:g}:{b:g}: reaches beyond what every stream the replay needs covers, "
                           f"{lo:.3f} .. {hi:.3f} s (past it, an estimate is held or a sensor missing, not measured)")


def log_coverage(log: FlightLog, sensors: Sequence[str], input_name: str, input_t: Array) -> Coverage:
    """The coverage of the sensors ``sensors`` of ``log`` and of its input (``input_name``, the
    times ``input_t`` of its valid rows)."""
    times = {n: log[n].valid_samples()[0] for n in sensors if n in log}
    streams = [stream_coverage(n, t) for n, t in times.items() if t.size]
    streams.append(stream_coverage(input_name, input_t))
    end = max(s.t1 for s in streams)
    warnings = []
    for s in streams:
        if end - s.t1 > max(GAP_INTERVALS * s.median_interval_s, WINDOW_EDGE_S):
            held = "the replay holds its last value" if s.name == input_name else "the estimate runs on the model alone"
            warnings.append(f"the {s.name} stream ends at {s.t1:.3f} s, {end - s.t1:.3f} s before the others "
                            f"({end:.3f} s): after it {held}")
        for a, b in s.gaps[:GAP_LINES_MAX]:
            warnings.append(f"the {s.name} stream has a gap of {b - a:.3f} s ({a:.3f} .. {b:.3f} s; its median "
                            f"interval is {s.median_interval_s:.3g} s)")
        if s.gaps_total > GAP_LINES_MAX and s.longest is not None:
            a, b = s.longest
            listed = "each" if s.gaps_total == len(s.gaps) else f"the first {len(s.gaps)}"
            warnings.append(f"the {s.name} stream has {s.gaps_total - GAP_LINES_MAX} more gaps, the longest of all "
                            f"{b - a:.3f} s ({a:.3f} .. {b:.3f} s); replay.json lists {listed} under coverage")
    if any("damaged stretch" in n for n in log.notes):
        warnings.append("the log is damaged or cut short (pyulog skipped messages): its streams may end early or "
                        "have gaps")
    return Coverage(tuple(streams), tuple(warnings))
